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


GIT_INFO_TTL = 30.0  #: [s] how long git_info reuses its answer (four git calls: ~12 ms)
_git_cache: dict[str, tuple[float, dict | None]] = {}


def git_info(path: str | Path | None = None) -> dict | None:
    """The git commit of the aprmpc source that is running, or None outside a checkout.

    Returns ``{"commit": sha, "dirty": bool}`` when ``path`` (default: the aprmpc
    package folder) is tracked in a git work tree whose files are the ones imported, and
    None otherwise (a wheel install, no git, a package copied elsewhere). The answer is
    reused for ``GIT_INFO_TTL`` seconds (a campaign worker records one per run).
    """
    import time

    key = str(path)
    hit = _git_cache.get(key)
    now = time.monotonic()
    if hit is not None and now - hit[0] < GIT_INFO_TTL:
        return None if hit[1] is None else dict(hit[1])
    info = _git_info(path)
    _git_cache[key] = (now, info)
    return None if info is None else dict(info)


def _git_info(path: str | Path | None) -> dict | None:
    import subprocess

    pkg = Path(path) if path is not None else Path(__file__).resolve().parent

    def git(*args: str) -> str | None:
        try:
            out = subprocess.run(["git", "-C", str(pkg), *args], capture_output=True,
                                 text=True, timeout=10, stdin=subprocess.DEVNULL)
        except (OSError, subprocess.SubprocessError):
            return None
        return out.stdout.strip() if out.returncode == 0 else None

    top = git("rev-parse", "--show-toplevel")
    if not top or git("ls-files", "--error-unmatch", "__init__.py") is None:
        return None  # not a checkout, or the package is not a tracked folder of it
    commit = git("rev-parse", "HEAD")
    if not commit:
        return None
    status = git("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit, "dirty": bool(status)}


def available_memory() -> int | None:
    """Memory available to a new allocation [bytes] (MemAvailable), None if unknown."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None
