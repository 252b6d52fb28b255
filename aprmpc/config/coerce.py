"""Values from a TOML file, ``--set`` or a record's JSON, checked against a type hint.

:func:`coerce` turns a parsed value into what a parameter annotated with ``hint``
expects, or raises :class:`~aprmpc.exceptions.ConfigError` naming the key. It knows the
hints aprmpc's settings use: ``bool``, ``int``, ``float``, ``str``, ``numpy.ndarray``
(a list of numbers), ``list``/``tuple``, ``dict[K, V]`` (string keys converted to ``K``),
dataclasses (a table of their fields), callables (an object spec, see
:mod:`aprmpc.config.objects`), ``X | None`` and unions. A missing hint means "any value".
"""

from __future__ import annotations

import collections.abc
import dataclasses
import inspect
import math
import types
import typing
from typing import Any, Union

import numpy as np

from ..exceptions import ConfigError

__all__ = ["coerce", "describe_hint", "hint_of_default", "strip_optional"]

_NONE = type(None)


def _members(hint) -> tuple:
    origin = typing.get_origin(hint)
    if origin is Union or isinstance(hint, types.UnionType):
        return typing.get_args(hint)
    return (hint,)


def strip_optional(hint) -> tuple[Any, bool]:
    """``(hint without None, whether None is allowed)``."""
    members = _members(hint)
    rest = tuple(m for m in members if m is not _NONE)
    optional = len(rest) != len(members)
    if not rest:
        return Any, True
    return (rest[0] if len(rest) == 1 else Union[rest]), optional  # noqa: UP007


def hint_of_default(default) -> Any:
    """The hint an unannotated parameter gets from its default value."""
    if default is inspect.Parameter.empty or default is None:
        return Any
    if isinstance(default, bool):
        return bool
    if isinstance(default, (int, np.integer)):
        return int
    if isinstance(default, (float, np.floating)):
        return float
    if isinstance(default, str):
        return str
    if isinstance(default, np.ndarray):
        return float | np.ndarray
    return type(default)


def describe_hint(hint) -> str:
    """A short human name of ``hint`` for error messages and ``--help``."""
    if hint is Any:
        return "any value"
    members = _members(hint)
    if len(members) > 1:
        return " or ".join(describe_hint(m) for m in members)
    if hint is _NONE:
        return "none"
    if hint is np.ndarray:
        return "array"
    if dataclasses.is_dataclass(hint):
        return f"table of {hint.__name__} fields"
    origin = typing.get_origin(hint)
    if origin is collections.abc.Callable or hint is collections.abc.Callable:
        return "callable (object spec)"
    if origin in (dict, collections.abc.Mapping):
        return "table"
    if origin in (list, tuple, collections.abc.Sequence):
        return "array"
    return getattr(hint, "__name__", str(hint))


def _is_number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


def _array(value, key: str) -> np.ndarray:
    if isinstance(value, np.ndarray):
        arr = value
    elif isinstance(value, (list, tuple)):
        try:
            arr = np.array(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ConfigError(key, f"must be an array of numbers, got {value!r}") from exc
    else:
        raise ConfigError(key, f"must be an array of numbers, got {value!r}")
    if arr.dtype == object or arr.ndim == 0:
        raise ConfigError(key, f"must be an array of numbers, got {value!r}")
    return arr.astype(float)


def coerce(value, hint, key: str):
    """``value`` converted for a parameter annotated ``hint``; ``key`` names it in errors.

    Raises
    ------
    ConfigError
        The value does not fit the hint.
    """
    if hint is Any or hint is inspect.Parameter.empty or hint is object:
        return value
    members = _members(hint)
    if len(members) > 1:
        if value is None:
            if _NONE in members:
                return None
            raise ConfigError(key, f"must be {describe_hint(hint)}, got none")
        # exact kinds first, so 3 stays an int for "int | float" and a number a float
        ordered = sorted((m for m in members if m is not _NONE), key=_rank(value))
        first_error = None
        for m in ordered:
            try:
                return coerce(value, m, key)
            except ConfigError as exc:
                first_error = first_error or exc
        if len(ordered) == 1 or _rank(value)(ordered[0]) < 8:
            raise first_error  # the member the value is shaped for says what is wrong
        raise ConfigError(key, f"must be {describe_hint(hint)}, got {value!r}")
    if hint is _NONE:
        if value is None:
            return None
        raise ConfigError(key, f"must be none, got {value!r}")
    if value is None:
        raise ConfigError(key, f"must be {describe_hint(hint)}, got none")
    if hint is bool:
        if isinstance(value, (bool, np.bool_)):
            return bool(value)
        raise ConfigError(key, f"must be true or false, got {value!r}")
    if hint is int:
        if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
            return int(value)
        raise ConfigError(key, f"must be an integer, got {value!r}")
    if hint is float:
        if _is_number(value):
            return float(value)
        raise ConfigError(key, f"must be a number, got {value!r}")
    if hint is str:
        if isinstance(value, str):
            return value
        raise ConfigError(key, f"must be a string, got {value!r}")
    if hint is np.ndarray:
        return _array(value, key)
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        return _dataclass(value, hint, key)
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if hint is collections.abc.Callable or origin is collections.abc.Callable:
        from .objects import build_object

        return build_object(value, key)
    if hint in (dict, collections.abc.Mapping) or origin in (dict, collections.abc.Mapping):
        if not isinstance(value, dict):
            raise ConfigError(key, f"must be a table, got {value!r}")
        if not args:
            return dict(value)
        kh, vh = args
        out = {}
        for k, v in value.items():
            ck = k
            if kh is int and isinstance(k, str):
                try:
                    ck = int(k)
                except ValueError:
                    raise ConfigError(f"{key}.{k}", "the key must be an integer") from None
            out[coerce(ck, kh, f"{key}.{k}")] = coerce(v, vh, f"{key}.{k}")
        return out
    if hint in (list, tuple) or origin in (list, tuple, collections.abc.Sequence):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(key, f"must be an array, got {value!r}")
        item = args[0] if args and (origin is not tuple or args[-1] is Ellipsis) else Any
        items = [coerce(v, item, f"{key}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if (origin or hint) is tuple else items
    if isinstance(hint, type):
        if isinstance(value, hint):
            return value
        raise ConfigError(key, f"must be {describe_hint(hint)}, got {value!r}")
    return value


def _rank(value):
    def rank(member) -> int:
        if member is bool:
            return 0 if isinstance(value, bool) else 9
        if member is int:
            return 1 if isinstance(value, int) and not isinstance(value, bool) else 8
        if member is float:
            return 2 if _is_number(value) else 8
        if member is str:
            return 3 if isinstance(value, str) else 8
        if member is np.ndarray:
            return 4 if isinstance(value, (list, tuple, np.ndarray)) else 8
        return 5
    return rank


def _dataclass(value, cls, key: str):
    if isinstance(value, cls):
        return value
    if not isinstance(value, dict):
        raise ConfigError(key, f"must be a table of {cls.__name__} fields, got {value!r}")
    hints = _hints(cls)
    known = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = [k for k in value if k not in known]
    if unknown:
        raise ConfigError(f"{key}.{unknown[0]}", unknown_message(unknown[0], known, cls.__name__))
    kwargs = {k: coerce(v, hints.get(k, Any), f"{key}.{k}") for k, v in value.items()}
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError(key, f"{cls.__name__}: {exc}") from exc


def _hints(obj) -> dict:
    try:
        return typing.get_type_hints(obj)
    except Exception:  # unresolvable annotations: no checking rather than no config
        return {}


def unknown_message(name: str, known, owner: str) -> str:
    """``"<owner> has no option 'x' (did you mean 'y'?); its options: ..."``."""
    import difflib

    names = sorted(known)
    close = difflib.get_close_matches(name, names, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    listed = ", ".join(names) if names else "none"
    return f"{owner} has no option {name!r}{hint}; its options: {listed}"


def is_finite_number(v) -> bool:
    """A real number (not bool) that is finite."""
    return _is_number(v) and math.isfinite(float(v))
