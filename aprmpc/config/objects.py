"""Objects in a configuration: a disturbance callable, a reference, any importable class.

An **object spec** is a table naming a callable by import path and giving its keyword
arguments::

    [plant.disturbance]
    factory = "aprmpc.sim.scenarios:SinusoidalDisturbance"
    amplitude = [5.0, 10.0, 5.0]
    frequency = [2.0, 3.0, 4.0]
    phase = [0.0, 1.0, 2.0]

A bare string ``"module:name"`` is the callable itself (a function). :func:`describe_object`
goes the other way for the run record: it writes an object as the spec of the first class
of its MRO whose constructor parameters are all attributes of the object, and keeps the
spec only if rebuilding it gives an object with the same attributes.
"""

from __future__ import annotations

import importlib
import inspect

import numpy as np

from ..exceptions import ConfigError

__all__ = ["FACTORY_KEY", "build_object", "describe_object", "import_path", "resolve_import"]

FACTORY_KEY = "factory"


def resolve_import(path: str, key: str):
    """The object ``"package.module:qualified.name"`` refers to."""
    if not isinstance(path, str) or ":" not in path:
        raise ConfigError(key, f"must name a callable as 'module:name', got {path!r}")
    module, _, name = path.partition(":")
    try:
        obj = importlib.import_module(module)
    except ImportError as exc:
        raise ConfigError(key, f"cannot import module {module!r}: {exc}") from exc
    for part in name.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise ConfigError(key, f"module {module!r} has no {name!r}") from None
    return obj


def import_path(obj) -> str:
    """``"module:qualname"`` of a class or function."""
    return f"{obj.__module__}:{obj.__qualname__}"


def build_object(spec, key: str):
    """Build the object of ``spec`` (a table with ``factory``) or resolve a ``"mod:name"``.

    Raises
    ------
    ConfigError
        Not a spec, not importable, or the factory refuses its arguments.
    """
    if isinstance(spec, str):
        obj = resolve_import(spec, key)
        if not callable(obj):
            raise ConfigError(key, f"{spec!r} is not callable")
        return obj
    if not isinstance(spec, dict) or FACTORY_KEY not in spec:
        raise ConfigError(key, f"must be a table with a {FACTORY_KEY!r} key ('module:Name') "
                               f"and its keyword arguments, got {spec!r}")
    factory = resolve_import(spec[FACTORY_KEY], f"{key}.{FACTORY_KEY}")
    kwargs = {k: v for k, v in spec.items() if k != FACTORY_KEY}
    try:
        return factory(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError(key, f"{spec[FACTORY_KEY]}: {exc}") from exc


def _plain(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    return value


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True)
    try:
        return bool(a == b)
    except ValueError:
        return False


def _overrides_behaviour(cls: type, base: type) -> bool:
    """Whether a class between ``cls`` and ``base`` defines methods besides __init__."""
    for klass in cls.__mro__:
        if klass is base:
            return False
        if any(callable(v) and k != "__init__" and not k.startswith("__")
               for k, v in vars(klass).items()):
            return True
    return False


def describe_object(obj) -> dict | str | None:
    """A spec that rebuilds ``obj`` (see the module docstring), or None if there is none.

    Functions and classes are described by their import path.
    """
    if inspect.isfunction(obj) or inspect.isclass(obj):
        path = import_path(obj)
        return path if "<" not in path else None
    state = getattr(obj, "__dict__", None)
    if state is None:
        return None
    for base in type(obj).__mro__:
        if base is object or "<" in base.__qualname__ or _overrides_behaviour(type(obj), base):
            continue
        try:
            params = [p for p in inspect.signature(base.__init__).parameters.values()][1:]
        except (TypeError, ValueError):
            continue
        if any(p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD) for p in params):
            continue
        if not all(p.name in state for p in params):
            continue
        spec = {FACTORY_KEY: import_path(base), **{p.name: _plain(state[p.name]) for p in params}}
        try:
            rebuilt = build_object(spec, "describe")
        except ConfigError:
            continue
        if vars(rebuilt).keys() == state.keys() and all(
                _same(state[k], vars(rebuilt)[k]) for k in state):
            return spec
    return None
