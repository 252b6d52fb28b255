"""qpmpc: linear time-variant MPC (``qpmpc.MPCProblem`` + ``qpmpc.solve_mpc``) on
qpsolvers' ProxQP backend.

The model is the arm linearised along the reference, one node per sample: at node j,
Pinocchio's ABA derivatives at ``(x_r(t_j), u_ff(t_j))`` discretised by zero-order hold
with the affine term (the same ZOH as aprmpc's), in error coordinates
``e = x − x_r``, ``δu = u − u_ff``:
``e_{j+1} = A_j e_j + B_j δu_j + D_j``. Successive steps share all nodes but the last, so
one linearisation per step is new (as in aprmpc). qpmpc has no affine term and scalar
weights, so its state is ``z = [S e; 1]`` with ``S = diag(1, √(w_v/w_q))`` (a scalar
weight ``w_q`` on ``z`` is the shared diagonal weight on ``e``) and the constant 1
carrying ``D_j``. The objective is scaled like aprmpc's (input weight 1, state weight
``w_q / w_u``) so that ProxQP's absolute tolerance means the same thing; qpmpc's stage
cost on ``x_0..x_{N−1}`` plus its terminal cost on ``x_N`` with the same weight is the
shared cost. Torque limits ``−τ_max ≤ u_ff + δu ≤ τ_max`` are qpmpc's per-step input
inequalities. Every step builds the problem, solves it through qpmpc's public API with
``solver="proxqp"``, ``eps_abs = 1e-6`` (aprmpc's) and the previous plan shifted as
``initvals``.
"""

from __future__ import annotations

import numpy as np

from aprmpc.control.controller import Controller
from aprmpc.model.discretize import ZOHDiscretizer

from . import RefHorizon, Task, check_linear_model

EPS_ABS = 1e-6


class QpmpcPeer(Controller):
    name = "qpmpc"

    def __init__(self, robot, reference, task: Task) -> None:
        super().__init__(robot, reference, task.Ts)
        import qpmpc

        self._qpmpc = qpmpc
        self.task = task
        n, Np = robot.nv, task.Np
        self.horizon = RefHorizon(robot, self.reference, task.Ts, Np)
        self.zoh = ZOHDiscretizer(2 * n, n, task.Ts)
        self._data = robot.model.createData()
        s = np.concatenate([np.ones(n), np.full(n, np.sqrt(task.w_v / task.w_q))])
        self._S, self._Sinv = s, 1.0 / s
        self.w_x = task.w_q / task.w_u
        self.w_u = 1.0
        self._eye_neg = np.vstack([np.eye(n), -np.eye(n)])
        self._target = np.zeros((Np, 2 * n + 1))
        self._target[:, -1] = 1.0
        self._goal = np.zeros(2 * n + 1)
        self._goal[-1] = 1.0
        self.reset()

    def reset(self, t0: float = 0.0) -> None:
        super().reset(t0)
        self.horizon.reset()
        self._nodes = []  # cached (A, B, d) of the nodes, oldest first
        self._t_nodes = None
        self._warm = None
        self.solver_failures = 0

    def _node(self, x_r, a_r, u_ff):
        n = self.nv
        A_l, B_l = self.robot.linearize(x_r[:n], x_r[n:], u_ff, check=False)
        c = np.concatenate([x_r[n:], a_r]) - A_l @ x_r - B_l @ u_ff
        A, B, d = self.zoh(A_l, B_l, c)
        return A.copy(), B.copy(), d.copy()

    def _acc(self, t):
        return self.reference(t)[2]

    def _step(self, t, x):
        n, Np, Ts = self.nv, self.task.Np, self.Ts
        hz = self.horizon
        hz.update(t)
        X, U = hz.X, hz.U
        if self._t_nodes is not None and abs(t - self._t_nodes - Ts) < 1e-9:
            self._nodes.pop(0)
            j = Np - 1
            self._nodes.append(self._node(X[j], self._acc(t + j * Ts), U[j]))
        else:
            self._nodes = [self._node(X[j], self._acc(t + j * Ts), U[j]) for j in range(Np)]
        self._t_nodes = t
        S, Sinv = self._S, self._Sinv
        As, Bs, ineq = [], [], []
        tm = self.tau_max
        for j, (A, B, d) in enumerate(self._nodes):
            D = A @ X[j] + B @ U[j] + d - X[j + 1]
            Az = np.zeros((2 * n + 1, 2 * n + 1))
            Az[:-1, :-1] = (S[:, None] * A) * Sinv[None, :]
            Az[:-1, -1] = S * D
            Az[-1, -1] = 1.0
            Bz = np.zeros((2 * n + 1, n))
            Bz[:-1] = S[:, None] * B
            As.append(Az)
            Bs.append(Bz)
            ineq.append(np.concatenate([tm - U[j], tm + U[j]]))
        z0 = np.concatenate([S * (x - X[0]), [1.0]])
        problem = self._qpmpc.MPCProblem(
            transition_state_matrix=As, transition_input_matrix=Bs,
            ineq_state_matrix=None, ineq_input_matrix=self._eye_neg, ineq_vector=ineq,
            nb_timesteps=Np, terminal_cost_weight=self.w_x, stage_state_cost_weight=self.w_x,
            stage_input_cost_weight=self.w_u, initial_state=z0, goal_state=self._goal,
            target_states=self._target)
        plan = self._qpmpc.solve_mpc(problem, solver="proxqp", initvals=self._warm,
                                     eps_abs=EPS_ABS, eps_rel=0.0, backend="dense")
        if plan.is_empty:
            self.solver_failures += 1
            self.info.qp_status = 2
            self._warm = None
            return self._clip(U[0])
        dU = plan.inputs
        self._warm = np.concatenate([dU[1:].ravel(), dU[-1]])
        self.info.qp_status = 0
        return self._clip(U[0] + dU[0])


def build(robot, reference, task: Task) -> QpmpcPeer:
    return QpmpcPeer(robot, reference, task)


def check(robot, reference=None) -> dict:
    """qpmpc takes the matrices it is given: check the linearisation they come from."""
    zoh = ZOHDiscretizer(robot.nx, robot.nv, Task.Ts)
    return check_linear_model(robot, lambda q, v, tau: robot.linearize(q, v, tau),
                              lambda A_l, B_l, c: zoh(A_l, B_l, c), reference=reference)


def versions() -> dict:
    from importlib import metadata

    return {"qpmpc": metadata.version("qpmpc"), "qpsolvers": metadata.version("qpsolvers")}
