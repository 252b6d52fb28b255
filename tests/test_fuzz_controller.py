"""Fuzzing ``Controller.step`` of every registered controller (hypothesis): wrong shapes,
NaN/inf, huge values, time repeated or going backwards. Each call gives a typed error
naming the argument or the documented safe behaviour; never a NaN torque."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import aprmpc
from aprmpc import DimensionError, NonFiniteError
from aprmpc.exceptions import TimeOrderError

NAMES = sorted(aprmpc.CONTROLLERS)
FUZZ = settings(max_examples=25, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])
#: a step that takes longer than this is a hang for the purpose of these tests [s]
HANG = 5.0


@pytest.fixture(scope="module")
def controllers():
    """One controller of each registered kind on the paper's arm (built once)."""
    robot = aprmpc.load_robot("three_link")
    ref = aprmpc.default_reference(robot)
    return {name: aprmpc.make_controller(name, robot, ref) for name in NAMES}


def _admissible(ctrl, tau):
    assert tau.shape == (ctrl.nv,)
    assert np.isfinite(tau).all()
    assert np.all(np.abs(tau) <= ctrl.tau_max)


def _timed_step(ctrl, t, x):
    start = time.perf_counter()
    tau = ctrl.step(t, x)
    assert time.perf_counter() - start < HANG
    return tau


wrong_shapes = hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=8).filter(
    lambda s: s != (6,))
any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)
huge = st.floats(min_value=-1e308, max_value=1e308, allow_nan=False) | st.sampled_from(
    [1e300, -1e300, 1e30, 1e12, -1e12, 5e-324])


@pytest.mark.parametrize("name", NAMES)
@FUZZ
@given(shape=wrong_shapes)
def test_wrong_shape_raises_dimension_error_naming_x(controllers, name, shape):
    """Any shape but (2 nv,) raises DimensionError naming ``x``."""
    ctrl = controllers[name]
    ctrl.reset()
    with pytest.raises(DimensionError, match="x must have shape"):
        ctrl.step(0.0, np.zeros(shape))


@pytest.mark.parametrize("name", NAMES)
@FUZZ
@given(x=hnp.arrays(np.float64, 6, elements=any_float))
def test_any_float_state_gives_an_admissible_torque(controllers, name, x):
    """NaN, inf or any finite state: a finite torque within the limits, and the step is
    flagged exactly when the state is not finite or implausible (q more than 2π outside
    its limits, |v| above 10× its limit)."""
    ctrl = controllers[name]
    ctrl.reset()
    tau = _timed_step(ctrl, 0.0, x)
    _admissible(ctrl, tau)
    r = ctrl.robot
    plausible = (np.all(np.abs(x[3:]) <= 10 * r.v_max) and np.all(x[:3] >= r.q_min - 2 * np.pi)
                 and np.all(x[:3] <= r.q_max + 2 * np.pi))
    assert ctrl.info.measurement_rejected == (not plausible)


@pytest.mark.parametrize("name", NAMES)
@FUZZ
@given(xs=st.lists(hnp.arrays(np.float64, 6, elements=huge | any_float), min_size=2,
                   max_size=6))
def test_sequences_of_bad_and_huge_states_never_give_nan(controllers, name, xs):
    """A run of states mixing huge values and NaN/inf bursts after a valid start: every
    torque is admissible; a rejected state gets gravity compensation of the last valid q."""
    ctrl = controllers[name]
    ctrl.reset()
    robot = ctrl.robot
    x0 = np.concatenate([ctrl.reference(0.0)[0], np.zeros(3)])
    _admissible(ctrl, _timed_step(ctrl, 0.0, x0))
    last_q = x0[:3]
    for k, x in enumerate(xs, 1):
        tau = _timed_step(ctrl, k * ctrl.Ts, x)
        _admissible(ctrl, tau)
        if ctrl.info.measurement_rejected:
            g = np.clip(robot.gravity(last_q), -ctrl.tau_max, ctrl.tau_max)
            np.testing.assert_allclose(tau, g)
        else:
            last_q = x[:3]


@pytest.mark.parametrize("name", NAMES)
@FUZZ
@given(dts=st.lists(st.sampled_from([0.0, 0.01, 0.02, -0.01, -1e-6, 1e-13, 0.5]),
                    min_size=1, max_size=8))
def test_time_repeated_returns_the_last_torque_and_backwards_raises(controllers, name, dts):
    """t equal to the last step's returns the same torque (flagged ``repeated``); t before
    it raises TimeOrderError naming t; reset() starts over."""
    ctrl = controllers[name]
    ctrl.reset()
    x = np.concatenate([ctrl.reference(0.0)[0], np.zeros(3)])
    t = 0.0
    last = ctrl.step(t, x)
    for dt in dts:
        if dt < 0:
            with pytest.raises(TimeOrderError, match="before the previous step"):
                ctrl.step(t + dt, x)
            continue
        tau = ctrl.step(t + dt, x)
        if dt <= 1e-12:
            assert ctrl.info.repeated
            np.testing.assert_array_equal(tau, last)
        else:
            assert not ctrl.info.repeated
        t += dt
        last = tau
    ctrl.reset()
    _admissible(ctrl, ctrl.step(0.0, x))


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("bad_t, error", [
    (float("nan"), NonFiniteError), (float("inf"), NonFiniteError),
    (np.zeros(2), DimensionError), ("0.0", TypeError), (1j, TypeError), (True, TypeError),
])
def test_bad_time_raises_a_typed_error_naming_t(controllers, name, bad_t, error):
    """A NaN/inf, array, string, complex or boolean time raises an error naming ``t``."""
    ctrl = controllers[name]
    ctrl.reset()
    with pytest.raises(error, match="t must"):
        ctrl.step(bad_t, np.zeros(6))


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("bad_x", [["a"] * 6, np.zeros(6, dtype=complex), [[0.0], [0.0, 1.0]]])
def test_non_numeric_state_raises_naming_x(controllers, name, bad_x):
    """Strings, complex numbers or a ragged list raise TypeError/DimensionError naming x."""
    ctrl = controllers[name]
    ctrl.reset()
    with pytest.raises((TypeError, DimensionError), match="x must"):
        ctrl.step(0.0, bad_x)
