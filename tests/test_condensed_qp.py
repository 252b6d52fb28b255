"""The condensed QP's unconstrained shortcut (``QPSettings.unconstrained_first``).

A convex QP whose unconstrained minimiser ``−H⁻¹ g`` is feasible has it as its solution;
the shortcut takes it only then. Checked against ProxQP on the same QPs (the shortcut
off): the same solution where no constraint is active, and where one is (an input bound, a
terminal row, a state row) the shortcut must decline and the returned plan must satisfy
the constraint — which it would not if the feasibility test were missing.
"""

from __future__ import annotations

import numpy as np
import pytest
from _factories import random_stages

import aprmpc
from aprmpc.control.condensed_qp import INF, CondensedQP, QPSettings

TS = 0.01


def _problem(seed: int, n: int = 3, Np: int = 10, shortcut: bool = True) -> CondensedQP:
    """A random condensed QP of the arm's structure."""
    nx = 2 * n
    A, B, D, e0, Q, R = random_stages(np.random.default_rng(seed), n, Np)
    qp = CondensedQP(nx, n, Np, Q, R, QPSettings(unconstrained_first=shortcut))
    qp.set_terminal_weight(10.0 * Q)
    qp.condense(A, B, D, e0, np.eye(nx))
    return qp


def _loose(qp: CondensedQP):
    m, n, nx = qp.n_in, qp.n, qp.nx
    return (np.full(m, -INF), np.full(m, INF), np.full(n, -INF), np.full(n, INF),
            np.full(nx, -INF), np.full(nx, INF))


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize(("n", "Np"), [(3, 10), (7, 5), (6, 20)])
def test_the_unconstrained_minimiser_is_proxqps_solution(seed, n, Np):
    """No active constraint: the shortcut answers (0 iterations), its plan is stationary
    (‖H x + g‖ at round-off) and ProxQP's solution of the same QP agrees to its tolerance."""
    qp, ref = _problem(seed, n, Np), _problem(seed, n, Np, shortcut=False)
    bounds = _loose(qp)
    ok, iters = qp.solve(*bounds[:4], np.zeros(qp.n), *bounds[4:])
    assert ok and iters == 0 and qp.used_unconstrained
    scale = np.abs(qp.H).max() * np.abs(qp.x).max() + np.abs(qp.g).max()
    assert np.abs(qp.H @ qp.x + qp.g).max() <= 1e-12 * scale
    ok, iters = ref.solve(*bounds[:4], np.zeros(ref.n), *bounds[4:])
    assert ok and iters >= 1 and not ref.used_unconstrained
    np.testing.assert_allclose(qp.x, ref.x, rtol=0, atol=1e-4 * np.abs(ref.x).max())


@pytest.mark.parametrize("which", ["box", "terminal", "state"])
@pytest.mark.parametrize("seed", range(4))
def test_an_active_constraint_sends_the_solve_to_proxqp(which, seed):
    """A bound cut through the unconstrained minimiser (an input bound, a terminal row or a
    state row at half the minimiser's value): the shortcut declines, ProxQP's plan keeps
    the bound and equals the plan with the shortcut off."""
    qp = _problem(seed)
    l, u, lb, ub, lt, ut = _loose(qp)
    x_unc = -np.linalg.solve(qp.H, qp.g)
    if which == "box":
        i = int(np.argmax(np.abs(x_unc)))
        (ub if x_unc[i] > 0 else lb)[i] = 0.5 * x_unc[i]
        value = lambda x: x[i]  # noqa: E731
    elif which == "terminal":
        t = qp.C_term @ x_unc
        i = int(np.argmax(np.abs(t)))
        (ut if t[i] > 0 else lt)[i] = 0.5 * t[i]
        value = lambda x: (qp.C_term @ x)[i]  # noqa: E731
    else:
        rows = qp.C_rows @ x_unc
        i = int(np.argmax(np.abs(rows[: -qp.nr])))  # a row of an inner stage
        (u if rows[i] > 0 else l)[i] = 0.5 * rows[i]
        value = lambda x: (qp.C_rows @ x)[i]  # noqa: E731
    bound = 0.5 * value(x_unc)
    ok, iters = qp.solve(l, u, lb, ub, np.zeros(qp.n), lt, ut)
    assert ok and iters >= 1 and not qp.used_unconstrained
    assert abs(value(qp.x)) <= abs(bound) + 1e-6 * max(1.0, abs(bound))
    ref = _problem(seed, shortcut=False)
    ok, _ = ref.solve(l, u, lb, ub, np.zeros(ref.n), lt, ut)
    assert ok
    np.testing.assert_allclose(qp.x, ref.x, rtol=0, atol=1e-9 * np.abs(ref.x).max())


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize(("n", "Np"), [(1, 1), (3, 10), (7, 5), (6, 40)])
def test_the_riccati_recursion_is_the_dense_solve(seed, n, Np):
    """The stage recursion (no H) against ``−H⁻¹ g`` from the condensed H and g (an
    independent derivation: the same LQ problem summed over the stages), to 1e-9."""
    qp = _problem(seed, n, Np)
    x = qp.riccati()
    ref = -np.linalg.solve(qp.H, qp.g)
    np.testing.assert_allclose(x, ref, rtol=0, atol=1e-9 * np.abs(ref).max())


def test_an_indefinite_problem_is_left_to_proxqp():
    """R made indefinite: the recursion reports it (None); H made indefinite: the shortcut
    declines."""
    qp = _problem(0)
    qp.Rbar[:] = -1e3 * np.abs(qp.H).max() * np.eye(qp.n)
    assert qp.riccati() is None
    qp = _problem(0)
    qp.H = qp.H - 2.0 * np.abs(np.linalg.eigvalsh(qp.H)).max() * np.eye(qp.n)
    bounds = _loose(qp)
    assert not qp._unconstrained(*bounds[:4], *bounds[4:])


@pytest.mark.parametrize(("name", "scenario"), [("three_link", "peer_task"),
                                                ("ur10", "disturbed"), ("panda", "disturbed"),
                                                ("so100", "nominal")])
def test_every_shortcut_step_is_at_least_as_good_as_proxqps(name, scenario):
    """The Python step on four arms, 1 s: at every step the shortcut took (most of them),
    ProxQP solves the same QP too, and the shortcut's plan has an objective no higher than
    ProxQP's (to round-off) and a stationarity residual at round-off. (ProxQP stops at
    ``eps_abs``: on the UR10, whose condensed Hessian has a condition number ~2e10, its
    first plan is 8 N·m from the exact one; the closed loops then differ by that much.)"""
    robot = aprmpc.load_robot(name)
    ctrl = aprmpc.APRMPC(robot, aprmpc.default_reference(robot), TS, backend="python")
    qp = ctrl.qp
    solve, seen = qp.solve, []

    def both(*args):
        qp.settings.unconstrained_first = False
        solve(*args)
        x_prox = qp.x.copy()
        qp.settings.unconstrained_first = True
        out = solve(*args)
        if qp.used_unconstrained:
            f = lambda x: 0.5 * x @ qp.H @ x + qp.g @ x  # noqa: E731
            a = np.abs(x_prox)
            scale = 0.5 * a @ np.abs(qp.H) @ a + np.abs(qp.g) @ a
            seen.append((f(qp.x) - f(x_prox)) / max(scale, 1e-300))
            res = np.abs(qp.H @ qp.x + qp.g).max()
            assert res <= 1e-9 * (np.abs(qp.H).max() * np.abs(qp.x).max() + np.abs(qp.g).max())
        return out

    qp.solve = both
    plant = aprmpc.Plant(robot, aprmpc.make_scenario(scenario, robot, seed=0).config)
    rec = aprmpc.run(ctrl, plant, 1.0)
    assert len(seen) >= 0.5 * len(rec.t)
    assert max(seen) <= 1e-12
