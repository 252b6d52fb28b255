r"""Terminal ingredients of the MPC (paper Assumption A2, Chisci et al. 2001): a terminal
set that is admissible and robustly invariant for the affine, time-varying error model
under the ancillary law, and a terminal weight for which the cost decreases.

**Terminal law.** Beyond the horizon the candidate of Theorem 2 applies
``δu = K_m e + v_m`` (:mod:`~aprmpc.control.model_table`): the ancillary gain plus the
correction that cancels the velocity part of the model's affine term ``D_m``; what is
left, ``D'_m``, is of order ``T_s³``.

**Terminal set.** ``X_f = {e : |V^{-1} e| ≤ β}``, a box in the eigen-coordinates
``z = V^{-1} e`` of the ideal closed loop ``Ā = V Λ V^{-1}``. It is robustly invariant
(Chisci's ``A_K X_f ⊕ A_K^{N} W ⊆ X_f``, with the affine term) when, for every component,

.. math::

    (I - |\Lambda| - \Delta^+)\,\beta \;\ge\; (|\Lambda| + \Delta^+)\,c + d,
    \qquad c = |\Lambda|^{N-1} |V^{-1}\tilde B|\,\bar a_{eff} + \varepsilon,

(componentwise) with ``Δ⁺`` the certified deviation of the true closed loops from ``Ā``,
``ε`` the tube's inflation and ``d ≥ |V^{-1} D'_m|``; it is admissible when ``|V| β`` fits
in the state set tightened for stage ``N`` around every reference point, and
``|K_m V| β + |u_m + v_m| + b̄_T`` in the tightened torque range (``b̄_T``: the bias the set
is made admissible for; a step with a larger bias estimate does not enforce it).
:func:`terminal_set` takes the largest admissible invariant ``β`` (two small LPs) and
raises, naming the joint and the setting to change, when there is none.

**Terminal weight.** ``H = γ H₀`` with ``H₀ = ρ^{-2} Āᵀ H₀ Ā + Q + K̄ᵀ R K̄`` (``ρ`` halfway
between the slowest pole and 1) and the smallest ``γ ≥ 1``
such that ``(A_m + B_m K_m)ᵀ H (A_m + B_m K_m) − H + Q + K_mᵀ R K_m ⪯ 0`` at every checked
reference point (A2 with the terminal law of the candidate). :func:`lqr` (the DARE at one
point) is kept for the option ``terminal_weight="lqr"``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..exceptions import InfeasibleSettings
from .ancillary import InertiaShapedGain


def lqr(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray):
    """Discrete LQR: ``(H, K)`` with ``u = K x`` and ``H`` the DARE solution."""
    H = scipy.linalg.solve_discrete_are(A, B, Q, R)
    H = 0.5 * (H + H.T)
    K = -np.linalg.solve(R + B.T @ H @ B, B.T @ H @ A)
    return H, K


def riccati_residual(A, B, Q, R, H, K) -> float:
    """Largest eigenvalue of ``(A+BK)ᵀH(A+BK) − H + Q + KᵀRK`` (≤ 0 means A2 holds)."""
    AK = A + B @ K
    S = AK.T @ H @ AK - H + Q + K.T @ R @ K
    return float(np.max(np.linalg.eigvalsh(0.5 * (S + S.T))))


def ancillary_terminal_weight(gain: InertiaShapedGain, Q: np.ndarray, R: np.ndarray,
                              K_samples: np.ndarray, AK_samples: np.ndarray
                              ) -> tuple[np.ndarray, float]:
    """``(H, γ)``: terminal weight satisfying A2 for the ancillary law at every sample.

    Parameters
    ----------
    K_samples : ndarray, shape (S, n, 2n)
    AK_samples : ndarray, shape (S, 2n, 2n)
        Gains and closed loops ``A_m + B_m K_m`` at the checked reference points.
    """
    K0 = K_samples[0]
    # the Lyapunov equation of Ā/ρ with ρ between max|λ| and 1 leaves a decrease of
    # (1 − ρ²) H₀ beyond the stage cost, which the true loops' small deviations from Ā
    # cannot eat up whatever the scale of R (with ρ = 1 they did, for large R)
    rho = 0.5 * (1.0 + float(np.max(np.abs(gain.poles))))
    H0 = scipy.linalg.solve_discrete_lyapunov(gain.A_bar.T / rho, Q + K0.T @ R @ K0)
    H0 = 0.5 * (H0 + H0.T)
    gamma = 1.0
    for K, AK in zip(K_samples, AK_samples, strict=True):
        decrease = H0 - AK.T @ H0 @ AK
        decrease = 0.5 * (decrease + decrease.T)
        stage = Q + K.T @ R @ K
        w, V = np.linalg.eigh(decrease)
        if w[0] <= 0:
            raise InfeasibleSettings(
                "the ancillary closed loop does not decrease the Lyapunov weight at a "
                "checked reference point; lower kf_bandwidth or Ts, or use "
                "terminal_weight='lqr'")
        Wh = V / np.sqrt(w)
        gamma = max(gamma, float(np.max(np.linalg.eigvalsh(Wh.T @ stage @ Wh))))
    return gamma * H0, gamma


@dataclass
class TerminalSet:
    """``X_f = {e : |V^{-1} e| ≤ β}``.

    Attributes
    ----------
    V_inv : ndarray, shape (2n, 2n)
        Rows of the terminal constraint.
    beta : ndarray, shape (2n,)
        Half-widths in ``z`` coordinates.
    beta_min : ndarray, shape (2n,)
        ``(I − |Λ| − Δ⁺)^{-1}((|Λ| + Δ⁺)c + d)``: the fixed point of the invariance
        condition, the smallest invariant box for the certified disturbance.
    extent : ndarray, shape (2n,)
        ``|V| β``: half-widths of the set's box hull in ``e`` [rad, rad/s].
    """

    V_inv: np.ndarray
    beta: np.ndarray
    beta_min: np.ndarray
    extent: np.ndarray

    def contains(self, e: np.ndarray, tol: float = 1e-9) -> bool:
        """Whether the error ``e`` (shape (2n,)) lies in the set."""
        return bool(np.all(np.abs(self.V_inv @ e) <= self.beta + tol))


def invariance_gap(gain: InertiaShapedGain, c: np.ndarray, d: np.ndarray,
                   delta_A: np.ndarray, beta: np.ndarray) -> np.ndarray:
    """``(I − |Λ| − Δ⁺) β − (|Λ| + Δ⁺) c − d``, shape (2n,): ≥ 0 componentwise iff the
    box ``β`` is robustly invariant."""
    lam = np.abs(gain.poles)
    Mc = np.diag(lam) + delta_A
    return beta - Mc @ beta - Mc @ c - d


def terminal_set(gain: InertiaShapedGain, c: np.ndarray, d: np.ndarray,
                 delta_A: np.ndarray, state_margin: np.ndarray, KV_abs: np.ndarray,
                 input_margin: np.ndarray, share: float = 0.9,
                 slack: float = 0.25) -> TerminalSet:
    """The largest admissible, robustly invariant terminal box (two small LPs).

    First the largest common size ``τ`` (``β = τ 1``), then, keeping ``β ≥ τ 1``, the
    largest ``Σ β_i``, subject to: invariance (:func:`invariance_gap` ≥ 0), the state
    margins ``|V| β ≤ share·state_margin`` and the torque margins
    ``|K_m V| β ≤ share·input_margin_m`` at every checked point.

    Parameters
    ----------
    c, d : ndarray, shape (2n,)
        Disturbance and affine-residual terms of the invariance condition (``z`` units).
    delta_A : ndarray, shape (2n, 2n)
        Certified ``Δ⁺ ≥ |V^{-1}(A_K,m − Ā)V|``.
    state_margin : ndarray, shape (2n,)
        Room for ``|e|`` around every checked reference point at stage ``N`` [rad, rad/s]
        (``inf`` where unbounded).
    KV_abs : ndarray, shape (S, n, 2n)
        ``|K_m V|`` at the checked points.
    input_margin : ndarray, shape (S, n)
        Torque left for ``|K_m e|`` at the checked points [N·m].
    share : float
        Fraction of the margins used (slack for the points not checked).
    slack : float
        Fraction of each component's contraction ``(1 − |λ_i|) β_i`` kept free in the
        invariance condition, for what the nonlinear arm adds to the linear image (checked
        by the controller).

    Raises
    ------
    InfeasibleSettings
        No admissible set is invariant; the message names the joint and the margins.
    """
    from scipy.optimize import linprog

    n, nx = gain.n, 2 * gain.n
    lam = np.abs(gain.poles)
    Mc = np.diag(lam) + delta_A
    rhs_inv = Mc @ c + d
    if np.any(state_margin <= 0) or np.any(input_margin <= 0):
        low = np.concatenate([state_margin, input_margin.min(axis=0)])
        i = int(np.argmin(low))
        what = ("position", "velocity", "torque")[0 if i < n else 1 if i < nx else 2]
        raise InfeasibleSettings(
            f"joint {i % n + 1}: the reference leaves no {what} margin for a terminal set "
            f"after the tube's tightening ({low[i]:.3g}); reduce w_bound or bias_bound, or "
            "raise q_limit_margin/the joint's limits")
    V_abs = np.abs(gain.V)
    big = 1e6
    reserve = slack * np.diag(1.0 - lam)
    rows = [np.hstack([-(np.eye(nx) - Mc - reserve), np.zeros((nx, 1))])]  # invariance
    rhs = [-rhs_inv]
    fin = np.isfinite(state_margin)
    rows.append(np.hstack([V_abs[fin], np.zeros((int(fin.sum()), 1))]))
    rhs.append(share * state_margin[fin])
    A_in = KV_abs.reshape(-1, nx)
    rows.append(np.hstack([A_in, np.zeros((A_in.shape[0], 1))]))
    rhs.append(share * input_margin.reshape(-1))
    rows.append(np.hstack([-np.eye(nx), np.ones((nx, 1))]))  # tau <= beta_i
    rhs.append(np.zeros(nx))
    A_ub, b_ub = np.vstack(rows), np.concatenate(rhs)
    bounds = [(0, big)] * nx + [(0, big)]
    cost = np.zeros(nx + 1)
    cost[-1] = -1.0
    res = linprog(cost, A_ub=A_ub, b_ub=b_ub, bounds=bounds, method="highs")
    if res.status != 0:
        # diagnose: the largest admissible box without invariance, and its shortfall
        res2 = linprog(cost, A_ub=A_ub[nx:], b_ub=b_ub[nx:], bounds=bounds, method="highs")
        beta = res2.x[:nx] if res2.status == 0 else np.zeros(nx)
        gap = invariance_gap(gain, c, d, delta_A, beta)
        i = int(np.argmin(gap))
        raise InfeasibleSettings(
            f"joint {i % n + 1}: no admissible terminal set is invariant (the largest "
            f"admissible one misses invariance by {-gap[i]:.3g} in z coordinates); reduce "
            "w_bound or bias_bound, raise kf_bandwidth or the horizon Np")
    tau = res.x[-1]
    bounds2 = [(0.999 * tau, big)] * nx + [(0, 0)]
    cost2 = np.concatenate([-np.ones(nx), [0.0]])
    res2 = linprog(cost2, A_ub=A_ub, b_ub=b_ub, bounds=bounds2, method="highs")
    beta = res2.x[:nx] if res2.status == 0 else res.x[:nx]
    return TerminalSet(V_inv=gain.V_inv, beta=beta,
                       beta_min=np.linalg.solve(np.eye(nx) - Mc, rhs_inv),
                       extent=V_abs @ beta)
