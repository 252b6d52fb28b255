r"""The ancillary gain of the tube: an inertia-shaped feedback that makes the error dynamics
the same fixed, decoupled, Schur matrix at every linearisation.

For a discretised linearisation ``e⁺ = A e + B δu`` of an arm, with ``e = [e_q; e_v]``,
the velocity rows of ``B`` (``B_v ≈ T_s M(q)^{-1}``) are invertible. The gain

.. math::

    K = B_v^{-1} (\bar A_v - A_v), \qquad \bar A_v = [\,-\alpha I \;\; (1-\beta) I\,]

makes the velocity rows of ``A + B K`` exactly ``Ā_v`` whatever the inertia, the gravity
stiffness ``∂a/∂q`` or the damping ``∂a/∂v`` at that point (it is computed torque in
linearised, sampled form). For the double integrator of unit inertia the closed loop is
then exactly ``Ā = I_n ⊗ A₂`` per joint,

.. math::

    A_2 = \begin{bmatrix} 1 - T_s\alpha/2 & T_s(1-\beta/2) \\ -\alpha & 1-\beta \end{bmatrix},
    \qquad \alpha = \frac{(1-z_1)(1-z_2)}{T_s},\quad
    \beta = 2 - \frac{(1-z_1)(1-z_2)}{2} - z_1 - z_2,

with eigenvalues ``z_i = exp(−ω_i T_s)``; for a real arm the position rows differ from
``Ā`` by terms of order ``T_s^3 ‖∂a/∂x‖``, which :mod:`aprmpc.control.tube` bounds and
absorbs. Distinct real poles make ``A₂`` diagonalisable with real eigenvectors ``V``, in
whose coordinates ``z = V^{-1} e`` the closed loop is diagonal: boxes in ``z`` are
contracted by ``max z_i`` per step, which gives the terminal set.
"""

from __future__ import annotations

import numpy as np


def default_bandwidth(Np: int, Ts: float, floor: float = 20.0) -> float:
    """Default ``ω₁`` [rad/s] of the ancillary loop: ``floor``, or ``1/((Np − 1) T_s)`` when
    larger, so the loop contracts a disturbance by at least ``e`` before it reaches the
    terminal set (the terminal set must absorb ``|Λ|^{Np−1}`` of it: with 20 rad/s at
    ``Np = 5``, ``T_s = 10 ms`` that is 0.45 of it, and on the xArm7, Z1 and TALOS arm no
    box is then both invariant for the nonlinear arm and large enough)."""
    span = (int(Np) - 1) * float(Ts)
    return float(floor) if span <= 0 else max(float(floor), 1.0 / span)


class InertiaShapedGain:
    """Design of the ancillary gain for ``n`` joints at sampling time ``Ts``.

    Parameters
    ----------
    n : int
        Number of joints.
    Ts : float
        Sampling time [s].
    bandwidth : float
        ``ω₁`` [rad/s], the slower closed-loop pole.
    ratio : float
        ``ω₂ / ω₁`` (> 1: distinct real poles).

    Attributes
    ----------
    A2 : ndarray, shape (2, 2)
        Per-joint closed loop ``[[e_q], [e_v]]⁺ = A₂ [e_q; e_v]``.
    A_bar : ndarray, shape (2n, 2n)
        Ideal closed loop of all joints (``e = [e_q; e_v]`` ordering).
    B_tilde : ndarray, shape (2n, n)
        Ideal input of an acceleration ``a`` held over a sample, ``[T_s²/2 I; T_s I]``.
    V, V_inv : ndarray, shape (2n, 2n)
        Eigenvectors of ``Ā`` (columns scaled to unit max of ``|e_q|, |e_v|/ω₁``) and inverse.
    poles : ndarray, shape (2n,)
        Eigenvalue of each column of ``V``.
    """

    def __init__(self, n: int, Ts: float, bandwidth: float = 20.0, ratio: float = 2.0) -> None:
        if not (np.isfinite(bandwidth) and bandwidth > 0):
            raise ValueError(f"kf_bandwidth must be > 0 rad/s, got {bandwidth}")
        if not (np.isfinite(ratio) and ratio > 1.0):
            raise ValueError(f"kf_ratio must be > 1 (distinct poles), got {ratio}")
        self.n, self.Ts = n, float(Ts)
        self.bandwidth, self.ratio = float(bandwidth), float(ratio)
        z1, z2 = np.exp(-bandwidth * Ts), np.exp(-bandwidth * ratio * Ts)
        self.z = (float(z1), float(z2))
        alpha = (1 - z1) * (1 - z2) / Ts
        beta = 2 - (1 - z1) * (1 - z2) / 2 - z1 - z2
        self.alpha, self.beta = float(alpha), float(beta)
        eye = np.eye(n)
        self.Av_target = np.hstack([-alpha * eye, (1 - beta) * eye])
        self.A2 = np.array([[1 - Ts * alpha / 2, Ts * (1 - beta / 2)], [-alpha, 1 - beta]])
        self.A_bar = _per_joint(self.A2, n)
        self.B_tilde = np.vstack([0.5 * Ts * Ts * eye, Ts * eye])
        lam, V2 = np.linalg.eig(self.A2)
        order = np.argsort(-lam.real)
        lam, V2 = lam.real[order], V2.real[:, order]
        V2 = V2 / np.maximum(np.abs(V2[0]), np.abs(V2[1]) / bandwidth)
        self.poles2 = lam
        self.V = _per_joint(V2, n)
        self.V_inv = _per_joint(np.linalg.inv(V2), n)
        self.poles = np.concatenate([np.full(n, lam[0]), np.full(n, lam[1])])

    def gain(self, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        """``K`` (shape (n, 2n)) for the discretised model ``(A, B)``."""
        n = self.n
        return np.linalg.solve(B[n:], self.Av_target - A[n:])

    def spectral_radius(self, A: np.ndarray, B: np.ndarray, K: np.ndarray) -> float:
        """``ρ(A + B K)``."""
        return float(np.max(np.abs(np.linalg.eigvals(A + B @ K))))


def _per_joint(M2: np.ndarray, n: int) -> np.ndarray:
    """The (2n, 2n) matrix acting as the 2×2 ``M2`` on each joint's ``(e_q,i, e_v,i)``."""
    return np.kron(M2, np.eye(n))
