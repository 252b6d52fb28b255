"""Build the objects of a run configuration and its resolved configuration.

:func:`build_run` makes the robot, reference, controller, scenario and plant, checking
everything with errors that name the key (:class:`~aprmpc.exceptions.ConfigError`), and
returns them with the **resolved** configuration: every option at its effective value,
the plant's full configuration, the reference as an object spec and the start state, so
that building the resolved configuration again gives the same run.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..exceptions import AprmpcError, ConfigError
from .attribution import component_error as _fail
from .layers import RunConfig
from .run_settings import MAX_SUBSTEPS, RunSettings, check_run_settings

__all__ = ["BuiltRun", "build_run"]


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
    settings = check_run_settings(config)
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
