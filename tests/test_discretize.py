"""Tests of aprmpc.model.discretize: zero-order hold and the matrix exponential.

References: scipy.linalg.expm of the augmented matrix, and a fine-step RK4 integration
of the continuous linear model with the input held over the sample.

Note: ``aprmpc.model.discretize`` is the *function* (it shadows the submodule attribute), so
the module's classes are imported with ``from aprmpc.model.discretize import ...``.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

import aprmpc
from aprmpc import DimensionError, NonFiniteError
from aprmpc.model.discretize import ZOHDiscretizer, expm

TS = 0.01


def _augmented(A_l, B_l, Ts, c=None):
    """Reference ZOH: blocks of expm([[A_l, B_l, c], [0, 0, 0]] Ts) by scipy."""
    nx, nu = B_l.shape
    n_aug = nx + nu + 1
    Z = np.zeros((n_aug, n_aug))
    Z[:nx, :nx] = A_l
    Z[:nx, nx : nx + nu] = B_l
    if c is not None:
        Z[:nx, -1] = c
    E = scipy.linalg.expm(Z * Ts)
    return E[:nx, :nx], E[:nx, nx : nx + nu], E[:nx, -1]


def _rk4_linear(A_l, B_l, c, x0, u, Ts, steps=2000):
    """Integrate ẋ = A_l x + B_l u + c over Ts with classical RK4 and u held."""
    w = B_l @ u + c

    def f(x):
        return A_l @ x + w

    h = Ts / steps
    x = x0.copy()
    for _ in range(steps):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def _robot_linearisation(robot, sample_state):
    q, v, tau = sample_state(robot)
    A_l, B_l = robot.linearize(q, v, tau)
    A_l, B_l = A_l.copy(), B_l.copy()
    x0 = np.concatenate((q, v))
    f0 = np.concatenate((v, robot.forward_dynamics(q, v, tau)))
    c = f0 - A_l @ x0 - B_l @ tau  # affine term of the linearisation away from equilibrium
    return A_l, B_l, c


def _close(actual, expected, tol):
    scale = max(1.0, np.abs(expected).max())
    np.testing.assert_allclose(actual, expected, rtol=0, atol=tol * scale)


# --------------------------------------------------------------------------- discretize
def test_discretize_matches_scipy_augmented_expm(robot, sample_state):
    """discretize(A_l, B_l, Ts) equals the blocks of scipy's expm of the augmented matrix."""
    A_l, B_l, c = _robot_linearisation(robot, sample_state)
    A_ref, B_ref, d_ref = _augmented(A_l, B_l, TS, c)
    A, B = aprmpc.discretize(A_l, B_l, TS)
    _close(A, A_ref, 1e-12)
    _close(B, B_ref, 1e-12)
    A2, B2, d = aprmpc.discretize(A_l, B_l, TS, c)
    np.testing.assert_array_equal(A2, A)
    np.testing.assert_array_equal(B2, B)
    _close(d, d_ref, 1e-12)


def test_discretize_matches_rk4_with_held_input(robot, sample_state, rng):
    """x⁺ = A x + B u + d equals a fine-step RK4 solution of ẋ = A_l x + B_l u + c over Ts."""
    A_l, B_l, c = _robot_linearisation(robot, sample_state)
    A, B, d = aprmpc.discretize(A_l, B_l, TS, c)
    for _ in range(3):
        x0 = rng.standard_normal(robot.nx)
        u = rng.uniform(-0.2, 0.2, robot.nv) * robot.tau_max
        x_rk4 = _rk4_linear(A_l, B_l, c, x0, u, TS)
        _close(A @ x0 + B @ u + d, x_rk4, 1e-11)
        # and without the affine term
        x_rk4_0 = _rk4_linear(A_l, B_l, np.zeros(robot.nx), x0, u, TS)
        A0, B0 = aprmpc.discretize(A_l, B_l, TS)
        _close(A0 @ x0 + B0 @ u, x_rk4_0, 1e-11)


def test_discretize_returns_pair_without_c_and_zero_d_for_zero_c(three_link, sample_state):
    """Without c discretize returns (A, B); with c = 0 it returns d = 0."""
    A_l, B_l, _ = _robot_linearisation(three_link, sample_state)
    out = aprmpc.discretize(A_l, B_l, TS)
    assert len(out) == 2
    A, B, d = aprmpc.discretize(A_l, B_l, TS, np.zeros(6))
    np.testing.assert_array_equal(d, 0.0)
    assert A.shape == (6, 6) and B.shape == (6, 3) and d.shape == (6,)


def test_discretize_of_double_integrator_hand_values():
    """A double integrator gives A = [[1, Ts], [0, 1]], B = [Ts²/2, Ts], d = c-analogue."""
    A_l = np.array([[0.0, 1.0], [0.0, 0.0]])
    B_l = np.array([[0.0], [1.0]])
    Ts = 0.1
    A, B, d = aprmpc.discretize(A_l, B_l, Ts, np.array([0.0, 2.0]))
    np.testing.assert_allclose(A, [[1.0, Ts], [0.0, 1.0]], rtol=0, atol=1e-15)
    np.testing.assert_allclose(B, [[Ts**2 / 2], [Ts]], rtol=0, atol=1e-15)
    np.testing.assert_allclose(d, [Ts**2, 2 * Ts], rtol=0, atol=1e-15)


def test_discretize_does_not_alias_inputs_or_buffers(three_link, sample_state):
    """discretize returns fresh arrays and leaves A_l, B_l untouched."""
    A_l, B_l, c = _robot_linearisation(three_link, sample_state)
    A_l0, B_l0 = A_l.copy(), B_l.copy()
    A, _, _ = aprmpc.discretize(A_l, B_l, TS, c)
    A_again, _, _ = aprmpc.discretize(2 * A_l, B_l, TS, c)
    np.testing.assert_array_equal(A_l, A_l0)
    np.testing.assert_array_equal(B_l, B_l0)
    assert not np.shares_memory(A, A_again)
    assert not np.array_equal(A, A_again)


@pytest.mark.parametrize(
    ("A_shape", "B_shape", "c_shape", "name"),
    [
        ((6, 5), (6, 3), None, "A_l"),
        ((6,), (6, 3), None, "A_l"),
        ((6, 6), (5, 3), None, "B_l"),
        ((6, 6), (6,), None, "B_l"),
        ((6, 6), (6, 3), (5,), "c"),
        ((6, 6), (6, 3), (6, 1), "c"),
    ],
)
def test_discretize_wrong_shapes_raise_dimension_error(A_shape, B_shape, c_shape, name):
    """discretize with a wrongly shaped A_l, B_l or c raises DimensionError naming it."""
    c = None if c_shape is None else np.zeros(c_shape)
    with pytest.raises(DimensionError, match=rf"^{name} must"):
        aprmpc.discretize(np.zeros(A_shape), np.zeros(B_shape), TS, c)


@pytest.mark.parametrize("which", ["A_l", "B_l", "c"])
def test_discretize_non_finite_raises(which):
    """A NaN in A_l, B_l or c raises NonFiniteError naming the argument."""
    args = {"A_l": np.zeros((4, 4)), "B_l": np.zeros((4, 2)), "c": np.zeros(4)}
    args[which][0, ...] = np.nan
    with pytest.raises(NonFiniteError, match=rf"^{which} contains"):
        aprmpc.discretize(args["A_l"], args["B_l"], TS, args["c"])


@pytest.mark.parametrize("Ts", [0.0, -0.01, float("nan")])
def test_non_positive_sampling_time_raises(Ts):
    """Ts <= 0 (or NaN) raises ValueError in discretize and ZOHDiscretizer."""
    with pytest.raises(ValueError, match="Ts"):
        aprmpc.discretize(np.zeros((2, 2)), np.zeros((2, 1)), Ts)
    with pytest.raises(ValueError, match="Ts"):
        ZOHDiscretizer(2, 1, Ts)


# --------------------------------------------------------------------------- ZOHDiscretizer
def test_zoh_discretizer_large_norm_uses_scaling_and_squaring(rng):
    """ZOHDiscretizer is accurate when ‖A_l‖₁ Ts ≫ 1 (the scaling-and-squaring branch)."""
    nx, nu, Ts = 8, 3, 0.1
    for target_norm in (15.0, 80.0, 400.0):
        X = rng.standard_normal((nx, nx))
        # stable-ish: shift the spectrum left so the exponential stays O(1)
        A_l = X * (target_norm / np.abs(X).sum(axis=0).max())
        A_l -= (np.max(np.linalg.eigvals(A_l).real) + 1.0) * np.eye(nx)
        assert np.abs(A_l).sum(axis=0).max() * Ts > 1.0  # forces the squaring branch
        B_l = rng.standard_normal((nx, nu))
        c = rng.standard_normal(nx)
        A, B, d = ZOHDiscretizer(nx, nu, Ts)(A_l, B_l, c)
        A_ref, B_ref, d_ref = _augmented(A_l, B_l, Ts, c)
        tol = 1e-13 * np.abs(A_l).sum(axis=0).max() * Ts
        _close(A, A_ref, tol)
        _close(B, B_ref, tol)
        _close(d, d_ref, tol)


def test_zoh_discretizer_on_robot_linearisations(robot, sample_state):
    """ZOHDiscretizer(nx, nu, Ts)(A_l, B_l, c) equals scipy's augmented expm for each robot."""
    disc = ZOHDiscretizer(robot.nx, robot.nv, TS)
    for _ in range(4):
        A_l, B_l, c = _robot_linearisation(robot, sample_state)
        A_ref, B_ref, d_ref = _augmented(A_l, B_l, TS, c)
        A, B, d = disc(A_l, B_l, c)
        _close(A, A_ref, 1e-12)
        _close(B, B_ref, 1e-12)
        _close(d, d_ref, 1e-12)
        A0, B0, d0 = disc(A_l, B_l)
        np.testing.assert_array_equal(d0, 0.0)
        _close(A0, A_ref, 1e-12)
        _close(B0, B_ref, 1e-12)


def test_zoh_discretizer_robot_with_long_sample(robot, sample_state):
    """ZOHDiscretizer stays accurate for a long sample (Ts = 0.5 s) on the robots' models."""
    Ts = 0.5
    A_l, B_l, c = _robot_linearisation(robot, sample_state)
    A, B, d = ZOHDiscretizer(robot.nx, robot.nv, Ts)(A_l, B_l, c)
    A_ref, B_ref, d_ref = _augmented(A_l, B_l, Ts, c)
    tol = 1e-12 * max(1.0, np.abs(A_l).sum(axis=0).max() * Ts)
    _close(A, A_ref, tol)
    _close(B, B_ref, tol)
    _close(d, d_ref, tol)


def test_zoh_discretizer_results_survive_the_next_call(rng):
    """Arrays returned by one call are not overwritten by the next (buffers are internal)."""
    disc = ZOHDiscretizer(4, 2, 0.05)
    A_l1, B_l1 = rng.standard_normal((4, 4)), rng.standard_normal((4, 2))
    A1, B1, d1 = disc(A_l1, B_l1, np.ones(4))
    A1c, B1c, d1c = A1.copy(), B1.copy(), d1.copy()
    disc(10 * rng.standard_normal((4, 4)), rng.standard_normal((4, 2)), -np.ones(4))
    np.testing.assert_array_equal(A1, A1c)
    np.testing.assert_array_equal(B1, B1c)
    np.testing.assert_array_equal(d1, d1c)


@pytest.mark.parametrize("r", [0.5, 1.0, 2.5, 37.0])
def test_zoh_discretizer_diagonal_hand_values(r):
    """For A_l = diag(λ): A = e^{λTs}, B = (e^{λTs} − 1)/λ · B_l, d likewise (max |λ|Ts = r).

    r = 1 is the edge of the unscaled branch, where the truncated φ₁ series is least
    accurate; r = 2.5 and 37 exercise the scaling-and-squaring branch.
    """
    Ts = 0.1
    lam = (r / Ts) * np.array([1.0, -1.0, 0.7, -0.3, 1e-12])
    nx = lam.size
    A, B, d = ZOHDiscretizer(nx, nx, Ts)(np.diag(lam), np.eye(nx), np.ones(nx))
    e = np.exp(lam * Ts)
    gain = np.expm1(lam * Ts) / lam
    rtol = 1e-14 * max(1.0, r)
    np.testing.assert_allclose(np.diag(A), e, rtol=rtol)
    np.testing.assert_array_equal(A - np.diag(np.diag(A)), 0.0)
    np.testing.assert_allclose(np.diag(B), gain, rtol=rtol)
    np.testing.assert_array_equal(B - np.diag(np.diag(B)), 0.0)
    np.testing.assert_allclose(d, gain, rtol=rtol)


def test_zero_dynamics_gives_identity_and_ts_b():
    """A_l = 0 gives A = I, B = Ts B_l, d = Ts c."""
    B_l = np.arange(6.0).reshape(3, 2)
    c = np.array([1.0, -2.0, 3.0])
    A, B, d = ZOHDiscretizer(3, 2, 0.2)(np.zeros((3, 3)), B_l, c)
    np.testing.assert_array_equal(A, np.eye(3))
    np.testing.assert_allclose(B, 0.2 * B_l, rtol=1e-15)
    np.testing.assert_allclose(d, 0.2 * c, rtol=1e-15)


# --------------------------------------------------------------------------- expm
@pytest.mark.parametrize("norm", [0.0, 1e-8, 1e-3, 0.3, 0.5, 1.0, 4.0, 20.0, 100.0])
@pytest.mark.parametrize("n", [1, 3, 12])
def test_expm_matches_scipy(norm, n, rng):
    """discretize.expm equals scipy.linalg.expm for random matrices of several norms."""
    for _ in range(3):
        X = rng.standard_normal((n, n))
        X *= norm / np.abs(X).sum(axis=0).max()
        E_ref = scipy.linalg.expm(X)
        E = expm(X)
        tol = 1e-14 * max(1.0, norm) * n
        np.testing.assert_allclose(E, E_ref, rtol=0, atol=tol * np.abs(E_ref).max())


def test_expm_of_rotation_generator():
    """expm of θ·[[0, −1], [1, 0]] is the rotation by θ (including θ ≫ 1)."""
    for theta in (0.1, 1.0, 7.0, 50.0):
        E = expm(theta * np.array([[0.0, -1.0], [1.0, 0.0]]))
        c, s = np.cos(theta), np.sin(theta)
        np.testing.assert_allclose(E, [[c, -s], [s, c]], rtol=0, atol=1e-13 * max(1, theta))


def test_expm_does_not_modify_its_argument(rng):
    """expm leaves its (large-norm) argument unchanged."""
    X = 10 * rng.standard_normal((5, 5))
    X0 = X.copy()
    expm(X)
    np.testing.assert_array_equal(X, X0)
