"""The reference over the prediction horizon and its inverse-dynamics feedforward.

At a step at time ``t`` the MPC needs ``x_r(t + j Ts)`` for ``j = 0..Np`` and the
feedforward ``u_ff(t + j Ts) = RNEA(q_r, v_r, a_r)`` for ``j = 0..Np-1``. The reference is
evaluated on the sampling grid in blocks (one vectorised call per ``block`` samples) and
the feedforward once per grid point, so a step on the grid costs one RNEA call and hands
out views into the tables; a step off the grid evaluates its own horizon.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ..model.reference import Reference
from ..model.robot import RobotModel


class ReferenceHorizon:
    """Reference and feedforward over a horizon, from tables on the sampling grid.

    Parameters
    ----------
    robot : RobotModel
        Model whose inverse dynamics gives the feedforward.
    reference : Reference
    Ts : float
        Sampling time [s].
    Np : int
        Horizon length (number of inputs).
    block : int
        Grid samples evaluated per vectorised reference call.

    Attributes (after :meth:`update`)
    ----------
    X : ndarray, shape (Np+1, nx)
        ``[q_r; v_r]`` at ``t + j Ts`` (a view: do not modify).
    Acc : ndarray, shape (Np+1, nv)
        ``a_r`` at ``t + j Ts``.
    U : ndarray, shape (Np, nv)
        Feedforward torques [N·m].
    """

    def __init__(self, robot: RobotModel, reference: Reference, Ts: float, Np: int,
                 block: int = 512) -> None:
        self.robot, self.reference, self.Ts, self.Np = robot, reference, Ts, Np
        self.block = max(int(block), Np + 1)
        self.reset()

    def reset(self, t0: float = 0.0) -> None:
        """Forget the tables; the grid starts at ``t0`` [s]."""
        self._t0 = float(t0)
        n = self.robot.nq
        self._X = np.zeros((0, 2 * n))
        self._Acc = np.zeros((0, n))
        self._U = np.zeros((0, n))
        self._u_done = 0  # feedforward computed for grid indices < _u_done

    def _extend(self, upto: int) -> None:
        """Make the tables cover grid indices ``< upto``."""
        have = len(self._X)
        if upto <= have:
            return
        new = max(upto - have, self.block)
        t = self._t0 + self.Ts * np.arange(have, have + new)
        q, v, a = self.reference.sample(t)
        n = self.robot.nq
        X = np.empty((have + new, 2 * n))
        X[:have] = self._X
        X[have:, :n], X[have:, n:] = q, v
        Acc = np.concatenate([self._Acc, a])
        U = np.zeros((have + new, n))
        U[: self._u_done] = self._U[: self._u_done]
        self._X, self._Acc, self._U = X, Acc, U

    def _feedforward(self, upto: int) -> None:
        model, data, n = self.robot.model, self.robot.data, self.robot.nq
        X, Acc, U = self._X, self._Acc, self._U
        for i in range(self._u_done, upto):
            U[i] = pin.rnea(model, data, X[i, :n], X[i, n:], Acc[i])
        self._u_done = max(self._u_done, upto)

    def update(self, t: float) -> None:
        """Point :attr:`X`, :attr:`Acc`, :attr:`U` at the horizon starting at ``t`` [s]."""
        Np, Ts = self.Np, self.Ts
        i = round((t - self._t0) / Ts)
        if i < 0 or abs(t - self._t0 - i * Ts) > 1e-9 * max(1.0, abs(t)):
            self._off_grid(t)
            return
        self._extend(i + Np + 1)
        self._feedforward(i + Np)
        self.X = self._X[i : i + Np + 1]
        self.Acc = self._Acc[i : i + Np + 1]
        self.U = self._U[i : i + Np]

    def _off_grid(self, t: float) -> None:
        Np = self.Np
        q, v, a = self.reference.sample(t + self.Ts * np.arange(Np + 1))
        self.X = np.concatenate([q, v], axis=1)
        self.Acc = a
        model, data = self.robot.model, self.robot.data
        self.U = np.array([pin.rnea(model, data, q[j], v[j], a[j]) for j in range(Np)])
