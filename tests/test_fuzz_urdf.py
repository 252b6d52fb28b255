"""Fuzzing ``load_robot`` with malformed and hostile URDFs (hypothesis): missing limits,
zero, negative or NaN masses, non-positive-definite inertias, continuous/floating/fixed
joints, 0 DOF, absurd sizes, truncated XML. Each loads into a usable model or raises
RobotFileError / UnsupportedRobot naming the file, robot, joint or body."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import aprmpc
from aprmpc.exceptions import NonFiniteError, RobotFileError, StiffPlantError, UnsupportedRobot

FUZZ = settings(max_examples=60, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])

numbers = st.one_of(
    st.floats(min_value=-10, max_value=10, allow_nan=False),
    st.sampled_from([0.0, -0.0, 1e-30, 1e30, 1e300, -1.0, float("nan"), float("inf")]),
)
positive = st.floats(min_value=1e-3, max_value=10.0)


@st.composite
def joints(draw):
    """One link + joint of a chain, each field possibly hostile."""
    jtype = draw(st.sampled_from(["revolute", "revolute", "prismatic", "continuous", "fixed",
                                  "floating", "planar"]))
    mass = draw(st.one_of(positive, numbers))
    diag = [draw(st.one_of(positive, numbers)) for _ in range(3)]
    off = [draw(st.one_of(st.just(0.0), numbers)) for _ in range(3)]
    limit = draw(st.one_of(
        st.none(),
        st.tuples(st.one_of(st.just(-3.0), numbers), st.one_of(st.just(3.0), numbers),
                  st.one_of(positive, numbers), st.one_of(positive, numbers))))
    length = draw(st.one_of(positive, numbers))
    return jtype, mass, diag, off, limit, length


def _urdf(chain) -> str:
    parts = ['<?xml version="1.0"?>\n<robot name="fuzz">\n<link name="base"/>']
    parent = "base"
    for i, (jtype, mass, diag, off, limit, length) in enumerate(chain):
        com = length / 2 if length == length else 0
        parts.append(
            f'<link name="l{i}"><inertial><origin xyz="0 0 {com}"/>'
            f'<mass value="{mass}"/><inertia ixx="{diag[0]}" iyy="{diag[1]}" izz="{diag[2]}" '
            f'ixy="{off[0]}" ixz="{off[1]}" iyz="{off[2]}"/></inertial></link>')
        lim = "" if limit is None else (f'<limit lower="{limit[0]}" upper="{limit[1]}" '
                                        f'effort="{limit[2]}" velocity="{limit[3]}"/>')
        parts.append(f'<joint name="j{i}" type="{jtype}"><parent link="{parent}"/>'
                     f'<child link="l{i}"/><origin xyz="0 0 {length}"/><axis xyz="0 1 0"/>'
                     f'{lim}</joint>')
        parent = f"l{i}"
    parts.append("</robot>")
    return "\n".join(parts)


def _check_loaded(robot: aprmpc.RobotModel) -> None:
    """What a loaded robot promises: positive finite limits, a finite SPD inertia at home,
    and a plant that steps to a finite state or refuses with a typed error."""
    assert robot.nq == robot.nv >= 1
    assert np.all(robot.tau_max > 0) and np.all(robot.v_max > 0)
    assert np.all(np.isfinite(robot.tau_max))
    M = robot.mass_matrix(robot.q_home)
    assert np.all(np.isfinite(M))
    assert np.linalg.eigvalsh(M)[0] > 0
    try:
        plant = aprmpc.Plant(robot)
        plant.reset(np.concatenate([robot.q_home, np.zeros(robot.nv)]))
        plant.step(np.zeros(robot.nv), 0.01)
        assert np.all(np.isfinite(plant.x))
    except (NonFiniteError, StiffPlantError) as exc:
        assert str(exc)


def _load_or_typed_error(path):
    try:
        robot = aprmpc.load_robot(path)
    except RobotFileError as exc:
        assert str(path) in str(exc)
        return None
    except UnsupportedRobot as exc:
        assert "fuzz" in str(exc) or str(path) in str(exc)
        return None
    _check_loaded(robot)
    return robot


@FUZZ
@given(chain=st.lists(joints(), min_size=0, max_size=5))
def test_hostile_chain_loads_or_raises_a_typed_error(tmp_path_factory, chain):
    """Any chain of hostile links and joints: a usable robot or a typed error."""
    path = tmp_path_factory.mktemp("urdf") / "fuzz.urdf"
    path.write_text(_urdf(chain))
    _load_or_typed_error(path)


@FUZZ
@given(chain=st.lists(joints(), min_size=1, max_size=3), cut=st.floats(0.0, 1.0))
def test_truncated_xml_raises_robot_file_error_or_loads(tmp_path_factory, chain, cut):
    """A URDF cut anywhere (an interrupted download) never hangs or crashes the loader."""
    text = _urdf(chain)
    path = tmp_path_factory.mktemp("urdf") / "fuzz.urdf"
    path.write_text(text[: int(cut * len(text))])
    _load_or_typed_error(path)


def _chain(n, mass=1.0, inertia=(0.1, 0.1, 0.1), jtype="revolute", limit=(-3, 3, 100, 3),
           length=0.5):
    return [(jtype, mass, list(inertia), [0.0, 0.0, 0.0], limit, length)] * n


@pytest.mark.parametrize("chain, error, words", [
    (_chain(2, limit=None), RobotFileError, "fuzz.urdf"),
    (_chain(2, mass=0.0, inertia=(0, 0, 0)), UnsupportedRobot, "moves (almost) no mass"),
    (_chain(2, inertia=(-0.1, 0.1, 0.1)), UnsupportedRobot, "inconsistent rotational inertia"),
    (_chain(2, inertia=(1.0, 0.1, 0.1)), UnsupportedRobot, "inconsistent rotational inertia"),
    (_chain(2, mass=-1.0), UnsupportedRobot, "negative or non-finite mass"),
    (_chain(2, jtype="continuous"), UnsupportedRobot, "continuous"),
    (_chain(2, jtype="fixed"), UnsupportedRobot, "no actuated joint"),
    (_chain(0), UnsupportedRobot, "no actuated joint"),
    (_chain(2, mass=1e-30, inertia=(1e-30,) * 3, length=1e-20), UnsupportedRobot, "singular"),
    (_chain(2, limit=(-3, 3, 0, 3)), UnsupportedRobot, "effort"),
    (_chain(2, limit=(-3, 3, 100, 0)), UnsupportedRobot, "velocity"),
    (_chain(2, limit=(3, -3, 100, 3)), UnsupportedRobot, "lower > upper"),
    (_chain(2, limit=(-3, 3, "1e400", 3)), (UnsupportedRobot, RobotFileError), ""),
    (_chain(2, limit=(-3, 3, float("nan"), 3)), (UnsupportedRobot, RobotFileError), ""),
])
def test_each_hostile_feature_names_its_reason(tmp_path, chain, error, words):
    """Each hostile feature alone raises its typed error with a message that says why."""
    path = tmp_path / "fuzz.urdf"
    path.write_text(_urdf(chain))
    with pytest.raises(error) as info:
        aprmpc.load_robot(path)
    assert words in str(info.value)


def test_absurdly_heavy_but_consistent_arm_loads(tmp_path):
    """Masses of 1e30 kg on 1e20 m links are absurd but consistent: the model loads (the
    documented behaviour) and its inertia is finite and positive definite."""
    path = tmp_path / "fuzz.urdf"
    path.write_text(_urdf(_chain(2, mass=1e30, inertia=(1e30,) * 3, length=1e20)))
    _check_loaded(aprmpc.load_robot(path))


def test_a_long_chain_loads(tmp_path):
    """A 100-joint chain loads (sizes are not capped; the file size is)."""
    path = tmp_path / "fuzz.urdf"
    path.write_text(_urdf(_chain(100, length=0.05)))
    assert aprmpc.load_robot(path).nv == 100


def test_an_oversized_file_is_refused_before_parsing(tmp_path, monkeypatch):
    """A file above MAX_URDF_BYTES is refused naming the file and its size."""
    from aprmpc.model import robot as robot_module

    path = tmp_path / "fuzz.urdf"
    path.write_text(_urdf(_chain(2)))
    monkeypatch.setattr(robot_module, "MAX_URDF_BYTES", 100)
    with pytest.raises(RobotFileError, match="bytes"):
        aprmpc.load_robot(path)
