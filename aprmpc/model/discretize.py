r"""Zero-order-hold discretisation of a (possibly affine) continuous linear model.

For :math:`\dot x = A_l x + B_l u + c` with ``u`` and ``c`` held over a sample ``Ts``:

.. math::

    x^+ = A x + B u + d, \quad A = e^{A_l T_s}, \quad
    B = \int_0^{T_s} e^{A_l t}\,dt\, B_l, \quad d = \int_0^{T_s} e^{A_l t}\,dt\, c,

all read off one matrix exponential of the augmented matrix
:math:`\begin{bmatrix} A_l & B_l & c \\ 0 & 0 & 0 \end{bmatrix} T_s`.
"""

from __future__ import annotations

import math

import numpy as np

from .._validation import as_matrix, as_vector
from ..exceptions import DimensionError

# Padé (6, 6) coefficients b_k = (12-k)! 6! / (12! k! (6-k)!)
_PADE6 = (1.0, 1.0 / 2, 5.0 / 44, 1.0 / 66, 1.0 / 792, 1.0 / 15840, 1.0 / 665280)


def expm(M: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring with a (6, 6) Padé approximant.

    Accurate to about machine precision once scaled to ``‖M‖₁ ≤ 0.5`` (the Padé
    truncation error there is below 1e-17 relative). Several times faster than
    ``scipy.linalg.expm`` for the small matrices of a control step.

    Parameters
    ----------
    M : ndarray, shape (n, n)

    Returns
    -------
    ndarray, shape (n, n)
    """
    norm = np.abs(M).sum(axis=0).max()
    s = 0
    if norm > 0.5:
        s = int(np.ceil(np.log2(norm / 0.5)))
        M = M * (0.5**s)
    n = M.shape[0]
    b = _PADE6
    M2 = M @ M
    M4 = M2 @ M2
    M6 = M4 @ M2
    eye = np.eye(n)
    U = M @ (b[1] * eye + b[3] * M2 + b[5] * M4)
    V = b[0] * eye + b[2] * M2 + b[4] * M4 + b[6] * M6
    R = np.linalg.solve(V - U, V + U)
    for _ in range(s):
        R = R @ R
    return R


# Taylor coefficients of phi_1(Y) = sum_j Y^j / (j+1)!, j = 0..15, grouped by four for a
# Paterson-Stockmeyer evaluation: phi_1 = P0 + Y4 (P1 + Y4 (P2 + Y4 P3)).
_PHI1 = np.array([[1.0 / math.factorial(4 * i + k + 1) for k in range(4)] for i in range(4)])


class ZOHDiscretizer:
    r"""Reusable zero-order-hold discretiser for fixed sizes.

    Uses :math:`A = I + \varphi_1(Y) Y`, :math:`[B \; d] = T_s \varphi_1(Y) [B_l \; c]` with
    :math:`Y = A_l T_s` and :math:`\varphi_1(Y) = \sum_j Y^j/(j+1)!` (the top block row of
    the augmented exponential), evaluated by a degree-15 Paterson-Stockmeyer polynomial
    after scaling to :math:`\|Y\|_1 \le 1` (truncation error below 3e-15 relative),
    undone by squaring when needed. About seven small matrix products per call.

    Parameters
    ----------
    nx, nu : int
        State and input sizes.
    Ts : float
        Sampling time [s], > 0.
    """

    def __init__(self, nx: int, nu: int, Ts: float) -> None:
        if not Ts > 0:
            raise ValueError(f"Ts must be > 0, got {Ts}")
        self.nx, self.nu, self.Ts = nx, nu, float(Ts)
        self._eye = np.eye(nx)
        self._S = np.zeros((4, nx, nx))
        self._S[0] = self._eye
        self._F = np.zeros((nx, nx + nu + 1))

    def __call__(
        self, A_l: np.ndarray, B_l: np.ndarray, c: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return ``(A, B, d)`` as new arrays; ``d`` is zero when ``c`` is None."""
        nx, nu = self.nx, self.nu
        F = self._F
        F[:, :nx] = A_l
        F[:, nx : nx + nu] = B_l
        F[:, -1] = 0.0 if c is None else c
        h = self.Ts
        # ||A_l h||_1 <= sqrt(nx) ||A_l h||_F: one cheap call instead of three reductions
        norm = float(np.sqrt(nx * np.vdot(A_l, A_l))) * h
        s = 0
        if norm > 1.0:
            s = int(np.ceil(np.log2(norm)))
            h = h / 2**s
        S = self._S
        np.multiply(A_l, h, out=S[1])
        np.matmul(S[1], S[1], out=S[2])
        np.matmul(S[2], S[1], out=S[3])
        Y4 = S[2] @ S[2]
        P = (_PHI1 @ S.reshape(4, nx * nx)).reshape(4, nx, nx)
        phi = P[2] + Y4 @ P[3]
        phi = P[1] + Y4 @ phi
        phi = P[0] + Y4 @ phi
        top = phi @ F
        top *= h
        top[:, :nx] += self._eye
        # top = [A(h), B(h), d(h)]; double the step s times:
        # A(2h) = A(h)^2, [B d](2h) = A(h) [B d](h) + [B d](h).
        for _ in range(s):
            rest = top[:, nx:]
            top = np.concatenate((top[:, :nx] @ top[:, :nx], top[:, :nx] @ rest + rest), axis=1)
        return top[:, :nx], top[:, nx : nx + nu], top[:, -1]


def discretize(
    A_l: np.ndarray, B_l: np.ndarray, Ts: float, c: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray] | tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation of ``ẋ = A_l x + B_l u (+ c)``.

    Parameters
    ----------
    A_l : ndarray, shape (nx, nx)
    B_l : ndarray, shape (nx, nu)
    Ts : float
        Sampling time [s].
    c : ndarray, shape (nx,), optional
        Affine term of a linearisation taken away from equilibrium,
        ``c = f(x0, u0) - A_l x0 - B_l u0``.

    Returns
    -------
    A : ndarray, shape (nx, nx)
    B : ndarray, shape (nx, nu)
    d : ndarray, shape (nx,)
        Only when ``c`` is given: the discrete affine term, ``x⁺ = A x + B u + d``.
    """
    A_l = np.asarray(A_l, dtype=float)
    if A_l.ndim != 2 or A_l.shape[0] != A_l.shape[1]:
        raise DimensionError(f"A_l must be square, got shape {A_l.shape}")
    nx = A_l.shape[0]
    A_l = as_matrix(A_l, (nx, nx), "A_l")
    B_l = np.asarray(B_l, dtype=float)
    if B_l.ndim != 2 or B_l.shape[0] != nx:
        raise DimensionError(f"B_l must have shape ({nx}, nu), got {B_l.shape}")
    B_l = as_matrix(B_l, B_l.shape, "B_l")
    disc = ZOHDiscretizer(nx, B_l.shape[1], Ts)
    if c is None:
        A, B, _ = disc(A_l, B_l)
        return A.copy(), B.copy()
    A, B, d = disc(A_l, B_l, as_vector(c, nx, "c"))
    return A.copy(), B.copy(), d.copy()
