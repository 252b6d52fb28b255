"""Layers of configuration values merged into one :class:`RunConfig`, with provenance.

Layers are merged in order (defaults, ``--from-record``, ``--config``, flags, ``--set``).
An object spec (``factory = ...``) naming another factory replaces the table below it.
A layer that changes a component's name discards what lower layers set for the previous
one: a new controller drops the old controller's options, a new scenario the old
scenario's options and the plant overrides, a new robot the robot options, ``x0``, the
reference and the plant overrides; setting ``start`` drops a lower ``x0``.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field

from ..exceptions import ConfigError
from .run_settings import COMPONENTS, RunSettings

__all__ = ["DEFAULTS", "Layer", "RunConfig", "compose", "set_dotted"]

DEFAULTS = {"robot": {"name": "three_link"}, "controller": {"name": "aprmpc"},
            "scenario": {"name": "disturbed"}, "reference": {"name": "default"}}
_NAMED = ("robot", "controller", "scenario")
_DISCARD_WITH = {"robot": ("x0", "reference", "plant"), "controller": (),
                 "scenario": ("plant",)}


@dataclass
class Layer:
    """One source of configuration values.

    Attributes
    ----------
    source : str
        Where the values come from (``"run.toml"``, ``"record runs/x"``).
    data : dict
        The values, as a run configuration table (dotted keys are not expanded here).
    labels : dict of str to str
        How the user wrote a key, for messages (``{"controller.Np": "--Np"}``).
    """

    source: str
    data: dict
    labels: dict[str, str] = field(default_factory=dict)


def set_dotted(doc: dict, key: str, value) -> None:
    """``doc["a"]["b"] = value`` for ``key = "a.b"`` (tables created as needed)."""
    parts = key.split(".")
    node = doc
    for i, p in enumerate(parts[:-1]):
        nxt = node.setdefault(p, {})
        if not isinstance(nxt, dict):
            if parts[0] in _NAMED and i == 0:
                nxt = node[p] = {"name": nxt}
            else:
                raise ConfigError(".".join(parts[: i + 1]), "is a value, not a table")
        node = nxt
    node[parts[-1]] = value


def _leaves(doc: dict, prefix: str = "") -> dict[str, object]:
    out = {}
    for k, v in doc.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v:
            out.update(_leaves(v, key + "."))
        else:
            out[key] = v
    return out


def _normalize(data: dict, source: str) -> dict:
    """Shorthand expanded (``robot = "ur5"``), unknown top-level keys refused."""
    if not isinstance(data, dict):
        raise ConfigError(source, f"a run configuration is a table, got {type(data).__name__}")
    known = {f.name for f in dataclasses.fields(RunSettings)} | set(COMPONENTS)
    out = {}
    for k, v in data.items():
        if k not in known:
            from .coerce import unknown_message

            raise ConfigError(k, unknown_message(k, known, "a run configuration"))
        if k in _NAMED and not isinstance(v, dict):
            v = {"name": v}
        if k in COMPONENTS and not isinstance(v, dict):
            raise ConfigError(k, f"must be a table, got {v!r}")
        out[k] = copy.deepcopy(v)
    return out


def _replaces(old: dict, new: dict) -> bool:
    """An object spec naming another factory (or a reference choosing by name instead of
    by factory) replaces the table below it instead of merging into it."""
    return ("factory" in new and new["factory"] != old.get("factory")) or (
        "name" in new and "factory" in old)


def _merge(into: dict, new: dict) -> None:
    for k, v in new.items():
        if isinstance(v, dict) and isinstance(into.get(k), dict) and not _replaces(into[k], v):
            _merge(into[k], v)
        else:
            into[k] = copy.deepcopy(v)


@dataclass
class RunConfig:
    """Merged configuration values with where each came from (not yet checked).

    Attributes
    ----------
    doc : dict
        The run configuration table.
    provenance : dict of str to str
        Dotted key to how it was set (``"--Np"``, ``"controller.Np (run.toml)"``);
        keys at their defaults are absent.
    """

    doc: dict
    provenance: dict[str, str]

    def label(self, key: str) -> str:
        """How the user set ``key`` (the flag, or the key and its file), else the key."""
        if key in self.provenance:
            return self.provenance[key]
        below = [v for k, v in self.provenance.items() if k.startswith(key + ".")]
        if below:
            return below[0]
        parts = key.split(".")
        for i in range(len(parts) - 1, 0, -1):
            label = self.provenance.get(".".join(parts[:i]))
            if label:
                return label
        return key

    def user_set(self, prefix: str) -> dict[str, str]:
        """The keys under ``prefix`` that a layer other than the defaults set."""
        return {k: v for k, v in self.provenance.items() if k.startswith(prefix + ".")}


def _layer_label(layer: Layer, key: str) -> str:
    """The label of ``key`` or of its closest parent in ``layer.labels``."""
    parts = key.split(".")
    for i in range(len(parts), 0, -1):
        label = layer.labels.get(".".join(parts[:i]))
        if label:
            return label
    return f"{key} ({layer.source})" if layer.source else key


def compose(layers: list[Layer]) -> RunConfig:
    """Merge ``layers`` over :data:`DEFAULTS` (see the module docstring for the rules)."""
    doc = copy.deepcopy(DEFAULTS)
    prov: dict[str, str] = {}
    for layer in layers:
        try:
            data = _normalize(layer.data, layer.source)
        except ConfigError as exc:  # no provenance yet: say where the key came from
            raise ConfigError(exc.key, exc.message, label=_layer_label(layer, exc.key)) \
                from exc
        for comp in _NAMED:
            new = data.get(comp, {}).get("name")
            if new is not None and new != doc.get(comp, {}).get("name"):
                doc[comp] = {"name": doc[comp]["name"]} if comp in doc else {}
                for other in _DISCARD_WITH[comp]:
                    doc.pop(other, None)
                dropped = (comp, *_DISCARD_WITH[comp])
                prov = {k: v for k, v in prov.items()
                        if not any(k == d or k.startswith(d + ".") for d in dropped)}
        if "start" in data and "x0" not in data:
            doc.pop("x0", None)
            prov.pop("x0", None)
        _merge(doc, data)
        for key in _leaves(data):
            prov[key] = _layer_label(layer, key)
    return RunConfig(doc, prov)
