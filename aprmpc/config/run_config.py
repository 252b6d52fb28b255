r"""A closed-loop run described as data: layers merged, checked, built, and written back.

A **run configuration** is a table (TOML file, ``--set`` overrides, a record's
``meta["config"]``)::

    duration = 10.0          # [s]            Ts = 0.01 [s], seed, start, x0, t0,
    [robot]                  # record_predictions: the fields of RunSettings
    name = "three_link"      # a known robot or a URDF path; the other keys: load_robot's
    [controller]
    name = "aprmpc"          # a name of aprmpc.CONTROLLERS; the other keys: its options
    Np = 10                  #   (constructor keywords, MPCSettings fields, ...)
    [scenario]
    name = "disturbed"       # a name of aprmpc.SCENARIOS; the other keys: make_scenario's
    [plant]                  # PlantConfig fields, overriding the scenario's plant
    [reference]
    name = "default"         # aprmpc.default_reference(robot, ...), or factory = "mod:Name"

``robot = "ur5"`` is short for ``[robot] name = "ur5"`` (likewise controller, scenario).
Every option comes from introspection (:mod:`aprmpc.config.options`), so new fields of
the controllers' or plant's settings appear here without any change.

Layers are merged in order (defaults, ``--from-record``, ``--config``, flags, ``--set``).
An object spec
(``factory = ...``) naming another factory replaces the table below it. A layer that
changes a component's name discards what lower layers set for the previous
one: a new controller drops the old controller's options, a new scenario the old
scenario's options and the plant overrides, a new robot the robot options, ``x0``, the
reference and the plant overrides; setting ``start`` drops a lower ``x0``.

:func:`build_run` makes the robot, reference, controller, scenario and plant, checking
everything with errors that name the key (:class:`~aprmpc.exceptions.ConfigError`), and
returns them with the **resolved** configuration: every option at its effective value,
the plant's full configuration, the reference as an object spec and the start state, so
that building the resolved configuration again gives the same run.
"""

from __future__ import annotations

import copy
import dataclasses
import inspect
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..exceptions import AprmpcError, ConfigError

__all__ = ["COMPONENTS", "DEFAULTS", "BuiltRun", "Layer", "RunConfig", "RunSettings",
           "build_run", "compose"]

#: the tables of a run configuration
COMPONENTS = ("robot", "controller", "scenario", "plant", "reference")
#: most samples a run may have: beyond 2**53 the sample times t0 + k Ts are not exact
MAX_SAMPLES = 2**53
#: most RK4 substeps of the plant per control sample
MAX_SUBSTEPS = 10**6


@dataclass
class RunSettings:
    """The run's own settings: the top level of a run configuration.

    Attributes
    ----------
    duration : float
        Run length [s]; ``round(duration / Ts)`` samples, at least 2.
    Ts : float
        Sampling time of the controller [s].
    seed : int
        Seed of the scenario's random torque and noise (>= 0).
    start : str
        ``"rest"``: start at ``[q_r(t0); 0]``; ``"reference"``: on ``[q_r(t0); v_r(t0)]``.
    x0 : list of float, optional
        Start state ``[q; v]`` (2 nv values); overrides ``start``.
    t0 : float
        Start time [s].
    record_predictions : bool
        Record the MPC's predicted trajectory at every step.
    """

    duration: float = 10.0
    Ts: float = 0.01
    seed: int = 0
    start: str = "rest"
    x0: list[float] | None = None
    t0: float = 0.0
    record_predictions: bool = False


DEFAULTS = {"robot": {"name": "three_link"}, "controller": {"name": "aprmpc"},
            "scenario": {"name": "disturbed"}, "reference": {"name": "default"}}
_NAMED = ("robot", "controller", "scenario")
_DISCARD_WITH = {"robot": ("x0", "reference", "plant"), "controller": (),
                 "scenario": ("plant",)}
_STARTS = ("rest", "reference")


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


# --------------------------------------------------------------------------- build
@dataclass
class BuiltRun:
    """The objects of a run configuration, ready for :func:`aprmpc.run_streamed`.

    Attributes
    ----------
    robot, reference, controller, scenario, plant
        Built from the configuration.
    settings : RunSettings
    x0 : ndarray, shape (2 nv,)
        The start state.
    samples : int
        ``round(duration / Ts)``.
    resolved : dict
        The resolved configuration (JSON-ready): building it again gives the same run.
    """

    robot: object
    reference: object
    controller: object
    scenario: object
    plant: object
    settings: RunSettings
    x0: np.ndarray
    samples: int
    resolved: dict

    def meta(self) -> dict:
        """Metadata for the run record: the resolved configuration and the scenario."""
        return {"config": self.resolved, "scenario": self.scenario.meta(),
                "seed": self.settings.seed, "start": self.settings.start}


def _plain(v):
    from .options import settings_as_dict

    if v is inspect.Parameter.empty:
        return None
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return settings_as_dict(v)
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, Path):
        return str(v)
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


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


def _options_set(config: RunConfig, component: str) -> str:
    items = [f"{k.split('.', 1)[1]} = {_short(config, k)} ({v})"
             for k, v in sorted(config.user_set(component).items())]
    return "; options set: " + ", ".join(items) if items else ""


def _short(config: RunConfig, key: str) -> str:
    node = config.doc
    for p in key.split("."):
        node = node.get(p) if isinstance(node, dict) else None
    text = repr(node)
    return text if len(text) <= 40 else text[:37] + "..."


def _fail(config: RunConfig, component: str, names, exc: BaseException, what: str,
          extra: tuple[str, ...] = (), also: str | None = None) -> ConfigError:
    """A ConfigError for ``exc``, raised while building ``component`` (``what``): keyed by
    the option it is about, with the user-set options listed when none is named. ``also``
    is a component whose user-set options produced the values (the scenario, for the plant).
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
    if key == component:
        msg = f"{what}: {msg}{_options_set(config, component)}"
    elif component == "controller":
        msg = f"{what}: {msg}"
    if also is not None and key not in config.provenance and config.user_set(also):
        msg += f" (values from {also} {config.doc[also].get('name')!r}" \
               f"{_options_set(config, also)})"
    return ConfigError(key, msg)


def _check_run_settings(config: RunConfig) -> RunSettings:
    from .options import dataclass_options

    top = {k: v for k, v in config.doc.items() if k not in COMPONENTS}
    s = RunSettings(**dataclass_options(RunSettings, "a run configuration").check(top, ""))
    for name in ("duration", "Ts"):
        v = getattr(s, name)
        if not (math.isfinite(v) and v > 0):
            raise ConfigError(name, f"must be a finite number of seconds > 0, got {v!r}")
    if not math.isfinite(s.t0):
        raise ConfigError("t0", f"must be a finite time [s], got {s.t0!r}")
    if s.seed < 0:
        raise ConfigError("seed", f"must be >= 0, got {s.seed}")
    if s.start not in _STARTS:
        raise ConfigError("start", f"must be one of {', '.join(_STARTS)}, got {s.start!r}")
    n = round(s.duration / s.Ts)
    if n < 2:
        ts_key = "Ts" if "Ts" in config.provenance and "duration" not in config.provenance \
            else "duration"
        raise ConfigError(ts_key, f"Ts = {s.Ts:g} s and duration = {s.duration:g} s give "
                                  f"{n} samples; a run needs at least 2 (Ts <= duration / 2)")
    if n > MAX_SAMPLES:
        raise ConfigError("duration", f"{s.duration:g} s at Ts = {s.Ts:g} s is {n:.3g} "
                                      f"samples, more than 2**53 (sample times not exact)")
    return s


def build_run(config: RunConfig) -> BuiltRun:
    """Check ``config`` and build its run (see the module docstring).

    Raises
    ------
    ConfigError
        A key is unknown, a value of the wrong type or out of range, or a component
        refuses it; the error's ``key`` says which.
    """
    import aprmpc

    from .objects import FACTORY_KEY, build_object, describe_object
    from .options import callable_options, controller_options, dataclass_options

    doc = config.doc
    settings = _check_run_settings(config)
    for comp in ("plant",):
        doc.setdefault(comp, {})

    # robot
    robot_doc = dict(doc["robot"])
    name = robot_doc.pop("name", None)
    if not (isinstance(name, (str, Path)) and str(name)):
        raise ConfigError("robot.name", f"must be a robot name or a URDF path, got {name!r}")
    robot_opts = callable_options(aprmpc.load_robot, 1, "load_robot")
    robot_kw = robot_opts.check(robot_doc, "robot")
    try:
        robot = aprmpc.load_robot(name, **robot_kw)
    except (aprmpc.RobotNotFound, aprmpc.RobotFileError) as exc:
        raise ConfigError("robot.name", " ".join(str(exc).split())) from exc
    except (AprmpcError, OSError, ValueError, TypeError, MemoryError) as exc:
        raise _fail(config, "robot", robot_opts.options, exc, f"robot {str(name)!r}") from exc

    # reference
    ref_doc = dict(doc.get("reference", {"name": "default"}))
    if FACTORY_KEY in ref_doc:
        reference = build_object(ref_doc, "reference")
    else:
        ref_name = ref_doc.pop("name", "default")
        if ref_name != "default":
            raise ConfigError("reference.name", f"must be 'default' (or give a factory = "
                                                f"'module:Name' table), got {ref_name!r}")
        ref_opts = callable_options(aprmpc.default_reference, 1, "reference 'default'")
        try:
            reference = aprmpc.default_reference(robot, **ref_opts.check(ref_doc, "reference"))
        except (ValueError, TypeError) as exc:
            raise _fail(config, "reference", ref_opts.options, exc, "reference") from exc

    # start state
    if settings.x0 is not None:
        x0 = np.asarray(settings.x0, dtype=float)
        if x0.shape != (robot.nx,) or not np.all(np.isfinite(x0)):
            raise ConfigError("x0", f"must be {robot.nx} finite numbers [q; v] for "
                                    f"{robot.name!r}, got {settings.x0!r}")
    else:
        try:
            q_r, v_r, _ = reference(settings.t0)
            x0 = np.concatenate([q_r, v_r if settings.start == "reference"
                                 else np.zeros(robot.nv)]).astype(float)
        except Exception as exc:
            raise ConfigError("reference", f"cannot evaluate the reference at t0 = "
                                           f"{settings.t0:g} s: {exc}") from exc
        if x0.shape != (robot.nx,):
            raise ConfigError("reference", f"gives {x0.size // 2} joints, robot "
                                           f"{robot.name!r} has {robot.nq}")

    # scenario and plant
    scen_doc = dict(doc["scenario"])
    scen_name = scen_doc.pop("name", None)
    if scen_name not in aprmpc.SCENARIOS:
        raise ConfigError("scenario.name", f"unknown scenario {scen_name!r}: known scenarios "
                                           f"are {', '.join(aprmpc.SCENARIOS)}")
    scen_opts = callable_options(aprmpc.make_scenario, ("name", "robot", "seed"),
                                 f"scenario {scen_name!r}")
    scen_kw = scen_opts.check(scen_doc, "scenario")
    try:
        scenario = aprmpc.make_scenario(scen_name, robot, seed=settings.seed, **scen_kw)
    except (ValueError, TypeError) as exc:
        raise _fail(config, "scenario", scen_opts.options, exc,
                    f"scenario {scen_name!r}") from exc
    plant_opts = dataclass_options(aprmpc.PlantConfig, "plant")
    plant_kw = plant_opts.check(doc["plant"], "plant")
    plant_cfg = dataclasses.replace(scenario.config, **plant_kw)
    scenario.config = plant_cfg
    substeps = settings.Ts / plant_cfg.dt if plant_cfg.dt > 0 else math.inf
    if substeps > MAX_SUBSTEPS:
        raise ConfigError("plant.dt", f"{plant_cfg.dt:g} s gives {substeps:.3g} RK4 substeps "
                                      f"per sample of Ts = {settings.Ts:g} s (at most "
                                      f"{MAX_SUBSTEPS:.0e})")
    try:
        plant = aprmpc.Plant(robot, plant_cfg)
    except (ValueError, TypeError, MemoryError) as exc:
        raise _fail(config, "plant", plant_opts.options, exc, "plant", also="scenario") from exc

    # controller
    ctrl_doc = dict(doc["controller"])
    ctrl_name = ctrl_doc.pop("name", None)
    if ctrl_name not in aprmpc.CONTROLLERS:
        raise ConfigError("controller.name", f"unknown controller {ctrl_name!r}: known "
                                             f"controllers are {', '.join(aprmpc.CONTROLLERS)}")
    ctrl_opts = controller_options(aprmpc.CONTROLLERS[ctrl_name], ctrl_name)
    ctrl_values = ctrl_opts.check(ctrl_doc, "controller")
    try:
        controller = aprmpc.make_controller(ctrl_name, robot, reference, settings.Ts,
                                            **ctrl_opts.split(ctrl_values))
    except (ValueError, TypeError, ArithmeticError, MemoryError, AprmpcError) as exc:
        raise _fail(config, "controller", ctrl_opts.options, exc,
                    f"controller {ctrl_name!r} (Ts = {settings.Ts:g} s)",
                    extra=("Ts",)) from exc

    # the resolved configuration
    resolved_ctrl = {"name": ctrl_name}
    for k, opt in ctrl_opts.options.items():
        if k in ctrl_opts.settings_fields:
            continue
        resolved_ctrl[k] = _plain(ctrl_values.get(k, opt.default))
    if ctrl_opts.settings is not None:
        cls = ctrl_opts.settings[1]
        held = next((v for v in vars(controller).values() if isinstance(v, cls)), None)
        if held is None:
            held = ctrl_opts.split(ctrl_values).get(ctrl_opts.settings[0]) or cls()
        resolved_ctrl.update(_plain(held))
    plant_resolved = {}
    for f in dataclasses.fields(plant_cfg):
        value = getattr(plant_cfg, f.name)
        if callable(value) and not isinstance(value, (np.ndarray, type)):
            spec = describe_object(value)
            value = spec if spec is not None else {
                "factory": None, "repr": repr(value),
                "note": "this callable cannot be written down; the run cannot be rebuilt"}
        plant_resolved[f.name] = _plain(value)
    ref_spec = describe_object(reference)
    resolved = {
        "duration": settings.duration, "Ts": settings.Ts, "seed": settings.seed,
        "start": settings.start, "x0": x0.tolist(), "t0": settings.t0,
        "record_predictions": settings.record_predictions,
        "robot": {"name": str(name) if str(name) in aprmpc.KNOWN_ROBOTS
                  else str(Path(name).resolve()),
                  **{k: _plain(robot_kw.get(k, o.default))
                     for k, o in robot_opts.options.items()}},
        "controller": resolved_ctrl,
        "scenario": {"name": scen_name, **{k: _plain(scen_kw.get(k, o.default))
                                            for k, o in scen_opts.options.items()}},
        "plant": plant_resolved,
        "reference": ref_spec if ref_spec is not None else {
            "factory": None, "repr": repr(reference),
            "note": "this reference cannot be written down; the run cannot be rebuilt"},
    }
    return BuiltRun(robot, reference, controller, scenario, plant, settings, x0,
                    round(settings.duration / settings.Ts), resolved)
