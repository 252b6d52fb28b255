"""TOML in and out: read a run file, parse ``--set key=value``, print a configuration."""

from __future__ import annotations

import json
import math
import re
import sys
from pathlib import Path

from ..exceptions import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["dumps_toml", "load_toml", "parse_assignment"]

_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def load_toml(path: str | Path) -> dict:
    """The table of TOML file ``path``.

    Raises
    ------
    ConfigError
        The file is missing, unreadable or not valid TOML (the message has the line).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(str(path), f"cannot read the configuration file: {exc}") from exc
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(path), f"not valid TOML: {exc}") from exc


def parse_assignment(text: str) -> tuple[str, object]:
    """``"controller.lam=0.1"`` as ``("controller.lam", 0.1)``.

    The value is read as a TOML value (``0.1``, ``true``, ``[1, 2]``, ``"text"``,
    ``{factory = "m:f"}``); anything else is taken as a bare string (``mpc``,
    ``runs/x.urdf``), and ``none``/``null`` as no value.

    Raises
    ------
    ConfigError
        No ``=``, or an empty or malformed key.
    """
    key, sep, raw = text.partition("=")
    key, raw = key.strip(), raw.strip()
    if not sep:
        raise ConfigError(text, "a --set assignment needs the form key=value")
    parts = key.split(".")
    if not key or not all(_BARE_KEY.match(p) for p in parts):
        raise ConfigError(key or text, "a --set key is a dotted name such as controller.lam")
    if raw == "":
        raise ConfigError(key, "--set needs a value after '='")
    if raw.lower() in ("none", "null"):
        return key, None
    try:
        return key, tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return key, raw


def _key(k: str) -> str:
    return k if _BARE_KEY.match(k) else json.dumps(k)


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()
                               if x is not None) + "}"
    raise TypeError(f"no TOML form for {type(v).__name__}")


def dumps_toml(doc: dict, comments: dict[str, str] | None = None) -> str:
    """``doc`` (nested dicts of JSON values) as TOML; ``None`` values become comments,
    as TOML has no null. ``comments`` maps dotted keys to a trailing comment."""
    comments = comments or {}
    lines: list[str] = []

    def emit(table: dict, prefix: str) -> None:
        subtables = []
        for k, v in table.items():
            dotted = f"{prefix}{k}"
            note = f"  # {comments[dotted]}" if dotted in comments else ""
            if isinstance(v, dict) and v:
                subtables.append((k, v))
            elif v is None:
                lines.append(f"# {_key(k)} = (none){note}")
            else:
                lines.append(f"{_key(k)} = {_value(v)}{note}")
        for k, v in subtables:
            name = f"{prefix}{_key(k)}"
            lines.append("")
            lines.append(f"[{name}]")
            emit(v, name + ".")

    emit(doc, "")
    return "\n".join(lines).lstrip("\n") + "\n"
