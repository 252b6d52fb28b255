"""Every controller on the paper's task: tracking bounds, admissible torques, input checks.

The runs start at rest on ``q_r(0)`` while the reference already moves, so the first
second is a transient; the bounds apply to the second half of each run ("tail").
"""

from __future__ import annotations

import numpy as np
import pytest
from _factories import TS, closed_loop, run_plant

import aprmpc
from aprmpc.exceptions import DimensionError

ALL = tuple(aprmpc.CONTROLLERS)
#: tail RMSE bound [rad] of the model-based controllers on the nominal arm
TIGHT = 1e-3
#: looser bound of the inertia-scaled PID (a PID lags a moving reference and its
#: integrator's slow mode is still decaying after 3 s)
FAIR_PID = 5e-2


def test_factory_knows_the_six_controllers():
    """CONTROLLERS registers the five controllers of the paper's comparison and the
    offset-free MPC (the fair baseline of the adaptive part)."""
    assert set(ALL) == {"aprmpc", "mpc", "ofmpc", "pid", "pid-fair", "ctc"}


@pytest.mark.parametrize("name", ALL)
def test_factory_builds_each_name(three_link, name):
    """make_controller(name) returns the registered class, named ``name``."""
    ctrl = aprmpc.make_controller(name, three_link, aprmpc.default_reference(three_link), TS)
    assert isinstance(ctrl, aprmpc.CONTROLLERS[name])
    assert ctrl.name == name and ctrl.Ts == TS


def test_unknown_controller_lists_the_known_ones(three_link):
    """An unknown controller name raises ValueError listing every known name."""
    with pytest.raises(ValueError, match="unknown controller 'lqg'") as err:
        aprmpc.make_controller("lqg", three_link, aprmpc.default_reference(three_link))
    for name in ALL:
        assert name in str(err.value)


@pytest.mark.parametrize("name", ["aprmpc", "mpc", "ctc"])
def test_model_based_controllers_track_the_paper_reference(three_link, name):
    """APRMPC, MPC and computed torque track the paper's reference on the nominal arm
    with a tail RMSE below 1e-3 rad, without QP failure."""
    _, rec = closed_loop(three_link, name)
    m = rec.meta["metrics"]
    assert rec.meta["status"] == "complete"
    assert np.isfinite(rec.x).all()
    assert m["rmse_tail"] < TIGHT, m["rmse_tail"]
    assert m["max_abs_error_tail"] < 5 * TIGHT
    assert m["qp_failures"] == 0


def test_fair_pid_tracks_with_a_looser_bound(three_link):
    """The inertia-scaled, gravity-compensated PID tracks with a tail RMSE below 5e-2 rad."""
    _, rec = closed_loop(three_link, "pid-fair")
    assert rec.meta["status"] == "complete"
    assert rec.meta["metrics"]["rmse_tail"] < FAIR_PID


def test_paper_pid_is_unstable_on_the_three_link_arm(three_link):
    """The paper's PID (107/50/10) stays finite and completes but does not track: joint 1
    sees J ≈ 60 kg·m² > Kd·Kp/Ki = 21.4 kg·m², so J s³ + Kd s² + Kp s + Ki is unstable."""
    ctrl, rec = closed_loop(three_link, "pid")
    J = np.diag(three_link.mass_matrix(aprmpc.default_reference(three_link)(0.0)[0]))
    limit = ctrl.kd * ctrl.kp / ctrl.ki  # Routh-Hurwitz bound of the third-order loop
    assert J[0] > limit[0] == pytest.approx(21.4)
    assert rec.meta["status"] == "complete"
    assert np.isfinite(rec.x).all() and np.isfinite(rec.u).all()
    _, fair = closed_loop(three_link, "pid-fair")
    assert rec.meta["metrics"]["rmse_tail"] > 0.1
    assert rec.meta["metrics"]["rmse_tail"] > 10 * fair.meta["metrics"]["rmse_tail"]


@pytest.mark.parametrize("robot_name", ["ur5", "panda"])
def test_aprmpc_tracks_other_arms(robots, robot_name):
    """APRMPC tracks the default reference on the UR5 and the Panda (2 s, nominal plant):
    tail RMSE below 1e-3 rad, no QP failure, no NaN."""
    _, rec = closed_loop(robots[robot_name], "aprmpc", duration=2.0)
    m = rec.meta["metrics"]
    assert rec.meta["status"] == "complete"
    assert np.isfinite(rec.x).all() and np.isfinite(rec.u).all()
    assert m["rmse_tail"] < TIGHT
    assert m["qp_failures"] == 0


@pytest.mark.parametrize("name", ALL)
def test_commanded_torques_are_admissible(three_link, name):
    """Every commanded torque of every controller is finite and within ±tau_max."""
    _, rec = closed_loop(three_link, name)
    assert np.isfinite(rec.u).all()
    assert np.all(np.abs(rec.u) <= three_link.tau_max)
    assert rec.meta["metrics"]["nonfinite_torques"] == 0


@pytest.mark.parametrize("name", ALL)
def test_step_gives_the_safe_torque_on_a_state_with_nan(three_link, name):
    """A state holding NaN gets gravity compensation of the reference's q (no valid
    measurement yet), clipped, and the step is flagged ``measurement_rejected``."""
    ref = aprmpc.default_reference(three_link)
    ctrl = aprmpc.make_controller(name, three_link, ref)
    x = np.zeros(three_link.nx)
    x[2] = np.nan
    tau = ctrl.step(0.0, x)
    assert ctrl.info.measurement_rejected
    expected = np.clip(three_link.gravity(ref(0.0)[0]), -three_link.tau_max, three_link.tau_max)
    np.testing.assert_allclose(tau, expected)


@pytest.mark.parametrize("name", ALL)
def test_step_rejects_a_state_of_the_wrong_shape(three_link, name):
    """step() raises DimensionError naming ``x`` for a state of the wrong length."""
    ctrl = aprmpc.make_controller(name, three_link, aprmpc.default_reference(three_link))
    with pytest.raises(DimensionError, match="x must have shape"):
        ctrl.step(0.0, np.zeros(three_link.nq))


@pytest.mark.parametrize("name", ALL)
def test_reset_makes_a_rerun_repeat_the_first(three_link, name):
    """Running the same controller object twice gives the same torques: reset() forgets
    integrators, estimates and warm starts."""
    ctrl = aprmpc.make_controller(name, three_link, aprmpc.default_reference(three_link))
    first = run_plant(ctrl, duration=0.5)
    second = run_plant(ctrl, duration=0.5)
    np.testing.assert_allclose(second.u, first.u, rtol=0, atol=1e-6)


@pytest.mark.parametrize("name", ALL)
def test_settings_name_the_controller(three_link, name):
    """settings() reports the controller's name and sampling time."""
    ctrl = aprmpc.make_controller(name, three_link, aprmpc.default_reference(three_link), 0.005)
    s = ctrl.settings()
    assert s["name"] == name and s["Ts"] == 0.005


def test_non_positive_sampling_time_is_refused(three_link):
    """A controller refuses Ts <= 0 with a ValueError naming Ts."""
    with pytest.raises(ValueError, match="Ts"):
        aprmpc.ComputedTorque(three_link, aprmpc.default_reference(three_link), 0.0)


def test_fair_pid_places_a_triple_pole(three_link):
    """FairPID's gains are Kp = 3Jω², Kd = 3Jω, Ki = Jω³ (roots of J s³ + Kd s² + Kp s + Ki
    at -ω, triple) with J between the joint's effective inertia 1/(M⁻¹)_ii and M_ii."""
    w = 12.0
    ref = aprmpc.default_reference(three_link)
    ctrl = aprmpc.FairPID(three_link, ref, bandwidth=w)
    M = three_link.mass_matrix(ref(0.0)[0])
    J = ctrl.kd / (3 * w)
    lo, hi = 1.0 / np.diag(np.linalg.inv(M)), np.diag(M)
    assert np.all((J >= lo * (1 - 1e-12)) & (J <= hi * (1 + 1e-12)))
    for i in range(three_link.nv):
        roots = np.roots([J[i], ctrl.kd[i], ctrl.kp[i], ctrl.ki[i]])
        np.testing.assert_allclose(roots, -w, atol=1e-3 * w)


def test_computed_torque_on_the_reference_is_the_inverse_dynamics(three_link):
    """On the reference state, computed torque commands the inverse-dynamics torque."""
    ref = aprmpc.default_reference(three_link)
    ctrl = aprmpc.ComputedTorque(three_link, ref)
    q, v, a = ref(0.7)
    tau = ctrl.step(0.7, np.concatenate([q, v]))
    np.testing.assert_allclose(tau, three_link.inverse_dynamics(q, v, a), atol=1e-9)

