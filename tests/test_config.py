"""Run configurations: options found by introspection (new fields appear by themselves),
values checked with errors naming the key, layers merged, and the resolved configuration
rebuilding the same run."""

from __future__ import annotations

import dataclasses
import json
import sys

import numpy as np
import pytest

import aprmpc
from aprmpc.config import Layer, build_run, compose, dumps_toml, parse_assignment
from aprmpc.config.objects import build_object, describe_object
from aprmpc.config.options import controller_options
from aprmpc.exceptions import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

SHORT = {"duration": 0.3}


def build(*layers: dict, **labels):
    return build_run(compose([Layer(f"layer{i}", d) for i, d in enumerate(layers)]))


# --------------------------------------------------------------------------- introspection
def test_every_mpc_settings_field_is_a_controller_option():
    """The MPC's options are exactly MPCSettings' fields (and its QPSettings nested)."""
    for name in ("aprmpc", "mpc"):
        opts = controller_options(aprmpc.CONTROLLERS[name], name)
        assert set(opts.options) == {f.name for f in dataclasses.fields(aprmpc.MPCSettings)}
        assert opts.settings == ("settings", aprmpc.MPCSettings) and not opts.open


def test_keyword_controllers_expose_their_constructor_keywords():
    """PID, fair PID and computed torque offer their keyword parameters."""
    import inspect

    for name in ("pid", "pid-fair", "ctc"):
        cls = aprmpc.CONTROLLERS[name]
        expected = {p.name for p in inspect.signature(cls.__init__).parameters.values()
                    if p.kind is p.KEYWORD_ONLY}
        assert set(controller_options(cls, name).options) == expected


@dataclasses.dataclass
class _Inner:
    depth: int = 2


@dataclasses.dataclass
class _FutureSettings:
    """Settings with fields no code of aprmpc knows about."""

    brand_new_gain: float = 1.0
    mode: str = "fast"
    inner: _Inner | None = None


class _FutureController(aprmpc.ComputedTorque):
    """A controller written after the configuration layer: settings plus a keyword."""

    name = "future"

    def __init__(self, robot, reference, Ts=0.01, settings: _FutureSettings | None = None,
                 *, extra_kd: float = 0.0, **overrides):
        super().__init__(robot, reference, Ts, kd=40.0 + extra_kd)
        self.cfg = dataclasses.replace(settings or _FutureSettings(), **overrides)


def test_new_fields_of_a_new_controller_are_options_at_once(monkeypatch):
    """A controller registered in CONTROLLERS with a settings dataclass nobody told the
    configuration layer about: its fields and keywords are set from --set-style layers,
    checked by their type hints, and resolved back."""
    monkeypatch.setitem(aprmpc.CONTROLLERS, "future", _FutureController)
    run = build({"controller": {"name": "future", "brand_new_gain": 3, "inner": {"depth": 5},
                                "extra_kd": 2.5}, **SHORT})
    assert run.controller.cfg == _FutureSettings(brand_new_gain=3.0, inner=_Inner(5))
    np.testing.assert_array_equal(run.controller.kd, 42.5)
    assert run.resolved["controller"] == {"name": "future", "extra_kd": 2.5,
                                          "brand_new_gain": 3.0, "mode": "fast",
                                          "inner": {"depth": 5}}
    with pytest.raises(ConfigError) as info:
        build({"controller": {"name": "future", "mode": 7}, **SHORT})
    assert info.value.key == "controller.mode" and "string" in info.value.message
    with pytest.raises(ConfigError) as info:
        build({"controller": {"name": "future", "inner": {"dept": 1}}, **SHORT})
    assert info.value.key == "controller.inner.dept" and "'depth'" in info.value.message


def test_plant_and_scenario_options_come_from_their_code():
    """Every PlantConfig field is a plant key; make_scenario's keywords are scenario keys."""
    run = build(SHORT)
    assert set(run.resolved["plant"]) == {f.name for f in dataclasses.fields(aprmpc.PlantConfig)}
    assert set(run.resolved["scenario"]) == {"name", "disturbance_scale", "mass_factor",
                                             "payload"}
    assert set(run.resolved["robot"]) == {"name", "gravity", "effort_limit", "velocity_limit"}


# --------------------------------------------------------------------------- values
@pytest.mark.parametrize(("text", "expected"), [
    ("controller.lam=0.1", ("controller.lam", 0.1)),
    ("controller.Np=20", ("controller.Np", 20)),
    ("plant.saturate=false", ("plant.saturate", False)),
    ("controller.name=mpc", ("controller.name", "mpc")),
    ("robot.name=robots/arm.urdf", ("robot.name", "robots/arm.urdf")),
    ("plant.viscous=[1, 2.5, 3]", ("plant.viscous", [1, 2.5, 3])),
    ('plant.disturbance={factory = "m:f", a = 1}', ("plant.disturbance",
                                                    {"factory": "m:f", "a": 1})),
    ("robot.gravity=none", ("robot.gravity", None)),
])
def test_set_values_are_read_as_toml(text, expected):
    assert parse_assignment(text) == expected


@pytest.mark.parametrize("text", ["controller.lam", "=3", "a..b=1", "controller.lam="])
def test_malformed_set_is_refused(text):
    with pytest.raises(ConfigError):
        parse_assignment(text)


@pytest.mark.parametrize(("doc", "key", "needle"), [
    ({"duration": -1.0}, "duration", "> 0"),
    ({"duration": "long"}, "duration", "number"),
    ({"Ts": 20.0}, "Ts", "at least 2"),
    ({"seed": 1.5}, "seed", "integer"),
    ({"seed": -1}, "seed", ">= 0"),
    ({"start": "moving"}, "start", "rest"),
    ({"x0": [0.0, 1.0]}, "x0", "6 finite numbers"),
    ({"colour": "red"}, "colour", "no option 'colour'"),
    ({"controller": {"name": "lqg"}}, "controller.name", "known controllers"),
    ({"controller": {"lamda": 0.1}}, "controller.lamda", "did you mean 'lam'"),
    ({"controller": {"Np": "ten"}}, "controller.Np", "integer"),
    ({"controller": {"lam": 7.0}}, "controller.lam", "(0, 2)"),
    ({"controller": {"qp": {"eps_abs": "tight"}}}, "controller.qp.eps_abs", "number"),
    ({"scenario": {"name": "storm"}}, "scenario.name", "known scenarios"),
    ({"plant": {"mass_scale": {"x": 2.0}}}, "plant.mass_scale.x", "integer"),
    ({"plant": {"dt": 1e-12}}, "plant.dt", "substeps"),
    ({"plant": {"disturbance": {"amplitude": 1}}}, "plant.disturbance", "factory"),
    ({"plant": {"disturbance": {"factory": "nope.nothing:F"}}}, "plant.disturbance.factory",
     "cannot import"),
    ({"robot": "r2d2"}, "robot.name", "unknown robot"),
    ({"robot": {"gravity": "down"}}, "robot.gravity", "number"),
    ({"reference": {"scale": [1, 2]}}, "reference.scale", "number"),
])
def test_bad_values_name_their_key(doc, key, needle):
    """Each bad value raises ConfigError whose key is the culprit and whose message says
    what is accepted."""
    with pytest.raises(ConfigError) as info:
        build(doc if "Ts" in doc else {**SHORT, **doc})
    assert info.value.key == key, info.value
    assert needle in info.value.message, info.value.message


# --------------------------------------------------------------------------- layers
def test_layers_override_in_order_with_provenance():
    cfg = compose([Layer("a.toml", {"controller": {"name": "mpc", "Np": 12}, "duration": 1.0}),
                   Layer("command line", {"controller": {"Np": 15}},
                         {"controller.Np": "--Np"})])
    assert cfg.doc["controller"] == {"name": "mpc", "Np": 15}
    assert cfg.label("controller.Np") == "--Np"
    assert cfg.label("duration") == "duration (a.toml)"
    assert cfg.label("seed") == "seed"


def test_changing_a_component_drops_what_belonged_to_the_previous_one():
    """A new controller drops the old one's options; a new scenario the plant overrides;
    a new robot x0, reference and plant; a start the lower x0."""
    base = Layer("record", {"controller": {"name": "aprmpc", "Np": 12},
                            "scenario": {"name": "disturbed", "mass_factor": 1.5},
                            "plant": {"viscous": 1.0}, "x0": [0.0] * 6,
                            "reference": {"factory": "aprmpc:PaperReference"}})
    cfg = compose([base, Layer("cli", {"controller": {"name": "pid"}})])
    assert cfg.doc["controller"] == {"name": "pid"} and cfg.doc["plant"] == {"viscous": 1.0}
    cfg = compose([base, Layer("cli", {"scenario": {"name": "nominal"}})])
    assert cfg.doc["scenario"] == {"name": "nominal"} and "plant" not in cfg.doc
    cfg = compose([base, Layer("cli", {"robot": "ur5"})])
    assert "x0" not in cfg.doc and "plant" not in cfg.doc and "reference" not in cfg.doc
    cfg = compose([base, Layer("cli", {"start": "reference"})])
    assert "x0" not in cfg.doc and "x0" not in cfg.provenance


def test_object_spec_of_another_factory_replaces_the_lower_one():
    cfg = compose([Layer("a", {"reference": {"factory": "aprmpc:Constant", "q": [0, 0, 0]}}),
                   Layer("b", {"reference": {"factory": "aprmpc:PaperReference"}})])
    assert cfg.doc["reference"] == {"factory": "aprmpc:PaperReference"}


# --------------------------------------------------------------------------- resolved
@pytest.mark.parametrize("controller", sorted(aprmpc.CONTROLLERS))
def test_resolved_configuration_rebuilds_itself(controller):
    """Building the resolved configuration (through JSON, as a record stores it, and
    through TOML, as --print-config writes it) gives the same resolved configuration."""
    run = build({"controller": controller, "scenario": "disturbed", "seed": 4, **SHORT})
    as_json = json.loads(json.dumps(run.resolved))
    assert as_json == run.resolved
    assert build(as_json).resolved == as_json
    assert build(tomllib.loads(dumps_toml(run.resolved))).resolved == as_json


def test_resolved_configuration_is_the_effective_one():
    """The MPC baseline's resolved settings say estimator = none, tube = false (what LinearMPC
    forces), the plant holds the scenario's friction and disturbance, the reference is
    the exact object spec, and x0 is the start state."""
    run = build({"controller": "mpc", **SHORT})
    c = run.resolved["controller"]
    assert c["estimator"] == "none" and c["tube"] is False and c["qp"] is None
    p = run.resolved["plant"]
    assert p["viscous"] == [2.0, 2.0, 2.0] and p["mass_scale"] == {"3": 1.2}
    assert p["disturbance"]["factory"] == "aprmpc.sim.scenarios:SinusoidalDisturbance"
    ref = build_object(run.resolved["reference"], "reference")
    t = np.linspace(0, 5, 11)
    for a, b in zip(ref.sample(t), run.reference.sample(t), strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(run.resolved["x0"], run.x0)


def test_rerun_of_the_resolved_configuration_gives_the_same_torques():
    """Computed torque on the disturbed plant, built from its resolved configuration,
    applies exactly the same torques (the plant is deterministic given its seed)."""
    first = build({"controller": "ctc", "seed": 7, "duration": 1.0})
    again = build(json.loads(json.dumps(first.resolved)))
    a = aprmpc.run(first.controller, first.plant, 1.0, x0=first.x0)
    b = aprmpc.run(again.controller, again.plant, 1.0, x0=again.x0)
    assert a.u.tobytes() == b.u.tobytes() and len(a) == 100


def test_urdf_path_robot_is_resolved_to_an_absolute_path(tmp_path, monkeypatch):
    """A robot given by a relative URDF path is recorded by its absolute path."""
    src = aprmpc.load_robot("three_link").urdf_path
    (tmp_path / "arm.urdf").write_text(src.read_text())
    monkeypatch.chdir(tmp_path)
    run = build({"robot": "arm.urdf", **SHORT})
    assert run.resolved["robot"]["name"] == str(tmp_path / "arm.urdf")


def test_objects_are_described_only_when_they_rebuild_the_same():
    """describe_object writes a reference or a disturbance as a spec that rebuilds an
    object with the same state, and gives None for a closure."""
    robot = aprmpc.load_robot("ur5")
    ref = aprmpc.default_reference(robot)
    spec = describe_object(ref)
    rebuilt = build_object(spec, "reference")
    t = np.linspace(0, 3, 7)
    for a, b in zip(ref.sample(t), rebuilt.sample(t), strict=True):
        np.testing.assert_array_equal(a, b)
    assert describe_object(lambda t, q, v: q) is None
