"""The reference over the prediction horizon and its inverse-dynamics feedforward.

At a step at time ``t`` the MPC needs ``x_r(t + j Ts)`` for ``j = 0..Np`` and the
feedforward ``u_ff(t + j Ts) = RNEA(q_r, v_r, a_r)`` for ``j = 0..Np-1``. Successive steps
share all but one sample, so the buffers are shifted and only the new end is evaluated.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .reference import Reference
from .robot import RobotModel


class ReferenceHorizon:
    """Buffers of the reference and feedforward over a horizon.

    Parameters
    ----------
    robot : RobotModel
        Model whose inverse dynamics gives the feedforward.
    reference : Reference
    Ts : float
        Sampling time [s].
    Np : int
        Horizon length (number of inputs).

    Attributes
    ----------
    X : ndarray, shape (Np+1, nx)
        ``[q_r; v_r]`` at ``t + j Ts``.
    Acc : ndarray, shape (Np+1, nv)
        ``a_r`` at ``t + j Ts``.
    U : ndarray, shape (Np, nv)
        Feedforward torques [N·m].
    """

    def __init__(self, robot: RobotModel, reference: Reference, Ts: float, Np: int) -> None:
        self.robot, self.reference, self.Ts, self.Np = robot, reference, Ts, Np
        n = robot.nq
        self.X = np.zeros((Np + 1, 2 * n))
        self.Acc = np.zeros((Np + 1, n))
        self.U = np.zeros((Np, n))
        self._offsets = Ts * np.arange(Np + 1)
        self._t = None

    def reset(self) -> None:
        """Forget the cached horizon."""
        self._t = None

    def update(self, t: float) -> None:
        """Fill the buffers for a step at time ``t`` [s]."""
        n, Np, Ts = self.robot.nq, self.Np, self.Ts
        model, data = self.robot.model, self.robot.data
        if self._t is not None and abs(t - self._t - Ts) < 1e-9 * max(1.0, abs(t)):
            self.X[:-1] = self.X[1:]
            self.Acc[:-1] = self.Acc[1:]
            self.U[:-1] = self.U[1:]
            q, v, a = self.reference(t + Np * Ts)
            self.X[-1, :n], self.X[-1, n:], self.Acc[-1] = q, v, a
            j = Np - 1
            self.U[j] = pin.rnea(model, data, self.X[j, :n], self.X[j, n:], self.Acc[j])
        else:
            q, v, a = self.reference.sample(t + self._offsets)
            self.X[:, :n], self.X[:, n:], self.Acc[:] = q, v, a
            for j in range(Np):
                self.U[j] = pin.rnea(model, data, q[j], v[j], a[j])
        self._t = t
