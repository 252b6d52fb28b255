r"""Linearised MPC, optionally adaptive and tube-robust: the paper's APRMPC and its MPC baseline.

One control step at time ``t`` with measured state ``x``:

1. **Reference horizon** ``x_r(t + jTs)`` and feedforward ``u_ff = RNEA(q_r, v_r, a_r)``
   (:class:`~aprmpc.control.horizon.ReferenceHorizon`, shifted from the previous step).
2. **Estimate** (adaptive only): the error ``e = x - x_r`` measured now updates the
   estimator with the one-step prediction made at the previous step
   (:class:`~aprmpc.control.estimator.GradientEstimator`).
3. **Linearise** the model at ``(x_r(t), u_ff(t))`` with Pinocchio's analytic ABA
   derivatives and **discretise** by zero-order hold, affine term included.
4. **Model**: ``e⁺ = Â e + B̂ δu + D_j + d̂`` with ``Â = A + ΔÂ``, ``B̂ = B + ΔB̂``
   (estimated corrections), ``D_j`` the affine term that carries the linearisation along
   the moving reference, ``d̂`` the estimated bias.
5. **QP** (:class:`~aprmpc.control.condensed_qp.CondensedQP`): condensed, with the state and
   input constraints tightened along the tube (:mod:`aprmpc.control.tube`) and a terminal box
   (:mod:`aprmpc.control.terminal`); warm-started from the shifted previous solution.
6. **Check**: the terminal set is enforced when the previous plan's shifted candidate
   (Theorem 2) ends inside it, otherwise the step is solved without it (status 1, counted);
   a failed QP is retried without the terminal set; if that fails too, the shifted
   previous plan plus the ancillary feedback is applied (the candidate of the paper's
   Theorem 2), and the step is counted. Never NaN.
7. **Apply** ``u = u_ff + δu*(0) + K_f (x - x̄)``; here the nominal initial state is the
   measured one, ``x̄(k|k) = x(k)``, so the ancillary term acts in the tube's
   tightening and in the fallback, where ``x̄`` is the previous prediction.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import asdict, dataclass

import numpy as np

from .._validation import broadcast_vector
from ..model.discretize import ZOHDiscretizer
from .condensed_qp import CondensedQP, QPSettings
from .controller import Controller
from .estimator import GradientEstimator
from .horizon import ReferenceHorizon
from .terminal import lqr, terminal_box
from .tube import tube_halfwidths

QP_OK, QP_RELAXED, QP_FALLBACK = 0, 1, 2


@dataclass
class MPCSettings:
    """Settings of :class:`RobustAdaptiveMPC` (all the choices the paper leaves open).

    Attributes
    ----------
    Np : int
        Prediction horizon (number of inputs); the paper uses 10.
    q_weight, v_weight : float or array_like, shape (nq,)
        Diagonal of ``Q`` on position [1/rad²] and velocity [s²/rad²] errors.
    r_weight : float or array_like, shape (nu,)
        Diagonal of ``R`` on ``δu = u − u_ff`` [1/(N·m)²].
    adaptive : bool
        Run the estimator (APRMPC) or not (MPC baseline).
    lam : float
        The paper's λ: gradient gain of the ``[ΔA ΔB]`` estimate, normalised regressor.
    bias_gain : float
        Gain γ of the bias (affine-term) estimate, in [0, 1].
    theta_radius : float
        Projection radius of the scaled ``[ΔA ΔB]`` estimate, relative to the Frobenius
        norm of the scaled nominal ``[A B]``.
    bias_bound : float
        Bound of the bias as a fraction of the torque limits, mapped through ``|B|``.
    x_scale_q, x_scale_v, u_scale : float
        Regressor scales: 1 unit of the scaled regressor is this many rad, rad/s, and
        this fraction of the torque limit.
    tube : bool
        Tighten constraints by the tube of the error dynamics (APRMPC) or not (MPC).
    w_bound : float or array_like
        Half-widths of the torque disturbance set W [N·m]; a scalar is a fraction of each
        torque limit when ``w_relative``. With adaptation the tube absorbs ``W ⊕ W`` (the
        one-step error of the adapted model, ``w`` minus a bias learnt from past ``w``).
    w_relative : bool
        Read a scalar ``w_bound`` as a fraction of the torque limits.
    feedback : {"velocity", "lqr"}
        Ancillary gain ``K_f``: the paper's velocity-only ``[0 | -diag(J_i ω_f)]`` with the
        effective inertias ``J_i = 1/(M⁻¹)_ii`` at the reference's start, or the LQR gain
        of the terminal weight.
    kf_bandwidth : float
        ``ω_f`` of the velocity-only gain [rad/s].
    terminal_constraint : bool
        Constrain the last predicted error to the terminal box.
    terminal_input_share : float
        Share of the (tightened) torque range the terminal LQR law may use.
    v_limit_share, q_limit_margin : float
        Velocity constraint as a share of the URDF velocity limits; margin kept from
        the URDF position limits [rad].
    qp : QPSettings
    """

    Np: int = 10
    q_weight: float | np.ndarray = 1e4
    v_weight: float | np.ndarray = 1e2
    r_weight: float | np.ndarray = 1e-4
    adaptive: bool = True
    lam: float = 0.01
    bias_gain: float = 0.5
    theta_radius: float = 0.5
    bias_bound: float = 0.5
    x_scale_q: float = 0.01
    x_scale_v: float = 0.1
    u_scale: float = 0.1
    tube: bool = True
    w_bound: float | np.ndarray = 0.01
    w_relative: bool = True
    feedback: str = "velocity"
    kf_bandwidth: float = 20.0
    terminal_constraint: bool = True
    terminal_input_share: float = 0.5
    v_limit_share: float = 1.0
    q_limit_margin: float = 0.0
    qp: QPSettings | None = None

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first bad field."""
        if not (isinstance(self.Np, (int, np.integer)) and self.Np >= 1):
            raise ValueError(f"Np must be an integer >= 1, got {self.Np!r}")
        if not (np.isfinite(self.lam) and 0 < self.lam < 2):
            raise ValueError(f"lam must be in (0, 2) (eq. 17), got {self.lam}")
        if not 0 <= self.bias_gain <= 1:
            raise ValueError(f"bias_gain must be in [0, 1], got {self.bias_gain}")
        if self.feedback not in ("velocity", "lqr"):
            raise ValueError(f"feedback must be 'velocity' or 'lqr', got {self.feedback!r}")
        for name in ("kf_bandwidth", "theta_radius", "x_scale_q", "x_scale_v", "u_scale"):
            val = getattr(self, name)
            if not (np.isfinite(val) and val > 0):
                raise ValueError(f"{name} must be > 0, got {val}")
        wb = np.asarray(self.w_bound, dtype=float)
        if not (np.all(np.isfinite(wb)) and np.all(wb >= 0)):
            raise ValueError(f"w_bound must be finite and >= 0, got {self.w_bound}")
        if not 0 < self.terminal_input_share <= 1:
            raise ValueError("terminal_input_share must be in (0, 1]")


class RobustAdaptiveMPC(Controller):
    """Adaptive, tube-robust linearised MPC on dense ProxQP.

    Parameters
    ----------
    robot : RobotModel
    reference : Reference or callable ``t -> (q_r, v_r, a_r)``
    Ts : float
        Sampling time [s].
    settings : MPCSettings, optional
    **overrides
        Fields of :class:`MPCSettings` to change, e.g. ``Np=20, lam=0.1``.
    """

    name = "aprmpc"

    def __init__(self, robot, reference, Ts=0.01, settings: MPCSettings | None = None,
                 **overrides):
        super().__init__(robot, reference, Ts)
        s = dataclasses.replace(settings) if settings is not None else MPCSettings()
        for key, val in overrides.items():
            if not hasattr(s, key):
                raise TypeError(f"unknown MPC setting {key!r}")
            setattr(s, key, val)
        s.validate()
        self.cfg = s
        n, nx, Np = self.nv, self.nx, s.Np
        self.Np = Np
        self.Q = np.diag(np.concatenate([broadcast_vector(s.q_weight, n, "q_weight"),
                                         broadcast_vector(s.v_weight, n, "v_weight")]))
        self.R = np.diag(broadcast_vector(s.r_weight, n, "r_weight"))
        if np.any(np.diag(self.Q) < 0) or np.any(np.diag(self.R) <= 0):
            raise ValueError("q_weight, v_weight must be >= 0 and r_weight > 0")
        self.horizon = ReferenceHorizon(robot, self.reference, self.Ts, Np)
        self.zoh = ZOHDiscretizer(nx, n, self.Ts)
        self.qp = CondensedQP(nx, n, Np, self.Q, self.R, s.qp or QPSettings())
        wb = np.asarray(s.w_bound, dtype=float)
        self.w_bar = (broadcast_vector(wb, n, "w_bound") * (self.tau_max if s.w_relative
                                                            and wb.ndim == 0 else 1.0))
        self.x_lo = np.concatenate([robot.q_min + s.q_limit_margin, -s.v_limit_share * robot.v_max])
        self.x_hi = np.concatenate([robot.q_max - s.q_limit_margin, s.v_limit_share * robot.v_max])
        self._phi_scale = np.concatenate([np.full(n, 1 / s.x_scale_q), np.full(n, 1 / s.x_scale_v),
                                          1.0 / (s.u_scale * self.tau_max)])
        self.reset()

    # --------------------------------------------------------------- set-up per run
    def reset(self, t0: float = 0.0) -> None:
        """Reset estimator, warm start and terminal/tube ingredients at the reference's
        start ``t0`` (linearised there)."""
        super().reset(t0)
        s, n, nx, Np = self.cfg, self.nv, self.nx, self.Np
        self.horizon.reset(t0)
        self.horizon.update(t0)
        Xr, Uff = self.horizon.X, self.horizon.U
        A_l, B_l = self.robot.linearize(Xr[0, :n], Xr[0, n:], Uff[0], check=False)
        A, B, _ = self.zoh(A_l, B_l)
        A, B = A.copy(), B.copy()
        # ancillary feedback K_f
        H, K_lqr = lqr(A, B, self.Q, self.R)
        if s.feedback == "lqr":
            K_f = K_lqr
        else:
            # effective inertia 1/(M^-1)_ii: with M_ii the coupled arm's velocity loop
            # (eigenvalues of M^-1 diag(M) up to ~7 on the paper's arm) went unstable
            J = 1.0 / np.diag(np.linalg.inv(self.robot.mass_matrix(Xr[0, :n])))
            K_f = np.hstack([np.zeros((n, n)), -np.diag(J * s.kf_bandwidth)])
            rho = float(np.max(np.abs(np.linalg.eigvals((A + B @ K_f)[n:, n:]))))
            if rho >= 1.0:
                raise ValueError(
                    f"the velocity-only ancillary gain is unstable (spectral radius {rho:.3f} "
                    f"of its velocity loop): lower kf_bandwidth ({s.kf_bandwidth} rad/s) or Ts "
                    f"({self.Ts} s), or use feedback='lqr'")
        self.K_f, self.K_lqr, self.H = K_f, K_lqr, H
        self.qp.set_terminal_weight(H)
        # tube tightening
        if s.tube:
            # With adaptation the model's one-step error is w minus a bias learnt from past
            # w, so for w in W it lies in W ⊕ W: the tube absorbs twice the half-widths.
            w_tube = self.w_bar * (2.0 if s.adaptive else 1.0)
            xt, ut = tube_halfwidths(A + B @ K_f, B, w_tube, K_f, Np)
        else:
            xt, ut = np.zeros((Np + 1, nx)), np.zeros((Np + 1, n))
        self.x_tight, self.u_tight = xt, ut
        self._x_lo = self.x_lo + xt[1:]  # (Np, nx), stages 1..Np
        self._x_hi = self.x_hi - xt[1:]
        self._u_hi = self.tau_max - ut[:Np]  # (Np, nu), stages 0..Np-1
        if np.any(self._x_lo >= self._x_hi) or np.any(self._u_hi <= 0):
            raise ValueError("the tube tightening leaves no admissible state or input: "
                             "reduce w_bound or raise the limits")
        u_margin = s.terminal_input_share * self._u_hi[-1]
        v_range = self._x_hi[-1, n:] - self._x_lo[-1, n:]
        x_margin = np.concatenate([np.full(n, np.inf), 0.5 * v_range])
        self.terminal_halfwidth, self.terminal_alpha = terminal_box(H, K_lqr, u_margin, x_margin)
        # estimator on the scaled regressor phi = [e; du] * phi_scale
        theta_nom = np.hstack([A, B]) / self._phi_scale
        bias_bound = np.abs(B) @ (s.bias_bound * self.tau_max)
        self.estimator = GradientEstimator(
            np.zeros((nx, nx + n)), s.lam, normalize=True,
            theta_radius=s.theta_radius * float(np.linalg.norm(theta_nom)),
            bias_gain=s.bias_gain, bias_bound=bias_bound) if s.adaptive else None
        self.qp.reset()
        self._have_prev = False
        self._phi = np.zeros(nx + n)
        self._pred_nom = np.zeros(nx)
        self.last_plan = np.zeros((Np, n))  # last solved plan dU, for the fallback
        self._plan_E = np.zeros((Np, nx))
        self._plan_end = np.zeros(nx)
        self._plan_qp = None
        self._warm = np.zeros(Np * n)
        self._AK_lqr = A + B @ K_lqr
        self._terminal_next = False
        self.timings = np.zeros(len(self.PHASES))
        self._plan_age = Np
        self.fallbacks = 0
        self.relaxations = 0
        self.last_dU = np.zeros(Np * n)

    # --------------------------------------------------------------- the step
    #: names of the phases timed in :attr:`timings` [s] at every step
    PHASES = ("horizon", "estimator", "linearize", "discretize", "qp_update", "qp_solve",
              "output")

    def _step(self, t, x):
        n, nx, Np = self.nv, self.nx, self.Np
        info = self.info
        clock = time.perf_counter
        tm = self.timings
        t0 = clock()
        hz = self.horizon
        hz.update(t)
        Xr, Uff = hz.X, hz.U
        e0 = x - Xr[0]
        t1 = clock()
        # 2. estimator: the prediction of e(k) made at step k-1
        est = self.estimator
        if self._have_prev:
            y = e0 - self._pred_nom
            info.pred_error_nominal = float(np.sqrt(y @ y))
            if est is not None:
                err = est.update(self._phi, y)
                info.pred_error = float(np.sqrt(err @ err))
            else:
                info.pred_error = info.pred_error_nominal
        t2 = clock()
        # 3. linearise at the reference point and discretise with the affine term
        x_r0, u_ff0 = Xr[0], Uff[0]
        A_l, B_l = self.robot.linearize(x_r0[:n], x_r0[n:], u_ff0, check=False)
        c = np.concatenate([x_r0[n:], hz.Acc[0]]) - A_l @ x_r0 - B_l @ u_ff0
        t3 = clock()
        A, B, d0 = self.zoh(A_l, B_l, c)
        t4 = clock()
        D = Xr[:-1] @ A.T + Uff @ B.T + d0 - Xr[1:]  # affine term of each stage
        # one-step nominal prediction of e(k+1) without du (for the next estimator update)
        pred_free = A @ e0 + D[0]
        B_nom = B
        # 4. estimated model
        if est is not None:
            dtheta = est.theta * self._phi_scale
            A = A + dtheta[:, :nx]
            B = B + dtheta[:, nx:]
            D += est.bias
        # 5. QP data
        qp = self.qp
        qp.condense(A, B, D, e0)
        E_free = qp.E_free
        ref_next = Xr[1:].ravel()
        l = self._x_lo.ravel() - ref_next - E_free
        u = self._x_hi.ravel() - ref_next - E_free
        uff = Uff.ravel()
        lb = -self._u_hi.ravel() - uff
        ub = self._u_hi.ravel() - uff
        terminal = self.cfg.terminal_constraint and self._terminal_next
        if terminal:
            bf, Ef = self.terminal_halfwidth, E_free[-nx:]
            lt, ut = l[-nx:].copy(), u[-nx:].copy()
            l[-nx:] = np.maximum(lt, -bf - Ef)
            u[-nx:] = np.minimum(ut, bf - Ef)
        # warm start: the previous plan shifted, ended by the terminal law (Theorem 2)
        warm = self._warm
        warm[:-n] = self.last_dU[n:]
        warm[-n:] = self.K_lqr @ self._plan_end
        t5 = clock()
        ok, iters = qp.solve(l, u, lb, ub, warm)
        status = QP_OK if terminal or not self.cfg.terminal_constraint else QP_RELAXED
        if not ok and terminal:
            l[-nx:], u[-nx:] = lt, ut
            ok, it2 = qp.solve(l, u, lb, ub, warm)
            iters += it2
            status = QP_RELAXED
        t6 = clock()
        if ok:
            dU = qp.x
            du0 = dU[:n]
            self.last_dU[:] = dU
            self.last_plan[:] = dU.reshape(Np, n)
            self._plan_qp = (qp.G, qp.E_free)  # the plan's prediction, evaluated lazily
            self._plan_E = None
            self._plan_age = 0
            info.fallback = False
            e_end = qp.terminal_error(dU)
            self._plan_end = e_end
            # enforce the terminal set next step only if the shifted candidate keeps it
            self._terminal_next = bool(
                (np.abs(self._AK_lqr @ e_end) <= self.terminal_halfwidth).all())
        else:
            du0 = self._fallback(e0)
            status = QP_FALLBACK
            self.fallbacks += 1
            info.fallback = True
            self._terminal_next = False
        self.relaxations += status == QP_RELAXED
        tau = self._clip(u_ff0 + du0)
        du_applied = tau - u_ff0
        # 7. for the next step's estimator update: the nominal one-step prediction
        #    of e(k+1) (ZOH model without the estimate) and the scaled regressor
        self._pred_nom = pred_free + B_nom @ du_applied
        phi = self._phi
        phi[:nx] = e0
        phi[nx:] = du_applied
        phi *= self._phi_scale
        self._have_prev = True
        info.qp_status = status
        info.qp_iter = iters
        t7 = clock()
        tm[0], tm[1], tm[2], tm[3] = t1 - t0, t2 - t1, t3 - t2, t4 - t3
        tm[4], tm[5], tm[6] = t5 - t4, t6 - t5, t7 - t6
        return tau

    def _fallback(self, e0: np.ndarray) -> np.ndarray:
        """Shifted previous plan plus ``K_f (e - ē)`` (paper Theorem 2's candidate)."""
        n = self.nv
        age = self._plan_age + 1
        self._plan_age = age
        E = self.plan_errors()
        if age < self.Np:
            du = self.last_plan[age] + self.K_f @ (e0 - E[age - 1])
        else:  # plan exhausted: terminal LQR law
            du = self.K_lqr @ e0
        self.last_dU[:-n] = self.last_dU[n:]
        self.last_dU[-n:] = self.K_lqr @ self._plan_end
        return du

    def plan_errors(self) -> np.ndarray:
        """Predicted errors ``e(j|k_s) = x(j|k_s) − x_r(j)``, ``j = 1..Np``, of the last
        solved plan (made at step ``k_s``), shape (Np, nx)."""
        if self._plan_E is None:
            G, E_free = self._plan_qp
            self._plan_E = (G @ self.last_plan.ravel() + E_free).reshape(self.Np, self.nx)
        return self._plan_E

    def predicted_states(self) -> np.ndarray:
        """Predicted states ``x(k+j|k)``, ``j = 1..Np``, of the plan solved at the last
        step (valid when that step did not fall back), shape (Np, nx)."""
        return self.plan_errors() + self.horizon.X[1:]

    def settings(self) -> dict:
        cfg = asdict(self.cfg)
        cfg["qp"] = asdict(self.cfg.qp or QPSettings())
        for k, v in cfg.items():
            if isinstance(v, np.ndarray):
                cfg[k] = v.tolist()
        return {**super().settings(), **cfg, "K_f": self.K_f.tolist(),
                "w_bar": self.w_bar.tolist(), "terminal_alpha": self.terminal_alpha}


class APRMPC(RobustAdaptiveMPC):
    """The paper's APRMPC: adaptive estimator + tube-robust MPC (defaults of
    :class:`MPCSettings`)."""

    name = "aprmpc"


class LinearMPC(RobustAdaptiveMPC):
    """The paper's MPC baseline: the same linearised model and QP, no adaptation, no tube."""

    name = "mpc"

    def __init__(self, robot, reference, Ts=0.01, settings=None, **overrides):
        overrides = {"adaptive": False, "tube": False, **overrides}
        super().__init__(robot, reference, Ts, settings, **overrides)
