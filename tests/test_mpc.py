"""The linearised MPC (APRMPC and its MPC baseline) through its public API.

Settings validation, the ingredients built at reset (tube, ancillary gain, disturbance
set), the one-step model against the plant, the estimator's effect on a mismatched plant,
the constraint promises, and the counted fallback of a failed QP.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from _factories import (
    TS,
    closed_loop,
    reference_start_model,
    run_plant,
    tail,
    velocity_gain,
)

import aprmpc
from aprmpc import APRMPC, LinearMPC, MPCSettings, RobustAdaptiveMPC
from aprmpc.control.condensed_qp import QPSettings
from aprmpc.control.mpc import QP_FALLBACK, QP_OK, QP_RELAXED
from aprmpc.control.tube import tube_halfwidths
from aprmpc.sim.scenarios import Scenario, disturbance_bound, peer_disturbance


@pytest.fixture(scope="module")
def ref(three_link):
    """The paper's reference for the three-link arm."""
    return aprmpc.default_reference(three_link)


# ---------------------------------------------------------------- settings validation
@pytest.mark.parametrize("field, value", [
    ("Np", 0), ("Np", 2.5), ("lam", 3.0), ("lam", 0.0), ("lam", float("nan")),
    ("bias_gain", 1.5), ("bias_gain", -0.1), ("feedback", "x"), ("kf_bandwidth", 0.0),
    ("theta_radius", -1.0), ("x_scale_q", 0.0), ("x_scale_v", -1.0), ("u_scale", 0.0),
    ("terminal_input_share", 0.0), ("terminal_input_share", 1.5),
])
def test_bad_setting_raises_value_error_naming_the_field(three_link, ref, field, value):
    """A bad MPCSettings field raises ValueError naming it, from validate() and from the
    constructor's keyword overrides."""
    with pytest.raises(ValueError, match=field):
        MPCSettings(**{field: value}).validate()
    with pytest.raises(ValueError, match=field):
        APRMPC(three_link, ref, **{field: value})


def test_unknown_setting_raises_type_error_naming_it(three_link, ref):
    """An unknown keyword override raises TypeError naming the keyword."""
    with pytest.raises(TypeError, match="horizon"):
        APRMPC(three_link, ref, horizon=5)


@pytest.mark.parametrize("field", ["q_weight", "v_weight", "r_weight"])
def test_bad_weight_raises_value_error_naming_it(three_link, ref, field):
    """A negative state weight or a non-positive input weight raises ValueError naming it."""
    with pytest.raises(ValueError, match=field):
        LinearMPC(three_link, ref, **{field: 0.0 if field == "r_weight" else -1.0})


def test_weight_of_the_wrong_length_raises_dimension_error(three_link, ref):
    """A per-joint weight vector of the wrong length raises DimensionError naming it."""
    with pytest.raises(aprmpc.DimensionError, match="q_weight"):
        LinearMPC(three_link, ref, q_weight=[1.0, 2.0])


def test_negative_disturbance_bound_is_refused(three_link, ref):
    """A negative w_bound raises ValueError naming w_bound (it would widen X and U)."""
    with pytest.raises(ValueError, match="w_bound"):
        APRMPC(three_link, ref, w_bound=-0.01)


def test_accepted_gains_keep_eq17(three_link, ref):
    """Gains the MPC accepts keep eq. 17 (condition < 2) for any regressor: (λ, γ) =
    (1.5, 0.9) is either refused with a ValueError naming lam or its law satisfies it."""
    try:
        ctrl = APRMPC(three_link, ref, lam=1.5, bias_gain=0.9)
    except ValueError as err:
        assert "lam" in str(err)
        return
    assert ctrl.estimator.condition(np.full(three_link.nx + three_link.nv, 100.0)) < 2


def test_constructor_leaves_the_callers_settings_alone(three_link, ref):
    """Building an MPC from an MPCSettings object does not modify that object, so it can
    be reused: a LinearMPC built from it must not turn a later APRMPC non-adaptive."""
    s = MPCSettings(Np=8)
    LinearMPC(three_link, ref, settings=s, r_weight=1e-3)
    assert s.adaptive and s.tube and s.r_weight == 1e-4
    apr = APRMPC(three_link, ref, settings=s)
    assert apr.estimator is not None and np.any(apr.x_tight > 0)


# ---------------------------------------------------------------- ingredients at reset
def test_linear_mpc_has_no_estimator_and_no_tube(three_link, ref):
    """The MPC baseline runs without the estimator and without constraint tightening."""
    mpc = LinearMPC(three_link, ref)
    assert mpc.name == "mpc" and mpc.estimator is None
    assert not np.any(mpc.x_tight) and not np.any(mpc.u_tight)


def test_aprmpc_tube_grows_from_zero(three_link, ref):
    """APRMPC's tube starts at zero, grows monotonically and tightens every velocity row."""
    apr = APRMPC(three_link, ref, Np=6)
    n = three_link.nv
    assert apr.x_tight.shape == (7, three_link.nx) and apr.u_tight.shape == (7, n)
    assert not np.any(apr.x_tight[0]) and not np.any(apr.u_tight[0])
    assert np.all(np.diff(apr.x_tight, axis=0) >= 0)
    assert np.all(apr.x_tight[1:, n:] > 0)


def test_tube_matches_an_independent_computation(three_link, ref):
    """x_tight/u_tight are the tube of A + B K_f for W ⊕ W (adaptive: w minus a bias learnt
    from past w), with (A, B) the ZOH model at the reference's start computed independently."""
    apr = APRMPC(three_link, ref)
    A, B = reference_start_model(three_link)
    xt, ut = tube_halfwidths(A + B @ apr.K_f, B, 2.0 * apr.w_bar, apr.K_f, apr.Np)
    np.testing.assert_allclose(apr.x_tight, xt, rtol=1e-8, atol=1e-14)
    np.testing.assert_allclose(apr.u_tight, ut, rtol=1e-8, atol=1e-10)


def test_ancillary_gain_is_the_papers_velocity_gain(three_link, ref):
    """K_f = [0 | -diag(J_i ω_f)] with J_i = 1/(M⁻¹(q_r(0)))_ii and ω_f = kf_bandwidth."""
    apr = APRMPC(three_link, ref, kf_bandwidth=15.0)
    np.testing.assert_allclose(apr.K_f, velocity_gain(three_link, 15.0), rtol=1e-12)


def test_lqr_feedback_uses_the_lqr_gain(three_link, ref):
    """feedback="lqr" makes the ancillary gain the terminal LQR gain."""
    apr = APRMPC(three_link, ref, feedback="lqr")
    np.testing.assert_array_equal(apr.K_f, apr.K_lqr)


def test_disturbance_set_is_relative_or_absolute(three_link, ref):
    """A scalar w_bound is a share of tau_max; with w_relative=False a vector is taken in N·m."""
    assert np.allclose(APRMPC(three_link, ref, w_bound=0.01).w_bar, 0.01 * three_link.tau_max)
    absolute = APRMPC(three_link, ref, w_bound=np.array([1.0, 2.0, 3.0]), w_relative=False)
    np.testing.assert_array_equal(absolute.w_bar, [1.0, 2.0, 3.0])


def test_too_large_disturbance_set_is_refused(three_link, ref):
    """A W whose tube leaves no admissible input raises ValueError saying to reduce w_bound."""
    with pytest.raises(ValueError, match="w_bound"):
        APRMPC(three_link, ref, w_bound=0.5)


@pytest.mark.parametrize("Ts", [0.015, 0.02])
def test_default_aprmpc_builds_at_a_coarser_sampling_time(three_link, ref, Ts):
    """APRMPC with the default settings builds at Ts = 15-20 ms with a bounded tube
    (its input tightening stays below the torque limits)."""
    apr = APRMPC(three_link, ref, Ts)
    assert np.all(apr.u_tight[-1] < three_link.tau_max)


def test_settings_are_json_serialisable(three_link, ref):
    """settings() is JSON-serialisable and carries the horizon, K_f, w_bar and α."""
    s = json.loads(json.dumps(APRMPC(three_link, ref, Np=7).settings()))
    assert s["name"] == "aprmpc" and s["Np"] == 7
    assert np.asarray(s["K_f"]).shape == (3, 6) and len(s["w_bar"]) == 3
    assert s["terminal_alpha"] > 0 and s["qp"]["max_iter"] > 0


# ---------------------------------------------------------------- one-step model
def test_counters_match_the_recorded_statuses(three_link):
    """fallbacks and relaxations count the steps recorded with status 2 and 1."""
    ctrl, rec = closed_loop(three_link, "aprmpc")
    assert ctrl.fallbacks == int(np.sum(rec.qp_status == QP_FALLBACK))
    assert ctrl.relaxations == int(np.sum(rec.qp_status == QP_RELAXED))
    assert set(np.unique(rec.qp_status)) <= {QP_OK, QP_RELAXED, QP_FALLBACK}
    assert np.all(rec.qp_iter[rec.qp_status != QP_FALLBACK] > 0)


def test_nominal_one_step_prediction_is_exact_on_the_nominal_plant(three_link):
    """On the nominal plant the MPC's nominal one-step prediction (linearisation + ZOH +
    affine term) misses the next error by < 1e-5 in the tail, a tenth of the state's
    tracking error or less: linearisation and affine term are consistent."""
    _, rec = closed_loop(three_link, "mpc")
    m = tail(rec)
    error = np.linalg.norm(rec.x - np.hstack([rec.q_ref, rec.v_ref]), axis=1)[m]
    pen = np.median(rec.pred_error_nominal[m])
    assert pen < 1e-5, pen
    assert pen < 0.1 * np.median(error)


def test_predicted_next_state_matches_the_plant(three_link):
    """The first state of the MPC's predicted trajectory, x(k+1|k), matches the nominal
    plant's next state to 1e-5 in the tail."""
    _, rec = closed_loop(three_link, "mpc")
    k = np.flatnonzero(tail(rec)[:-1] & ~rec.fallback[:-1])
    miss = np.linalg.norm(rec.predicted[k, 0] - rec.x_true[k + 1], axis=1)
    assert np.median(miss) < 1e-5, np.median(miss)


def test_prediction_error_without_adaptation_is_recorded_for_the_baseline(three_link):
    """Without an estimator, pred_error equals pred_error_nominal (both are the nominal model's)."""
    _, rec = closed_loop(three_link, "mpc")
    assert np.isnan(rec.pred_error[0])
    np.testing.assert_array_equal(rec.pred_error[1:], rec.pred_error_nominal[1:])
    assert np.isfinite(rec.pred_error[1:]).all()


# ---------------------------------------------------------------- adaptation
def test_estimator_lowers_the_prediction_error_on_the_peer_task(three_link):
    """On the peer task's plant (link 3 ×1.2 plus disturbance) the adapted model's one-step
    prediction error is less than half the nominal model's, in the same run."""
    _, rec = closed_loop(three_link, "aprmpc", "peer_task")
    m = tail(rec)
    assert np.median(rec.pred_error[m]) < 0.5 * np.median(rec.pred_error_nominal[m])


def test_estimator_lowers_the_prediction_error_under_mass_mismatch_only(three_link, ref):
    """With only link 3's mass and inertia ×1.2 (no disturbance), the adapted one-step
    prediction error is less than half the nominal model's."""
    rec = run_plant(APRMPC(three_link, ref), aprmpc.PlantConfig(mass_scale={3: 1.2}))
    m = tail(rec)
    assert rec.meta["status"] == "complete"
    assert np.median(rec.pred_error[m]) < 0.5 * np.median(rec.pred_error_nominal[m])


def test_aprmpc_beats_the_mpc_baseline_on_the_peer_task(three_link):
    """APRMPC's tail RMSE on the peer task is less than half the MPC baseline's."""
    _, apr = closed_loop(three_link, "aprmpc", "peer_task")
    _, mpc = closed_loop(three_link, "mpc", "peer_task")
    assert apr.meta["metrics"]["rmse_tail"] < 0.5 * mpc.meta["metrics"]["rmse_tail"]


# ---------------------------------------------------------------- constraints
def _inside_w(robot, w_bar):
    """A plant with only additive torque disturbances (sinusoid + random), bounded by
    60 % of the peer task's and checked to lie inside W = w_bar."""
    w = peer_disturbance(robot)
    w.amplitude = 0.6 * w.amplitude
    cfg = aprmpc.PlantConfig(disturbance=w, torque_noise=1.0, seed=5)
    bound = disturbance_bound(Scenario("inside_w", cfg, "additive, inside W"), robot)
    assert np.all(bound < w_bar)
    return cfg, bound


def test_disturbance_inside_w_keeps_inputs_and_states_admissible(three_link, ref):
    """With an additive disturbance inside W, APRMPC's torques stay within ±tau_max, the
    positions within the joint limits and the speeds within the velocity limits."""
    ctrl = APRMPC(three_link, ref, w_bound=0.02)
    cfg, bound = _inside_w(three_link, ctrl.w_bar)
    rec = run_plant(ctrl, cfg)
    assert np.all(np.abs(rec.disturbance) <= bound + 1e-12)
    q, v = rec.x_true[:, :3], rec.x_true[:, 3:]
    assert np.all(np.abs(rec.u) <= three_link.tau_max)
    assert np.all((q >= three_link.q_min) & (q <= three_link.q_max))
    assert np.all(np.abs(v) <= three_link.v_max)
    assert rec.meta["metrics"]["constraint_violations"] == 0
    assert rec.meta["metrics"]["qp_failures"] == 0


def test_active_velocity_limit_is_respected_by_the_mpc_only(three_link, ref):
    """With the velocity limit cut to 20 % (0.6 rad/s, below the reference's 0.75 rad/s),
    APRMPC keeps every speed within it, the limit is active, and computed torque (no
    constraints) exceeds it on the same task."""
    share = 0.2
    limit = share * three_link.v_max
    rec = run_plant(APRMPC(three_link, ref, v_limit_share=share))
    speed = np.abs(rec.x_true[:, 3:])
    assert np.all(speed <= limit + 1e-6), speed.max(axis=0)
    assert np.any(speed.max(axis=0) > 0.97 * limit)  # the constraint is active
    assert np.all(np.abs(rec.u) <= three_link.tau_max)
    _, ctc = closed_loop(three_link, "ctc")
    assert np.any(np.abs(ctc.x_true[:, 3:]) > limit + 0.1)


def test_active_velocity_limit_holds_under_a_disturbance_inside_w(three_link, ref):
    """With a random torque inside W (95 % of w_bar, uniform per sample; three seeds) and
    the velocity limit cut to 20 %, APRMPC keeps every speed within the limit (the tube's
    promise)."""
    for seed in (1, 3, 6):
        ctrl = APRMPC(three_link, ref, v_limit_share=0.2)
        cfg = aprmpc.PlantConfig(torque_noise=0.95 * ctrl.w_bar, seed=seed)
        rec = run_plant(ctrl, cfg, duration=2.0)
        assert np.all(np.abs(rec.disturbance) <= ctrl.w_bar)
        assert np.all(np.abs(rec.x_true[:, 3:]) <= 0.2 * three_link.v_max + 1e-3), seed


# ---------------------------------------------------------------- failures and fallback
def test_every_failed_qp_falls_back_and_is_counted(three_link, ref):
    """With ProxQP limited to one iteration every QP fails: each step is recorded with
    status 2 and the fallback flag, counted, and the torques stay finite and admissible;
    the fallback (shifted plan, then the LQR law) still tracks."""
    ctrl = APRMPC(three_link, ref, qp=QPSettings(max_iter=1))
    rec = run_plant(ctrl, duration=2.0)
    N = len(rec)
    assert rec.meta["status"] == "complete" and N == 200
    assert np.all(rec.qp_status == QP_FALLBACK) and np.all(rec.fallback)
    assert ctrl.fallbacks == N == rec.meta["metrics"]["qp_failures"]
    assert np.isfinite(rec.u).all() and np.all(np.abs(rec.u) <= three_link.tau_max)
    assert rec.meta["metrics"]["rmse_tail"] < 1e-3


class _JumpingReference(aprmpc.Reference):
    """The paper's reference with joint 2 jumping +5 rad (beyond its ±2 rad limit) at t_jump."""

    def __init__(self, base: aprmpc.Reference, t_jump: float) -> None:
        self.base, self.t_jump, self.nq = base, t_jump, base.nq

    def sample(self, t):
        q, v, a = self.base.sample(t)
        t = np.asarray(t, dtype=float).reshape(-1, 1)
        return q + np.where(t >= self.t_jump, np.array([0.0, 5.0, 0.0]), 0.0), v, a


@pytest.mark.parametrize("cls", [APRMPC, LinearMPC])
def test_infeasible_reference_falls_back_without_nan(three_link, ref, cls):
    """A reference jumping outside the joint limits makes QPs fail once the horizon reaches
    it: the failures are recorded (status 2), counted, and every torque stays finite and
    within ±tau_max until the end of the run."""
    ctrl = cls(three_link, _JumpingReference(ref, 1.0))
    rec = run_plant(ctrl, duration=2.0)
    failed = rec.qp_status == QP_FALLBACK
    assert rec.meta["status"] == "complete"
    assert not failed[rec.t < 1.0 - ctrl.Np * TS - 1e-9].any()
    assert failed.any()
    assert ctrl.fallbacks == int(failed.sum()) == rec.meta["metrics"]["qp_failures"]
    np.testing.assert_array_equal(rec.fallback, failed)
    assert np.isfinite(rec.u).all() and np.all(np.abs(rec.u) <= three_link.tau_max)


def test_generic_class_runs_with_both_parts_switched_off(three_link, ref):
    """RobustAdaptiveMPC(adaptive=False, tube=False) behaves as the MPC baseline."""
    a = run_plant(RobustAdaptiveMPC(three_link, ref, adaptive=False, tube=False), duration=0.5)
    b = run_plant(LinearMPC(three_link, ref), duration=0.5)
    np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-6)

