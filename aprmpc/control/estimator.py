r"""The paper's adaptive estimator (§3, eq. 16) with a normalised, scaled regressor.

The paper's gradient law is :math:`\hat\Theta(k+1) = \hat\Theta(k) + \lambda\, e(k+1)\,
\Phi(k)^\top` with :math:`e(k+1) = y(k+1) - \hat\Theta(k)\Phi(k)`; its Theorem 1 needs
:math:`\lambda \Phi^\top\Phi \le 2 - \alpha` (eq. 17). With the arm's torques of hundreds of
N·m, :math:`\lambda\Phi^\top\Phi \gg 2` for λ = 0.01 and the raw law diverges (see
``normalize=False``). aprmpc therefore

1. **scales** the regressor, ``φ = Φ / s`` (per-entry scales, e.g. 0.01 rad, 0.1 rad/s,
   10 % of the torque limit), and
2. **normalises** the step: :math:`\hat\Theta \mathrel{+}= \lambda\, e\, \varphi^\top /
   (1 + \varphi^\top\varphi)`, so the effective gain :math:`\lambda_k = \lambda/(1+\varphi^\top
   \varphi)` gives :math:`\lambda_k\varphi^\top\varphi < \lambda` and eq. 17 holds by
   construction for every λ < 2 (α = 2 − λ);
3. optionally estimates a **bias** (constant regressor entry) with its own gain γ:
   :math:`\hat d \mathrel{+}= \gamma\, e / (1 + \varphi^\top\varphi)`, the affine term that
   ``Φ = [x; u]`` cannot carry; the joint law is the normalised gradient law with gain
   diag(λ I, γ) on the regressor ``[φ; 1]``, whose eq.-17 analogue
   :math:`(\lambda\varphi^\top\varphi + \gamma)/(1 + \varphi^\top\varphi) < 2` holds for
   λ < 2, γ ≤ 1 (with ``V = ‖Θ̃‖²/λ + ‖d̃‖²/γ``, ``ΔV < 0``);
4. **projects** (Assumption A1): ``‖Θ̂ - Θ₀‖_F ≤ ρ_Θ`` by radial scaling and
   ``|d̂_i| ≤ d_max,i`` by clipping.
"""

from __future__ import annotations

import numpy as np

from .._validation import as_matrix, as_vector


class GradientEstimator:
    """Online gradient estimate of ``y ≈ Θ φ + d``.

    Parameters
    ----------
    theta0 : ndarray, shape (ny, nphi)
        Initial (and projection-centre) parameters ``Θ₀``.
    lam : float
        Gradient gain λ (the paper's λ), > 0.
    normalize : bool
        Divide the step by ``1 + φᵀφ`` (True) or apply the paper's raw law (False).
    theta_radius : float
        Projection radius ``ρ_Θ`` of ``‖Θ̂ - Θ₀‖_F`` (inf: no projection).
    bias_gain : float
        Gain γ of the bias estimate (0: no bias).
    bias_bound : ndarray, shape (ny,), optional
        Bounds ``d_max`` of the bias (inf by default).
    """

    def __init__(self, theta0, lam: float, *, normalize: bool = True,
                 theta_radius: float = np.inf, bias_gain: float = 0.0, bias_bound=None):
        theta0 = np.asarray(theta0, dtype=float)
        self.theta0 = as_matrix(theta0, theta0.shape, "theta0").copy()
        if not (np.isfinite(lam) and lam > 0):
            raise ValueError(f"lam must be > 0, got {lam}")
        if not 0.0 <= bias_gain <= 1.0:
            raise ValueError(f"bias_gain must be in [0, 1], got {bias_gain}")
        if not theta_radius > 0:
            raise ValueError(f"theta_radius must be > 0, got {theta_radius}")
        self.lam, self.normalize = float(lam), bool(normalize)
        self.theta_radius, self.bias_gain = float(theta_radius), float(bias_gain)
        ny = self.theta0.shape[0]
        self.bias_bound = (np.full(ny, np.inf) if bias_bound is None
                           else as_vector(bias_bound, ny, "bias_bound"))
        if np.any(self.bias_bound < 0):
            raise ValueError("bias_bound must be >= 0")
        self._bias_lo = -self.bias_bound
        self._centred = bool(np.any(self.theta0))
        self.reset()

    def reset(self) -> None:
        """Back to ``Θ₀`` and zero bias."""
        self.theta = self.theta0.copy()
        self.bias = np.zeros(self.theta0.shape[0])
        self.projections = 0
        self.last_gain = 0.0

    def predict(self, phi: np.ndarray) -> np.ndarray:
        """``Θ̂ φ + d̂``, shape (ny,)."""
        return self.theta @ phi + self.bias

    def condition(self, phi: np.ndarray) -> float:
        """The left side of eq. 17 for this step (must be < 2): ``(λ φᵀφ + γ)/(1 + φᵀφ)``
        normalised, ``λ φᵀφ + γ`` raw."""
        pp = float(phi @ phi)
        if self.normalize:
            return (self.lam * pp + self.bias_gain) / (1.0 + pp)
        return self.lam * pp + self.bias_gain

    def update(self, phi: np.ndarray, y: np.ndarray) -> np.ndarray:
        """One step of the law with regressor ``φ(k)`` and measurement ``y(k+1)``.

        Returns the a-priori prediction error ``e(k+1) = y - Θ̂(k) φ - d̂(k)``.
        """
        err = y - self.theta @ phi
        err -= self.bias
        pp = float(phi @ phi)
        gain = self.lam / (1.0 + pp) if self.normalize else self.lam
        self.last_gain = gain
        self.theta += np.multiply.outer(gain * err, phi)
        if self.theta_radius < np.inf:
            dev = self.theta - self.theta0 if self._centred else self.theta
            norm = float(np.sqrt(np.vdot(dev, dev)))
            if norm > self.theta_radius:
                dev *= self.theta_radius / norm
                if self._centred:
                    np.add(self.theta0, dev, out=self.theta)
                self.projections += 1
        if self.bias_gain:
            b = self.bias
            b += (self.bias_gain / (1.0 + pp) if self.normalize else self.bias_gain) * err
            np.minimum(b, self.bias_bound, out=b)
            np.maximum(b, self._bias_lo, out=b)
        return err
