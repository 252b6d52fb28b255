"""do-mpc: nonlinear MPC on CasADi + IPOPT with the hand-written arm of :mod:`.arm_casadi`.

Continuous-time model ``[q̇; q̈] = [dq; f(q, dq, τ)]``, discretised by do-mpc's default
orthogonal collocation (Radau, degree 2, one element per interval) over ``Np`` intervals of
``Ts``; the reference ``q_r, v_r`` and the feedforward ``u_ff`` enter as time-varying
parameters. Stage cost (do-mpc sums it over the intervals, no ``dt``):
``w_q‖q − q_r‖² + w_v‖dq − v_r‖² + w_u‖τ − u_ff‖²``; terminal: the same state terms.
No ``rterm`` (no Δu penalty: the shared cost has none). Torque bounds ±τ_max. do-mpc warm
starts IPOPT from its previous solution; its history logging is kept lean
(no Lagrange multipliers, no full solution) so the step time is the solve's.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from aprmpc.control.controller import Controller

from . import RefHorizon, Task

NAME = "do-mpc NMPC (CasADi + IPOPT)"


class DoMPCPeer(Controller):
    name = "do-mpc"

    def __init__(self, robot, reference, task: Task, form: str = "implicit",
                 ipopt: dict | None = None) -> None:
        super().__init__(robot, reference, task.Ts)
        import do_mpc

        from .arm_casadi import forward_dynamics, inverse_dynamics

        self.task, self.form = task, form
        n = robot.nv
        model = do_mpc.model.Model("continuous", "SX")
        q = model.set_variable("_x", "q", (n, 1))
        dq = model.set_variable("_x", "dq", (n, 1))
        tau = model.set_variable("_u", "tau", (n, 1))
        q_r = model.set_variable("_tvp", "q_r", (n, 1))
        v_r = model.set_variable("_tvp", "v_r", (n, 1))
        u_ff = model.set_variable("_tvp", "u_ff", (n, 1))
        model.set_rhs("q", dq)
        if form == "explicit":  # q̈ = M⁻¹(τ − h): an ODE, but a heavy exact Hessian
            model.set_rhs("dq", forward_dynamics()(q, dq, tau))
        else:  # q̈ as an algebraic state with M(q) q̈ + h(q, q̇) − τ = 0 (a DAE)
            ddq = model.set_variable("_z", "ddq", (n, 1))
            model.set_rhs("dq", ddq)
            model.set_alg("dynamics", inverse_dynamics()(q, dq, ddq) - tau)
        model.setup()
        mpc = do_mpc.controller.MPC(model)
        s = mpc.settings
        s.n_horizon = task.Np
        s.t_step = task.Ts
        s.n_robust = 0
        s.store_full_solution = False
        s.store_lagr_multiplier = False
        s.store_solver_stats = ["success", "iter_count"]
        s.supress_ipopt_output()
        s.nlpsol_opts.update(ipopt or {})
        eq, ev, eu = q - q_r, dq - v_r, tau - u_ff
        state_cost = task.w_q * (eq.T @ eq) + task.w_v * (ev.T @ ev)
        mpc.set_objective(mterm=state_cost, lterm=state_cost + task.w_u * (eu.T @ eu))
        tm = robot.tau_max
        mpc.bounds["lower", "_u", "tau"] = -tm
        mpc.bounds["upper", "_u", "tau"] = tm
        self._tvp = mpc.get_tvp_template()
        self.horizon = RefHorizon(robot, self.reference, task.Ts, task.Np)
        self._flat_ok = False
        self._flat_ok = self._check_flat_layout()
        mpc.set_tvp_fun(self._tvp_fun)
        mpc.setup()
        self.mpc = mpc
        self.reset()

    def _tvp_fun(self, t_now):
        """do-mpc's time-varying parameters over the horizon. Filling the template field
        by field costs about 0.2 ms per field through casadi's struct indexing, so after
        checking once that the flat layout is ``[q_r; v_r; u_ff]`` per node, the whole
        vector is written at once."""
        hz = self.horizon
        hz.update(float(np.asarray(t_now).ravel()[0]))
        tvp = self._tvp
        if self._flat_ok:
            tvp.master = ca.DM(np.hstack([hz.X, hz.U]).ravel())
            return tvp
        n = self.nv
        for k in range(self.task.Np + 1):
            tvp["_tvp", k, "q_r"] = hz.X[k, :n]
            tvp["_tvp", k, "v_r"] = hz.X[k, n:]
            tvp["_tvp", k, "u_ff"] = hz.U[k]
        return tvp

    def _check_flat_layout(self) -> bool:
        hz = self.horizon
        hz.reset()
        self._flat_ok = False
        slow = np.array(self._tvp_fun(0.37).master).ravel().copy()
        flat = np.hstack([hz.X, hz.U]).ravel()
        hz.reset()
        return slow.shape == flat.shape and bool(np.array_equal(slow, flat))

    def reset(self, t0: float = 0.0) -> None:
        super().reset(t0)
        self.horizon.reset()
        mpc = self.mpc
        mpc.reset_history()
        mpc.t0 = t0
        q_r = self.reference(t0)[0]
        mpc.x0 = np.concatenate([q_r, np.zeros(self.nv)])
        mpc.set_initial_guess()
        self.solver_failures = 0

    def _step(self, t, x):
        mpc = self.mpc
        mpc.t0 = t
        u = np.asarray(mpc.make_step(x)).ravel()
        stats = mpc.solver_stats
        self.info.qp_iter = int(stats.get("iter_count", 0))
        if not stats.get("success", True):
            self.solver_failures += 1
            self.info.qp_status = 2
        else:
            self.info.qp_status = 0
        return self._clip(u)


def build(robot, reference, task: Task) -> DoMPCPeer:
    return DoMPCPeer(robot, reference, task)


def check(robot) -> dict:
    from .arm_casadi import check as check_arm

    return check_arm(robot)


def versions() -> dict:
    import casadi
    import do_mpc

    return {"do-mpc": do_mpc.__version__, "casadi": casadi.__version__}
