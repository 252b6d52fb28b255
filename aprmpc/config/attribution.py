"""Which key an error raised by a component is about, for messages that name it."""

from __future__ import annotations

import re

from ..exceptions import ConfigError
from .layers import RunConfig

__all__ = ["component_error"]


def _mentions(text: str, name: str) -> bool:
    return re.search(rf"(?<![\w.]){re.escape(name)}(?!\w)", text) is not None


def _blame(exc: BaseException, component: str, names, config: RunConfig,
           extra: tuple[str, ...] = ()) -> str:
    """The key an error message is about: the user-set options of ``component``, then
    the user-set top-level keys of ``extra``, named as a word in the message; the
    component itself when the user set other options of it (the message then lists
    them); else an option the message names, or the component."""
    text = str(exc)
    user = {k.split(".", 1)[1].split(".")[0] for k in config.user_set(component)}
    by_length = sorted(names, key=lambda n: -len(n))
    for name in (n for n in by_length if n in user):
        if _mentions(text, name):
            return f"{component}.{name}"
    for name in extra:
        if name in config.provenance and _mentions(text, name):
            return name
    if user:  # the user changed something else: name that, not an untouched default
        return component
    for name in by_length:
        if _mentions(text, name):
            return f"{component}.{name}"
    return component


def _options_set(config: RunConfig, component: str, everywhere: bool = False) -> str:
    chosen = config.provenance if everywhere else config.user_set(component)
    items = [f"{k if everywhere else k.split('.', 1)[1]} = {_short(config, k)} ({v})"
             for k, v in sorted(chosen.items())]
    return "; options set: " + ", ".join(items) if items else ""


def _short(config: RunConfig, key: str) -> str:
    node = config.doc
    for p in key.split("."):
        node = node.get(p) if isinstance(node, dict) else None
    text = repr(node)
    return text if len(text) <= 40 else text[:37] + "..."


def component_error(config: RunConfig, component: str, names, exc: BaseException, what: str,
                    extra: tuple[str, ...] = (), also: str | None = None) -> ConfigError:
    """A ConfigError for ``exc``, raised while building ``component`` (``what``).

    Keyed by the option the message is about (see :func:`_blame`). When that is not a
    value the user set, the message lists what the user did set — in ``component``, or
    anywhere else (the reference or the plant can make a controller fail) — so the
    error always points at something the user chose.
    """
    if isinstance(exc, ConfigError):
        return exc
    user = config.user_set(component)
    msg = " ".join(str(exc).split()) or type(exc).__name__
    if isinstance(exc, MemoryError):
        key = next(iter(user)) if len(user) == 1 else component
        return ConfigError(key, f"{what} needs more memory than this machine has ({msg})"
                                + ("" if len(user) == 1 else _options_set(config, component)))
    key = _blame(exc, component, names, config, extra)
    if key == component or component == "controller":
        msg = f"{what}: {msg}"
    user_key = key != component and any(k == key or k.startswith(key + ".")
                                        for k in config.provenance)
    if not user_key:
        if user:
            msg += _options_set(config, component)
        elif config.provenance:
            msg += _options_set(config, "", everywhere=True)
    if also is not None and not user_key and config.user_set(also) and not user:
        msg += f" (from {also} {config.doc[also].get('name')!r})"
    return ConfigError(key, msg)
