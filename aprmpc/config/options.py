"""The options of a component, found by introspection: never a hand-written list.

* a **function** (``load_robot``, ``make_scenario``, ``default_reference``): its keyword
  parameters after the ones the caller fills in, typed by their annotations (or their
  defaults);
* a **dataclass** (``PlantConfig``): its fields;
* a **controller class**: the keyword parameters of its constructor after ``robot,
  reference, Ts``; a parameter typed with a dataclass (``settings: MPCSettings | None``)
  contributes that dataclass's fields instead, flattened into the controller's options
  (``controller.Np``, ``controller.qp.eps_abs``) and passed back as one instance of it.
  Annotations missing on a subclass's constructor are taken from its base classes'.

A field added to ``MPCSettings`` or a keyword added to a controller is an option at once.
"""

from __future__ import annotations

import dataclasses
import inspect
import typing
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from ..exceptions import ConfigError
from .coerce import coerce, hint_of_default, strip_optional, unknown_message

__all__ = ["Option", "Options", "callable_options", "controller_options", "dataclass_options",
           "settings_as_dict"]


@dataclass(frozen=True)
class Option:
    """One option: its name, type hint and default (``inspect.Parameter.empty``: required)."""

    name: str
    hint: Any
    default: Any


@dataclass
class Options:
    """The options of one component.

    Attributes
    ----------
    owner : str
        What they belong to, for messages (``"controller 'pid'"``).
    options : dict of str to Option
    settings : tuple (parameter name, dataclass) or None
        The constructor parameter that receives the flattened dataclass fields.
    settings_fields : set of str
        The option names that are fields of that dataclass.
    open : bool
        The callable takes ``**kwargs`` that are not a settings dataclass: unknown
        options are passed through for it to check.
    """

    owner: str
    options: dict[str, Option] = field(default_factory=dict)
    settings: tuple[str, type] | None = None
    settings_fields: set[str] = field(default_factory=set)
    open: bool = False

    def check(self, values: dict, prefix: str) -> dict:
        """``values`` coerced by the options' hints; unknown names refused (ConfigError)."""
        out = {}
        for name, value in values.items():
            key = f"{prefix}.{name}" if prefix else name
            opt = self.options.get(name)
            if opt is None:
                if self.open:
                    out[name] = value
                    continue
                raise ConfigError(key, unknown_message(name, self.options, self.owner))
            out[name] = coerce(value, opt.hint, key)
        return out

    def defaults(self) -> dict:
        """Every option with a default, at its default."""
        return {k: o.default for k, o in self.options.items()
                if o.default is not inspect.Parameter.empty}

    def split(self, values: dict) -> dict:
        """Keyword arguments for the callable: settings fields gathered into one instance
        of the settings dataclass (only when one of them is given)."""
        kwargs = {k: v for k, v in values.items() if k not in self.settings_fields}
        fields_given = {k: v for k, v in values.items() if k in self.settings_fields}
        if self.settings is not None and fields_given:
            name, cls = self.settings
            try:
                kwargs[name] = cls(**fields_given)
            except (TypeError, ValueError) as exc:
                raise ConfigError(self.owner, f"{cls.__name__}: {exc}") from exc
        return kwargs


def _hints(fn) -> dict:
    try:
        return typing.get_type_hints(fn)
    except Exception:  # annotations that do not resolve: fall back to the defaults
        return {}


def _field_default(f: dataclasses.Field):
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return inspect.Parameter.empty


def dataclass_options(cls: type, owner: str | None = None) -> Options:
    """The init fields of dataclass ``cls``."""
    hints = _hints(cls)
    out = Options(owner or cls.__name__)
    for f in dataclasses.fields(cls):
        if f.init:
            default = _field_default(f)
            out.options[f.name] = Option(f.name, hints.get(f.name, hint_of_default(default)),
                                         default)
    return out


def callable_options(fn: Callable, skip: int | tuple[str, ...], owner: str) -> Options:
    """The keyword parameters of ``fn`` (the first ``skip`` parameters, or those named in
    ``skip``, are the caller's)."""
    sig = inspect.signature(fn)
    hints = _hints(fn)
    out = Options(owner)
    for i, p in enumerate(sig.parameters.values()):
        if (isinstance(skip, int) and i < skip) or (isinstance(skip, tuple) and p.name in skip):
            continue
        if p.kind is p.VAR_KEYWORD:
            out.open = True
            continue
        if p.kind is p.VAR_POSITIONAL:
            continue
        out.options[p.name] = Option(p.name, hints.get(p.name, hint_of_default(p.default)),
                                     p.default)
    return out


def _constructor_hints(cls: type) -> dict:
    """Annotations of ``cls.__init__``'s parameters, completed from its base classes'."""
    merged: dict = {}
    for klass in cls.__mro__:
        init = vars(klass).get("__init__")
        if init is not None:
            for k, v in _hints(init).items():
                merged.setdefault(k, v)
    return merged


#: the parameters ``make_controller(name, robot, reference, Ts, **options)`` fills in
CONTROLLER_ARGS = ("self", "robot", "reference", "Ts")


def controller_options(cls: type, name: str) -> Options:
    """The options of controller class ``cls`` (registered as ``name``)."""
    sig = inspect.signature(cls.__init__)
    hints = _constructor_hints(cls)
    out = Options(f"controller {name!r}")
    var_kw = False
    for p in sig.parameters.values():
        if p.name in CONTROLLER_ARGS or p.kind is p.VAR_POSITIONAL:
            continue
        if p.kind is p.VAR_KEYWORD:
            var_kw = True
            continue
        hint = hints.get(p.name, hint_of_default(p.default))
        base, _ = strip_optional(hint)
        if dataclasses.is_dataclass(base) and isinstance(base, type) and out.settings is None:
            out.settings = (p.name, base)
            continue
        out.options[p.name] = Option(p.name, hint, p.default)
    if out.settings is not None:
        fields = dataclass_options(out.settings[1]).options
        clash = set(fields) & (set(out.options) | {"name"})
        if clash:  # cannot flatten: the dataclass stays one table under its parameter name
            pname, cls_ = out.settings
            out.options[pname] = Option(pname, cls_ | None, None)
            out.settings = None
        else:
            out.options.update(fields)
            out.settings_fields = set(fields)
    out.open = var_kw and out.settings is None
    return out


def settings_as_dict(obj) -> dict:
    """A dataclass instance as a JSON-ready dict (nested dataclasses too, arrays as lists)."""
    import numpy as np

    def plain(v):
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, np.ndarray):
            return v.tolist()
        if isinstance(v, np.generic):
            return v.item()
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        return v

    return plain(obj)
