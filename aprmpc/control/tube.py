r"""Tube of the error dynamics ``x̃⁺ = (Â + B̂ K_f) x̃ + B̂ ω`` for a bounded torque disturbance.

With ``|ω_i| ≤ ω̄_i`` the error after ``j`` steps lies in the zonotope
:math:`F_j = \bigoplus_{i<j} A_K^i \hat B\, \Omega`, whose box hull has half-widths
:math:`\sum_{i<j} |A_K^i \hat B|\,\bar\omega` (exact for each term). The nominal MPC
tightens its constraints by these sets: ``X̄_j = X ⊖ F_j`` and ``Ū_j = U ⊖ K_f F_j``
(constraint tightening along the tube, Chisci, Rossiter & Zappa 2001). ``F_j`` grows
monotonically towards the minimal robust positively invariant set
:math:`F_\infty` (Raković et al. 2005), of which :func:`mrpi_box` gives an outer box
when ``A_K`` is Schur.
"""

from __future__ import annotations

import numpy as np


def tube_halfwidths(A_K: np.ndarray, Bw: np.ndarray, w_bar: np.ndarray, K: np.ndarray,
                    Np: int) -> tuple[np.ndarray, np.ndarray]:
    """Box half-widths of ``F_j`` and of ``K F_j`` for ``j = 0..Np``.

    Parameters
    ----------
    A_K : ndarray, shape (nx, nx)
        Closed-loop error matrix ``Â + B̂ K_f``.
    Bw : ndarray, shape (nx, nw)
        Disturbance input matrix (``B̂`` for a torque disturbance).
    w_bar : ndarray, shape (nw,)
        Disturbance half-widths.
    K : ndarray, shape (nu, nx)
        Ancillary feedback ``K_f``.
    Np : int

    Returns
    -------
    x_tight : ndarray, shape (Np+1, nx)
    u_tight : ndarray, shape (Np+1, nu)
    """
    nx, nu = A_K.shape[0], K.shape[0]
    x_tight = np.zeros((Np + 1, nx))
    u_tight = np.zeros((Np + 1, nu))
    M = Bw.copy()  # A_K^i Bw
    for j in range(1, Np + 1):
        x_tight[j] = x_tight[j - 1] + np.abs(M) @ w_bar
        u_tight[j] = u_tight[j - 1] + np.abs(K @ M) @ w_bar
        M = A_K @ M
    return x_tight, u_tight


def mrpi_box(A_K: np.ndarray, Bw: np.ndarray, w_bar: np.ndarray, alpha: float = 0.05,
             s_max: int = 10_000) -> tuple[np.ndarray, int]:
    r"""Outer box of the minimal RPI set ``F_∞`` of ``x⁺ = A_K x + Bw ω``, ``|ω| ≤ w̄``.

    Finds the smallest ``s`` with ``‖A_K^s‖_∞ ≤ α`` and returns
    ``box(F_s) + α/(1-α) ‖box(F_s)‖_∞``, which contains ``F_∞`` because
    ``F_∞ = F_s ⊕ A_K^s F_∞`` (Raković et al. 2005, in the ∞-norm).

    Raises
    ------
    ValueError
        If ``A_K`` is not Schur (no bounded RPI set exists), e.g. a velocity-only gain
        leaves the position error integrating.
    """
    rho = max(abs(np.linalg.eigvals(A_K)))
    if rho >= 1.0:
        raise ValueError(f"A_K has spectral radius {rho:.6f} >= 1: no bounded RPI set")
    half = np.zeros(A_K.shape[0])
    M = Bw.copy()
    P = np.eye(A_K.shape[0])
    for s in range(1, s_max + 1):
        half += np.abs(M) @ w_bar
        M = A_K @ M
        P = A_K @ P
        a = np.abs(P).sum(axis=1).max()
        if a <= alpha:
            return half + a / (1.0 - a) * half.max(), s
    raise ValueError(f"‖A_K^s‖ did not fall below {alpha} within {s_max} steps")
