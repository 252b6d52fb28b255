"""TinyMPC: ADMM MPC on a fixed linear error model (its design: an LTI model whose
Riccati recursion is cached once).

The model is the arm linearised once, at the reference's start ``(x_r(0), u_ff(0))``
(Pinocchio's ABA derivatives, zero-order hold, the same as aprmpc's), in error coordinates
``e = x − x_r``, ``δu = u − u_ff``: ``e⁺ = A e + B δu``. TinyMPC needs diagonal ``Q, R``:
the shared weights, scaled like aprmpc's objective (``R = I``,
``Q = diag(w_q, w_v) / w_u``); its terminal cost is its own infinite-horizon Riccati
matrix. ``N = Np + 1`` knot points (Np inputs). Each step sets ``x0 = e`` and the input
bounds ``−τ_max − u_ff ≤ δu ≤ τ_max − u_ff`` along the horizon; TinyMPC warm starts its
ADMM iterates from the previous solve by itself. (Its C++ core prints "Solver converged
in N iterations" to stdout at every solve; ``benchmarks/peers.py`` points file
descriptor 1 at /dev/null while it runs.)
"""

from __future__ import annotations

import numpy as np

from aprmpc.control.controller import Controller
from aprmpc.model.discretize import ZOHDiscretizer

from . import RefHorizon, Task, check_linear_model

#: ADMM penalty (TinyMPC's default). Tried once on the task over {1, 10, 1e2, 1e3, 1e4}:
#: the RMSE grows with rho (tail RMSE nominal 3.0e-5 at 1, 1.8e-4 at 1e2, 1.0e-3 at 1e4) at
#: about the same step time; see docs/BENCHMARKS.md. The scaled problem has R = I.
RHO = 1.0
SETTINGS = {"abs_pri_tol": 1e-4, "abs_dua_tol": 1e-4, "max_iter": 100, "check_termination": 1}


class TinyMPCPeer(Controller):
    name = "tinympc"

    def __init__(self, robot, reference, task: Task, rho: float = RHO,
                 settings: dict | None = None) -> None:
        super().__init__(robot, reference, task.Ts)
        import tinympc

        self.task = task
        n, Np = robot.nv, task.Np
        self.horizon = RefHorizon(robot, self.reference, task.Ts, Np)
        self.horizon.update(0.0)
        x_r, u_ff = self.horizon.X[0], self.horizon.U[0]
        A_l, B_l = robot.linearize(x_r[:n], x_r[n:], u_ff)
        A, B, _ = ZOHDiscretizer(2 * n, n, task.Ts)(A_l, B_l)
        self.A, self.B = np.array(A), np.array(B)
        Q = np.diag(np.concatenate([np.full(n, task.w_q), np.full(n, task.w_v)]) / task.w_u)
        R = np.eye(n)
        self.solver = tinympc.TinyMPC()
        self.solver.setup(self.A, self.B, Q, R, Np + 1, rho=rho, **(settings or SETTINGS))
        self._u_min = np.zeros((n, Np))
        self._u_max = np.zeros((n, Np))
        self.reset()

    def reset(self, t0: float = 0.0) -> None:
        super().reset(t0)
        self.horizon.reset()

    def _step(self, t, x):
        hz = self.horizon
        hz.update(t)
        Np = self.task.Np
        U = hz.U[:Np].T
        tm = self.tau_max[:, None]
        np.subtract(-tm, U, out=self._u_min)
        np.subtract(tm, U, out=self._u_max)
        s = self.solver
        s.set_x0(x - hz.X[0])
        s.set_bound_constraints(None, None, self._u_min, self._u_max)
        sol = s.solve()
        res = s._solver.solution  # iteration count and flag (not in solve()'s dict)
        self.info.qp_iter = int(res.iter)
        self.info.qp_status = 0 if res.solved else 1
        du = np.asarray(sol["controls"]).ravel()
        return self._clip(hz.U[0] + du)


def build(robot, reference, task: Task) -> TinyMPCPeer:
    return TinyMPCPeer(robot, reference, task)


def check(robot, reference=None) -> dict:
    """TinyMPC takes the matrices it is given: check the linearisation they come from."""
    zoh = ZOHDiscretizer(robot.nx, robot.nv, Task.Ts)
    return check_linear_model(robot, lambda q, v, tau: robot.linearize(q, v, tau),
                              lambda A_l, B_l, c: zoh(A_l, B_l, c), reference=reference)


def versions() -> dict:
    from importlib import metadata

    return {"tinympc": metadata.version("tinympc")}
