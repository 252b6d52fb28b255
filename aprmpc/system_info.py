"""What a run or a benchmark ran on: CPU model and package versions."""

from __future__ import annotations

import functools
import platform
from importlib import metadata
from pathlib import Path


def cpu_model() -> str:
    """The CPU model name from /proc/cpuinfo (or the platform's processor string)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def dist_version(dist: str) -> str:
    """Installed version of distribution ``dist``, or ``"not installed"``."""
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "not installed"


@functools.lru_cache(maxsize=1)
def _package_versions() -> tuple[tuple[str, str], ...]:
    return tuple(_versions().items())


def package_versions() -> dict[str, str]:
    """Versions of Python and the packages aprmpc rests on (read once per process)."""
    return dict(_package_versions())


def _versions() -> dict[str, str]:
    """Versions of the packages a run depends on."""
    out = {"python": platform.python_version()}
    for dist in ("aprmpc", "pin", "proxsuite", "numpy", "scipy", "example-robot-data"):
        out[dist] = dist_version(dist)
    return out


def machine() -> dict:
    """Date, CPU model, core count, load average and Python version, for a report header."""
    import datetime
    import os

    return {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "load_average": [round(x, 2) for x in os.getloadavg()],
        "python": platform.python_version(),
    }
