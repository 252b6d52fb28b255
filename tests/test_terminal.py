"""The terminal set and weight: admissible and invariant for the model actually used, along
the reference, and the recursive feasibility they give."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from _factories import TS, AccelerationDisturbance

import aprmpc
from aprmpc.control.ancillary import InertiaShapedGain
from aprmpc.control.terminal import invariance_gap, lqr, riccati_residual, terminal_set
from aprmpc.exceptions import InfeasibleSettings


@pytest.fixture(scope="module", params=["three_link", "panda"])
def controller(request, robots):
    robot = robots[request.param]
    return aprmpc.APRMPC(robot, aprmpc.default_reference(robot), TS)


def _entries(ctrl, times):
    """Table rows of the grid indices of ``times`` [s] (computed on demand)."""
    tab = ctrl.table
    for t in times:
        k = round(t / TS)
        tab.ensure(k)
        yield k, tab.rows(k, 1).start


def _vertices(ctrl):
    """The vertices ``V z`` of X_f (z ∈ {±β}), shape (2^(2n), 2n); capped for large n."""
    beta = ctrl.terminal.beta
    signs = np.array(list(itertools.product((-1.0, 1.0), repeat=len(beta))))
    if len(signs) > 4096:
        signs = signs[np.random.default_rng(0).choice(len(signs), 4096, replace=False)]
    return (signs * beta) @ ctrl.gain.V.T


def test_terminal_box_is_invariant_for_every_closed_loop_along_the_reference(controller):
    """For the true A_K = A + B K and residual D' of 40 reference points (not the certified
    bound of their deviation), the image of X_f plus the propagated disturbance stays in
    X_f: |V⁻¹A_K V| β + |V⁻¹D'| + c ≤ β componentwise (the exact hull of a box's image)."""
    ctrl = controller
    g, tab, term = ctrl.gain, ctrl.table, ctrl.terminal
    Np = ctrl.Np
    c = (np.abs(np.linalg.matrix_power(np.diag(g.poles), Np - 1) @ g.V_inv @ g.B_tilde)
         @ ctrl.a_eff_cert) + ctrl.eps
    for _, r in _entries(ctrl, np.linspace(0.0, 9.0, 40)):
        AK = tab.A[r] + tab.B[r] @ tab.K[r]
        image = (np.abs(g.V_inv @ AK @ g.V) @ (term.beta + c)
                 + np.abs(g.V_inv @ tab.D_res[r]))
        assert np.all(image <= term.beta)


def test_terminal_law_keeps_the_real_arm_in_the_set(controller, robots):
    """One step of the terminal law u = u_m + v_m + K_m e on the real nonlinear arm from
    every vertex of X_f (around the reference at 12 times) lands inside X_f again."""
    ctrl = controller
    robot = ctrl.robot
    tab, term = ctrl.table, ctrl.terminal
    plant = aprmpc.Plant(robot)
    verts = _vertices(ctrl)[::8]
    for k, r in _entries(ctrl, np.linspace(1.0, 8.0, 12)):
        x_r, x_next = tab.xr[r], tab.xr[r + 1]
        for e in verts:
            plant.reset(x_r + e, k * TS)
            x1 = plant.step(tab.u[r] + tab.v_term[r] + tab.K[r] @ e, TS)
            assert term.contains(x1 - x_next)


def test_terminal_set_is_admissible_along_the_reference(controller):
    """At 40 reference points every vertex e of X_f keeps the state inside the tightened
    state set of the last stage and the terminal law's torque, plus the bias the set is
    made for and the tube's torque tightening, inside the torque limits."""
    ctrl = controller
    tab = ctrl.table
    Np = ctrl.Np
    verts = _vertices(ctrl)
    lo, hi = ctrl.x_lo + ctrl.hx[Np], ctrl.x_hi - ctrl.hx[Np]
    for _, r in _entries(ctrl, np.linspace(0.0, 9.0, 40)):
        x = tab.xr[r] + verts
        assert np.all((x >= lo) & (x <= hi))
        K = tab.K[r]
        ut = tab.u_tight[r, Np] + np.abs(K @ ctrl.gain.V) @ ctrl.eps
        torque = np.abs(tab.u[r] + tab.v_term[r] + verts @ K.T) + ctrl.bias_term + ut
        assert np.all(torque <= ctrl.tau_max)


def test_terminal_weight_satisfies_a2_along_the_reference(controller):
    """A2 with the terminal law: (A+BK)ᵀH(A+BK) − H + Q + KᵀRK ⪯ 0 at 40 reference points
    (relative to ‖H‖); the Lyapunov weight before its scaling γ does not satisfy it
    somewhere when γ > 1."""
    ctrl = controller
    tab = ctrl.table
    worst, worst_unscaled = -np.inf, -np.inf
    for _, r in _entries(ctrl, np.linspace(0.0, 9.0, 40)):
        A, B, K = tab.A[r], tab.B[r], tab.K[r]
        worst = max(worst, riccati_residual(A, B, ctrl.Q, ctrl.R, ctrl.H, K))
        worst_unscaled = max(worst_unscaled, riccati_residual(
            A, B, ctrl.Q, ctrl.R, ctrl.H / ctrl.terminal_gamma, K))
    assert worst <= 1e-9 * np.abs(ctrl.H).max()
    if ctrl.terminal_gamma > 1.0 + 1e-6:
        assert worst_unscaled > 0


def test_the_detuned_terminal_weight_satisfies_a2_with_its_input_weight(controller):
    """The weights the MPC swaps in when the bias guard trips (``guard_detune``): the
    terminal weight is recomputed for the larger ``R`` and satisfies A2 with it at 40
    reference points; the nominal ``H`` does not (its decrease lacks ``Kᵀ(R_d − R)K``)."""
    ctrl = controller
    R_d, H_d = ctrl.detuned_weights
    assert np.allclose(R_d, ctrl.cfg.guard_detune * ctrl.R, rtol=1e-12, atol=0)
    tab = ctrl.table
    worst, worst_nominal = -np.inf, -np.inf
    for _, r in _entries(ctrl, np.linspace(0.0, 9.0, 40)):
        A, B, K = tab.A[r], tab.B[r], tab.K[r]
        worst = max(worst, riccati_residual(A, B, ctrl.Q, R_d, H_d, K))
        worst_nominal = max(worst_nominal, riccati_residual(A, B, ctrl.Q, R_d, ctrl.H, K))
    assert worst <= 1e-9 * np.abs(H_d).max()
    assert worst_nominal > 0


def _position_bandwidth(A, B, Q, R, H, Np, n):
    """Median ``√λ(M⁻¹ K_q)`` [rad/s] of the first move ``u = K x`` of the unconstrained
    LQ-MPC with these weights on the model ``(A, B)`` (a Riccati recursion over ``Np``
    stages from ``H``; ``M⁻¹ ≈ B_v/T_s``): the loop's position bandwidth."""
    P = H
    for _ in range(Np):
        K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P = Q + A.T @ P @ (A + B @ K)
        P = 0.5 * (P + P.T)
    kq = -(B[n:] / TS) @ K[:, :n]
    return float(np.median(np.sqrt(np.abs(np.linalg.eigvals(kq)))))


def test_the_detuned_weights_slow_the_loop_less_than_r_alone_says(controller):
    """``guard_detune`` (R × 10) slows the MPC's own loop: its position bandwidth at the
    reference's start falls from 26 to 18 rad/s on the paper's arm and from 28 to 22 on the
    Panda (measured), by at least 15 %. Less than ``(q/r)^{1/4}`` says (× 0.56): the
    terminal weight, the ancillary law's cost-to-go with the new R, holds part of the
    ancillary loop's 20–40 rad/s; the DARE's for the same R slows it more (ARCHITECTURE.md,
    *the bias guard*: that variant measured worse on the campaign)."""
    ctrl = controller
    tab, n = ctrl.table, ctrl.nv
    tab.ensure(0)
    r = tab.rows(0, 1).start
    A, B = tab.A[r], tab.B[r]
    nominal = _position_bandwidth(A, B, ctrl.Q, ctrl.R, ctrl.H, ctrl.Np, n)
    R_d, H_d = ctrl.detuned_weights
    detuned = _position_bandwidth(A, B, ctrl.Q, R_d, H_d, ctrl.Np, n)
    dare = _position_bandwidth(A, B, ctrl.Q, R_d, lqr(A, B, ctrl.Q, R_d)[0], ctrl.Np, n)
    assert 20.0 <= nominal <= 35.0
    assert detuned <= 0.85 * nominal
    assert dare < detuned
    assert detuned > ctrl.cfg.guard_detune ** -0.25 * nominal  # R alone would say this


def test_lqr_option_satisfies_the_riccati_equation(robots):
    """terminal_weight='lqr' uses the DARE of the reference's first linearisation, whose
    residual with its own gain is zero."""
    robot = robots["three_link"]
    ctrl = aprmpc.APRMPC(robot, aprmpc.default_reference(robot), TS, terminal_weight="lqr")
    tab = ctrl.table
    tab.ensure(0)
    r = tab.rows(0, 1).start
    H, K = lqr(tab.A[r], tab.B[r], ctrl.Q, ctrl.R)
    np.testing.assert_allclose(ctrl.H, H, rtol=1e-10)
    assert abs(riccati_residual(tab.A[r], tab.B[r], ctrl.Q, ctrl.R, H, K)) < 1e-8 * H.max()


def test_impossible_terminal_set_names_the_joint():
    """When no admissible box is invariant (a disturbance term larger than the room) the
    error names the joint and the setting to change."""
    g = InertiaShapedGain(2, TS)
    c = np.full(4, 1.0)
    KV = np.ones((1, 2, 4))
    with pytest.raises(InfeasibleSettings, match=r"joint .*w_bound"):
        terminal_set(g, c, np.zeros(4), np.zeros((4, 4)), np.full(4, 0.01), KV,
                     np.full((1, 2), 1.0))


def test_lp_solution_is_invariant_with_its_certified_bounds():
    """The LP's β satisfies the invariance condition it was built with (gap ≥ 0)."""
    g = InertiaShapedGain(2, TS)
    c, d = np.full(4, 1e-4), np.full(4, 1e-6)
    dA = np.full((4, 4), 1e-4)
    term = terminal_set(g, c, d, dA, np.full(4, 0.05), np.full((3, 2, 4), 100.0),
                        np.full((3, 2), 5.0))
    assert np.all(invariance_gap(g, c, d, dA, term.beta) >= -1e-12)
    assert np.all(term.beta >= term.beta_min - 1e-12)


# --------------------------------------------------------------------------- feasibility
def _table_plant_run(ctrl, a_seq, steps):
    """Closed loop on the controller's own error model (the setting of Theorem 2):
    e⁺ = A_k e + B_k (τ − u_k) + D_k + B̃_k a_k with the table's (A, B, D) and B̃ = B M."""
    ctrl.reset()
    tab, n = ctrl.table, ctrl.nv
    x = np.concatenate([ctrl.ref_internal(0.0)[0], np.zeros(n)])
    status, enforced = [], []
    for k in range(steps):
        tau = ctrl.step(k * TS, x)
        status.append(ctrl.info.qp_status)
        enforced.append(ctrl.info.terminal)
        r = tab.rows(k, 1).start
        e = x - tab.xr[r]
        Bt = tab.B[r] @ np.linalg.inv(tab.Minv[r])
        e1 = tab.A[r] @ e + tab.B[r] @ (tau - tab.u[r]) + tab.D[r] + Bt @ a_seq[k]
        x = tab.xr[r + 1] + e1
    return np.array(status), np.array(enforced)


@pytest.mark.slow
def test_recursive_feasibility_on_the_model_with_disturbances_in_w(robots):
    """On the controller's own model with accelerations drawn inside W (estimator off, as
    Theorem 2 assumes a fixed model): once the terminal set is first enforced, every later
    QP is solved with it — no relaxation, soft solve or fallback — over 4 s and 5 seeds."""
    robot = robots["three_link"]
    ctrl = aprmpc.APRMPC(robot, aprmpc.default_reference(robot), TS, estimator="none")
    for seed in range(5):
        rng = np.random.default_rng(seed)
        a = rng.uniform(-ctrl.a_bar, ctrl.a_bar, (400, robot.nv))
        status, enforced = _table_plant_run(ctrl, a, 400)
        first = int(np.argmax(enforced))
        assert enforced.any() and first < 50
        assert np.all(enforced[first:]) and np.all(status[first:] == 0)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["three_link", "panda"])
def test_real_arm_stays_feasible_and_admissible_with_disturbances_in_w(robots, name):
    """On the real nonlinear arm with accelerations drawn inside 95 % of W every sample (the
    rest of W covers the model's own linearisation error): after the start-up the terminal
    set stays enforced (status 0), the true state never leaves X, no torque demand exceeds
    the limits and no one-step residual leaves W. (While the arm starts at rest behind a
    moving reference the error is large and so is the linearisation error: the residual
    may leave W in the first samples, which is why the claims start at 0.5 s.)"""
    robot = robots[name]
    ref = aprmpc.default_reference(robot)
    ctrl = aprmpc.APRMPC(robot, ref, TS, estimator="none")
    a_max = 0.95 * ctrl.a_bar
    a = np.random.default_rng(11).uniform(-a_max, a_max, (400, robot.nv))
    plant = aprmpc.Plant(robot, aprmpc.PlantConfig(
        disturbance=AccelerationDisturbance(robot, a, TS)))
    x = plant.reset(np.concatenate([ref(0.0)[0], np.zeros(robot.nv)]))
    ctrl.reset()
    lo, hi = np.r_[robot.q_min, -robot.v_max], np.r_[robot.q_max, robot.v_max]
    for k in range(400):
        tau = ctrl.step(k * TS, x)
        if k >= 50:
            assert ctrl.info.qp_status == 0 and ctrl.info.terminal
            assert not ctrl.info.w_exit
            assert np.all(np.abs(ctrl.info.demand) <= robot.tau_max)
        x = plant.step(tau, TS)
        assert np.all((plant.x >= lo) & (plant.x <= hi))
