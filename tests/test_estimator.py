"""The adaptive estimator: the paper's raw law against the normalised one, eq. 17,
projection (Assumption A1), bias clipping and convergence on a linear system."""

from __future__ import annotations

import numpy as np
import pytest
from _factories import closed_loop, reference_start_model

from aprmpc import GradientEstimator, NonFiniteError
from aprmpc.exceptions import DimensionError


@pytest.fixture(scope="module")
def run_data(three_link):
    """``(Θ0, Φ, Y)`` from a real closed-loop run of the three-link arm: the absolute
    regressor ``Φ(k) = [x(k); u(k)]`` (torques of hundreds of N·m), ``Y(k) = x(k+1)``, and
    the nominal ZOH ``[A B]`` at the reference's start as ``Θ0``."""
    _, rec = closed_loop(three_link, "ctc")
    A, B = reference_start_model(three_link)
    phi = np.hstack([rec.x[:-1], rec.u[:-1]])
    return np.hstack([A, B]), phi, rec.x[1:]


def _synthetic(rng, ny=3, nphi=4, N=3000, scale=1.0):
    """Data of ``y = Θ_true φ + d`` with a persistently exciting Gaussian regressor."""
    theta = rng.standard_normal((ny, nphi))
    d = rng.uniform(-1.0, 1.0, ny)
    phi = scale * rng.standard_normal((N, nphi))
    return theta, d, phi, phi @ theta.T + d


def test_raw_law_violates_eq17_and_diverges_on_a_real_run(run_data):
    """The paper's raw law Θ += λ e Φᵀ with λ = 0.01 and Φ = [x; u] of the arm has
    λ ΦᵀΦ > 2 at every step (eq. 17 fails) and its estimate blows up."""
    theta0, phi, y = run_data
    est = GradientEstimator(theta0, 0.01, normalize=False)
    assert np.all(np.abs(phi[:, 6:]).max(axis=1) > 100)  # torques of hundreds of N·m
    conditions, deviation = [], []
    with np.errstate(over="ignore", invalid="ignore"):
        for p, yk in zip(phi, y, strict=True):
            conditions.append(est.condition(p))
            est.update(p, yk)
            deviation.append(np.linalg.norm(est.theta - theta0))
    assert min(conditions) > 2
    dev = np.array(deviation)
    assert not np.all(np.isfinite(dev) & (dev < 1e6 * np.linalg.norm(theta0)))


def test_normalised_law_keeps_eq17_and_stays_bounded_on_a_real_run(run_data):
    """The normalised law on the same data has λ_k ΦᵀΦ < 2 at every step and a bounded
    estimate whose prediction errors never grow beyond twice the first ones (the raw law's
    grow without bound, above)."""
    theta0, phi, y = run_data
    est = GradientEstimator(theta0, 0.01, normalize=True)
    errors = []
    for p, yk in zip(phi, y, strict=True):
        assert est.condition(p) < 2
        errors.append(np.linalg.norm(est.update(p, yk)))
        assert est.last_gain * float(p @ p) < 2
    errors = np.array(errors)
    assert np.isfinite(est.theta).all() and np.isfinite(errors).all()
    assert np.linalg.norm(est.theta - theta0) < np.linalg.norm(theta0)
    assert errors.max() <= 2.0 * errors[:10].max()


@pytest.mark.parametrize("normalize", [True, False])
def test_condition_is_the_left_side_of_eq17(normalize):
    """Without a bias, condition(φ) is eq. 17's λ_k φᵀφ with λ_k = λ/(1+φᵀφ) (normalised)
    or λ (the paper's raw law)."""
    est = GradientEstimator(np.zeros((2, 3)), 0.3, normalize=normalize)
    phi = np.array([1.0, -2.0, 3.0])
    pp = 14.0
    expected = (0.3 / (1 + pp) if normalize else 0.3) * pp
    assert est.condition(phi) == pytest.approx(expected)


def test_normalised_condition_is_below_two_for_any_regressor():
    """With λ = 0.5, γ = 0.5 the normalised law's condition stays below 2 for regressors
    from 1e-3 to 1e6 in size (eq. 17 by construction)."""
    est = GradientEstimator(np.zeros((2, 3)), 0.5, bias_gain=0.5)
    for size in 10.0 ** np.arange(-3, 7):
        assert est.condition(np.full(3, size)) < 2


def test_update_returns_the_a_priori_error():
    """update() returns y - Θ̂(k) φ - d̂(k), the error before the step."""
    rng = np.random.default_rng(1)
    est = GradientEstimator(rng.standard_normal((2, 3)), 0.1, bias_gain=0.5)
    est.update(rng.standard_normal(3), rng.standard_normal(2))  # non-zero bias and Θ
    phi, y = rng.standard_normal(3), rng.standard_normal(2)
    expected = y - est.theta @ phi - est.bias
    np.testing.assert_allclose(est.update(phi, y), expected, rtol=1e-14)
    np.testing.assert_allclose(est.predict(phi), est.theta @ phi + est.bias)


def test_normalised_law_converges_on_a_linear_system():
    """With y = Θ_true φ + d and an exciting regressor the normalised law with a bias
    recovers Θ_true and d."""
    rng = np.random.default_rng(7)
    theta, d, phi, y = _synthetic(rng)
    est = GradientEstimator(np.zeros_like(theta), 0.5, bias_gain=0.3)
    for p, yk in zip(phi, y, strict=True):
        est.update(p, yk)
    np.testing.assert_allclose(est.theta, theta, atol=1e-6)
    np.testing.assert_allclose(est.bias, d, atol=1e-6)


@pytest.mark.parametrize("lam, gamma", [(0.5, 0.5), (0.9, 1.0)])
def test_joint_law_converges_for_a_regressor_of_varying_size(lam, gamma):
    """For λ < 1, γ <= 1 (the range the module documents as satisfying eq. 17's analogue)
    the joint Θ-and-bias law converges when |φ| varies between 0.1 and 30 from step to
    step, as the MPC's scaled regressor does between transients and steady tracking."""
    rng = np.random.default_rng(3)
    theta, d, phi, y = _synthetic(rng)
    phi *= np.exp(rng.uniform(np.log(0.1), np.log(30.0), len(phi)))[:, None]
    y = phi @ theta.T + d
    est = GradientEstimator(np.zeros_like(theta), lam, bias_gain=gamma)
    with np.errstate(over="ignore", invalid="ignore"):
        for p, yk in zip(phi, y, strict=True):
            est.update(p, yk)
    np.testing.assert_allclose(est.theta, theta, atol=1e-6)
    np.testing.assert_allclose(est.bias, d, atol=1e-6)


@pytest.mark.parametrize("centre", ["zero", "nonzero"])
def test_projection_keeps_the_estimate_in_the_ball(centre):
    """After every update ‖Θ̂ − Θ0‖_F <= theta_radius, and the projection is active."""
    rng = np.random.default_rng(11)
    theta0 = np.zeros((3, 4)) if centre == "zero" else rng.standard_normal((3, 4))
    radius = 0.25
    est = GradientEstimator(theta0, 1.0, theta_radius=radius)
    target = theta0 + 5.0 * rng.standard_normal((3, 4))  # far outside the ball
    for _ in range(200):
        p = rng.standard_normal(4)
        est.update(p, target @ p)
        assert np.linalg.norm(est.theta - theta0) <= radius * (1 + 1e-12)
    assert est.projections > 0
    assert np.linalg.norm(est.theta - theta0) == pytest.approx(radius)
    np.testing.assert_array_equal(est.theta0, theta0)  # the centre is not moved


def test_bias_is_clipped_to_its_bound():
    """Under a persistent offset the bias saturates at bias_bound and never exceeds it."""
    bound = np.array([0.1, 0.2, 0.05])
    est = GradientEstimator(np.zeros((3, 2)), 0.1, bias_gain=1.0, bias_bound=bound)
    y = np.array([10.0, -10.0, 0.02])
    for _ in range(50):
        est.update(np.zeros(2), y)
        assert np.all(np.abs(est.bias) <= bound)
    np.testing.assert_allclose(est.bias, [0.1, -0.2, 0.02])


def test_reset_restores_the_initial_estimate():
    """reset() goes back to Θ0 and a zero bias."""
    theta0 = np.ones((2, 2))
    est = GradientEstimator(theta0, 0.5, bias_gain=0.5)
    est.update(np.array([1.0, 2.0]), np.array([5.0, -5.0]))
    est.reset()
    np.testing.assert_array_equal(est.theta, theta0)
    np.testing.assert_array_equal(est.bias, 0.0)


@pytest.mark.parametrize("kwargs, field", [
    ({"lam": 0.0}, "lam"), ({"lam": float("nan")}, "lam"), ({"bias_gain": 1.5}, "bias_gain"),
    ({"theta_radius": 0.0}, "theta_radius"), ({"bias_bound": [-1.0, 1.0]}, "bias_bound"),
])
def test_bad_arguments_raise_value_error_naming_them(kwargs, field):
    """A bad gain, radius or bias bound raises ValueError naming the argument."""
    args = {"lam": 0.1, **kwargs}
    lam = args.pop("lam")
    with pytest.raises(ValueError, match=field):
        GradientEstimator(np.zeros((2, 2)), lam, **args)


def test_bad_initial_estimate_is_refused():
    """A Θ0 with NaN raises NonFiniteError; a bias bound of the wrong length DimensionError."""
    with pytest.raises(NonFiniteError, match="theta0"):
        GradientEstimator(np.full((2, 2), np.nan), 0.1)
    with pytest.raises(DimensionError, match="bias_bound"):
        GradientEstimator(np.zeros((2, 2)), 0.1, bias_bound=[1.0, 2.0, 3.0])


def test_mpc_estimator_is_normalised_and_projected(three_link):
    """APRMPC with the paper's estimator runs the normalised law with the settings' λ and
    γ, and its recorded ‖Θ̂ − Θ0‖ stays within the projection radius through a mismatched
    run."""
    ctrl, rec = closed_loop(three_link, "aprmpc", "peer_task",
                            options=(("estimator", "paper"),))
    est = ctrl.estimator
    assert est.normalize and est.lam == ctrl.cfg.lam and est.bias_gain == ctrl.cfg.bias_gain
    assert np.all(rec.estimate_theta_norm[1:] <= est.theta_radius * (1 + 1e-12))
    assert np.all(np.abs(rec.estimate_bias) <= est.bias_bound)
    assert np.any(rec.estimate_bias[-1] != 0)  # it adapted
