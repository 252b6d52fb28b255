"""The inertial-parameter and bias estimator: the regression is the arm's dynamics, every
estimate is physical, a payload is identified fast, and adaptation is not inert."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from _factories import TS, closed_loop, elastic_tail_rmse, run_plant
from hypothesis import given, settings
from hypothesis import strategies as st

import aprmpc
from aprmpc.control.inertial_estimator import (
    GUARD_REVERSALS,
    GUARD_SWING,
    BodyBlock,
    InertialEstimator,
    PayloadBlock,
    payload_map,
    ramp_filter_gains,
)
from aprmpc.model.inertial import CholeskyInertia, all_parameters, pseudo_inertia


def test_regressor_times_parameters_is_the_inverse_dynamics(three_link, rng):
    """Y(q, v, a) π equals Pinocchio's RNEA for random states (the linear-in-parameters
    form the estimator relies on)."""
    m = three_link.model
    d = m.createData()
    pi = all_parameters(m)
    for _ in range(5):
        q, v, a = rng.standard_normal((3, 3))
        Y = pin.computeJointTorqueRegressor(m, d, q, v, a)
        np.testing.assert_allclose(Y @ pi, pin.rnea(m, d, q, v, a), atol=1e-10)


def test_payload_map_is_a_point_mass_added_to_the_link(rng):
    """payload_map(X)·(m, m c) is Pinocchio's own transform of a point mass at c in frame
    X, except for the neglected rotational inertia of the mass about the frame's origin,
    R m(|c|²1 − ccᵀ) Rᵀ (second order in the offset), for random frames and offsets."""
    idx = ((0, 0), (0, 1), (1, 1), (0, 2), (1, 2), (2, 2))
    for _ in range(5):
        X = pin.SE3.Random()
        m, c = 1.7, 0.1 * rng.standard_normal(3)
        exact = X.act(pin.Inertia(m, c, np.zeros((3, 3)))).toDynamicParameters()
        approx = payload_map(X) @ np.concatenate([[m], m * c])
        R = X.rotation
        neglected = R @ (m * (c @ c * np.eye(3) - np.outer(c, c))) @ R.T
        np.testing.assert_allclose(approx[:4], exact[:4], atol=1e-12)
        np.testing.assert_allclose(approx[4:] + [neglected[i, j] for i, j in idx], exact[4:],
                                   atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-3, 3), min_size=10, max_size=10))
def test_every_log_cholesky_coordinate_is_a_physical_body(phi):
    """For any coordinates the body has positive mass and a positive-definite pseudo-
    inertia (positive-definite inertia satisfying the triangle inequalities)."""
    body = CholeskyInertia(2.0, 0.5)
    pi, _ = body.parameters(np.array(phi))
    assert pi[0] > 0
    assert np.linalg.eigvalsh(pseudo_inertia(pi))[0] > 0
    inertia = pin.Inertia.FromDynamicParameters(pi)
    ev = np.linalg.eigvalsh(inertia.inertia)
    assert ev[0] > -1e-9 * ev[-1] and ev[2] <= ev[0] + ev[1] + 1e-9 * ev[-1]


def test_log_cholesky_round_trip_and_jacobian(three_link):
    """Coordinates of a body give its parameters back (to the regularisation of a thin rod's
    zero axial inertia, eps·m_ref·ℓ²), and ∂π/∂φ matches central finite differences."""
    pi0 = three_link.model.inertias[2].toDynamicParameters()
    body = CholeskyInertia(8.0, 1.75)
    phi = body.to_coordinates(pi0)
    pi, J = body.parameters(phi)
    np.testing.assert_allclose(pi, pi0, atol=3 * body.eps * 8.0 * 1.75**2)
    h = 1e-6
    fd = np.array([(body.parameters(phi + h * e)[0] - body.parameters(phi - h * e)[0]) / (2 * h)
                   for e in np.eye(10)]).T
    np.testing.assert_allclose(J, fd, atol=1e-6 * np.abs(J).max())


def test_ramp_filter_gains_are_the_steady_state_kalman_gains():
    """ramp_filter_gains equals the gain of a Kalman filter iterated to convergence on the
    ramp model with the same noises."""
    Ts, w = 0.01, 20.0
    alpha, beta = ramp_filter_gains(Ts, w)
    F = np.array([[1.0, Ts], [0.0, 1.0]])
    q = Ts * w**4
    Q = q * np.array([[Ts**3 / 3, Ts**2 / 2], [Ts**2 / 2, Ts]])
    P = np.eye(2)
    for _ in range(5000):
        P = F @ P @ F.T + Q
        K = P[:, 0] / (P[0, 0] + 1.0)
        P = P - np.outer(K, P[0])
    np.testing.assert_allclose([alpha, beta], [K[0], K[1] * Ts], rtol=1e-6)


def _estimator(robot, block, **kw):
    Mii = np.diag(robot.mass_matrix(robot.q_home))
    return InertialEstimator(robot.model, block, TS, bias_bound=0.2 * robot.tau_max,
                             noise=Mii, **kw)


def test_payload_estimate_recovers_a_payload_from_the_plant(three_link):
    """Regressing a 3 kg payload's plant (open-loop data from computed torque) the payload
    estimate reaches 3 kg within 2 %, with the bias off."""
    ref = aprmpc.default_reference(three_link)
    cfg = aprmpc.PlantConfig(payload_mass=3.0)
    rec = run_plant(aprmpc.ComputedTorque(three_link, ref), cfg, duration=3.0)
    est = _estimator(three_link, PayloadBlock(three_link.model, three_link.ee_frame, 10.0),
                     bias=False)
    for k in range(len(rec) - 1):
        est.update(rec.x_true[k], rec.x_true[k + 1], rec.u_applied[k])
    assert est.masses()[0] == pytest.approx(3.0, rel=0.02)


def test_no_excitation_no_drift_and_bounded_covariance(three_link):
    """Holding still (no excitation, exact data) the estimate does not move and the
    covariance stays at most its prior (no wind-up)."""
    est = _estimator(three_link, BodyBlock(three_link.model, [3], [20.0], [1.0]), bias=False)
    q = np.array([0.2, -0.3, 0.1])
    x = np.concatenate([q, np.zeros(3)])
    tau = three_link.gravity(q)
    theta0 = est.theta.copy()
    for _ in range(500):
        est.update(x, x, tau)
    np.testing.assert_allclose(est.theta, theta0, atol=1e-5)  # rod regularisation
    assert np.all(np.diag(est.P) <= np.diag(est.P0) * (1 + 1e-12))


def test_link_estimates_stay_physical_along_a_run(three_link):
    """With every link adapting (log-Cholesky) on the disturbed task each estimate of the
    run has positive mass and a positive-definite pseudo-inertia."""
    ref = aprmpc.default_reference(three_link)
    ctrl = aprmpc.APRMPC(three_link, ref, adapt="all")
    plant = aprmpc.Plant(three_link, aprmpc.make_scenario("disturbed", three_link).config)
    x = plant.reset(np.concatenate([ref(0.0)[0], np.zeros(3)]))
    worst = np.inf
    for k in range(300):
        x = plant.step(ctrl.step(k * TS, x), TS)
        pi = ctrl.inertial.pi
        for b in range(3):
            worst = min(worst, np.linalg.eigvalsh(pseudo_inertia(pi[10 * b : 10 * b + 10]))[0])
    assert worst > 0


@pytest.mark.parametrize("scale", [1.5, 0.7])
def test_link_mass_identified_in_closed_loop(three_link, scale):
    """Adapting the last link (log-Cholesky, extended RLS) on a plant whose link 3 is
    ``scale`` × heavier, APRMPC's estimate of that link's mass ends within 5 % of the
    truth (10 kg nominal) and the run completes."""
    ref = aprmpc.default_reference(three_link)
    ctrl = aprmpc.APRMPC(three_link, ref, adapt="last")
    rec = aprmpc.run(ctrl, aprmpc.Plant(three_link, aprmpc.PlantConfig(mass_scale={3: scale})),
                     6.0)
    assert rec.meta["status"] == "complete"
    assert rec.extras["mass_estimate"][-1, 0] == pytest.approx(10.0 * scale, rel=0.05)


def test_link_estimate_does_not_run_off_at_low_bandwidth(three_link):
    """A slow controller (ω = 3 rad/s) on the disturbed task with the last link adapting:
    the extended RLS is kept to its trust region and box, so the link stays within a few
    times its nominal mass and the loop does not fail (it once reached 700 kg in 0.1 s and
    a singular mass matrix)."""
    ref = aprmpc.default_reference(three_link)
    ctrl = aprmpc.APRMPC(three_link, ref, adapt="last", r_weight=1e4 / 3.0**4,
                         bias_bandwidth=3.0)
    plant = aprmpc.Plant(three_link, aprmpc.make_scenario("disturbed", three_link).config)
    rec = aprmpc.run(ctrl, plant, 2.0)
    assert rec.meta["status"] == "complete"
    m = rec.extras["mass_estimate"][:, 0]
    assert np.all(np.isfinite(m)) and m.max() < 30.0 and m.min() > 2.0


# ---------------------------------------------------------------- in closed loop
def _mass_track(ctrl, config: aprmpc.PlantConfig, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """``ctrl`` in closed loop on a plant of ``config`` from its reference's start, at rest:
    the times [s] after each step and the payload mass estimate [kg] there."""
    ref, robot = ctrl.reference, ctrl.robot
    plant = aprmpc.Plant(robot, config)
    x = plant.reset(np.concatenate([ref(0.0)[0], np.zeros(robot.nv)]))
    mass = []
    for k in range(steps):
        x = plant.step(ctrl.step(k * TS, x), TS)
        mass.append(ctrl.inertial.masses()[0])
    return TS * np.arange(1, steps + 1), np.array(mass)


@pytest.fixture(scope="module")
def pickup(three_link):
    """APRMPC on the payload pick-up scenario (3 kg at t = 3 s), with its mass estimate."""
    ctrl = aprmpc.APRMPC(three_link, aprmpc.default_reference(three_link))
    return _mass_track(ctrl, aprmpc.make_scenario("payload_pickup", three_link).config, 800)[1]


def test_payload_mass_converges_within_two_seconds_of_the_pickup(pickup):
    """The payload mass estimate is within 10 % of the 3 kg truth from 2 s after the pick-up
    on (the reference's own motion is the excitation), and near 0 before it."""
    t = TS * np.arange(1, len(pickup) + 1)
    assert np.all(np.abs(pickup[t >= 5.0] - 3.0) <= 0.3)
    assert np.all(np.abs(pickup[(t > 0.5) & (t < 3.0)]) <= 0.1)


@pytest.mark.parametrize("arm", ["three_link", "ur5", "panda"])
def test_a_released_payload_is_seen_as_a_change_and_forgotten(robots, arm):
    """A payload held from t = 0 and released at 5 s: the release is detected (the start-up,
    when the estimate is still at its prior, must not inflate the detector's baseline for
    seconds: it once did, and the estimate then decayed with the 3 s memory, 0.44 kg of 3 kg
    left at 10 s) and the estimate is below 10 % of the payload 2 s after the release."""
    robot = robots[arm]
    cfg = aprmpc.make_scenario("payload_release", robot).config
    ctrl = aprmpc.APRMPC(robot, aprmpc.default_reference(robot))
    t, mass = _mass_track(ctrl, cfg, 700)
    assert ctrl.inertial.changes >= 1
    assert np.all(np.abs(mass[(t > 3.0) & (t < 5.0)] - cfg.payload_mass)
                  <= 0.1 * cfg.payload_mass)
    assert np.all(mass[t >= 7.0] <= 0.1 * cfg.payload_mass)


@pytest.mark.slow
def test_parameters_cut_the_prediction_error_with_the_bias_off(three_link):
    """With the bias off, on the payload run the adapted model's one-step prediction error
    after convergence (5-8 s) is at least 10 times below the nominal model's: the
    parameter estimate is not inert."""
    ref = aprmpc.default_reference(three_link)
    ctrl = aprmpc.APRMPC(three_link, ref, bias=False)
    rec = run_plant(ctrl, aprmpc.make_scenario("payload_pickup", three_link).config,
                    duration=8.0)
    m = rec.t >= 5.0
    assert np.median(rec.pred_error[m]) * 10 < np.median(rec.pred_error_nominal[m])


@pytest.mark.slow
def test_adaptation_beats_the_bias_alone_on_a_payload(three_link):
    """After a payload pick-up APRMPC's tail RMSE is below the offset-free MPC's (the same
    bias filter, no parameters) by more than a factor 2, and no worse in the two seconds
    after the pick-up: the parameters predict over the horizon what a bias only follows."""
    cfg = aprmpc.make_scenario("payload_pickup", three_link).config
    ref = aprmpc.default_reference(three_link)
    apr = run_plant(aprmpc.APRMPC(three_link, ref), cfg, duration=8.0)
    ofm = run_plant(aprmpc.OffsetFreeMPC(three_link, ref), cfg, duration=8.0)
    assert apr.meta["metrics"]["rmse_tail"] * 2 < ofm.meta["metrics"]["rmse_tail"]
    w = (apr.t >= 3.0) & (apr.t < 5.0)
    after = [aprmpc.rmse(r.q_true[w], r.q_ref[w]) for r in (apr, ofm)]
    assert after[0] <= after[1]


@pytest.mark.parametrize("arm", ["three_link", "ur5", "panda"])
def test_covariance_resetting_identifies_a_payload_in_a_tenth_of_a_second(robots, arm):
    """With ``change_reset`` the payload's mass is within 10 % of the truth 0.1 s after the
    pick-up (measured: within 0.2 % after 0.05 s) and stays there; without it the
    covariance regrows by forgetting only, and 0.1 s after the pick-up the estimate is
    still below half the truth (measured: 3 %, a second to converge)."""
    robot = robots[arm]
    cfg = aprmpc.make_scenario("payload_pickup", robot).config
    for reset in (True, False):
        ctrl = aprmpc.APRMPC(robot, aprmpc.default_reference(robot), change_reset=reset)
        t, mass = _mass_track(ctrl, cfg, 500)
        late = mass[t >= 3.1]
        assert ctrl.inertial.changes >= 1
        if reset:
            assert np.all(np.abs(late - cfg.payload_mass) <= 0.1 * cfg.payload_mass)
        else:
            assert late[0] < 0.5 * cfg.payload_mass


@pytest.mark.slow
@pytest.mark.parametrize("arm", ["three_link", "ur5", "panda"])
def test_without_the_bias_a_payload_is_tracked_by_the_parameters_alone(robots, arm):
    """On the payload pick-up (the payload the arm's only unknown, sensor noise) APRMPC
    with ``bias=False`` still tracks to 1e-4 rad over the tail, with its whole-run IAFV at
    least 5 % below the default's (measured: 8-15 %, docs/ADAPTATION.md) and below the
    offset-free MPC's: the parameters carry the payload over the horizon, and the bias,
    with nothing left to estimate, only passes the noise of the measured acceleration
    into the torque."""
    robot = robots[arm]
    cfg = aprmpc.make_scenario("payload_pickup", robot).config
    ref = aprmpc.default_reference(robot)
    off = run_plant(aprmpc.APRMPC(robot, ref, bias=False), cfg, duration=10.0).meta["metrics"]
    on = run_plant(aprmpc.APRMPC(robot, ref), cfg, duration=10.0).meta["metrics"]
    ofm = run_plant(aprmpc.OffsetFreeMPC(robot, ref), cfg, duration=10.0).meta["metrics"]
    assert off["rmse_tail"] <= 1e-4
    assert off["iafv"] <= 0.95 * on["iafv"]
    assert off["iafv"] < ofm["iafv"]


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["mass_error", "peer_task"])
def test_the_bias_carries_what_no_parameter_explains(three_link, scenario):
    """Where the plant differs from the model beyond the payload block (a middle link's mass
    x1.5; a sinusoidal torque), APRMPC without its bias leaves at least 10 times the tail
    error of the default (measured: 2600x and 20x): the bias is not decoration."""
    cfg = aprmpc.make_scenario(scenario, three_link).config
    ref = aprmpc.default_reference(three_link)
    off = run_plant(aprmpc.APRMPC(three_link, ref, bias=False), cfg, duration=10.0).meta["metrics"]
    on = run_plant(aprmpc.APRMPC(three_link, ref), cfg, duration=10.0).meta["metrics"]
    assert off["rmse_tail"] >= 10 * on["rmse_tail"]


# ---------------------------------------------------------------- the bias guard
def _drive(est, robot, disturbance, duration):
    """Feed the estimator ``duration`` s of a held arm whose torque carries
    ``disturbance(t)`` [N·m] beyond gravity (so the regression's residual is that
    disturbance); the bias after every update, shape (K, nv)."""
    q = robot.q_home
    x = np.concatenate([q, np.zeros(robot.nv)])
    g = robot.gravity(q)
    out = []
    for k in range(round(duration / TS)):
        est.update(x, x, g + disturbance(k * TS))
        out.append(est.bias.copy())
    return np.array(out)


def _square(robot, f, amp, t_end=np.inf):
    bound = 0.2 * robot.tau_max
    return lambda t: (amp * bound * np.sign(np.sin(2 * np.pi * f * t + 0.1))
                      if t < t_end else np.zeros(robot.nv))


def _swing(b, bound):
    """rms change of the bias per sample over a run's last 3 s, / its bound, per joint."""
    return np.sqrt(np.mean(np.diff(b[-300:], axis=0) ** 2, axis=0)) / bound


@pytest.mark.parametrize(("f", "rule", "by"), [(10.0, "reversals", 0.3), (25.0, "swing", None)])
def test_the_guard_trips_on_a_ringing_bias_and_switches_it_off(three_link, f, rule, by):
    """A residual reversing at 10 Hz (a resonance, far above the filter's 20 rad/s) across
    twice the bound swings the bias from one bound to the other every 5 samples: the
    reversal rule trips after three of them (0.19 s). At 25 Hz the bias swings through
    0.9 of its range without reaching the bounds: the swing's accumulated excess trips the
    guard once it reaches ``guard_hold`` (0.75 s; 0.66 s after the start here, with the
    0.25-s average's rise). Either way the bias is zero from then on whatever comes;
    without the guard it keeps swinging."""
    ring = _square(three_link, f, 2.0)
    est = _estimator(three_link, None)
    b = _drive(est, three_link, ring, 3.0)
    if rule == "reversals":
        assert 0 < est.guard_tripped_at <= by / TS
        assert est._guard[5].max() >= GUARD_REVERSALS
    else:
        assert 0.5 * est.guard_hold / TS <= est.guard_tripped_at <= (est.guard_hold + 0.5) / TS
        assert est._guard[5].max() == 0  # not the reversals: the bias never reached a bound
    assert np.all(b[est.guard_tripped_at:] == 0.0)
    off = _estimator(three_link, None, bias_guard=False)
    b_off = _drive(off, three_link, ring, 4.0)
    assert off.guard_tripped_at == -1
    assert _swing(b_off, 0.2 * three_link.tau_max).max() > GUARD_SWING  # the premise


@pytest.mark.parametrize("case", ["step", "sine", "square", "short burst", "noise"])
def test_the_guard_leaves_a_bias_that_is_an_estimate(three_link, case):
    """What a bias is for does not trip the guard: a constant torque from 0.5 s (a payload,
    a torque loss); a 2.5-Hz sinusoid across the bound; a 2.5-Hz square wave across twice
    the bound (the bias crosses from bound to bound in 0.06 s, but stays at each for a
    half-period of 0.2 s > 2/ω_b: a rule timing the crossings, not the arrivals, trips
    here); the 25-Hz ringing of the previous test for 0.5 s only (a fault's transient: the
    0.25-s average rises slowly, and the excess accumulates to a fraction of
    ``guard_hold``'s 0.75 s); measurement noise as the
    finite-difference acceleration makes it (differenced white noise) that swings the bias
    by 0.1–0.3 of its bound per sample, as the noisy campaign runs did on which a 10 %
    threshold tripped (its spells above 30 % last up to 0.8 s: a rule that trips on 0.5 s
    above it trips here)."""
    bound = 0.2 * three_link.tau_max
    rng = np.random.default_rng(0)
    w = rng.standard_normal((1000, three_link.nv))
    dist = {
        "step": lambda t: 0.8 * bound * (t >= 0.5),
        "sine": lambda t: bound * np.sin(2 * np.pi * 2.5 * t),
        "square": _square(three_link, 2.5, 2.0),
        "short burst": _square(three_link, 25.0, 2.0, t_end=0.5),
        "noise": lambda t: 0.8 * bound * (w[round(t / TS) + 1] - w[round(t / TS)]),
    }[case]
    est = _estimator(three_link, None)
    b = _drive(est, three_link, dist, 4.0)
    assert est.guard_tripped_at == -1
    if case == "noise":  # the premise: swings above the first version's threshold
        assert np.all((_swing(b, bound) > 0.1) & (_swing(b, bound) < GUARD_SWING))
    else:
        assert case == "short burst" or np.any(est.bias != 0.0)


@pytest.mark.slow
@pytest.mark.parametrize(("arm", "elastic"), [("ur5", (30.5, 0.4, 0.72)),
                                              ("panda", (48.0, 0.31, 0.72)),
                                              ("three_link", (35.8, 0.17, 0.38))])
def test_the_guard_stops_the_bias_ringing_with_an_elastic_joint(robots, arm, elastic):
    """Elastic joints the model lacks (the campaign's elastic runs: UR5 148, Panda 120,
    three-link 10): without the guard the bias loop rings and APRMPC's tail error is ≥ 3×
    (UR5: ~100×) that of the MPC without a bias; with it the guard trips and APRMPC is
    within 2× of that MPC. On the same arm without the spring (``disturbed``) the guard
    does not trip."""
    robot = robots[arm]
    guarded, ctrl = elastic_tail_rmse(robot, "aprmpc", elastic)
    unguarded, _ = elastic_tail_rmse(robot, "aprmpc", elastic, bias_guard=False)
    plain, _ = elastic_tail_rmse(robot, "mpc", elastic)
    assert ctrl.inertial.guard_tripped_at > 0
    assert unguarded >= 3.0 * plain
    assert guarded <= 2.0 * plain
    _, rec = closed_loop(robot, "aprmpc", "disturbed")
    assert rec.extras["bias_on"].all()


@pytest.mark.slow
@pytest.mark.parametrize(("arm", "elastic"), [("ur5", (77.0, 0.12, 0.70)),
                                              ("ur5", (40.0, 0.30, 0.97)),
                                              ("three_link", (35.8, 0.17, 0.38))])
@pytest.mark.parametrize("backend", ["python", "cpp"])
def test_a_tripped_guard_slows_the_mpc_down(robots, arm, elastic, backend):
    """Elastic joints whose resonance the MPC's own loop rings at (the campaign's UR5 22
    and 72, three-link 10): once the guard trips, the MPC runs with ``guard_detune`` × R
    and the terminal weight for it (its position bandwidth ~0.7–0.8×: test_terminal.py).
    Its tail error is then a third
    or less of the same controller's with the bias off alone (``guard_detune=1``), which is
    about MPC's. UR5: 1.0e-3 and 1.4e-3 against 2.6e-2 and 1.4e-2 (measured); the
    paper's arm: 4.3e-2 against 7.0e-2, so its bound is 0.7×."""
    robot = robots[arm]
    detuned, ctrl = elastic_tail_rmse(robot, "aprmpc", elastic, backend=backend)
    kept, ctrl_kept = elastic_tail_rmse(robot, "aprmpc", elastic, backend=backend,
                                        guard_detune=1.0)
    assert 0 < ctrl.inertial.guard_tripped_at < 1.0 / TS
    assert ctrl.detuned and not ctrl_kept.detuned
    if backend == "python":
        R = ctrl.qp.Rbar[: robot.nv, : robot.nv] / ctrl.qp._scale
        assert np.allclose(R, ctrl.cfg.guard_detune * ctrl.R, rtol=1e-12, atol=0)
    assert detuned <= (0.7 if arm == "three_link" else 1 / 3) * kept


@pytest.mark.slow
@pytest.mark.parametrize(("arm", "controller"), [("ur3", "aprmpc"), ("xarm7", "aprmpc"),
                                                 ("z1", "ofmpc"), ("so100", "ofmpc")])
def test_the_reversal_rule_catches_a_bias_loop_that_diverges_in_a_few_periods(
        arm, controller, monkeypatch):
    """Light arms with an elastic joint (30.5 rad/s, ζ 0.4, motor inertia 0.72 J): the bias
    loop rings at the free resonance (~47 rad/s) and loses the arm within 0.3 s, before the
    swing rule's 0.25-s average has risen. The reversal rule, counting the bias's swings
    between ``±u`` with ``u = min(b̄, M_ii · GUARD_ACCEL)``, trips within 0.4 s and the
    controller then tracks within 2× of MPC without a bias. Without the rule the run is
    lost (tail error > 0.1 rad); with the rule but ``u = b̄`` (the bound is 10–3000× the
    wrists' ``M_ii · 100 rad/s²`` there) it is lost too, except on the xArm7."""
    import aprmpc.control.inertial_estimator as ie
    import aprmpc.control.mpc as mpc_module

    robot = aprmpc.load_robot(arm)
    plain, _ = elastic_tail_rmse(robot, "mpc")
    guarded, ctrl = elastic_tail_rmse(robot, controller)
    est = ctrl.inertial
    Mii = np.diag(robot.mass_matrix(robot.q_home))
    np.testing.assert_allclose(est.guard_unit, np.minimum(est.bias_bound, 100.0 * Mii))
    assert np.any(est.guard_unit < 0.1 * est.bias_bound)  # the premise: a light arm
    assert 0 < est.guard_tripped_at <= 0.4 / TS
    assert est._guard[5].max() >= GUARD_REVERSALS  # tripped by the reversals
    assert guarded <= 2.0 * plain
    with monkeypatch.context() as m:
        m.setattr(ie, "GUARD_REVERSALS", 10**9)
        without, _ = elastic_tail_rmse(robot, controller)
    assert not without <= 0.1  # (NaN: lost too)
    if arm != "xarm7":
        monkeypatch.setattr(mpc_module, "GUARD_ACCEL", np.inf)
        in_bound, ctrl = elastic_tail_rmse(robot, controller)
        assert np.array_equal(ctrl.inertial.guard_unit, ctrl.inertial.bias_bound)
        assert not in_bound <= 0.1


@pytest.mark.parametrize("arm", list(aprmpc.KNOWN_ROBOTS))
def test_the_guard_does_not_trip_on_a_disturbed_rigid_arm(arm):
    """On every named arm's ``disturbed`` plant (rigid joints, payload, friction,
    multi-sine disturbance) the bias is an estimate: the guard never trips in 3 s."""
    robot = aprmpc.load_robot(arm)
    ref = aprmpc.default_reference(robot)
    ctrl = aprmpc.APRMPC(robot, ref, TS)
    rec = run_plant(ctrl, aprmpc.make_scenario("disturbed", robot, seed=0).config, duration=3.0)
    assert rec.extras["bias_on"].all()
    assert not ctrl.detuned
