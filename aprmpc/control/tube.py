r"""The tube: how far the true error can drift from a prediction, and how much the
constraints are tightened for it.

**Disturbance set.** ``W`` is a box of accelerations, ``|a_w,i| ≤ ā_i`` [rad/s²]: the
assumption is that the one-step residual of the model the QP uses (with its adaptive
estimate) is ``x(k+1) − x̂(k+1|k) = B̃_k a_w(k)`` with ``B̃_k = B_k M_k`` (the effect of an
acceleration held over the sample). Stated in accelerations, the set does not change
with the arm's inertia or configuration, so the same ``W`` holds along the reference and
while the inertial estimate moves; a torque bound ``w̄`` maps into it through
``ā = max_q |M(q)^{-1}| w̄`` (:func:`torque_to_acceleration_bound`).

**Tube.** Under the ancillary law ``δu = K_k e`` (:mod:`~aprmpc.control.ancillary`) the
error obeys ``e⁺ = (Ā + Δ_k) e + (B̃ + ΔB_k) a_w`` with ``Ā`` fixed and Schur, ``Δ_k`` zero
in the velocity rows (by design) and small elsewhere, and ``ΔB_k`` small. A disturbance
entering ``i`` steps before stage ``j`` contributes ``Ā^i B̃ a_w`` (ideal part), so the
predictions are tightened (Chisci, Rossiter & Zappa 2001) by the box hulls

.. math::

    h_{x,j} = \sum_{i<j} |\bar A^i \tilde B|\,\bar a_{eff} + |V|\,\varepsilon,\qquad
    h_{u,j}(K_m) = \sum_{i<j} |K_m \bar A^i \tilde B|\,\bar a_{eff} + |K_m V|\,\varepsilon,

where ``ε`` bounds componentwise, in ``z = V^{-1} e``, what the perturbations add:
``ε = (I − |Λ| − Δ⁺)^{-1}(Δ⁺ z̄ + δ_B)`` with ``Δ⁺ ≥ |V^{-1}Δ_kV|`` entrywise, ``δ_B``
the bound of the part of ``ΔB_k a_w`` outside the range of ``B̃`` and ``z̄`` the ideal tube
in ``z``; the part inside it is an effective acceleration ``|a'| ≤ |B̃_{k,v}/T_s| ā``, so
the ideal sums are taken with that ``ā_eff`` (certified over the reference). Both
sums converge geometrically (``Ā`` is Schur), so the tightening is bounded whatever
``Np`` — ``h_∞`` is an outer box of the minimal robust positively invariant set — and
the sets are nested as recursive feasibility needs (``h_{j+1} = h_j + |Ā^j B̃| ā``).
"""

from __future__ import annotations

import numpy as np

from .ancillary import InertiaShapedGain

#: torque fraction and acceleration cap of the default ``W`` (see :func:`default_w_bound`)
DEFAULT_W_TORQUE_SHARE = 0.02
DEFAULT_W_ACCEL_CAP = 2.0


def default_w_bound(tau_max: np.ndarray, M_home: np.ndarray,
                    share: float = DEFAULT_W_TORQUE_SHARE,
                    cap: float = DEFAULT_W_ACCEL_CAP) -> np.ndarray:
    """Default ``ā`` [rad/s²]: ``share`` of each torque limit over the joint's inertia
    ``M_ii`` at home, capped at ``cap`` (light distal links would otherwise get a set of
    hundreds of rad/s²). Shape (nv,)."""
    return np.minimum(cap, share * tau_max / np.diag(M_home))


def identify_w_bound(accel_residual: np.ndarray, t: np.ndarray | None = None, *,
                     skip: float = 0.5, margin: float = 1.25,
                     floor: float = 1e-6) -> np.ndarray:
    """``ā`` [rad/s²] identified from a calibration run: ``margin`` × the largest one-step
    acceleration residual per joint, after the first ``skip`` seconds.

    The residual is the one the tube's assumption is about (the measured state minus the
    QP model's one-step prediction, with the estimate, mapped to accelerations); an APRMPC
    run records it as ``extras["accel_residual"]``. Pass the result as ``w_bound`` to a
    controller run on the same plant: the tube then covers what that plant did (what it
    did not do — a larger payload, a new disturbance — it need not cover).

    Parameters
    ----------
    accel_residual : ndarray, shape (K, nv)
        Residuals [rad/s²] (rows of NaN or zeros before the first residual are ignored).
    t : ndarray, shape (K,), optional
        Their times [s] (default: every row counts).
    skip : float
        Start-up seconds left out (the start-up transient: at rest behind a moving
        reference the estimate is still learning).
    margin : float
        Factor (≥ 1) on the largest residual.
    floor : float
        Smallest half-width [rad/s²] returned (a joint that never moved).

    Returns
    -------
    ndarray, shape (nv,)
    """
    r = np.asarray(accel_residual, dtype=float)
    if r.ndim != 2 or r.shape[0] == 0:
        raise ValueError(f"accel_residual must have shape (K, nv) with K > 0, got {r.shape}")
    if not margin >= 1.0:
        raise ValueError(f"margin must be >= 1, got {margin}")
    if t is not None:
        t = np.asarray(t, dtype=float)
        if t.shape != (r.shape[0],):
            raise ValueError(f"t must have shape ({r.shape[0]},), got {t.shape}")
        r = r[t >= t[0] + skip]
    r = r[np.all(np.isfinite(r), axis=1)]
    if r.shape[0] == 0:
        raise ValueError(f"accel_residual has no finite sample after skip = {skip} s")
    return np.maximum(margin * np.max(np.abs(r), axis=0), floor)


def torque_to_acceleration_bound(w_torque: np.ndarray, Minv_samples: np.ndarray) -> np.ndarray:
    """``ā = max_k |M_k^{-1}| w̄``: acceleration box covering a torque box ``w̄`` [N·m] at
    every sampled ``M_k^{-1}`` (shape (K, n, n)). Shape (n,)."""
    return np.max(np.abs(Minv_samples) @ w_torque, axis=0)


class TubeTerms:
    """The ideal tube of :class:`~aprmpc.control.ancillary.InertiaShapedGain` for ``ā``.

    Parameters
    ----------
    gain : InertiaShapedGain
    a_bar : ndarray, shape (n,)
        Half-widths of ``W`` [rad/s²].
    tol : float
        The series is summed until ``‖Ā^i‖_∞ < tol`` (the tail is then bounded and added
        to the infinite-horizon terms).

    Attributes
    ----------
    T : ndarray, shape (L, 2n, n)
        ``Ā^i B̃`` for ``i < L``.
    hx : ndarray, shape (L+1, 2n)
        ``Σ_{i<j} |Ā^i B̃| ā`` for ``j = 0..L`` (ideal state tightening of stage ``j``).
    hx_inf : ndarray, shape (2n,)
        Limit of ``hx`` (with the tail bound).
    z_bar : ndarray, shape (2n,)
        ``Σ_i |Λ^i V^{-1} B̃| ā``: the ideal tube in ``z`` coordinates.
    """

    def __init__(self, gain: InertiaShapedGain, a_bar: np.ndarray, tol: float = 1e-10) -> None:
        self.gain = gain
        self.a_bar = a_bar = np.asarray(a_bar, dtype=float)
        A, Bt = gain.A_bar, gain.B_tilde
        lam = float(np.max(np.abs(gain.poles)))
        self.lam = lam
        L = max(1, int(np.ceil(np.log(tol) / np.log(lam)))) if lam > 0 else 1
        self.L = L
        T = np.empty((L, A.shape[0], Bt.shape[1]))
        M = Bt.copy()
        for i in range(L):
            T[i] = M
            M = A @ M
        self.T = T
        terms = np.abs(T) @ a_bar  # (L, 2n)
        self.hx = np.vstack([np.zeros(A.shape[0]), np.cumsum(terms, axis=0)])
        # tail: |Ā^L B̃| ā ≤ ‖Ā^L‖∞ ... geometric in λ (diagonalisable Ā)
        tail = np.abs(gain.V) @ (np.abs(np.linalg.matrix_power(np.diag(gain.poles), L)
                                        @ gain.V_inv @ Bt) @ a_bar) / (1 - lam)
        self.hx_inf = self.hx[-1] + tail
        zt = np.abs(gain.V_inv @ Bt) @ a_bar  # per-step z contribution
        self.z_bar = zt / (1 - np.abs(gain.poles))

    def stage_x(self, N: int) -> np.ndarray:
        """Ideal state tightening of stages ``0..N``, shape (N+1, 2n)."""
        if N <= self.L:
            return self.hx[: N + 1].copy()
        extra = np.repeat(self.hx_inf[None], N - self.L, axis=0)
        return np.vstack([self.hx, extra])

    def input_terms(self, K: np.ndarray, N: int) -> np.ndarray:
        """``Σ_{i<j} |K Ā^i B̃| ā`` for ``j = 0..N`` and, as last row, ``j = ∞``;
        shape (N+2, n)."""
        terms = np.abs(np.einsum("ux,ixw->iuw", K, self.T)) @ self.a_bar  # (L, n)
        csum = np.cumsum(terms, axis=0)
        out = np.zeros((N + 2, K.shape[0]))
        m = min(N, self.L)
        out[1 : m + 1] = csum[:m]
        out[m + 1 : N + 1] = csum[-1]
        tail = np.abs(K @ self.gain.V) @ (np.abs(np.linalg.matrix_power(
            np.diag(self.gain.poles), self.L) @ self.gain.V_inv @ self.gain.B_tilde)
            @ self.a_bar) / (1 - self.lam)
        out[N + 1] = csum[-1] + tail
        return out


def ltv_inflation(z_bar: np.ndarray, lam: np.ndarray, delta_A: np.ndarray,
                  delta_B: np.ndarray) -> np.ndarray:
    """``ε`` (shape (2n,)): componentwise bound, in ``z = V^{-1} e``, of what the
    perturbations add to the ideal tube,
    ``ε = (I − |Λ| − Δ⁺)^{-1} (Δ⁺ z̄ + δ_B)``.

    Parameters
    ----------
    z_bar : ndarray, shape (2n,)
        Bound of the ideal tube in ``z``.
    lam : ndarray, shape (2n,)
        ``|λ_i|`` of the ideal closed loop.
    delta_A : ndarray, shape (2n, 2n)
        Entrywise bound ``Δ⁺ ≥ |V^{-1}(A_K,m − Ā)V|``.
    delta_B : ndarray, shape (2n,)
        Bound of the position-row residual of the disturbance input, in ``z``.

    Raises
    ------
    ValueError
        If ``ρ(|Λ| + Δ⁺) ≥ 1`` (the perturbed closed loop is not certified to contract).
    """
    Mc = np.diag(lam) + delta_A
    rho = float(np.max(np.abs(np.linalg.eigvals(Mc))))
    if rho >= 1.0:
        raise ValueError(
            f"the ancillary closed loop is not certified contractive (ρ(|Λ| + Δ) = {rho:.4f}"
            " >= 1); lower kf_bandwidth or Ts")
    return np.linalg.solve(np.eye(len(lam)) - Mc, delta_A @ z_bar + delta_B)
