"""The tube of the error dynamics against brute-force propagation, and the mRPI box."""

from __future__ import annotations

import numpy as np
import pytest
from _factories import mpc_weights, reference_start_model, velocity_gain

from aprmpc.control.terminal import lqr
from aprmpc.control.tube import mrpi_box, tube_halfwidths

NP = 8


def _random_system(rng, nx=4, nu=2):
    """A random Schur ``A_K`` (spectral radius 0.9), ``Bw``, ``w̄`` and ``K``."""
    M = rng.standard_normal((nx, nx))
    A_K = 0.9 * M / max(abs(np.linalg.eigvals(M)))
    return A_K, rng.standard_normal((nx, nu)), rng.uniform(0.5, 2.0, nu), rng.standard_normal(
        (nu, nx))


def _arm_system(robot, gain: str):
    """``(A_K, B, w̄, K)`` of the three-link arm's ZOH model at the reference's start with
    the velocity-only gain or the LQR gain, and W = 2 % of the torque limits."""
    A, B = reference_start_model(robot)
    K = velocity_gain(robot, 20.0) if gain == "velocity" else lqr(A, B, *mpc_weights(robot))[1]
    return A + B @ K, B, 0.02 * robot.tau_max, K


def _propagate(A_K, Bw, w_seq):
    """Errors ``x̃_j``, j = 0..len(w_seq), of ``x̃⁺ = A_K x̃ + Bw ω`` from ``x̃_0 = 0``."""
    x = np.zeros(A_K.shape[0])
    out = [x]
    for w in w_seq:
        x = A_K @ x + Bw @ w
        out.append(x)
    return np.array(out)


@pytest.fixture(params=["random", "arm-velocity", "arm-lqr"])
def system(request, three_link):
    """A random system, and the arm with the paper's velocity gain and with the LQR gain."""
    if request.param == "random":
        return _random_system(np.random.default_rng(4))
    return _arm_system(three_link, request.param.split("-")[1])


def test_random_disturbances_stay_inside_the_tube(system):
    """Random disturbance sequences within ±w̄ never leave the tube's half-widths, for
    the state and for the ancillary input K x̃."""
    A_K, Bw, w_bar, K = system
    xt, ut = tube_halfwidths(A_K, Bw, w_bar, K, NP)
    rng = np.random.default_rng(0)
    for trial in range(200):
        if trial % 2:
            w_seq = rng.uniform(-1, 1, (NP, len(w_bar))) * w_bar
        else:  # extreme points only
            w_seq = rng.choice([-1.0, 1.0], (NP, len(w_bar))) * w_bar
        x = _propagate(A_K, Bw, w_seq)
        assert np.all(np.abs(x) <= xt * (1 + 1e-9) + 1e-15)
        assert np.all(np.abs(x @ K.T) <= ut * (1 + 1e-9) + 1e-12)


def test_vertex_sequences_reach_the_half_widths(system):
    """For every stage and component some vertex sequence of W attains the half-width
    exactly (the box of F_j is tight)."""
    A_K, Bw, w_bar, K = system
    xt, ut = tube_halfwidths(A_K, Bw, w_bar, K, NP)
    powers = [np.linalg.matrix_power(A_K, i) @ Bw for i in range(NP)]
    for j in range(1, NP + 1):
        for rows, label, C in ((xt[j], "x", np.eye(A_K.shape[0])), (ut[j], "u", K)):
            for r, width in enumerate(rows):
                # ω_{j-1-i} = w̄ sign(row r of C A_K^i Bw)
                w_seq = [w_bar * np.sign((C @ powers[j - 1 - m])[r]) for m in range(j)]
                x = _propagate(A_K, Bw, np.array(w_seq))[-1]
                assert (C @ x)[r] == pytest.approx(width, rel=1e-9, abs=1e-15), (j, label, r)


def test_tube_starts_at_zero_and_grows(system):
    """F_0 = {0} and the half-widths never shrink along the horizon."""
    A_K, Bw, w_bar, K = system
    xt, ut = tube_halfwidths(A_K, Bw, w_bar, K, NP)
    assert xt.shape == (NP + 1, A_K.shape[0]) and ut.shape == (NP + 1, K.shape[0])
    assert not xt[0].any() and not ut[0].any()
    assert np.all(np.diff(xt, axis=0) >= 0) and np.all(np.diff(ut, axis=0) >= 0)


def test_tube_scales_linearly_with_the_disturbance(system):
    """Doubling w̄ doubles every half-width (the sets are linear images of W)."""
    A_K, Bw, w_bar, K = system
    xt, ut = tube_halfwidths(A_K, Bw, w_bar, K, NP)
    xt2, ut2 = tube_halfwidths(A_K, Bw, 2 * w_bar, K, NP)
    np.testing.assert_allclose(xt2, 2 * xt, rtol=1e-12)
    np.testing.assert_allclose(ut2, 2 * ut, rtol=1e-12)


@pytest.mark.parametrize("which", ["random", "arm-lqr"])
def test_mrpi_box_contains_long_trajectories(three_link, which):
    """Long simulated error trajectories under random and extreme disturbances stay in
    mrpi_box, and so does every finite-horizon tube F_j."""
    rng = np.random.default_rng(9)
    A_K, Bw, w_bar, K = (_random_system(np.random.default_rng(4)) if which == "random"
                         else _arm_system(three_link, "lqr"))
    box, s = mrpi_box(A_K, Bw, w_bar)
    assert s >= 1 and np.all(box > 0)
    for extreme in (False, True):
        w_seq = (rng.choice([-1.0, 1.0], (3000, len(w_bar))) if extreme
                 else rng.uniform(-1, 1, (3000, len(w_bar)))) * w_bar
        x = _propagate(A_K, Bw, w_seq)
        assert np.all(np.abs(x) <= box)
    xt, _ = tube_halfwidths(A_K, Bw, w_bar, K, 60)
    assert np.all(xt <= box * (1 + 1e-12))


def test_mrpi_box_of_a_scalar_system_is_close_to_exact():
    """For x⁺ = a x + ω, |ω| <= w̄, F_∞ = [-w̄/(1-a), w̄/(1-a)]: the box contains it and
    overestimates by at most the factor 1/(1-α)."""
    a, w, alpha = 0.8, 2.0, 0.05
    box, _ = mrpi_box(np.array([[a]]), np.array([[1.0]]), np.array([w]), alpha=alpha)
    exact = w / (1 - a)
    assert exact <= box[0] <= exact / (1 - alpha)


@pytest.mark.parametrize("which", ["velocity-gain", "unstable"])
def test_mrpi_box_refuses_a_non_schur_matrix(three_link, which):
    """A non-Schur A_K (the velocity-only gain leaves the position error integrating; an
    unstable matrix) raises ValueError: no bounded RPI set exists."""
    if which == "velocity-gain":
        A_K, Bw, w_bar, _ = _arm_system(three_link, "velocity")
    else:
        A_K, Bw, w_bar = np.diag([1.05, 0.5]), np.eye(2), np.ones(2)
    with pytest.raises(ValueError, match="spectral radius"):
        mrpi_box(A_K, Bw, w_bar)
