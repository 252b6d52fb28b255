"""The tube: bounded in the horizon, an exact hull of the ideal error reachable sets, and
containing the real arm's deviation from a plan whenever the disturbance is inside W."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from _factories import TS, AccelerationDisturbance

import aprmpc
from aprmpc.control.ancillary import InertiaShapedGain
from aprmpc.control.tube import (
    TubeTerms,
    default_w_bound,
    ltv_inflation,
    torque_to_acceleration_bound,
)


@pytest.fixture(scope="module")
def gain():
    return InertiaShapedGain(2, TS, 20.0, 2.0)


def test_state_tightening_is_the_exact_hull_of_the_reachable_set(gain):
    """For j = 4 the tightening equals the largest |e| over every vertex sequence of W
    (brute force over the 4^4 sign sequences of a 2-joint box), component by component."""
    a_bar = np.array([1.5, 0.5])
    tube = TubeTerms(gain, a_bar)
    j = 4
    T = [np.linalg.matrix_power(gain.A_bar, i) @ gain.B_tilde for i in range(j)]
    worst = np.zeros(4)
    vertices = [np.array(s) * a_bar for s in itertools.product((-1, 1), repeat=2)]
    for seq in itertools.product(vertices, repeat=j):
        e = sum(T[j - 1 - i] @ seq[i] for i in range(j))
        worst = np.maximum(worst, np.abs(e))
    np.testing.assert_allclose(tube.hx[j], worst, rtol=1e-12)


def test_tightening_is_nested_and_bounded_in_the_horizon(gain):
    """h_{j+1} = h_j + |Ā^j B̃| ā ≥ h_j, and the infinite-horizon box bounds every stage:
    stage 400 is within 1e-9 of it and stage 40 within 0.1 % of stage 400."""
    tube = TubeTerms(gain, np.array([2.0, 0.3]))
    h = tube.stage_x(400)
    assert np.all(np.diff(h, axis=0) >= 0)
    np.testing.assert_allclose(np.diff(h[:6], axis=0),
                               [np.abs(t) @ tube.a_bar for t in tube.T[:5]], rtol=1e-12)
    assert np.all(h <= tube.hx_inf + 1e-15)
    np.testing.assert_allclose(h[400], tube.hx_inf, rtol=1e-9)
    np.testing.assert_allclose(h[40], h[400], rtol=1e-3)


def test_input_tightening_is_the_hull_of_the_ancillary_torques(gain):
    """input_terms(K)[j] = Σ_{i<j} |K Ā^i B̃| ā: the largest |K e| over the vertex
    sequences (brute force, j = 3)."""
    K = np.array([[-30.0, 2.0, -4.0, 0.5], [1.0, -50.0, 0.3, -6.0]])
    a_bar = np.array([1.0, 2.0])
    tube = TubeTerms(gain, a_bar)
    terms = tube.input_terms(K, 10)
    j = 3
    T = [np.linalg.matrix_power(gain.A_bar, i) @ gain.B_tilde for i in range(j)]
    worst = np.zeros(2)
    vertices = [np.array(s) * a_bar for s in itertools.product((-1, 1), repeat=2)]
    for seq in itertools.product(vertices, repeat=j):
        worst = np.maximum(worst, np.abs(K @ sum(T[j - 1 - i] @ seq[i] for i in range(j))))
    np.testing.assert_allclose(terms[j], worst, rtol=1e-12)
    assert np.all(terms[-1] >= terms[10])


def test_inflation_is_zero_without_perturbation_and_refuses_a_non_contracting_loop(gain):
    """ε = 0 for an exact ideal loop; ε grows with the deviation; a deviation that makes
    |Λ| + Δ non-contracting is refused naming kf_bandwidth."""
    lam = np.abs(gain.poles)
    z = np.full(4, 1e-3)
    np.testing.assert_array_equal(ltv_inflation(z, lam, np.zeros((4, 4)), np.zeros(4)), 0.0)
    small = ltv_inflation(z, lam, np.full((4, 4), 1e-4), np.zeros(4))
    large = ltv_inflation(z, lam, np.full((4, 4), 1e-3), np.zeros(4))
    assert np.all(large > small) and np.all(small > 0)
    with pytest.raises(ValueError, match="kf_bandwidth"):
        ltv_inflation(z, lam, np.full((4, 4), 0.1), np.zeros(4))


def test_default_w_is_torque_share_over_inertia_capped():
    """Default ā: 2 % of the torque limit over M_ii, capped at 2 rad/s²."""
    a = default_w_bound(np.array([500.0, 500.0, 20.0]), np.diag([60.0, 3.0, 0.001]))
    np.testing.assert_allclose(a, [10 / 60, 2.0, 2.0])


def test_torque_box_maps_to_the_accelerations_it_can_cause():
    """ā = max_k |M_k⁻¹| w̄ covers M_k⁻¹ w for every w in the box at every sample."""
    rng = np.random.default_rng(3)
    Minv = np.array([np.linalg.inv(np.eye(2) + 0.3 * rng.standard_normal((2, 2)) @
                                   rng.standard_normal((2, 2)).T) for _ in range(5)])
    Minv = 0.5 * (Minv + Minv.transpose(0, 2, 1))
    w = np.array([2.0, 0.5])
    a = torque_to_acceleration_bound(w, Minv)
    for Mi in Minv:
        for s in itertools.product((-1, 1), repeat=2):
            assert np.all(np.abs(Mi @ (np.array(s) * w)) <= a + 1e-12)


# --------------------------------------------------------------------------- closed loop
def _frozen_plan_deviation(ctrl, robot, x0, k0, a_seq):
    """Apply the plan solved at step k0 with the ancillary law on the deviation (Theorem
    2's candidate) to the real nonlinear arm, with accelerations ``a_seq`` added; return
    the deviations e(k0+j) − ē(k0+j|k0), j = 1..Np, and the applied torques."""
    n, Np = robot.nv, ctrl.Np
    tab = ctrl.table
    rows = tab.rows(k0, Np)
    Xr = tab.xr[rows.start : rows.start + Np + 1]
    Uff = ctrl._feedforward(rows)
    K = tab.K[rows]
    dU = ctrl.last_dU.reshape(Np, n)
    E = ctrl.plan_errors()
    plant = aprmpc.Plant(robot, aprmpc.PlantConfig(
        disturbance=AccelerationDisturbance(robot, a_seq, TS, k0 * TS)))
    x = plant.reset(x0, k0 * TS)
    e_bar = x - Xr[0]
    dev, taus = [], []
    for j in range(Np):
        e = x - Xr[j]
        tau = Uff[j] + dU[j] + K[j] @ (e - e_bar)
        taus.append(tau)
        x = plant.step(tau, TS)
        e_bar = E[j]
        dev.append(x - Xr[j + 1] - E[j])
    return np.array(dev), np.array(taus)


def _controller_at(robot, k0, **opts):
    """APRMPC run on the nominal plant up to step k0 (past the start-up transient), its
    plan solved at k0, and the true state there."""
    ref = aprmpc.default_reference(robot)
    ctrl = aprmpc.APRMPC(robot, ref, TS, **opts)
    plant = aprmpc.Plant(robot)
    x = plant.reset(np.concatenate([ref(0.0)[0], np.zeros(robot.nv)]))
    for k in range(k0):
        x = plant.step(ctrl.step(k * TS, x), TS)
    ctrl.step(k0 * TS, x)
    assert ctrl.info.qp_status == 0 and ctrl.info.terminal
    return ctrl, x


def _sequences(ctrl, rng, count, scale=1.0):
    """Disturbance sequences inside ``scale``·W: uniform, random vertices, constant
    vertices, and for every state component the sequence that drives it furthest at the
    last stage (its sign pattern through Ā^i B̃)."""
    n, Np, a = ctrl.nv, ctrl.Np, scale * ctrl.a_bar
    out = []
    for _ in range(count):
        out.append(rng.uniform(-a, a, (Np, n)))
        out.append(a * rng.choice([-1.0, 1.0], (Np, n)))
        out.append(np.tile(a * rng.choice([-1.0, 1.0], n), (Np, 1)))
    g = ctrl.gain
    T = [np.linalg.matrix_power(g.A_bar, i) @ g.B_tilde for i in range(Np)]
    for c in range(2 * n):
        out.append(np.array([a * np.sign(T[Np - 1 - i][c]) for i in range(Np)]))
    return out


@pytest.mark.slow
@pytest.mark.parametrize(("name", "k0s", "count"), [("three_link", (100, 170, 240, 310), 15),
                                                    ("panda", (150,), 15)])
def test_deviation_stays_in_the_tube_for_disturbances_inside_w(robots, name, k0s, count):
    """≥ 200 runs on the paper's arm (and 59 on the Panda): with the plan of step k0 applied
    to the real nonlinear arm under the ancillary law and any acceleration disturbance
    inside W (uniform, vertices, constant, the worst sequence of each component), every
    deviation from the prediction lies in the tube's box at every stage, and the torques
    stay within the limits. The sign-aligned sequences bring the deviation to more than
    half the box somewhere (the tube is not a vacuous bound)."""
    robot = robots[name]
    rng = np.random.default_rng(7)
    runs, worst_ratio = 0, 0.0
    for k0 in k0s:
        ctrl, x0 = _controller_at(robot, k0)
        hx = ctrl.hx
        for a_seq in _sequences(ctrl, rng, count):
            dev, taus = _frozen_plan_deviation(ctrl, robot, x0, k0, a_seq)
            runs += 1
            assert np.all(np.abs(dev) <= hx[1:] + 1e-12), "deviation left the tube"
            assert np.all(np.abs(taus) <= robot.tau_max)
            worst_ratio = max(worst_ratio, float(np.max(np.abs(dev) / hx[1:])))
    assert runs >= (200 if name == "three_link" else 50)
    assert worst_ratio > 0.5


@pytest.mark.slow
def test_disturbances_beyond_w_leave_the_tube(robots):
    """Control for the test above: with the worst sequences at 1.6 × W the deviation leaves
    the box, so the containment above is a property of W, not a loose bound."""
    robot = robots["three_link"]
    ctrl, x0 = _controller_at(robot, 150)
    rng = np.random.default_rng(1)
    exits = 0
    for a_seq in _sequences(ctrl, rng, 0, scale=1.6):
        dev, _ = _frozen_plan_deviation(ctrl, robot, x0, 150, a_seq)
        exits += int(np.any(np.abs(dev) > ctrl.hx[1:]))
    assert exits > 0


@pytest.mark.parametrize("name", ["three_link", "ur10", "panda"])
def test_tightening_at_np_40_is_within_a_small_factor_of_np_10(robots, name):
    """The state and torque tightenings of the last stage grow by at most 50 % from Np = 10
    to Np = 40 and never exceed the infinite-horizon box (a bounded tube: stage 10 already
    holds about 3/4 of it; the first version's grew geometrically with Np)."""
    robot = robots[name] if name in robots else aprmpc.load_robot(name)
    ref = aprmpc.default_reference(robot)
    c10 = aprmpc.APRMPC(robot, ref, TS, Np=10)
    c40 = aprmpc.APRMPC(robot, ref, TS, Np=40)
    assert np.all(c40.hx[40] <= 1.5 * c10.hx[10] + 1e-15)
    infl = np.abs(c40.gain.V) @ c40.eps
    assert np.all(c40.hx <= c40.tube.hx_inf + infl + 1e-15)
    c10.table.ensure(0)
    c40.table.ensure(0)
    u10 = c10.table.u_tight[c10.table.rows(0, 1).start]
    u40 = c40.table.u_tight[c40.table.rows(0, 1).start]
    assert np.all(u40[40] <= 1.5 * u10[10] + 1e-12)


def test_identified_w_covers_another_run_of_the_same_plant():
    """W identified from a calibration run (1.25 × its largest one-step residual) holds on
    a run of the same disturbed plant with another noise seed: no residual leaves it after
    the start-up, where the default W is left."""
    robot = aprmpc.load_robot("ur5")
    ref = aprmpc.default_reference(robot)

    def late_exits(ctrl, seed):
        cfg = aprmpc.make_scenario("disturbed", robot, seed=seed).config
        rec = aprmpc.run(ctrl, aprmpc.Plant(robot, cfg), 4.0)
        assert rec.meta["status"] == "complete"
        return rec, int(rec.extras["w_exit"][rec.t >= 0.5].sum())

    calib, exits_default = late_exits(aprmpc.APRMPC(robot, ref, TS), 0)
    a_bar = aprmpc.identify_w_bound(calib.extras["accel_residual"], calib.t)
    assert exits_default > 0
    rec, exits = late_exits(aprmpc.APRMPC(robot, ref, TS, w_bound=a_bar), 1)
    assert exits == 0
    assert rec.meta["metrics"]["rmse_tail"] < 1e-3


def test_identify_w_bound_checks_its_input():
    with pytest.raises(ValueError, match="accel_residual"):
        aprmpc.identify_w_bound(np.zeros(3))
    with pytest.raises(ValueError, match="margin"):
        aprmpc.identify_w_bound(np.ones((4, 2)), margin=0.5)
    with pytest.raises(ValueError, match="no finite sample"):
        aprmpc.identify_w_bound(np.ones((4, 2)), np.arange(4) * 0.01, skip=1.0)
    np.testing.assert_allclose(
        aprmpc.identify_w_bound(np.array([[1.0, -2.0], [-3.0, 0.0]]), margin=1.0), [3.0, 2.0])
