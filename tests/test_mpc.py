"""The linearised MPC (APRMPC, the offset-free MPC and the MPC baseline) through its API:
settings, the one-step model against the plant, the constraint promises with the reference
projection, the counted relaxations, soft solves and fallbacks, and other arms and
horizons."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
from _factories import TS, closed_loop, elastic_tail_rmse, run_plant, tail

import aprmpc
from aprmpc import APRMPC, LinearMPC, MPCSettings, OffsetFreeMPC, RobustAdaptiveMPC
from aprmpc.control.condensed_qp import QPSettings
from aprmpc.control.mpc import QP_FALLBACK, QP_OK, QP_RELAXED, QP_SOFT


@pytest.fixture(scope="module")
def ref(three_link):
    """The paper's reference for the three-link arm."""
    return aprmpc.default_reference(three_link)


# ---------------------------------------------------------------- settings
@pytest.mark.parametrize(("field", "value"), [
    ("Np", 0), ("Np", 2.5), ("lam", 3.0), ("lam", 0.0), ("bias_gain", 1.5),
    ("estimator", "kalman"), ("terminal_weight", "x"), ("kf_bandwidth", 0.0),
    ("kf_ratio", 1.0), ("param_memory", 0.0), ("bias_bandwidth", -1.0),
    ("certify_horizon", 0.0), ("terminal_share", 1.5), ("bias_bound", -0.1),
    ("w_bound", -0.01), ("w_torque", np.nan), ("r_weight", 0.0), ("refresh_tol", 0.0),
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


@pytest.mark.parametrize("adapt", [(0, 7), "none", "payload ", ("1", "x"), None])
def test_bad_adapt_names_the_setting(three_link, ref, adapt):
    """adapt outside 'payload', 'payload_com', 'last', 'all' or valid joints (a word it does
    not know, too: it once raised int()'s "invalid literal") names adapt."""
    with pytest.raises(ValueError, match="adapt must be"):
        APRMPC(three_link, ref, adapt=adapt)


def test_weight_of_the_wrong_length_raises_dimension_error(three_link, ref):
    """A per-joint weight vector of the wrong length raises DimensionError naming it."""
    with pytest.raises(aprmpc.DimensionError, match="q_weight"):
        LinearMPC(three_link, ref, q_weight=[1.0, 2.0])


def test_constructor_leaves_the_callers_settings_alone(three_link, ref):
    """Building controllers from one MPCSettings object leaves it unchanged."""
    s = MPCSettings(Np=8)
    before = json.dumps(s.__dict__, default=str)
    APRMPC(three_link, ref, settings=s, estimator="bias")
    LinearMPC(three_link, ref, settings=s)
    assert json.dumps(s.__dict__, default=str) == before


def test_baselines_switch_off_what_they_lack(three_link, ref):
    """The MPC baseline has no estimator, no tube and no projection; the offset-free MPC
    adds the bias estimate alone; APRMPC has all three."""
    mpc, ofm = LinearMPC(three_link, ref), OffsetFreeMPC(three_link, ref)
    apr = APRMPC(three_link, ref)
    assert mpc.inertial is None and mpc.tube is None and mpc.ref_internal is mpc.reference
    assert not np.any(mpc.hx)
    assert ofm.inertial is not None and ofm.inertial.block is None and ofm.tube is None
    assert apr.inertial.block is not None and apr.tube is not None
    assert apr.ref_internal is not apr.reference and np.all(apr.hx[1:] > 0)


def test_input_weight_is_normalised_by_the_inertia(three_link, ref):
    """R = diag(r_weight / M_ii²) at the reference's start (r_per_inertia), or r_weight."""
    Mii = np.diag(three_link.mass_matrix(ref(0.0)[0]))
    np.testing.assert_allclose(np.diag(APRMPC(three_link, ref, r_weight=2.0).R), 2.0 / Mii**2)
    np.testing.assert_allclose(np.diag(LinearMPC(three_link, ref, r_weight=2.0,
                                                 r_per_inertia=False).R), 2.0)


def test_settings_are_json_serialisable(three_link, ref):
    """settings() is JSON-serialisable and carries the horizon, W, the terminal set."""
    s = json.loads(json.dumps(APRMPC(three_link, ref, Np=7).settings()))
    assert s["name"] == "aprmpc" and s["Np"] == 7
    assert len(s["a_bar"]) == 3 and len(s["terminal_beta"]) == 6
    assert s["qp"]["max_iter"] > 0


def test_tube_too_large_for_the_limits_is_refused_naming_the_joint(three_link, ref):
    """A disturbance set that leaves no admissible state or torque is an error naming the
    joint and w_bound (the setting to change)."""
    with pytest.raises(aprmpc.InfeasibleSettings, match=r"joint \d.*w_bound"):
        APRMPC(three_link, ref, w_bound=500.0)


def test_off_grid_time_is_refused(three_link, ref):
    """A step between grid points raises ValueError naming t."""
    ctrl = LinearMPC(three_link, ref)
    x = np.concatenate([ref(0.0)[0], np.zeros(3)])
    ctrl.step(0.0, x)
    with pytest.raises(ValueError, match="grid"):
        ctrl.step(0.015, x)


# ---------------------------------------------------------------- one-step model
def test_counters_match_the_recorded_statuses(three_link):
    """fallbacks, relaxations and soft solves count the steps recorded with their status."""
    ctrl, rec = closed_loop(three_link, "aprmpc", "peer_task")
    assert ctrl.fallbacks == int(np.sum(rec.qp_status == QP_FALLBACK))
    assert ctrl.relaxations == int(np.sum(rec.qp_status == QP_RELAXED))
    assert ctrl.soft_solves == int(np.sum(rec.qp_status == QP_SOFT))
    assert set(np.unique(rec.qp_status)) <= {QP_OK, QP_RELAXED, QP_FALLBACK, QP_SOFT}


def test_one_step_prediction_is_exact_on_the_nominal_plant(three_link):
    """On the nominal plant the MPC's one-step prediction (linearisation along the
    reference + ZOH + affine term) misses the next state by < 1e-5 in the tail (the
    second-order terms of one sample of motion)."""
    _, rec = closed_loop(three_link, "mpc")
    m = tail(rec)
    assert np.median(rec.pred_error_nominal[m]) < 1e-5


def test_predicted_next_state_matches_the_plant(three_link):
    """The first state of the predicted trajectory, x(k+1|k), is the nominal plant's next
    state to 1e-5 in the tail."""
    _, rec = closed_loop(three_link, "mpc")
    k = np.flatnonzero(tail(rec)[:-1] & ~rec.fallback[:-1])
    miss = np.linalg.norm(rec.predicted[k, 0] - rec.x_true[k + 1], axis=1)
    assert np.median(miss) < 1e-5


def test_reset_makes_a_second_run_repeat_the_first(three_link, ref):
    """Two runs of one APRMPC on the same plant give the same torques (reset forgets the
    estimate, the model changes and the warm start)."""
    ctrl = APRMPC(three_link, ref)
    cfg = aprmpc.make_scenario("payload_pickup", three_link, seed=2).config
    a = run_plant(ctrl, cfg, duration=4.0)
    b = run_plant(ctrl, cfg, duration=4.0)
    np.testing.assert_array_equal(a.u, b.u)


def test_offset_free_mpc_removes_a_constant_torque_offset(three_link, ref):
    """Under a constant torque disturbance the offset-free MPC's tail error is at least 20
    times below the MPC baseline's (which keeps a steady offset)."""
    cfg = aprmpc.PlantConfig(disturbance=lambda t, q, v: np.array([15.0, -25.0, 8.0]))
    mpc = run_plant(LinearMPC(three_link, ref), cfg).meta["metrics"]["rmse_tail"]
    ofm = run_plant(OffsetFreeMPC(three_link, ref), cfg).meta["metrics"]["rmse_tail"]
    assert ofm < mpc / 20


def test_generic_class_with_everything_off_is_the_baseline(three_link, ref):
    """RobustAdaptiveMPC with the estimator, tube, projection and braking rows off gives the
    MPC baseline's torques."""
    a = run_plant(RobustAdaptiveMPC(three_link, ref, estimator="none", tube=False,
                                    reference_projection=False, braking=False), duration=0.5)
    b = run_plant(LinearMPC(three_link, ref), duration=0.5)
    np.testing.assert_allclose(a.u, b.u, rtol=0, atol=1e-8)  # ProxQP's SIMD: ~1e-11


# ---------------------------------------------------------------- constraints
def _limit_reference():
    """The issue's reference: joint 3 runs to 2.6 rad, past its 2.4 rad limit."""
    return aprmpc.MultiSine([0.5, 0.3, 2.6], [1.5, 1.2, 0.9])


@pytest.mark.slow
def test_reference_beyond_a_position_limit_keeps_the_state_inside_x(three_link):
    """With joint 3's reference running past its limit on the nominal plant, APRMPC keeps
    the true state inside X with every QP solved as a hard QP (no fallback, no soft solve;
    the terminal set is not enforced where the reference hugs the limit, counted as a
    relaxation), while the MPC baseline leaves X."""
    ref = _limit_reference()
    apr = APRMPC(three_link, ref)
    rec = run_plant(apr, duration=10.0)
    m = rec.meta["metrics"]
    assert m["constraint_violations"] == 0 and m["qp_failures"] == 0
    assert apr.soft_solves == 0
    assert np.all(np.isin(rec.qp_status[rec.t >= 0.5], (QP_OK, QP_RELAXED)))
    assert np.mean(rec.qp_status[rec.t >= 0.5] == QP_OK) > 0.5
    assert rec.x_true[:, 2].max() < three_link.q_max[2]
    mpc = run_plant(LinearMPC(three_link, ref), duration=10.0)
    assert mpc.meta["metrics"]["constraint_violation_detail"]["position"] > 0


def test_active_velocity_limit_is_respected(three_link, ref):
    """With the velocity limit cut to 20 % (0.6 rad/s, below the reference's 0.75 rad/s)
    APRMPC keeps every true speed within it, the limit is active, and computed torque
    (no constraints) exceeds it on the same task."""
    share = 0.2
    limit = share * three_link.v_max
    rec = run_plant(APRMPC(three_link, ref, v_limit_share=share))
    speed = np.abs(rec.x_true[:, 3:])
    assert np.all(speed <= limit + 1e-6), speed.max(axis=0)
    assert np.any(speed.max(axis=0) > 0.97 * limit)
    _, ctc = closed_loop(three_link, "ctc")
    assert np.any(np.abs(ctc.x_true[:, 3:]) > limit + 0.1)


@pytest.mark.parametrize("backend", ["cpp", "python"])
def test_a_reference_inside_the_limits_but_not_the_tube_starts_and_tracks(
        backend, caplog):
    """The SO-100 (velocity limits 1 rad/s) on its default reference at 0.92 of its
    amplitude and 1.36 × its frequencies (a campaign run): joints 1 and 4 move at 0.945 of
    their limits, inside them, but not inside the tube's tightened limits. APRMPC used to
    refuse to start. It starts, says where, and tracks (the terminal set is not enforced
    at those points). Not covered: where the hard and the soft QP fail there (the soft
    QPs stop at their 500 iterations), the candidate fallback holds no state row, and
    the arm reaches 1.06 × its velocity limit for a few samples (ARCHITECTURE.md)."""
    so100 = aprmpc.load_robot("so100")
    ref = aprmpc.default_reference(so100, scale=0.9246)
    ref.frequencies = ref.frequencies * 1.3623
    plant = aprmpc.Plant(so100, aprmpc.make_scenario("nominal", so100, seed=0).config)
    with caplog.at_level(logging.WARNING, logger="aprmpc.control.mpc"):
        ctrl = APRMPC(so100, ref, TS, backend=backend)
    assert any("not after the tube's tightening" in r.getMessage() for r in caplog.records)
    assert ctrl.inadmissible > 0
    rec = aprmpc.run(ctrl, plant, 3.0)
    assert rec.meta["status"] == "complete"
    assert rec.meta["metrics"]["rmse_tail"] < 1e-4
    assert np.abs(rec.x_true[:, so100.nq:]).max() <= 1.1 * so100.v_max.min()


class _JumpingReference(aprmpc.Reference):
    """The paper's reference with joint 2 jumping +5 rad (beyond its ±2 rad limit) at t_jump."""

    def __init__(self, base: aprmpc.Reference, t_jump: float) -> None:
        self.base, self.t_jump, self.nq = base, t_jump, base.nq

    def sample(self, t):
        q, v, a = self.base.sample(t)
        t = np.asarray(t, dtype=float).reshape(-1, 1)
        return q + np.where(t >= self.t_jump, np.array([0.0, 5.0, 0.0]), 0.0), v, a


def test_reference_jumping_outside_the_limits_is_followed_inside_them(three_link, ref):
    """A reference jumping 5 rad outside joint 2's limit: APRMPC follows its admissible part
    (projection + braking rows) with every QP solved as a hard QP, keeps every position
    inside its limits and overshoots a speed limit by at most 2 % (the jump makes the error,
    and so the linearisation error, far larger than W for a few samples); the MPC baseline
    runs into soft solves and leaves the position and speed limits for many samples."""
    apr = APRMPC(three_link, _JumpingReference(ref, 1.0))
    rec = run_plant(apr, duration=2.0)
    m = rec.meta["metrics"]
    assert m["qp_failures"] == 0 and apr.soft_solves == 0
    assert m["constraint_violation_detail"]["position"] == 0
    assert np.all(np.abs(rec.x_true[:, 3:]) <= 1.02 * three_link.v_max)
    mpc = LinearMPC(three_link, _JumpingReference(ref, 1.0))
    base = run_plant(mpc, duration=2.0)
    detail = base.meta["metrics"]["constraint_violation_detail"]
    assert detail["position"] > 0 and detail["velocity"] > 5 * m["constraint_violations"]
    assert mpc.soft_solves == int(np.sum(base.qp_status == QP_SOFT)) > 0
    assert np.isfinite(base.u).all() and np.all(np.abs(base.u) <= three_link.tau_max)


def test_every_failed_qp_falls_back_and_is_counted(three_link, ref):
    """With ProxQP limited to one iteration every QP (hard, relaxed and soft) fails: each
    step is a counted fallback (Theorem 2's candidate, then the terminal law) with finite,
    admissible torques that still track."""
    ctrl = APRMPC(three_link, ref, qp=QPSettings(max_iter=1, eps_abs=1e-15,
                                                 unconstrained_first=False))
    rec = run_plant(ctrl, duration=2.0)
    assert rec.meta["status"] == "complete"
    assert np.all(rec.qp_status == QP_FALLBACK) and np.all(rec.fallback)
    assert ctrl.fallbacks == len(rec) == rec.meta["metrics"]["qp_failures"]
    assert np.isfinite(rec.u).all() and np.all(np.abs(rec.u) <= three_link.tau_max)
    assert rec.meta["metrics"]["rmse_tail"] < 1e-3


# ---------------------------------------------------------------- other arms, horizons
@pytest.mark.slow
@pytest.mark.parametrize("name", ["panda", "ur10"])
@pytest.mark.parametrize("Np", [20, 40])
def test_long_horizons_start_and_track_on_panda_and_ur10(name, Np, robots):
    """Regression (the first version over-tightened the Panda at Np ≥ 20 and refused the
    UR10): with default settings APRMPC starts, tracks the nominal plant to 1e-4 rad in the
    tail, never falls back, and enforces the terminal set after the start-up."""
    robot = robots[name] if name in robots else aprmpc.load_robot(name)
    ctrl = APRMPC(robot, aprmpc.default_reference(robot), TS, Np=Np)
    rec = run_plant(ctrl, duration=2.0)
    late = rec.t >= 0.5
    assert rec.meta["metrics"]["rmse_tail"] < 1e-4
    assert rec.meta["metrics"]["qp_failures"] == 0
    assert np.all(rec.qp_status[late] == QP_OK)


@pytest.mark.slow
@pytest.mark.parametrize(("name", "Np"), [
    ("three_link", 10), ("ur3", 10), ("ur5", 10), ("xarm7", 10), ("z1", 10), ("so100", 10),
    ("talos_arm", 10), ("finger_edu", 10), ("xarm7", 5), ("z1", 5), ("talos_arm", 5)])
def test_every_arm_starts_and_enforces_the_terminal_set_after_the_start_up(name, Np, robots):
    """Issue 9's generality criteria on the other arms (the first version refused UR10,
    xArm7, Z1 and SO-100; at Np = 5 the ancillary loop's default bandwidth rises so it
    contracts by e over the horizon, or the xArm7, Z1 and TALOS arm were refused): with
    default settings APRMPC starts, never falls back or softens, enforces the terminal set
    from 0.5 s on, and tracks the nominal plant."""
    robot = robots[name] if name in robots else aprmpc.load_robot(name)
    ctrl = APRMPC(robot, aprmpc.default_reference(robot), TS, Np=Np)
    rec = run_plant(ctrl, duration=2.0)
    late = rec.t >= 0.5
    assert rec.meta["status"] == "complete"
    assert ctrl.fallbacks == 0 and ctrl.soft_solves == 0
    assert np.all(rec.qp_status[late] == QP_OK)
    assert rec.meta["metrics"]["rmse_tail"] < 1e-3


def test_without_a_terminal_set_the_controller_starts_says_so_and_tracks(caplog):
    """A fast multi-sine on the xArm7 leaves no terminal box that is invariant for the
    nonlinear arm and large enough for the certified disturbance: APRMPC starts anyway with
    its terminal weight only, logs why, reports it in settings(), and tracks the nominal
    plant (it used to refuse to start)."""
    robot = aprmpc.load_robot("xarm7")
    rng = np.random.default_rng(5)
    n = robot.nv
    half = 0.3 * np.minimum(robot.q_home - robot.q_min, robot.q_max - robot.q_home)
    ref = aprmpc.MultiSine(rng.uniform(0.2, 1.0, (n, 2)) * half[:, None] / 2,
                           rng.uniform(0.5, 2.0, (n, 2)), offset=robot.q_home)
    ctrl = aprmpc.APRMPC(robot, ref, 0.01)
    with caplog.at_level("WARNING", logger="aprmpc.control.mpc"):
        rec = aprmpc.run(ctrl, aprmpc.Plant(robot), 2.0)
    assert ctrl.terminal is None
    assert ctrl.settings()["terminal_status"].startswith("none: the terminal set cannot")
    assert any("no terminal set" in r.getMessage() for r in caplog.records)
    assert rec.meta["metrics"]["rmse_tail"] < 1e-4
    assert ctrl.fallbacks == 0


@pytest.mark.parametrize("backend", ["python", "cpp"])
def test_the_iteration_limit_drops_after_a_failed_qp_for_failure_memory_steps(
        three_link, backend):
    """QPSettings.max_iter_after_failure and failure_memory: a state far outside the velocity
    limits makes the hard QP infeasible; the first such step iterates to max_iter (500) in
    every hard solve it tries, a later one to 15 while one of the last ``failure_memory`` steps
    failed (here 3, even after solved steps between), and to 500 again once that many steps
    solved. (The bias guard is off: bias estimates from states that jump to 5 v_max and
    back swing from bound to bound, which trips its reversal rule and detunes the MPC.)"""
    from aprmpc.control import hotpath

    if backend == "cpp" and not hotpath.available():
        pytest.skip("aprmpc._hotpath is not built")
    ref = aprmpc.PaperReference()
    ctrl = APRMPC(three_link, ref, 0.01, backend=backend, qp=QPSettings(failure_memory=3),
                  bias_guard=False)
    ctrl.reset(0.0)
    x = np.concatenate([ref(0.0)[0], np.zeros(3)])
    bad = x.copy()
    bad[3:] = 5 * three_link.v_max
    iters = {}

    def step(k: int, state: str) -> None:
        t = 0.01 * k
        # (a bad state moved a little each step: a repeated sample would be stale)
        ctrl.step(t, bad + 1e-6 * k if state == "bad" else np.concatenate(ref(t)[:2]))
        iters[k] = ctrl.info.qp_iter
        soft_or_fallback = ctrl.info.qp_status >= 2
        assert soft_or_fallback == (state == "bad"), (k, ctrl.info.qp_status)

    for k, state in enumerate(["good", "bad", "bad", "good", "good", "bad",
                               "good", "good", "good", "bad"]):
        step(k, state)
        if backend == "python" and k == 2:  # the hard QPs' limit drops, the soft QP's stays
            assert ctrl.qp._max_iter_now == 15
            assert ctrl.qp._soft.settings.max_iter == QPSettings().max_iter_soft
    first = iters[1]
    assert first > 1000, iters
    assert iters[2] < first / 5 and iters[5] < first / 5, iters  # within the memory
    assert iters[9] > 1000, iters  # three solved steps after the last failure
    if backend == "python":
        assert ctrl.qp._max_iter_now == 500


def test_slow_start_up_solves_keep_the_full_iteration_limit():
    """The SO-100's first QPs need up to ~430 ProxQP iterations and solve (the unconstrained
    shortcut off, so that ProxQP solves them): with the default limits it starts without a
    fallback; one limit of 50 for every solve would fall back there. (With the shortcut
    those solves take 0 iterations.)"""
    robot = aprmpc.load_robot("so100")
    ref = aprmpc.default_reference(robot)
    plant_cfg = aprmpc.make_scenario("nominal", robot).config

    def run(**qp):
        ctrl = APRMPC(robot, ref, 0.01, qp=QPSettings(**qp))
        return aprmpc.run(ctrl, aprmpc.Plant(robot, plant_cfg), 1.0)

    rec = run(unconstrained_first=False)
    assert int(rec.fallback.sum()) == 0 and rec.qp_iter.max() > 50
    assert int(run(unconstrained_first=False, max_iter=50).fallback.sum()) > 0
    assert int(run().fallback.sum()) == 0


@pytest.mark.slow
def test_the_soft_qp_gets_the_iterations_a_badly_scaled_arm_needs():
    """An elastic SO-100 (its QPs badly scaled: inertias of 1e-5–1e-2 kg·m² against torque
    limits of 35 N·m): once the bias guard has tripped, the hard QPs fail and the soft QPs
    need up to ~500 ProxQP iterations. With the default ``max_iter_soft`` (500) APRMPC
    tracks within 2× of MPC without a bias; at 50 the soft solves fail, the candidate
    fallback rings and the arm is lost."""
    robot = aprmpc.load_robot("so100")
    plain, _ = elastic_tail_rmse(robot, "mpc")
    solved, ctrl = elastic_tail_rmse(robot, "aprmpc")
    assert ctrl.soft_solves > 50
    assert solved <= 2.0 * plain
    capped, _ = elastic_tail_rmse(robot, "aprmpc", qp=QPSettings(max_iter_soft=50))
    assert not capped <= 0.1  # (NaN: lost too)


@pytest.mark.parametrize("field, value", [("max_iter", 0), ("max_iter_after_failure", -1),
                                          ("failure_memory", -1), ("failure_memory", 1.5),
                                          ("max_iter_in", True), ("eps_abs", 0.0),
                                          ("soft_penalty", float("nan"))])
def test_qp_settings_name_a_bad_field(field, value):
    with pytest.raises(ValueError, match=f"QPSettings.{field}"):
        QPSettings(**{field: value})


def test_qp_settings_may_be_given_as_a_table(three_link):
    """``qp={...}`` (a campaign's or a script's plain table) becomes a QPSettings; an
    unknown field or another type is refused naming ``qp``."""
    ref = aprmpc.PaperReference()
    ctrl = APRMPC(three_link, ref, 0.01, qp={"max_iter": 100, "failure_memory": 5})
    assert isinstance(ctrl.cfg.qp, QPSettings) and ctrl.cfg.qp.max_iter == 100
    assert ctrl.qp.settings.failure_memory == 5
    with pytest.raises(ValueError, match=r"qp: unknown QPSettings field.*bogus"):
        APRMPC(three_link, ref, 0.01, qp={"bogus": 1})
    with pytest.raises(ValueError, match=r"QPSettings\.max_iter_soft"):
        APRMPC(three_link, ref, 0.01, qp={"max_iter_soft": 0})
    with pytest.raises(TypeError, match="qp must be a QPSettings"):
        APRMPC(three_link, ref, 0.01, qp=5)
