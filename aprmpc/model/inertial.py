r"""Inertial parameters of the bodies of an arm: the linear-in-parameters form of its dynamics.

The dynamics are linear in the bodies' inertial parameters (Slotine & Li 1987):
``M(q) a + C(q, v) v + G(q) = Y(q, v, a) π``, with Pinocchio's joint-torque regressor
``Y`` (``pinocchio.computeJointTorqueRegressor``, shape (nv, 10·nbodies)) and, per body,
the 10 parameters of ``pinocchio.Inertia.toDynamicParameters()``:

.. math::

    \pi_b = [m,\; m c_x,\; m c_y,\; m c_z,\; I_{xx},\; I_{xy},\; I_{yy},\; I_{xz},\; I_{yz},
    \; I_{zz}]

(mass [kg], first moments [kg·m], rotational inertia about the body frame's origin
[kg·m²]). A parameter vector is *physically consistent* when it is the inertia of a
positive mass distribution, i.e. when its pseudo-inertia matrix

.. math::

    J(\pi_b) = \begin{bmatrix} \tfrac12 \mathrm{tr}(\bar I)\,\mathbb 1 - \bar I & h \\
    h^\top & m \end{bmatrix} \succeq 0

(Wensing, Kim & Slotine 2017); :func:`project_consistent` projects onto the strictly
consistent set ``J ⪰ ε J_scale`` by clipping the eigenvalues of ``J`` (the Frobenius-nearest
such pseudo-inertia, since ``π ↦ J`` is linear and invertible).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

N_PARAMS = 10  #: inertial parameters per body


def body_columns(joint_ids: list[int] | tuple[int, ...]) -> np.ndarray:
    """Column indices of the regressor that belong to the bodies of ``joint_ids``
    (Pinocchio's 1-based joint numbering), shape (10·len(joint_ids),)."""
    return np.concatenate([np.arange(N_PARAMS * (j - 1), N_PARAMS * j) for j in joint_ids])


def body_parameters(model: pin.Model, joint_ids) -> np.ndarray:
    """Stacked parameters ``π`` of the bodies of ``joint_ids``, shape (10·len,)."""
    return np.concatenate([model.inertias[j].toDynamicParameters() for j in joint_ids])


def all_parameters(model: pin.Model) -> np.ndarray:
    """Parameters of every body, in the regressor's column order, shape (10·nbodies,)."""
    return body_parameters(model, range(1, model.njoints))


def set_body_parameters(model: pin.Model, joint_ids, pi: np.ndarray) -> None:
    """Write ``π`` (shape (10·len(joint_ids),)) into ``model.inertias`` (in place)."""
    for k, j in enumerate(joint_ids):
        model.inertias[j] = pin.Inertia.FromDynamicParameters(
            np.ascontiguousarray(pi[N_PARAMS * k : N_PARAMS * (k + 1)]))


def pseudo_inertia(pi_b: np.ndarray) -> np.ndarray:
    """Pseudo-inertia ``J`` (4×4, symmetric) of one body's parameters ``π_b`` (10,)."""
    m, hx, hy, hz, ixx, ixy, iyy, ixz, iyz, izz = pi_b
    inertia = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    J = np.empty((4, 4))
    J[:3, :3] = 0.5 * np.trace(inertia) * np.eye(3) - inertia
    J[:3, 3] = J[3, :3] = (hx, hy, hz)
    J[3, 3] = m
    return J


def from_pseudo_inertia(J: np.ndarray) -> np.ndarray:
    """Inverse of :func:`pseudo_inertia`: the 10 parameters of a pseudo-inertia ``J``."""
    sigma = J[:3, :3]
    inertia = np.trace(sigma) * np.eye(3) - sigma
    return np.array([J[3, 3], J[0, 3], J[1, 3], J[2, 3], inertia[0, 0], inertia[0, 1],
                     inertia[1, 1], inertia[0, 2], inertia[1, 2], inertia[2, 2]])


def consistency_margin(pi_b: np.ndarray) -> float:
    """Smallest eigenvalue of the pseudo-inertia (≥ 0 for a physical body) [kg·m² or kg]."""
    return float(np.linalg.eigvalsh(pseudo_inertia(pi_b))[0])


def project_consistent(pi_b: np.ndarray, eps: float) -> tuple[np.ndarray, bool]:
    """Nearest parameters (in the pseudo-inertia's Frobenius norm) with ``J ⪰ eps·I``.

    Parameters
    ----------
    pi_b : ndarray, shape (10,)
    eps : float
        Smallest eigenvalue kept [mixed units of J: kg·m² and kg]; > 0 keeps the body
        strictly physical (positive mass, positive-definite inertia satisfying the
        triangle inequalities).

    Returns
    -------
    (pi_b, changed) : (ndarray, bool)
    """
    J = pseudo_inertia(pi_b)
    w, V = np.linalg.eigh(J)
    if w[0] >= eps:
        return pi_b, False
    J = (V * np.maximum(w, eps)) @ V.T
    return from_pseudo_inertia(0.5 * (J + J.T)), True


class CholeskyInertia:
    r"""Log-Cholesky coordinates of one body's inertia: every value is physically
    consistent (Rucker & Wensing 2022, "Smooth parameterizations of rigid-body inertia").

    The pseudo-inertia, normalised by a mass ``m_ref`` [kg] and a length ``ℓ`` [m],
    ``J_s = T J T / m_ref`` with ``T = diag(1/ℓ, 1/ℓ, 1/ℓ, 1)``, is written ``J_s = L Lᵀ`` with
    ``L`` lower triangular; the 10 coordinates ``φ`` are the logarithms of ``L``'s diagonal
    and its 6 entries below the diagonal. ``J_s ≻ 0`` for every ``φ``, so the body always has
    positive mass and a positive-definite inertia satisfying the triangle inequalities.

    Parameters
    ----------
    m_ref, length : float
        Normalisation [kg], [m].
    eps : float
        Regularisation added to ``J_s`` when converting a degenerate body (e.g. a thin rod
        with no inertia about its axis) to coordinates.
    """

    _LOWER = ((1, 0), (2, 0), (2, 1), (3, 0), (3, 1), (3, 2))

    def __init__(self, m_ref: float, length: float, eps: float = 1e-6) -> None:
        if not (m_ref > 0 and length > 0):
            raise ValueError(f"m_ref and length must be > 0, got {m_ref}, {length}")
        self.m_ref, self.length, self.eps = float(m_ref), float(length), float(eps)
        ell = self.length
        self._T = np.diag([1 / ell, 1 / ell, 1 / ell, 1.0])
        self._Tinv = np.diag([ell, ell, ell, 1.0])
        # the linear map J -> pi as a (10, 16) matrix
        basis = np.eye(16).reshape(16, 4, 4)
        self._J_to_pi = np.array([from_pseudo_inertia(0.5 * (E + E.T)) for E in basis]).T

    def to_coordinates(self, pi_b: np.ndarray) -> np.ndarray:
        """``φ`` (10,) of the parameters ``π_b`` (regularised by ``eps`` if degenerate)."""
        J_s = self._T @ pseudo_inertia(pi_b) @ self._T / self.m_ref
        w, V = np.linalg.eigh(0.5 * (J_s + J_s.T))
        J_s = (V * np.maximum(w, 0.0)) @ V.T + self.eps * np.eye(4)
        L = np.linalg.cholesky(J_s)
        return np.concatenate([np.log(np.diag(L)), [L[i, j] for i, j in self._LOWER]])

    def parameters(self, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(π_b, ∂π_b/∂φ)``: the parameters (10,) and their Jacobian (10, 10)."""
        L = np.diag(np.exp(phi[:4]))
        for k, (i, j) in enumerate(self._LOWER):
            L[i, j] = phi[4 + k]
        dL = np.zeros((10, 4, 4))
        for i in range(4):
            dL[i, i, i] = L[i, i]
        for k, (i, j) in enumerate(self._LOWER):
            dL[4 + k, i, j] = 1.0
        S = self.m_ref * self._Tinv  # J = S J_s Tinv with J_s = L L^T
        J = S @ (L @ L.T) @ self._Tinv
        dJ = np.einsum("ab,kbc,cd,de->kae", S, dL, L.T, self._Tinv)
        dJ = dJ + dJ.transpose(0, 2, 1)
        pi = self._J_to_pi @ J.reshape(16)
        dpi = self._J_to_pi @ dJ.reshape(10, 16).T
        return pi, dpi
