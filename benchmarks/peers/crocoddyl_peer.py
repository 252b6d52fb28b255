"""Crocoddyl NMPC on the same Pinocchio model: Box-FDDP (Euler or RK4 integrator) and,
where mim-solvers installs, its constrained SQP (CSQP).

The shooting problem has ``Np`` running nodes of ``Ts`` and a terminal node. Each running
node is ``DifferentialActionModelFreeFwdDynamics`` (ABA on the model's Pinocchio model,
full actuation) with the shared cost ``½ w·r²``: state residual ``x − x_r(t + jTs)`` with
weights ``(w_q, w_v)`` (with RK4, at the interval's midpoint: see the code) and control
residual ``u − u_ff(t + jTs)`` with weight ``w_u``;
Crocoddyl integrates the running cost over ``Ts`` (× Ts), so the terminal node's state
weights are ``Ts (w_q, w_v)``: one more stage. Torque limits: the nodes' ``u_lb, u_ub``
for Box-FDDP, control-bound constraints for CSQP. Every step updates the references,
sets ``x0`` and warm starts from the previous solution shifted by one node. At most
``MAXITER`` iterations per step; the problem runs on ``NTHREADS`` OpenMP threads.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from aprmpc.control.controller import Controller

from . import RefHorizon, Task, aba, random_states

MAXITER = 10  # per control step; the solvers stop earlier on their own criteria
NTHREADS = 1


def _rk4(robot, x, u, dt):
    n = robot.nv

    def f(z):
        return np.concatenate([z[n:], aba(robot, z[:n], z[n:], u)])

    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def _euler(robot, x, u, dt):
    """Crocoddyl's (semi-implicit) Euler: v⁺ = v + dt a, q⁺ = q + dt v⁺."""
    n = robot.nv
    a = aba(robot, x[:n], x[n:], u)
    v = x[n:] + dt * a
    return np.concatenate([x[:n] + dt * v, v])


class CrocoddylPeer(Controller):
    """``solver``: "fddp" (crocoddyl.SolverBoxFDDP) or "csqp" (mim_solvers.SolverCSQP);
    ``integrator``: "euler" or "rk4"."""

    def __init__(self, robot, reference, task: Task, solver: str = "fddp",
                 integrator: str = "euler") -> None:
        super().__init__(robot, reference, task.Ts)
        import crocoddyl

        self.task, self.solver_name, self.integrator = task, solver, integrator
        self.name = f"crocoddyl-{solver}-{integrator}"
        n, Np, Ts = robot.nv, task.Np, task.Ts
        self.horizon = RefHorizon(robot, self.reference, Ts, Np)
        # RK4 integrates the running cost over the interval (weights 1/6, 2/6, 2/6, 1/6 at
        # t_j, t_j + Ts/2, t_j + Ts/2, t_j + Ts): a reference held at x_r(t_j) would be
        # tracked Ts/2 late, so its state reference is the interval's midpoint
        self._mid = RefHorizon(robot, self.reference, Ts, Np) if integrator == "rk4" else None
        state = crocoddyl.StateMultibody(robot.model)
        actuation = crocoddyl.ActuationModelFull(state)
        w_x = np.array([task.w_q] * n + [task.w_v] * n)
        self._x_res, self._u_res = [], []
        running = []
        tm = robot.tau_max
        for _ in range(Np):
            costs = crocoddyl.CostModelSum(state, n)
            rx = crocoddyl.ResidualModelState(state, np.zeros(2 * n), n)
            ru = crocoddyl.ResidualModelControl(state, np.zeros(n))
            costs.addCost("x", crocoddyl.CostModelResidual(
                state, crocoddyl.ActivationModelWeightedQuad(w_x), rx), 1.0)
            costs.addCost("u", crocoddyl.CostModelResidual(
                state, crocoddyl.ActivationModelWeightedQuad(np.full(n, task.w_u)), ru), 1.0)
            if solver == "csqp":
                cons = crocoddyl.ConstraintModelManager(state, n)
                cons.addConstraint("tau", crocoddyl.ConstraintModelResidual(
                    state, crocoddyl.ResidualModelControl(state, n), -tm, tm))
                dam = crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, costs,
                                                                      cons)
            else:
                dam = crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, costs)
                dam.u_lb, dam.u_ub = -tm, tm
            iam = self._integrate(crocoddyl, dam, Ts)
            if solver != "csqp":
                iam.u_lb, iam.u_ub = -tm, tm
            running.append(iam)
            self._x_res.append(rx)
            self._u_res.append(ru)
        costs = crocoddyl.CostModelSum(state, n)
        rx = crocoddyl.ResidualModelState(state, np.zeros(2 * n), n)
        costs.addCost("x", crocoddyl.CostModelResidual(
            state, crocoddyl.ActivationModelWeightedQuad(Ts * w_x), rx), 1.0)
        if solver == "csqp":
            dam_t = crocoddyl.DifferentialActionModelFreeFwdDynamics(
                state, actuation, costs, crocoddyl.ConstraintModelManager(state, n))
        else:
            dam_t = crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, costs)
        terminal = self._integrate(crocoddyl, dam_t, 0.0)
        self._x_res.append(rx)
        self.problem = crocoddyl.ShootingProblem(np.zeros(2 * n), running, terminal)
        # Crocoddyl's OpenMP default is one thread per core (2 here): on 10 small nodes and a
        # shared 2-core machine that made the step 5-20x slower (median and p99), see
        # docs/BENCHMARKS.md, so the problem is evaluated on one thread
        self.problem.nthreads = NTHREADS
        if solver == "csqp":
            import mim_solvers

            sol = mim_solvers.SolverCSQP(self.problem)
            sol.termination_tolerance = 1e-6
            sol.eps_abs = 1e-6
            sol.eps_rel = 0.0
            sol.max_qp_iters = 1000
            sol.with_callbacks = False
        else:
            sol = crocoddyl.SolverBoxFDDP(self.problem)
            sol.th_stop = 1e-9
        self.solver = sol
        self._dam = running[0].differential
        self.reset()

    def _integrate(self, crocoddyl, dam, dt):
        if self.integrator == "rk4":
            return crocoddyl.IntegratedActionModelRK(dam, crocoddyl.RKType.four, dt)
        return crocoddyl.IntegratedActionModelEuler(dam, dt)

    def reset(self, t0: float = 0.0) -> None:
        super().reset(t0)
        self.horizon.reset()
        if self._mid is not None:
            self._mid.reset()
        self._xs = None
        self._us = None
        self.solver_failures = 0

    def _step(self, t, x):
        hz = self.horizon
        hz.update(t)
        Np = self.task.Np
        xref = hz.X
        if self._mid is not None:
            self._mid.update(t + 0.5 * self.task.Ts)
            xref = self._mid.X
        for j in range(Np):
            self._x_res[j].reference = xref[j]
        self._x_res[Np].reference = hz.X[Np]
        for j in range(Np):
            self._u_res[j].reference = hz.U[j]
        self.problem.x0 = x
        if self._xs is None:  # first step: the reference and its feedforward
            xs = [x.copy()] + [hz.X[j].copy() for j in range(1, Np + 1)]
            us = [hz.U[j].copy() for j in range(Np)]
        else:  # previous solution shifted by one node
            xs = [x.copy(), *self._xs[2:], self._xs[-1]]
            us = [*self._us[1:], self._us[-1]]
        ok = self.solver.solve(xs, us, MAXITER, False)
        self._xs = [np.array(v) for v in self.solver.xs]
        self._us = [np.array(v) for v in self.solver.us]
        self.info.qp_iter = int(self.solver.iter)
        if not ok and not np.all(np.isfinite(self._us[0])):
            self.solver_failures += 1
            self.info.qp_status = 2
            return self._clip(hz.U[0])
        return self._clip(self._us[0])


def build(robot, reference, task: Task, solver: str = "fddp",
          integrator: str = "euler") -> CrocoddylPeer:
    return CrocoddylPeer(robot, reference, task, solver, integrator)


def check(robot, solver: str = "fddp", integrator: str = "euler", n: int = 100,
          seed: int = 0) -> dict:
    """Crocoddyl's dynamics against Pinocchio's, gravity included: the differential model's
    ``xout`` against ``pinocchio.aba``, its ``Fx, Fu`` against
    ``pinocchio.computeABADerivatives``, and one integrated node's ``xnext`` against the
    same integration scheme applied to ``pinocchio.aba``."""
    import crocoddyl

    peer = CrocoddylPeer(robot, lambda t: (np.zeros(robot.nv),) * 3, Task(), solver,
                         integrator)
    dam = peer._dam
    dd = dam.createData()
    iam = peer.problem.runningModels[0]
    idata = iam.createData()
    data = robot.model.createData()
    Ts = peer.task.Ts
    worst = {"xout": 0.0, "Fx": 0.0, "xnext": 0.0}
    for q, v, tau in random_states(robot, n, seed):
        x = np.concatenate([q, v])
        dam.calc(dd, x, tau)
        dam.calcDiff(dd, x, tau)
        a = aba(robot, q, v, tau)
        scale = max(float(np.max(np.abs(a))), 1e-9)
        worst["xout"] = max(worst["xout"], float(np.max(np.abs(dd.xout - a))) / scale)
        dq, dv, Minv = pin.computeABADerivatives(robot.model, data, q, v, tau)
        ref = np.hstack([dq, dv, Minv])
        ours = np.hstack([dd.Fx, dd.Fu])
        worst["Fx"] = max(worst["Fx"], float(np.max(np.abs(ours - ref))
                                             / max(float(np.max(np.abs(ref))), 1e-9)))
        iam.calc(idata, x, tau)
        step = _rk4 if integrator == "rk4" else _euler
        xn = step(robot, x, tau, Ts)
        worst["xnext"] = max(worst["xnext"], float(np.max(np.abs(idata.xnext - xn))))
    q0 = np.zeros(robot.nv)
    dam.calc(dd, np.zeros(robot.nx), q0)
    fall = {"crocoddyl": np.array(dd.xout).tolist(), "pinocchio": aba(robot, q0, q0, q0).tolist()}
    ok = worst["xout"] < 1e-9 and worst["Fx"] < 1e-8 and worst["xnext"] < 1e-9
    return {"ok": ok, "what": f"crocoddyl {crocoddyl.__version__} on pinocchio {pin.__version__}: "
            f"xout vs aba, (Fx, Fu) vs computeABADerivatives (relative), xnext vs "
            f"{integrator} of aba over Ts (absolute), at {n} random states, gravity included",
            "max_rel_error_xout": worst["xout"], "max_rel_error_derivatives": worst["Fx"],
            "max_abs_error_xnext": worst["xnext"], "free_fall_at_q0": fall}


def versions(solver: str = "fddp") -> dict:
    import crocoddyl

    out = {"crocoddyl": crocoddyl.__version__, "pin": pin.__version__}
    if solver == "csqp":
        import mim_solvers

        out["mim-solvers"] = getattr(mim_solvers, "__version__", "unknown")
    return out
