r"""Terminal ingredients of the MPC (paper Assumption A2).

``H`` solves the discrete algebraic Riccati equation of ``(Â, B̂, Q, R)`` and ``K`` is the
matching LQR gain, so :math:`(\hat A + \hat BK)^\top H (\hat A + \hat BK) - H + Q + K^\top RK = 0`
(A2 with equality). The level set :math:`\{e : e^\top H e \le \alpha\}` is invariant under
``K``; α is the largest value for which ``K e`` and ``e`` stay inside given margins. The
QP takes a box inscribed in that ellipsoid as its terminal constraint.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg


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


def terminal_box(H: np.ndarray, K: np.ndarray, u_margin: np.ndarray,
                 x_margin: np.ndarray) -> tuple[np.ndarray, float]:
    """Half-widths of a box inside the invariant, admissible ellipsoid ``eᵀHe ≤ α``.

    Parameters
    ----------
    H : ndarray, shape (nx, nx)
    K : ndarray, shape (nu, nx)
    u_margin : ndarray, shape (nu,)
        ``|K e|_i`` must stay below this [N·m].
    x_margin : ndarray, shape (nx,)
        ``|e_i|`` must stay below this (inf for no bound).

    Returns
    -------
    b : ndarray, shape (nx,)
        Box half-widths with ``bᵀ|H|b = α`` (so the box lies in the ellipsoid).
    alpha : float
    """
    Hinv = np.linalg.inv(H)
    rows = np.vstack([K, np.eye(H.shape[0])])
    margins = np.concatenate([u_margin, x_margin])
    spread = np.einsum("ij,jk,ik->i", rows, Hinv, rows)  # c H^-1 c^T per row
    finite = np.isfinite(margins)
    alpha = float(np.min(margins[finite] ** 2 / spread[finite]))
    beta = 1.0 / np.sqrt(np.diag(H))
    scale = np.sqrt(alpha / (beta @ np.abs(H) @ beta))
    return scale * beta, alpha
