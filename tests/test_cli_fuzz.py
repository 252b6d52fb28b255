"""Fuzzed command lines: every option of ``aprmpc track`` (and ``replay``) either works or
is refused with exit code 2 and one line naming the option, never a traceback."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

import aprmpc
from aprmpc.cli import replay as replay_cli
from aprmpc.cli import track as track_cli
from aprmpc.config.options import controller_options

FUZZ = settings(max_examples=100, deadline=None,
                suppress_health_check=[HealthCheck.too_slow,
                                       HealthCheck.function_scoped_fixture])

numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -1.0, 1e-300, 1e300, 1e9, 1e-9, 0.01, 0.02, 2.5, 5.0]),
    st.integers(-(10**20), 10**20),
)
garbage = st.text(alphabet="abcxyz-_.=/[]{}\"' 0123456789", max_size=8)
number_text = st.one_of(numbers.map(repr), garbage)
int_text = st.one_of(st.integers(-5, 40).map(str), st.integers(10**9, 10**13).map(str),
                     st.sampled_from(["2**70", "1.5", "ten", ""]))



def mostly(valid: list[str], invalid) -> st.SearchStrategy:
    """Valid values three times as often as the invalid strategy's."""
    ok = st.sampled_from(valid)
    return st.one_of(ok, ok, ok, invalid)


FLAGS = {
    "--duration": mostly(["0.5", "1", "3.0", "1e9", "0.05"], number_text),
    "--Ts": mostly(["0.01", "0.005", "0.02"], number_text),
    "--lam": mostly(["0.01", "0.5", "1.9"], number_text),
    "--Np": mostly(["1", "5", "10", "20"], int_text),
    "--seed": mostly(["0", "3", "123456789"], st.one_of(st.integers(-5, 2**70).map(str),
                                                        garbage)),
    "--controller": st.sampled_from([*aprmpc.CONTROLLERS, "lqg", ""]),
    "--scenario": st.sampled_from([*aprmpc.SCENARIOS, "storm"]),
    "--robot": st.sampled_from(["three_link", "r2d2", "/nonexistent/arm.urdf", "", "."]),
    "--start": st.sampled_from(["rest", "reference", "flying"]),
    "--chunk-samples": mostly(["1", "100", "500"], int_text),
}


def _keys() -> list[str]:
    """Configuration keys of every component, found the way the CLI finds them."""
    from aprmpc.config import RunSettings

    keys = [f.name for f in dataclasses.fields(RunSettings)]
    for name, cls in aprmpc.CONTROLLERS.items():
        keys += [f"controller.{k}" for k in controller_options(cls, name).options]
    keys += [f"plant.{f.name}" for f in dataclasses.fields(aprmpc.PlantConfig)]
    keys += ["scenario.mass_factor", "scenario.disturbance_scale", "robot.gravity",
             "robot.effort_limit", "robot.velocity_limit", "reference.scale",
             "controller.qp.eps_abs", "controller.qp.max_iter", "plant.mass_scale.3",
             "no.such.key", "controller", "plant"]
    return sorted(set(keys))


values = st.one_of(
    st.sampled_from(["0.5", "1", "2", "0.01", "10", "true", "false"]),
    st.sampled_from(["0.5", "1", "2", "0.01", "10", "true", "false"]),
    numbers.map(lambda v: repr(v) if not (isinstance(v, float) and math.isnan(v)) else "nan"),
    st.sampled_from(["true", "false", "[1, 2, 3]", "[0.5]", '"text"', "{a = 1}",
                     '{factory = "aprmpc:Constant", q = [0, 0, 0]}', "none", "-0", "inf"]),
    garbage,
)
assignments = st.lists(st.tuples(st.sampled_from(_keys()), values).map(lambda kv: "=".join(kv)),
                       max_size=2)


def call(main, argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


@FUZZ
@given(flags=st.dictionaries(st.sampled_from(sorted(FLAGS)), st.none(), max_size=4).flatmap(
    lambda chosen: st.fixed_dictionaries({k: FLAGS[k] for k in chosen})), sets=assignments)
def test_track_options_build_or_are_refused_naming_the_option(flags, sets):
    """Random values for every option and random --set keys and values: ``aprmpc track
    --check`` (which builds robot, reference, controller and plant) exits 0, or 2 with one
    stderr line "aprmpc track: error: ..." that names one of the options given; an accepted
    one prints nothing on stderr but logger warnings."""
    argv = [f"{k}={v}" for k, v in flags.items()]
    for s in sets:
        argv += ["--set", s]
    code, _out, err = call(track_cli.main, [*argv, "--check"])
    assert code in (0, 2), (code, argv, err)
    lines = err.strip().splitlines()
    if code == 0:
        event("accepted")
        # an accepted configuration may log warnings (e.g. Np = 1 leaves no room for the
        # terminal set): each is one logger line, never an error or a traceback
        assert all(line.startswith("WARNING aprmpc") for line in lines), (argv, err)
        return
    event("refused")
    assert len(lines) == 1 and lines[0].startswith("aprmpc track: error: "), (argv, err)
    assert "Traceback" not in err
    given_names = [*flags, *(s.split("=", 1)[0] for s in sets), "argument", "--set"]
    assert any(name in lines[0] for name in given_names), (argv, lines[0])


@pytest.fixture(scope="module")
def record_path(tmp_path_factory):
    robot = aprmpc.load_robot("three_link")
    ctrl = aprmpc.ComputedTorque(robot, aprmpc.default_reference(robot))
    rec = aprmpc.run(ctrl, aprmpc.Plant(robot), 0.3)
    return aprmpc.save_record(rec, tmp_path_factory.mktemp("rec") / "r")


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(speed=number_text, extra=st.sampled_from([[], ["--ghost"], ["--compare", "/nowhere"],
                                                 ["--salvage"], ["--bogus"]]))
def test_replay_options_work_or_are_refused(record_path, speed, extra):
    """``aprmpc replay R --speed S --no-serve`` exits 0 or 2 with one line naming the
    problem."""
    code, _out, err = call(replay_cli.main, [str(record_path), f"--speed={speed}",
                                             "--no-serve", *extra])
    assert code in (0, 2), (code, speed, extra, err)
    lines = err.strip().splitlines()
    if code == 2:
        assert len(lines) == 1 and lines[0].startswith("aprmpc replay: error: ")
        assert any(t in lines[0] for t in ("--speed", "argument", "/nowhere", "--bogus",
                                           "unrecognized"))
    else:
        assert lines == [] and np.isfinite(float(speed)) and float(speed) > 0
