"""Terminal ingredients (Assumption A2): the DARE solution, and the terminal box inside
the invariant, admissible ellipsoid."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from _factories import mpc_weights, reference_start_model

import aprmpc
from aprmpc.control.terminal import lqr, riccati_residual, terminal_box


@pytest.fixture(scope="module")
def arm(three_link):
    """``(A, B, Q, R, H, K)`` of the three-link arm's ZOH model at the reference's start
    with the MPC's default weights."""
    A, B = reference_start_model(three_link)
    Q, R = mpc_weights(three_link)
    H, K = lqr(A, B, Q, R)
    return A, B, Q, R, H, K


@pytest.fixture(scope="module")
def box(arm, three_link):
    """A terminal box with the MPC's kind of margins: 250 N·m on K e, 3 rad/s on speeds."""
    *_, H, K = arm
    u_margin = np.full(3, 250.0)
    x_margin = np.concatenate([np.full(3, np.inf), three_link.v_max])
    b, alpha = terminal_box(H, K, u_margin, x_margin)
    return b, alpha, u_margin, x_margin


def _on_ellipsoid(H, alpha, n_points, rng):
    """Points e with eᵀ H e = α, spread over the ellipsoid's surface."""
    L = np.linalg.cholesky(H)  # H = L Lᵀ, e = sqrt(α) L⁻ᵀ z / |z|
    z = rng.standard_normal((n_points, H.shape[0]))
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    return np.sqrt(alpha) * np.linalg.solve(L.T, z.T).T


def test_lqr_solves_the_riccati_equation(arm):
    """H solves the DARE: (A+BK)ᵀH(A+BK) − H + Q + KᵀRK = 0 (A2 with equality)."""
    A, B, Q, R, H, K = arm
    AK = A + B @ K
    S = AK.T @ H @ AK - H + Q + K.T @ R @ K
    assert np.abs(S).max() < 1e-8 * np.abs(H).max()
    assert abs(riccati_residual(A, B, Q, R, H, K)) < 1e-8 * np.abs(H).max()


def test_lqr_gain_is_optimal_and_stabilising(arm):
    """K = −(R + BᵀHB)⁻¹BᵀHA, H is symmetric positive definite and A+BK is Schur."""
    A, B, _Q, R, H, K = arm
    np.testing.assert_allclose(K, -np.linalg.solve(R + B.T @ H @ B, B.T @ H @ A), rtol=1e-9)
    np.testing.assert_array_equal(H, H.T)
    assert np.linalg.eigvalsh(H).min() > 0
    assert max(abs(np.linalg.eigvals(A + B @ K))) < 1


def test_riccati_residual_detects_a_wrong_terminal_weight(arm):
    """riccati_residual is positive (A2 violated) for H/2 in place of the DARE solution."""
    A, B, Q, R, H, K = arm
    assert riccati_residual(A, B, Q, R, 0.5 * H, K) > 1e-3 * np.abs(Q).max()


def test_box_lies_inside_the_ellipsoid(arm, box):
    """bᵀ|H|b = α, and every vertex of the box satisfies eᵀHe <= α."""
    *_, H, _K = arm
    b, alpha, *_ = box
    assert b @ np.abs(H) @ b == pytest.approx(alpha, rel=1e-12)
    for signs in itertools.product((-1.0, 1.0), repeat=len(b)):
        v = np.array(signs) * b
        assert v @ H @ v <= alpha * (1 + 1e-12)


def test_ellipsoid_points_satisfy_the_margins(arm, box):
    """Every point of {eᵀHe <= α} keeps |K e| within u_margin and |e_i| within x_margin,
    and the tightest margin is attained (α is the largest such level)."""
    *_, H, K = arm
    _b, alpha, u_margin, x_margin = box
    e = _on_ellipsoid(H, alpha, 20000, np.random.default_rng(2))
    assert np.all(np.abs(e @ K.T) <= u_margin * (1 + 1e-9))
    assert np.all(np.abs(e) <= x_margin * (1 + 1e-9))
    # the maximiser of c·e on the ellipsoid for the binding row reaches its margin
    rows = np.vstack([K, np.eye(H.shape[0])])
    margins = np.concatenate([u_margin, x_margin])
    reach = np.sqrt(alpha * np.einsum("ij,jk,ik->i", rows, np.linalg.inv(H), rows))
    assert np.min(margins / reach) == pytest.approx(1.0, rel=1e-9)


def test_ellipsoid_is_invariant_under_the_lqr_law(arm, box):
    """e in {eᵀHe <= α} stays in it under e⁺ = (A + BK) e."""
    A, B, _Q, _R, H, K = arm
    _, alpha, *_ = box
    e = _on_ellipsoid(H, alpha, 5000, np.random.default_rng(3))
    e_next = e @ (A + B @ K).T
    assert np.all(np.einsum("ij,jk,ik->i", e_next, H, e_next) <= alpha * (1 + 1e-12))


def test_mpc_terminal_weight_solves_the_dare_of_its_model(three_link):
    """The MPC's H and K_lqr satisfy A2 for the ZOH model at the reference's start, and
    its terminal box lies inside {eᵀHe <= terminal_alpha}."""
    mpc = aprmpc.APRMPC(three_link, aprmpc.default_reference(three_link))
    A, B = reference_start_model(three_link)
    Q, R = mpc_weights(three_link)
    assert abs(riccati_residual(A, B, Q, R, mpc.H, mpc.K_lqr)) < 1e-8 * np.abs(mpc.H).max()
    b, alpha = mpc.terminal_halfwidth, mpc.terminal_alpha
    assert b.shape == (three_link.nx,) and np.all(b > 0)
    assert b @ np.abs(mpc.H) @ b <= alpha * (1 + 1e-12)
