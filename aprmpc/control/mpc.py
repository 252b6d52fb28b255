r"""Linearised MPC along the reference, optionally adaptive and tube-robust: APRMPC, the
offset-free MPC and the paper's MPC baseline.

One control step at grid time ``t_k`` with measured state ``x``:

1. **Estimate** (adaptive only): the sample ``x(k−1) → x(k)`` under the torque applied at
   ``k−1`` updates the estimator — the arm's inertial parameters and a torque bias
   (:class:`~aprmpc.control.inertial_estimator.InertialEstimator`, default), a bias alone
   (offset-free MPC), or the paper's ``[ΔA ΔB]`` gradient law
   (:class:`~aprmpc.control.estimator.GradientEstimator`). A new inertial estimate is
   written into the controller's own Pinocchio model, so the feedforward and every
   linearisation use it. A joint whose sensor holds its last value (a stale measurement,
   :class:`~aprmpc.control.controller.Controller`) is replaced by the model's prediction,
   and the estimator and the residual check pause over the samples into and out of it.
2. **Model along the reference** (:class:`~aprmpc.control.model_table.ModelTable`): the
   stage models ``e_{j+1} = A_j e_j + B_j δu_j + D_j`` of the linearisations at the
   (projected) reference points ``k .. k+Np``, one new entry per step, and the
   feedforward ``u_ff = RNEA_π̂(q_r, v_r, a_r) + b̂``.
3. **QP** (:class:`~aprmpc.control.condensed_qp.CondensedQP`): condensed, state and input
   constraints tightened along the tube (:mod:`~aprmpc.control.tube`), the terminal set
   (:mod:`~aprmpc.control.terminal`), warm-started at Theorem 2's candidate (the shifted
   plan ended by the terminal law).
4. **Check**: the terminal set is enforced once the previous plan ended inside it (then,
   with the residual in ``W``, the candidate keeps it feasible); a QP that fails with it is
   re-solved without it (a relaxation, counted); a QP that fails without it is re-solved
   with exact-penalty soft state constraints; only if that fails too the candidate of
   Theorem 2 — the shifted plan plus the ancillary feedback — is applied (counted).
5. **Apply** ``τ = clip(u_ff(k) + δu*(0))`` and predict ``x(k+1)`` for the next step's
   residual check (``residual ∈ B̃ W`` is the tube's assumption; exits are counted).

The nominal state is re-initialised at the measurement (Chisci, Rossiter & Zappa 2001):
the ancillary law acts in the tightening, in the candidate (warm start and fallback) and
in the terminal law, which is where the recursive-feasibility argument uses it.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import asdict, dataclass

import numpy as np

from .._validation import broadcast_vector
from ..exceptions import InfeasibleSettings
from ..model.inertial import set_body_parameters
from ..model.reference import ProjectedReference
from . import hotpath
from .ancillary import InertiaShapedGain, default_bandwidth
from .condensed_qp import INF, CondensedQP, QPSettings
from .controller import Controller
from .estimator import GradientEstimator
from .hotpath import BACKENDS
from .hotpath import attach as attach_backend
from .inertial_estimator import GUARD_ACCEL, BodyBlock, InertialEstimator, PayloadBlock
from .model_table import ModelTable
from .terminal import ancillary_terminal_weight, lqr, terminal_set
from .tube import TubeTerms, default_w_bound, ltv_inflation, torque_to_acceleration_bound

logger = logging.getLogger(__name__)

QP_OK, QP_RELAXED, QP_FALLBACK, QP_SOFT = 0, 1, 2, 3
ESTIMATORS = ("physical", "bias", "paper", "none")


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
        Input weight. With ``r_per_inertia`` (default) it weighs ``δu_i / M_ii`` — the
        acceleration the torque correction causes [s⁴/rad²] — so every joint and every arm
        gets the same closed-loop bandwidth: ``R = diag(r_weight / M_ii²)`` with ``M`` at
        the reference's start. Otherwise ``R = diag(r_weight)`` [1/(N·m)²].
    r_per_inertia : bool
        See ``r_weight``.
    estimator : {"physical", "bias", "paper", "none"}
        ``physical``: inertial parameters of the bodies in ``adapt`` plus a torque bias
        (RLS with forgetting, physically consistent); ``bias``: the torque bias alone
        (offset-free MPC); ``paper``: the paper's eq.-16 gradient law on ``[ΔA ΔB]`` (with
        ``lam``, ``bias_gain``, ...); ``none``: no adaptation.
    adapt : "payload", "payload_com", "last", "all" or tuple of int
        What adapts: a point-mass payload at the end-effector frame (its mass; with
        ``payload_com`` also its centre of mass), or all 10 inertial parameters of the last link,
        of every link, or of the given ones (Pinocchio joint indices, 1-based), in
        log-Cholesky coordinates (:mod:`~aprmpc.control.inertial_estimator`).
    param_memory, change_memory : float
        Forgetting memories [s] of the parameters: while nothing changes, and for half a
        second after a change is detected (a jump of the residual's energy).
    change_reset : bool
        At a detected change also reset the parameters' covariance to their prior
        (covariance resetting), so the estimate follows a payload picked up or released
        within a few samples instead of about a second, the bias held meanwhile. Off by
        default: it makes the 2 s after a pick-up 1.8-4.2x more accurate on eleven arms,
        but those after a release 1.2-1.6x less on two of them (docs/ARCHITECTURE.md).
    bias_bandwidth : float
        Bandwidth ``ω_b`` [rad/s] of the bias filter.
    bias_order : {1, 2, 3}
        Order of the bias model: a random walk, a ramp (the bias and its rate), a
        parabola (:func:`~aprmpc.control.inertial_estimator.polynomial_filter`).
    bias : bool
        Estimate the torque bias (with ``estimator="physical"``).
    bias_guard : bool
        Switch the bias off for the rest of the run when it rings at a resonance the model
        lacks (an elastic joint; :mod:`~aprmpc.control.inertial_estimator`, *the bias
        guard*).
    bias_guard_hold : float
        How long [s] the bias must ring at ``√2 ×`` the guard's threshold before the guard
        trips (less when it rings harder; :mod:`~aprmpc.control.inertial_estimator`).
    guard_detune : float
        Factor on the input weight ``R`` once the bias guard trips (1: keep it). A bias
        that rings says the arm has dynamics the model lacks near the loop's bandwidth (an
        elastic joint, an unmodelled delay); the MPC's own feedback rings there too. ``R``
        sets that bandwidth with the terminal weight, which follows it (the ancillary
        cost-to-go with the new ``R``): the position loop's median bandwidth at the
        reference's start is 26–32 rad/s at the defaults and 18–27 rad/s at ten times
        ``R`` on the campaign's arms (``(q/r)^{1/4}`` alone would say 32 → 18; the terminal
        weight holds part of the ancillary loop's 20–40 rad/s). The tube, the terminal set
        and every constraint stay as certified (they depend on the ancillary law, not on
        ``R``). How the default was chosen, and the variants that measured worse:
        docs/ARCHITECTURE.md, *the bias guard*.
    bias_bound : float
        Bound of the bias estimate, as a fraction of each torque limit.
    mass_prior : float
        Prior standard deviation of the payload's mass (or the mass scale of an adapted
        link beyond its nominal mass), as a fraction of the arm's total mass (how big a
        payload is plausible).
    lam, bias_gain, theta_radius, x_scale_q, x_scale_v, u_scale : float
        The paper's estimator (``estimator="paper"``): λ of eq. 16 on the normalised,
        scaled regressor, the gain γ of its bias, the projection radius, and the regressor
        scales (rad, rad/s, fraction of the torque limit).
    tube : bool
        Tighten the constraints by the tube of the error dynamics (APRMPC) or not.
    w_bound : float or array_like or None
        Half-widths ``ā`` of the disturbance set ``W`` [rad/s²] (a box of accelerations,
        see :mod:`~aprmpc.control.tube`); None: the default of
        :func:`~aprmpc.control.tube.default_w_bound`.
    w_torque : float or array_like or None
        A torque box [N·m] to use instead, mapped to accelerations over the reference.
    kf_bandwidth, kf_ratio : float
        Poles ``ω₁`` [rad/s] and ``ω₂ = ratio·ω₁`` of the ancillary closed loop; None:
        :func:`~aprmpc.control.ancillary.default_bandwidth` (20 rad/s, more for horizons
        shorter than 50 ms so the loop contracts by ``e`` over the horizon).
    terminal_constraint : bool
        Constrain the last predicted error to the terminal set.
    terminal_weight : {"ancillary", "lqr"}
        Terminal weight: A2 for the ancillary terminal law along the reference, or the DARE
        at the reference's start.
    terminal_share : float
        Fraction of the largest admissible terminal set used.
    terminal_bias : float
        Bias (fraction of each torque limit) for which the terminal set is admissible;
        a step whose bias estimate exceeds it does not enforce the terminal set (counted
        as a relaxation): the set's torque margin is then not guaranteed.
    certify_horizon : float
        Length [s] of the reference over which the tube, the terminal set and the
        reference's admissibility are checked at ``reset()``; later samples are checked as
        they enter the horizon and counted in ``certificate_violations``.
    v_limit_share, q_limit_margin : float
        Velocity constraint as a share of the URDF velocity limits; margin kept from the
        URDF position limits [rad].
    reference_projection : bool
        Bend the reference smoothly inside the position limits tightened by the tube and
        the terminal set (:class:`~aprmpc.model.reference.ProjectedReference`).
    projection_blend : float
        Width [rad] of that bend.
    terminal_position : float
        Room [rad] kept for the terminal set's positions between the projected reference
        and the tightened position limits (capped at a tenth of each joint's range).
    soft_constraints : bool
        When the hard QP fails, retry with exact-penalty soft state constraints before
        falling back to the candidate.
    braking : bool
        Constrain each joint's speed towards a position limit to what it can brake from
        (``v + c q`` rows, see ``_make_qp``), so the state constraints stay feasible
        whatever the reference does.
    refresh_tol : float
        Recompute the model rows already in the horizon when the inertial estimate moved
        by more than this fraction of its bodies' mass (and length) scales since they were
        computed.
    measurement_delay : int
        Known measurement delay [whole samples], compensated by a predictor on the
        controller's model (:mod:`~aprmpc.control.timing`).
    actuator_lag : float or array_like, shape (nv,)
        Known first-order actuator time constant per joint [s], compensated by inverting
        it (:mod:`~aprmpc.control.timing`).
    sensor_noise_q, sensor_noise_v : float or array_like, shape (nv,), or "auto"
        Known std of the measurement noise in position [rad] and velocity [rad/s]: the QP
        and the estimator get the state of an observer on the controller's (adapted) model
        instead of the measurement (:mod:`~aprmpc.control.observer`). 0: none. ``"auto"``
        (both): estimated from the measurements (:mod:`~aprmpc.control.noise_estimator`).
    backend : {"auto", "cpp", "python"}
        Where the control step runs: the compiled hot path (:mod:`~aprmpc.control.hotpath`,
        the same computation in one C++ call) or this module's Python step (the reference);
        ``auto`` takes C++ when it is built for this environment and supports the settings.
    qp : QPSettings
    """

    Np: int = 10
    q_weight: float | np.ndarray = 1e4
    v_weight: float | np.ndarray = 1e2
    r_weight: float | np.ndarray = 0.01
    r_per_inertia: bool = True
    estimator: str = "physical"
    adapt: str | tuple = "payload"
    param_memory: float = 3.0
    change_memory: float = 0.2
    change_reset: bool = False
    bias_bandwidth: float = 20.0
    bias_order: int = 2
    bias: bool = True
    bias_guard: bool = True
    bias_guard_hold: float = 0.75
    guard_detune: float = 10.0
    bias_bound: float = 0.25
    mass_prior: float = 0.5
    lam: float = 0.01
    bias_gain: float = 0.5
    theta_radius: float = 0.5
    x_scale_q: float = 0.01
    x_scale_v: float = 0.1
    u_scale: float = 0.1
    tube: bool = True
    w_bound: float | np.ndarray | None = None
    w_torque: float | np.ndarray | None = None
    kf_bandwidth: float | None = None
    kf_ratio: float = 2.0
    terminal_constraint: bool = True
    terminal_weight: str = "ancillary"
    terminal_share: float = 0.9
    terminal_bias: float = 0.05
    certify_horizon: float = 10.0
    v_limit_share: float = 1.0
    q_limit_margin: float = 0.0
    reference_projection: bool = True
    projection_blend: float = 0.05
    terminal_position: float = 0.01
    soft_constraints: bool = True
    braking: bool = True
    refresh_tol: float = 0.02
    measurement_delay: int = 0
    actuator_lag: float | np.ndarray = 0.0
    sensor_noise_q: float | np.ndarray | str = 0.0
    sensor_noise_v: float | np.ndarray | str = 0.0
    backend: str = "auto"
    qp: QPSettings | None = None

    @property
    def estimates_bias(self) -> bool:
        """Whether the controller estimates a torque bias (the bias estimator alone, or
        with the physical parameters and ``bias`` on)."""
        return self.estimator == "bias" or (self.estimator == "physical" and self.bias)

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first bad field."""
        if not (isinstance(self.Np, (int, np.integer)) and self.Np >= 1):
            raise ValueError(f"Np must be an integer >= 1, got {self.Np!r}")
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {ESTIMATORS}, got {self.estimator!r}")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        if not (np.isfinite(self.lam) and 0 < self.lam < 2):
            raise ValueError(f"lam must be in (0, 2) (eq. 17), got {self.lam}")
        if not 0 <= self.bias_gain <= 1:
            raise ValueError(f"bias_gain must be in [0, 1], got {self.bias_gain}")
        if self.terminal_weight not in ("ancillary", "lqr"):
            raise ValueError("terminal_weight must be 'ancillary' or 'lqr', "
                             f"got {self.terminal_weight!r}")
        if self.kf_bandwidth is not None and not (np.isfinite(self.kf_bandwidth)
                                                  and self.kf_bandwidth > 0):
            raise ValueError(f"kf_bandwidth must be > 0, got {self.kf_bandwidth}")
        for name in ("theta_radius", "x_scale_q", "x_scale_v", "u_scale",
                     "param_memory", "change_memory", "bias_bandwidth", "bias_guard_hold",
                     "certify_horizon",
                     "projection_blend", "terminal_position", "v_limit_share", "refresh_tol"):
            val = getattr(self, name)
            if not (np.isfinite(val) and val > 0):
                raise ValueError(f"{name} must be > 0, got {val}")
        if not (np.isfinite(self.guard_detune) and self.guard_detune >= 1):
            raise ValueError(f"guard_detune must be >= 1, got {self.guard_detune}")
        for name in ("bias_bound", "mass_prior", "q_limit_margin", "terminal_bias"):
            val = getattr(self, name)
            if not (np.isfinite(val) and val >= 0):
                raise ValueError(f"{name} must be >= 0, got {val}")
        if not (np.isfinite(self.kf_ratio) and self.kf_ratio > 1):
            raise ValueError(f"kf_ratio must be > 1, got {self.kf_ratio}")
        for name in ("w_bound", "w_torque"):
            val = getattr(self, name)
            if val is not None:
                arr = np.asarray(val, dtype=float)
                if not (np.all(np.isfinite(arr)) and np.all(arr >= 0)):
                    raise ValueError(f"{name} must be finite and >= 0, got {val}")
        if self.bias_order not in (1, 2, 3):
            raise ValueError(f"bias_order must be 1, 2 or 3, got {self.bias_order!r}")
        if not 0 < self.terminal_share <= 1:
            raise ValueError(f"terminal_share must be in (0, 1], got {self.terminal_share}")
        rw = np.asarray(self.r_weight, dtype=float)
        if not (np.all(np.isfinite(rw)) and np.all(rw > 0)):
            raise ValueError(f"r_weight must be > 0, got {self.r_weight}")
        if isinstance(self.qp, dict):  # e.g. a campaign's TOML table
            known = [f.name for f in dataclasses.fields(QPSettings)]
            bad = sorted(set(self.qp) - set(known))
            if bad:
                raise ValueError(f"qp: unknown QPSettings field(s) {', '.join(bad)}; known: "
                                 f"{', '.join(known)}")
            self.qp = QPSettings(**self.qp)
        elif self.qp is not None and not isinstance(self.qp, QPSettings):
            raise TypeError("qp must be a QPSettings or a dict of its fields, got "
                            f"{type(self.qp).__name__}")


class RobustAdaptiveMPC(Controller):
    """Adaptive, tube-robust MPC on the linearisations along the reference, dense ProxQP.

    Parameters
    ----------
    robot : RobotModel
    reference : Reference or callable ``t -> (q_r, v_r, a_r)``
    Ts : float
        Sampling time [s].
    settings : MPCSettings, optional
    **overrides
        Fields of :class:`MPCSettings` to change, e.g. ``Np=20, estimator="bias"``.

    Raises
    ------
    InfeasibleSettings
        At construction/``reset()``, when the tube or the terminal set leave no admissible
        state or input along the reference; the message names the joint, the time and
        the setting to change.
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
        n, Np = self.nv, s.Np
        self.Np = Np
        self.model = robot.model.copy()  # the controller's own model (estimates go here)
        self.set_timing(s.measurement_delay, s.actuator_lag)
        self.set_observer(s.sensor_noise_q, s.sensor_noise_v)
        q_start = self.reference(0.0)[0]
        self.M_start = robot.mass_matrix(q_start)
        Mii = np.diag(self.M_start)
        self.Q = np.diag(np.concatenate([broadcast_vector(s.q_weight, n, "q_weight"),
                                         broadcast_vector(s.v_weight, n, "v_weight")]))
        r = broadcast_vector(s.r_weight, n, "r_weight")
        self.R = np.diag(r / Mii**2 if s.r_per_inertia else r)
        if np.any(np.diag(self.Q) < 0):
            raise ValueError("q_weight, v_weight must be >= 0")
        self.kf_bandwidth = (default_bandwidth(self.Np, self.Ts) if s.kf_bandwidth is None
                             else float(s.kf_bandwidth))
        self.gain = InertiaShapedGain(n, self.Ts, self.kf_bandwidth, s.kf_ratio)
        self.qp = None  # built by the first certification (its rows depend on it)
        self.x_lo = np.concatenate([robot.q_min + s.q_limit_margin, -s.v_limit_share * robot.v_max])
        self.x_hi = np.concatenate([robot.q_max - s.q_limit_margin, s.v_limit_share * robot.v_max])
        self.bias_max = s.bias_bound * self.tau_max
        self.bias_term = min(s.terminal_bias, s.bias_bound) * self.tau_max
        self._adapt_ids = self._adapted_joints(s.adapt) if s.estimator == "physical" else ()
        self.reset()

    # --------------------------------------------------------------- set-up per run
    def _adapted_joints(self, adapt) -> tuple[int, ...]:
        nj = self.model.njoints
        if adapt in ("payload", "payload_com"):
            frame = self.model.frames[self.model.getFrameId(self.robot.ee_frame)]
            return (int(frame.parentJoint),)
        if adapt == "last":
            return (nj - 1,)
        if adapt == "all":
            return tuple(range(1, nj))
        msg = ("adapt must be 'payload', 'payload_com', 'last', 'all' or joint indices in "
               f"1..{nj - 1}, got {adapt!r}")
        try:
            ids = tuple(int(j) for j in np.atleast_1d(adapt))
        except (TypeError, ValueError):
            raise ValueError(msg) from None
        if not ids or any(not 1 <= j < nj for j in ids):
            raise ValueError(msg)
        return tuple(sorted(set(ids)))

    def _w_bound(self, Minv_samples: np.ndarray) -> np.ndarray:
        s, n = self.cfg, self.nv
        if not s.tube:
            return np.zeros(n)
        if s.w_torque is not None:
            return torque_to_acceleration_bound(broadcast_vector(s.w_torque, n, "w_torque"),
                                                Minv_samples)
        if s.w_bound is not None:
            return broadcast_vector(s.w_bound, n, "w_bound")
        return default_w_bound(self.tau_max, self.robot.mass_matrix(self.robot.q_home))

    def reset(self, t0: float = 0.0) -> None:
        """Reset the estimator, the model and the warm start; certify the tube, the
        terminal set and the reference projection from ``t0`` (once per ``t0``: they do not
        depend on anything a run changes)."""
        super().reset(t0)
        n, nx, Np = self.nv, self.nx, self.Np
        self.t0 = float(t0)
        for j in range(1, self.model.njoints):
            self.model.inertias[j] = self.robot.model.inertias[j]
        if getattr(self, "_certified_t0", None) != self.t0:
            self._build(self.t0)  # the certificate depends on t0 only: computed once
        self.table.tube = self.tube
        self.table.on_row = self._check_row
        self.table.reset(t0)
        self._make_estimator()
        self.qp.reset()
        self.qp.set_weights(self.R, self.H)  # the nominal ones (a run may have detuned)
        self._k_prev = None
        self._prev_stale = False
        self._x_prev = None
        self._tau_prev = None
        self._x_pred = None
        self._x_pred_nom = None
        self._phi = np.zeros(nx + n)
        self.last_dU = np.zeros(Np * n)
        self._plan_E = np.zeros((Np, nx))
        self._plan_end = np.zeros(nx)
        self._plan_age = Np
        self._warm = np.zeros(Np * n)
        self._terminal_next = False
        self._qp_troubled = 0  # steps the lower iteration limit still holds
        self.timings = np.zeros(len(self.PHASES))
        self.fallbacks = 0
        self.relaxations = 0
        self.soft_solves = 0
        self.w_exits = 0
        self.certificate_violations = 0
        self._pi_tab = self.inertial.pi.copy() if self.inertial is not None else None
        self._obs_pi = None  # the estimate last written into the observer's model
        if self._adapt_ids:
            scale = self.inertial.block.mass_scale
            ell = np.array([self._body_length(j) for j in self._adapt_ids])
            self._pi_scale = np.concatenate([
                scale * np.array([1.0] + [e] * 3 + [e**2] * 6) for e in ell])
        self.last_accel_residual = np.zeros(n)
        # the bias refers to the middle of the last sample; stage j acts over
        # [t_k + j Ts, t_k + (j+1) Ts]: its middle is (j + 1) Ts later
        self._bias_dt = self.Ts * (np.arange(Np) + 1.0)
        attach_backend(self)  # the compiled step (settings.backend), bound to this run

    def set_timing(self, measurement_delay: int = 0,
                   actuator_lag: float | np.ndarray = 0.0) -> None:
        super().set_timing(measurement_delay, actuator_lag)
        hotpath.bind_step(self)

    def set_observer(self, sensor_noise_q: float | np.ndarray | str = 0.0,
                     sensor_noise_v: float | np.ndarray | str = 0.0) -> None:
        super().set_observer(sensor_noise_q, sensor_noise_v)
        hotpath.bind_step(self)

    def _bind_step(self) -> None:
        hotpath.bind_step(self)

    @property
    def detuned(self) -> bool:
        """Whether the MPC runs with the detuned weights (``guard_detune``): the bias guard
        tripped in this run and there are detuned weights."""
        return (self.detuned_weights is not None and self.inertial is not None
                and self.inertial.guard_tripped_at >= 0)

    def _build(self, t0: float) -> None:
        """Certify the tube, the terminal set and the reference projection along the
        reference from ``t0`` (see :meth:`reset`)."""
        s, n, Np = self.cfg, self.nv, self.Np
        g = self.gain
        # 1. W (a torque box is mapped to accelerations over the raw reference)
        M_check = max(round(s.certify_horizon / self.Ts), Np + 1)
        stride = max(1, M_check // 200)
        Minv = None
        if s.tube and s.w_torque is not None:
            probe = ModelTable(self.model, self.reference, self.Ts, Np, g, np.zeros(n))
            probe.reset(t0)
            Minv = []
            for m in range(0, M_check, stride):
                probe.ensure(m)
                Minv.append(probe.Minv[probe.rows(m, 1)][0].copy())
            Minv = np.array(Minv)
        self.a_bar = self._w_bound(Minv)
        # 2. the table along the (projected) reference; certify it and fix the tube
        cols = None
        if self._adapt_ids:
            from ..model.inertial import body_columns

            cols = body_columns(self._adapt_ids)
        span = self.robot.q_max - self.robot.q_min
        self._term_q = np.minimum(s.terminal_position, 0.1 * span)
        a_guess = 1.2 * self.a_bar
        for _attempt in range(3):
            self.ref_internal = self.reference
            if s.reference_projection:
                hq = (TubeTerms(g, a_guess).hx_inf[:n] if s.tube and np.any(a_guess > 0)
                      else np.zeros(n))
                self._proj_margin = 1.5 * hq
                lo = self.x_lo[:n] + self._proj_margin + self._term_q
                hi = self.x_hi[:n] - self._proj_margin - self._term_q
                if np.any(lo >= hi):
                    j = int(np.argmin(hi - lo))
                    raise InfeasibleSettings(
                        f"joint {j + 1}: the tube ({hq[j]:.3g} rad) and the terminal set "
                        f"({self._term_q[j]:.3g} rad) leave no admissible position inside "
                        "the limits; reduce w_bound or terminal_position")
                self.ref_internal = ProjectedReference(self.reference, lo, hi,
                                                       np.full(n, s.projection_blend))
            self.table = ModelTable(self.model, self.ref_internal, self.Ts, Np, g,
                                    self.a_bar, cols)
            self.table.kernel = hotpath.row_kernel(s.backend, self.model, g, self.Ts,
                                                   self.a_bar, cols)
            self.table.reset(t0)
            self._certify(M_check, stride)
            if not s.reference_projection or np.all(self.hx[-1, :n] <= self._proj_margin):
                break
            a_guess = 1.5 * self.a_eff_cert  # the projection assumed too small a tube
        self._certified_t0 = t0

    def _certify(self, M_check: int, stride: int) -> None:
        """Check the ancillary loop, the tube, the reference's admissibility and the
        terminal set over ``M_check`` samples from ``t0``; set the tightening, the tube
        (:attr:`tube`, :attr:`hx`, :attr:`eps`) and the terminal ingredients."""
        s, n, nx, Np = self.cfg, self.nv, self.nx, self.Np
        g, tab = self.gain, self.table
        samples = []  # copies: the table slides while it is filled
        dev = []
        dA = np.zeros((nx, nx))
        dB = np.zeros(nx)
        a_eff = np.zeros(n)
        for m in range(0, M_check):
            tab.ensure(m)
            r = m - tab.base
            dev.append(tab.delta_A[r].copy())
            np.maximum(dA, tab.delta_A[r], out=dA)
            np.maximum(dB, tab.delta_B[r], out=dB)
            a_eff = np.maximum(a_eff, tab.a_eff[r])
            if m % stride == 0:
                samples.append({"t": self.t0 + m * self.Ts, "xr": tab.xr[r].copy(),
                                "M_diag": np.diag(np.linalg.inv(tab.Minv[r])),
                                "xr_next": tab.xr[r + 1].copy(),
                                "K": tab.K[r].copy(), "u": tab.u[r].copy(),
                                "v_term": tab.v_term[r].copy(),
                                "D_res": tab.D_res[r].copy(),
                                "AK": tab.A[r] + tab.B[r] @ tab.K[r]})
        # the ancillary loop must contract at every point: ρ(A_K,m) ≤ ρ(|Λ| + Δ_m) < 1
        lam_diag = np.diag(np.abs(g.poles))
        if float(np.max(np.abs(np.linalg.eigvals(lam_diag + dA)))) >= 1.0:
            for m, d_m in enumerate(dev):
                rho = float(np.max(np.abs(np.linalg.eigvals(lam_diag + d_m))))
                if rho >= 1.0:
                    raise InfeasibleSettings(
                        f"the ancillary closed loop is not certified Schur at t = "
                        f"{self.t0 + m * self.Ts:.3f} s (ρ(|Λ| + |V⁻¹(A_K − Ā)V|) = "
                        f"{rho:.4f}); lower kf_bandwidth or Ts")
        del dev
        # certified bounds, with a margin for the points not checked
        self.a_eff_cert = 1.1 * a_eff
        tube = (TubeTerms(g, self.a_eff_cert)
                if s.tube and np.any(self.a_bar > 0) else None)
        self.tube = tube
        hx_ideal = tube.stage_x(Np) if tube is not None else np.zeros((Np + 1, nx))
        for smp in samples:
            smp["u_tight"] = (tube.input_terms(smp["K"], Np)[Np] if tube is not None
                              else np.zeros(n))
        self.delta_A_cert = 1.25 * dA + 1e-12
        self.delta_B_cert = 1.25 * dB + 1e-15
        lam = np.abs(g.poles)
        z_bar = tube.z_bar if tube is not None else np.zeros(nx)
        if tube is None:
            self.delta_B_cert = np.zeros(nx)
        try:
            self.eps = ltv_inflation(z_bar, lam, self.delta_A_cert, self.delta_B_cert)
        except ValueError as exc:
            raise InfeasibleSettings(str(exc)) from exc
        V_abs = np.abs(g.V)
        infl = V_abs @ self.eps
        self.hx = hx_ideal + np.where(np.arange(Np + 1)[:, None] > 0, infl, 0.0)
        self._x_lo_t = self.x_lo + self.hx[1:]
        self._x_hi_t = self.x_hi - self.hx[1:]
        if np.any(self._x_lo_t >= self._x_hi_t):
            j, i = np.unravel_index(int(np.argmin(self._x_hi_t - self._x_lo_t)),
                                    self._x_hi_t.shape)
            kind, joint = ("position", i + 1) if i < n else ("velocity", i - n + 1)
            raise InfeasibleSettings(
                f"joint {joint}: the tube leaves no admissible {kind} at stage {j + 1} "
                f"(tightening {self.hx[j + 1, i]:.3g} of a range "
                f"{self.x_hi[i] - self.x_lo[i]:.3g}); reduce w_bound or raise kf_bandwidth")
        self._u_infl = np.zeros(n)  # |K V| 1 ε, added per entry below
        # reference admissibility at the last stage (the tightest) and the terminal data
        hN = self.hx[Np]
        bias_t = self.bias_term * (s.estimator in ("physical", "bias"))
        rows = []
        from ..model.integrate import rk4_sampler

        rk4 = rk4_sampler(self.model)
        for smp in samples:
            xr, K = smp["xr"], smp["K"]
            ut = smp["u_tight"] + np.abs(K @ g.V) @ self.eps
            raw_u = self.tau_max - np.abs(smp["u"] + smp["v_term"])
            raw_v = self.x_hi[n:] - np.abs(xr[n:])
            # the terminal law's one-step residual along the reference, of the linear rows
            # and of the arm itself (they differ at O(Ts³): the invariance must hold for both)
            d_nl = rk4(xr, smp["u"] + smp["v_term"], self.Ts) - smp["xr_next"]
            dz = np.maximum(np.abs(g.V_inv @ smp["D_res"]), np.abs(g.V_inv @ d_nl))
            rows.append((smp, raw_u, raw_v, raw_u - ut - bias_t, raw_v - hN[n:], dz))
        raw_u, raw_v, tight_u, tight_v, dz = (np.array([r[i] for r in rows]) for i in range(1, 6))
        for kind, raw, tight in (("torque", raw_u, tight_u), ("velocity", raw_v, tight_v)):
            # a joint whose reference stays inside the limits but not inside the tightened
            # ones is followed where it can be, as one whose reference leaves the limits:
            # those points are inadmissible below (no terminal set there), and it is said
            keeps = np.all(raw > 0, axis=0)
            bad = keeps[None, :] & (tight <= 0)
            if bad.any():
                i, j = np.unravel_index(int(np.argmin(np.where(bad, tight, np.inf))),
                                        bad.shape)
                logger.warning(
                    "%s: joint %d: the reference's %s is inside the limits but not after the "
                    "tube's tightening at stage %d at %d of %d checked points (margin %.3g "
                    "at t = %.3f s); there it runs without the terminal set, as on a "
                    "reference that leaves the limits (reduce w_bound or bias_bound, or raise "
                    "kf_bandwidth, to keep it admissible)", self.name, j + 1, kind, Np,
                    int(bad[:, j].sum()), len(rows), tight[i, j], rows[i][0]["t"])
        # points where the terminal set can be admissible and invariant: inside the
        # tightened sets with room, and where the reference is smooth (a reference jump
        # makes D' huge for a sample: no set is invariant there)
        self._d_cap = 10.0 * np.median(dz, axis=0) + 1e-12
        # room a point needs: twice the smallest invariant box (so the LP has a choice)
        lam = np.abs(g.poles)
        Mc = np.diag(lam) + self.delta_A_cert
        c = self._terminal_c()
        beta_req = 2.0 * np.linalg.solve(np.eye(nx) - Mc - 0.25 * np.diag(1.0 - lam),
                                         Mc @ c + self._d_cap)
        ext_req = np.abs(g.V) @ beta_req
        KVreq = np.array([np.abs(r[0]["K"] @ g.V) @ beta_req for r in rows])
        pos_room = np.array([np.minimum(self.x_hi[:n] - hN[:n] - r[0]["xr"][:n],
                                        r[0]["xr"][:n] - self.x_lo[:n] - hN[:n]) for r in rows])
        ok = (np.all(tight_u >= KVreq, axis=1) & np.all(tight_v >= ext_req[n:], axis=1)
              & np.all(pos_room >= ext_req[:n], axis=1) & np.all(dz <= self._d_cap, axis=1))
        self.inadmissible = int(np.sum(~ok))
        if self.inadmissible:
            logger.warning("%s: at %d of %d checked points the reference leaves the torque or "
                           "velocity limits (after the tube) or jumps; the controller follows "
                           "its admissible part and does not enforce the terminal set there",
                           self.name, self.inadmissible, len(samples))
        KV, U_margin = [], []
        state_margin = np.full(nx, np.inf)
        dres = np.zeros(nx)
        for (smp, *_), good, tu, tv, d in zip(rows, ok, tight_u, tight_v, dz, strict=True):
            if not good:
                continue
            xr = smp["xr"]
            KV.append(np.abs(smp["K"] @ g.V))
            U_margin.append(tu)
            pos = np.minimum(self.x_hi[:n] - hN[:n] - xr[:n], xr[:n] - self.x_lo[:n] - hN[:n])
            state_margin = np.minimum(state_margin, np.concatenate([pos, tv]))
            dres = np.maximum(dres, d)
        self._tight_slack = hN
        # terminal set
        self.terminal_status = "set" if s.terminal_constraint and KV else (
            "off" if not s.terminal_constraint else "none: no admissible checked point")
        if s.terminal_constraint and KV:
            c = self._terminal_c()
            try:
                self.terminal = terminal_set(g, c, np.maximum(dres, self._d_cap),
                                             self.delta_A_cert,
                                             state_margin, np.array(KV), np.array(U_margin),
                                             s.terminal_share)
                self._shrink_for_nonlinearity(samples, c)
            except InfeasibleSettings as exc:
                # no box is admissible, invariant and large enough along this reference
                # (a fast reference on a light distal link; a baseline without the tube
                # keeps no margin from the limits): the controller runs with its terminal
                # weight and no terminal set, and says so (settings()["terminal_status"])
                logger.warning("%s: no terminal set, the terminal weight only (%s)",
                               self.name, exc)
                self.terminal = None
                self.terminal_status = f"none: {exc}"
        else:
            self.terminal = None
        # terminal weight
        AK = np.array([smp["AK"] for smp in samples])
        Ks = np.array([smp["K"] for smp in samples])
        def terminal_weight(R: np.ndarray) -> tuple[np.ndarray, float]:
            if s.terminal_weight == "ancillary":
                return ancillary_terminal_weight(g, self.Q, R, Ks, AK)
            tab.ensure(0)
            r0 = tab.rows(0, 1).start
            return lqr(tab.A[r0], tab.B[r0], self.Q, R)[0], float("nan")

        self.H, self.terminal_gamma = terminal_weight(self.R)
        self._make_qp(samples)
        self.qp.set_terminal_weight(self.H)
        # the weights once the bias guard trips (guard_detune): computed now, swapped in
        # one step
        self.detuned_weights = None
        if s.guard_detune > 1 and s.bias_guard and s.estimates_bias:
            R_d = self.R * s.guard_detune
            self.detuned_weights = (R_d, terminal_weight(R_d)[0])

    def _make_qp(self, samples: list[dict]) -> None:
        """The braking rows and the QP. ``v + c q ∈ [c q_min, c q_max]`` per joint, with
        ``c = 2 a_b / v_max``: the chord under ``|v| ≤ sqrt(2 a_b d)`` (d: distance to the
        limit the joint moves towards), so a joint that satisfies it can stop before the
        limit at the deceleration ``a_b`` — half of what the torque left by the
        feedforward, the tube and the bias can give at the checked points. Without them a
        reference that jumps or runs into a limit drives the arm, within a horizon too
        short to brake, into states from which no input keeps it inside X."""
        s, n, nx, Np = self.cfg, self.nv, self.nx, self.Np
        finite = (np.isfinite(self.x_lo[:n]) & np.isfinite(self.x_hi[:n])
                  & np.isfinite(self.x_hi[n:]) & (self.x_hi[n:] > 0))
        c = np.zeros(n)
        if s.braking and samples:
            bias_t = self.bias_term * (s.estimator in ("physical", "bias"))
            room = np.min([(self.tau_max - np.abs(smp["u"]) - smp["u_tight"] - bias_t)
                           / smp["M_diag"] for smp in samples], axis=0)
            a_b = 0.5 * np.maximum(room, 0.0)
            with np.errstate(divide="ignore", invalid="ignore"):
                c = np.where(finite & (a_b > 0), 2.0 * a_b / self.x_hi[n:], 0.0)
        self.brake_c = c
        row_map = None
        hx = self.hx[1:]
        lo, hi = self._x_lo_t, self._x_hi_t
        if np.any(c > 0):
            row_map = np.vstack([np.eye(nx), np.hstack([np.diag(c), np.eye(n)])])
            tb = c * hx[:, :n] + hx[:, n:]  # tightening of the combination
            on = c > 0
            blo = np.where(on, c * self.x_lo[:n] + tb, -INF)
            bhi = np.where(on, c * self.x_hi[:n] - tb, INF)
            lo, hi = np.hstack([lo, blo]), np.hstack([hi, bhi])
        self._rows_lo, self._rows_hi = lo, hi  # (Np, nr), absolute
        self._row_map = np.eye(nx) if row_map is None else row_map
        nr = self._row_map.shape[0]
        scale = np.concatenate([np.full(n, 1e-3), np.full(n, 1e-2), np.full(nr - nx, 1e-2)])
        self._soft_scale = np.tile(scale, Np)
        self.qp = CondensedQP(nx, n, Np, self.Q, self.R, s.qp or QPSettings(), row_map)

    def _terminal_c(self) -> np.ndarray:
        """The propagated disturbance in the terminal invariance condition (``z`` units):
        ``|Λ|^{N−1} |V^{-1} B̃| ā_eff + ε``."""
        g = self.gain
        if self.tube is None:
            return self.eps.copy()
        return (np.abs(np.linalg.matrix_power(np.diag(g.poles), self.Np - 1) @ g.V_inv
                       @ g.B_tilde) @ self.a_eff_cert) + self.eps

    def _shrink_for_nonlinearity(self, samples: list[dict], c: np.ndarray) -> None:
        """Shrink the terminal box until it is invariant for the nonlinear arm too: from
        vertices of ``X_f`` around a few checked reference points, one sample of the
        model's own dynamics under the terminal law must land in ``X_f`` with room for the
        propagated disturbance ``(|Λ| + Δ⁺) c``. The linear condition is exact for the
        linearisation; what the arm adds is second order in ``e`` (Coriolis, gravity
        curvature). The box moves towards ``β_t = min(1.5 β_min, β)`` — every box
        between the two satisfies the linear condition (it is linear in ``β`` and ``β_t``
        satisfies it with half of ``β_min``'s right-hand side to spare) — so the
        components far from their minimum shrink most: the second-order terms come from
        the large ones, and a uniform shrink took small components below their minimum
        first (SO-100, TALOS arm)."""
        from ..model.integrate import rk4_sampler

        term, g = self.terminal, self.gain
        rk4 = rk4_sampler(self.model)
        room = (np.diag(np.abs(g.poles)) + self.delta_A_cert) @ c
        nx = self.nx
        signs = np.vstack([np.eye(nx), -np.eye(nx),
                           np.random.default_rng(0).choice([-1.0, 1.0], (16, nx))])
        points = samples[:: max(1, len(samples) // 6)]
        beta_lp = term.beta.copy()
        beta_t = np.minimum(1.5 * term.beta_min, beta_lp)
        scale = 1.0
        for _ in range(30):
            ok = True
            for smp in points:
                for sg in signs:
                    e = g.V @ (sg * term.beta)
                    x1 = rk4(smp["xr"] + e, smp["u"] + smp["v_term"] + smp["K"] @ e, self.Ts)
                    if np.any(np.abs(g.V_inv @ (x1 - smp["xr_next"])) + room > term.beta):
                        ok = False
                        break
                if not ok:
                    break
            if ok:
                return
            scale *= 0.7
            term.beta = beta_t + scale * (beta_lp - beta_t)
            term.extent = np.abs(g.V) @ term.beta
        raise InfeasibleSettings(
            "the terminal set cannot be both invariant for the nonlinear arm and "
            "large enough for the certified disturbance; reduce w_bound or raise "
            "kf_bandwidth")

    def _make_estimator(self) -> None:
        s, n = self.cfg, self.nv
        self.estimator = None  # the paper's law
        self.inertial = None   # inertial parameters and/or bias
        if s.estimator == "paper":
            tab = self.table
            r0 = tab.rows(tab.base, 1).start
            A, B = tab.A[r0], tab.B[r0]
            self._phi_scale = np.concatenate([np.full(n, 1 / s.x_scale_q),
                                              np.full(n, 1 / s.x_scale_v),
                                              1.0 / (s.u_scale * self.tau_max)])
            theta_nom = np.hstack([A, B]) / self._phi_scale
            bias_bound = np.abs(B) @ (s.bias_bound * self.tau_max)
            self.estimator = GradientEstimator(
                np.zeros((self.nx, self.nx + n)), s.lam, normalize=True,
                theta_radius=s.theta_radius * float(np.linalg.norm(theta_nom)),
                bias_gain=s.bias_gain, bias_bound=bias_bound)
        elif s.estimator in ("physical", "bias"):
            Mii = np.diag(self.robot.mass_matrix(self.robot.q_home))
            total = sum(self.robot.model.inertias[j].mass for j in range(1, self.model.njoints))
            block = None
            if s.estimator == "physical" and s.adapt in ("payload", "payload_com"):
                block = PayloadBlock(self.robot.model, self.robot.ee_frame,
                                     mass_std=s.mass_prior * total,
                                     com=s.adapt == "payload_com")
            elif s.estimator == "physical":
                ids = self._adapt_ids
                block = BodyBlock(self.robot.model, ids,
                                  [self.robot.model.inertias[j].mass + s.mass_prior * total
                                   for j in ids],
                                  [self._body_length(j) for j in ids])
            self.inertial = InertialEstimator(
                self.robot.model, block, self.Ts, memory=s.param_memory,
                change_memory=min(s.change_memory, s.param_memory),
                change_reset=s.change_reset,
                bias=s.estimates_bias, bias_bandwidth=s.bias_bandwidth,
                bias_order=s.bias_order, bias_guard=s.bias_guard,
                guard_hold=max(s.bias_guard_hold, self.Ts),
                bias_bound=self.bias_max, noise=Mii, guard_unit=Mii * GUARD_ACCEL)

    def _body_length(self, j: int) -> float:
        """Length scale [m] of body ``j``: the farthest of its centre of mass (×2), the
        placements of its child joints and of its frames."""
        model = self.robot.model
        ell = 2.0 * float(np.linalg.norm(model.inertias[j].lever))
        for k in range(1, model.njoints):
            if model.parents[k] == j:
                ell = max(ell, float(np.linalg.norm(model.jointPlacements[k].translation)))
        for f in model.frames:
            if f.parentJoint == j:
                ell = max(ell, float(np.linalg.norm(f.placement.translation)))
        return max(ell, 0.05)

    # --------------------------------------------------------------- the step
    #: names of the phases timed in :attr:`timings` [s] at every step
    PHASES = ("estimator", "model", "qp_update", "qp_solve", "output")

    def _grid_index(self, t: float) -> int:
        k = round((t - self.t0) / self.Ts)
        if k < 0 or abs(t - self.t0 - k * self.Ts) > 1e-6 * self.Ts + 1e-12 * abs(t):
            raise ValueError(
                f"t = {t!r} s is not on the controller's sampling grid t0 + k·Ts "
                f"(t0 = {self.t0}, Ts = {self.Ts}); call reset(t0) first")
        return k

    def prepare(self) -> None:
        """The next window's model rows (:meth:`Controller.prepare`); the compiled step
        also runs the Riccati backward pass of the unconstrained minimiser (or, with
        ``QPSettings.unconstrained_first`` off, condenses the matrices)."""
        if self._k_prev is not None:
            self.table.ensure(self._k_prev + 1)

    def _step(self, t, x):
        s, n, nx, Np = self.cfg, self.nv, self.nx, self.Np
        info = self.info
        clock = time.perf_counter
        tm = self.timings
        c0 = clock()
        k = self._grid_index(t)
        tab = self.table
        consecutive = self._k_prev is not None and k == self._k_prev + 1
        # a stale joint (a held sensor, Controller.step) is predicted by the model; the
        # samples into and out of a stale one pair no two real states: the estimator and
        # the residual check pause over them
        stale = self._stale
        paired = consecutive and stale is None and not self._prev_stale
        self._prev_stale = stale is not None
        if stale is not None and consecutive:
            x = x.copy()
            x[:n][stale] = self._x_pred[:n][stale]
            x[n:][stale] = self._x_pred[n:][stale]
        # 1. estimator and residual check with the sample k-1 -> k
        info.w_exit = False
        if consecutive:
            r_pred = x - self._x_pred
            info.pred_error = float(np.sqrt(r_pred @ r_pred))
            r_nom = x - self._x_pred_nom
            info.pred_error_nominal = float(np.sqrt(r_nom @ r_nom))
            acc = self._Minv_prev @ np.linalg.solve(self._Bv_prev, r_pred[n:])
            self.last_accel_residual = acc
            if paired and self.tube is not None \
                    and np.any(np.abs(acc) > self.a_bar * (1 + 1e-9)):
                info.w_exit = True
                self.w_exits += 1
            if paired and self.inertial is not None:
                self.inertial.update(self._x_prev, x, self._tau_prev)
                if self._adapt_ids:
                    self._push_estimate(k)
                if self.detuned_weights is not None \
                        and self.inertial.guard_tripped_at == self.inertial.updates - 1:
                    self.qp.set_weights(*self.detuned_weights)  # the guard tripped just now
            elif paired and self.estimator is not None:
                self.estimator.update(self._phi, x - self._x_pred_paper)
        c1 = clock()
        # 2. model along the reference
        tab.ensure(k)
        rows = tab.rows(k, Np)
        r0 = rows.start
        A, B, D = tab.A[rows], tab.B[rows], tab.D[rows]
        Xr = tab.xr[r0 : r0 + Np + 1]
        Uff = self._feedforward(rows)
        e0 = x - Xr[0]
        if self.estimator is not None:
            est = self.estimator
            dtheta = est.theta * self._phi_scale
            A = A + dtheta[:, :nx]
            B = B + dtheta[:, nx:]
            D = D + est.bias
        c2 = clock()
        # 3. QP data
        qp = self.qp
        term = self.terminal
        qp.condense(A, B, D, e0, term.V_inv if term is not None else None)
        E_free = qp.E_free
        ref_rows = (Xr[1:] @ self._row_map.T).ravel()
        l = self._rows_lo.ravel() - ref_rows - qp.E_rows
        u = self._rows_hi.ravel() - ref_rows - qp.E_rows
        if self.tube is not None:
            u_hi = self.tau_max - tab.u_tight[r0 + np.arange(Np), np.arange(Np)] - self._u_eps(rows)
        else:
            u_hi = np.broadcast_to(self.tau_max, (Np, n))
        uff = Uff.ravel()
        lb = -u_hi.ravel() - uff
        ub = u_hi.ravel() - uff
        enforce = (term is not None and self._terminal_next and self._bias_in_budget()
                   and bool(tab.term_ok[r0 + Np]))
        lt = ut = None
        if enforce:
            zf = term.V_inv @ E_free[-nx:]
            lt, ut = -term.beta - zf, term.beta - zf
        warm = self._warm
        warm[:-n] = self.last_dU[n:]
        rl = tab.rows(k + Np - 1, 1).start
        warm[-n:] = tab.K[rl] @ self._plan_end + tab.v_term[rl]
        c3 = clock()
        # 4. solve, relax, soften, fall back (the lower iteration limit while one of the
        # last failure_memory steps' first QP failed: QPSettings.max_iter_after_failure)
        qs = qp.settings
        qp.set_max_iter(min(qs.max_iter, qs.max_iter_after_failure) if self._qp_troubled
                        else qs.max_iter)
        ok, iters = qp.solve(l, u, lb, ub, warm, lt, ut)
        self._qp_troubled = qs.failure_memory if not ok else max(self._qp_troubled - 1, 0)
        status = QP_OK
        if not ok and enforce:
            ok, it2 = qp.solve(l, u, lb, ub, warm)
            iters += it2
            status = QP_RELAXED
        elif term is not None and not enforce:
            status = QP_RELAXED
        if not ok and s.soft_constraints:
            ok, it3 = qp.solve_soft(l, u, lb, ub, warm, self._soft_scale)
            iters += it3
            if ok:
                status = QP_SOFT
                self.soft_solves += 1
        info.slack = qp.slack if status == QP_SOFT else 0.0
        c4 = clock()
        if ok:
            dU = qp.x
            du0 = dU[:n]
            self.last_dU[:] = dU
            self._plan_qp = (qp.G.copy(), qp.E_free.copy())
            self._plan_E = None
            self._plan_age = 0
            info.fallback = False
            e_end = qp.terminal_error(dU)
            self._plan_end = e_end
            self._terminal_next = term is not None and term.contains(e_end)
        else:
            du0 = self._fallback(k, e0)
            status = QP_FALLBACK
            self.fallbacks += 1
            info.fallback = True
            self._terminal_next = False
        self.relaxations += status == QP_RELAXED
        info.terminal = bool(enforce and status == QP_OK)
        tau = self._clip(Uff[0] + du0)
        # 5. one-step prediction for the next residual check
        du_applied = tau - Uff[0]
        pred = Xr[1] + A[0] @ e0 + B[0] @ du_applied + D[0]
        self._x_pred = pred
        if self.inertial is not None:
            self._x_pred_nom = pred + B[0] @ (Uff[0] - self._feedforward_nominal(r0))
        else:
            self._x_pred_nom = pred
        self._x_pred_paper = pred
        self._Bv_prev = B[0][n:].copy()
        self._Minv_prev = tab.Minv[r0].copy()
        if self.estimator is not None:
            phi = self._phi
            phi[:nx] = e0
            phi[nx:] = du_applied
            phi *= self._phi_scale
            self._x_pred_paper = pred - self.estimator.predict(phi)
            self._x_pred_nom = Xr[1] + tab.A[r0] @ e0 + tab.B[r0] @ du_applied + tab.D[r0]
        self._k_prev, self._x_prev, self._tau_prev = k, x.copy(), tau.copy()
        info.qp_status = status
        info.qp_iter = iters
        c5 = clock()
        tm[0], tm[1], tm[2], tm[3], tm[4] = c1 - c0, c2 - c1, c3 - c2, c4 - c3, c5 - c4
        return tau

    # --------------------------------------------------------------- helpers
    def _feedforward(self, rows: slice) -> np.ndarray:
        """``u_ff`` of the rows with the current estimate, shape (Np, nv)."""
        tab = self.table
        inertial = self.inertial
        if inertial is None:
            return tab.u[rows]
        if self._adapt_ids:
            U = tab.tau_rest[rows] + tab.Y[rows] @ inertial.pi
        else:
            U = tab.u[rows].copy()
        if inertial.has_bias:
            U += inertial.bias_ahead(self._bias_dt)
        return U

    def _feedforward_nominal(self, r: int) -> np.ndarray:
        tab = self.table
        if self._adapt_ids:
            return tab.tau_rest[r] + tab.Y[r] @ self.inertial.pi0
        return tab.u[r]

    def _u_eps(self, rows: slice) -> np.ndarray:
        """``|K V| 1 ε`` of the rows, the tube's inflation of the torque tightening."""
        K = self.table.K[rows]
        return np.abs(K @ self.gain.V) @ self.eps

    def _bias_in_budget(self) -> bool:
        """The bias estimate is within the one the terminal set was made admissible for."""
        inertial = self.inertial
        if inertial is None or not inertial.has_bias:
            return True
        return bool(np.all(np.abs(inertial.bias) <= self.bias_term))

    def _observer_model(self):
        """A copy of the controller's model that holds the current inertial estimate (the
        controller's own is refreshed only past ``refresh_tol``); one copy, shared by the
        observer and the noise estimator, the estimate written in at the next step."""
        if getattr(self, "_obs_model", None) is None:
            self._obs_model = self.model.copy()
        self._obs_pi = None
        return self._obs_model

    def _model_torque_offset(self) -> np.ndarray | None:
        """The plant's torque is the delivered one minus the bias estimate
        (:mod:`~aprmpc.control.inertial_estimator`); writes the current inertial estimate
        into the observer's model."""
        inertial = self.inertial
        if inertial is None:
            return None
        pi = inertial.pi
        if self._adapt_ids and not np.array_equal(pi, self._obs_pi):
            set_body_parameters(self._obs_model, self._adapt_ids, pi)
            self._obs_pi = pi.copy()
        return -inertial.bias if inertial.has_bias else None

    def _push_estimate(self, k: int) -> None:
        """Bring the model rows up to the inertial estimate when it has moved by more than
        ``refresh_tol`` of its bodies' scales since they were computed: write it into the
        controller's model and recompute the rows of the horizon. Between refreshes every
        row keeps the same parameters (one consistent time-varying model) and the
        feedforward carries the current estimate, ``u_ff = τ_rest + Y (π̂ − π_rows) + …``,
        exact to first order; writing every step's estimate into the newest row made
        consecutive rows disagree by the estimate's noise and the plans rougher."""
        pi = self.inertial.pi
        if np.max(np.abs(pi - self._pi_tab) / self._pi_scale) > self.cfg.refresh_tol:
            set_body_parameters(self.model, self._adapt_ids, pi)
            self.table.invalidate(k)
            self._pi_tab = pi.copy()

    def _check_row(self, r: int) -> None:
        """Checks of a new row of the table (its reference point enters the horizon): the
        certificate of the ancillary loop (a violation is counted) and whether the terminal
        set is admissible and invariant there (``term_ok``)."""
        tab, g, n, nx_ = self.table, self.gain, self.nv, self.nx
        if (np.any(tab.delta_A[r] > self.delta_A_cert) or np.any(tab.delta_B[r] > self.delta_B_cert)
                or np.any(tab.a_eff[r] > self.a_eff_cert)):
            self.certificate_violations += 1
        term = self.terminal
        if term is None:
            return
        Np = self.Np
        KV = np.abs(tab.K[r] @ g.V)
        hN = self.hx[Np]
        tight_u = (self.tau_max - np.abs(tab.u[r] + tab.v_term[r]) - tab.u_tight[r, Np]
                   - KV @ self.eps - self.bias_term * (self.inertial is not None))
        xr = tab.xr[r]
        room = np.concatenate([
            np.minimum(self.x_hi[:n] - hN[:n] - xr[:n], xr[:n] - self.x_lo[:n] - hN[:n]),
            self.x_hi[n:] - np.abs(xr[n:]) - hN[n:]])
        ok = bool(np.all(KV @ term.beta <= tight_u) and np.all(term.extent <= room)
                  and np.all(np.abs(g.V_inv @ tab.D_res[r]) <= self._d_cap))
        c = self.brake_c
        if ok and np.any(c > 0):
            on = c > 0
            s_r = xr[n:] + c * xr[:n]
            ext = c * term.extent[:n] + term.extent[n:]
            lo, hi = self._rows_lo[-1, nx_:], self._rows_hi[-1, nx_:]
            ok = bool(np.all((s_r - ext >= lo) | ~on) and np.all((s_r + ext <= hi) | ~on))
        tab.term_ok[r] = ok

    def _fallback(self, k: int, e0: np.ndarray) -> np.ndarray:
        """Theorem 2's candidate: the shifted plan plus ``K (e − ē)``, or the terminal law
        once the plan is exhausted."""
        n = self.nv
        tab = self.table
        r = tab.rows(k, 1).start
        age = self._plan_age + 1
        self._plan_age = age
        if age < self.Np:
            E = self.plan_errors()
            du = self.last_dU.reshape(self.Np, n)[age] + tab.K[r] @ (e0 - E[age - 1])
        else:
            du = tab.K[r] @ e0 + tab.v_term[r]
        return du

    def plan_errors(self) -> np.ndarray:
        """Predicted errors ``e(j|k_s)``, ``j = 1..Np``, of the last solved plan (made at
        step ``k_s``), shape (Np, nx)."""
        if self._plan_E is None:
            G, E_free = self._plan_qp
            self._plan_E = (G @ self.last_dU + E_free).reshape(self.Np, self.nx)
        return self._plan_E

    def predicted_states(self) -> np.ndarray:
        """Predicted states ``x(k+j|k)``, ``j = 1..Np``, of the plan solved at the last
        step (valid when that step did not fall back), shape (Np, nx)."""
        tab = self.table
        r0 = tab.rows(self._k_prev, 1).start
        return self.plan_errors() + tab.xr[r0 + 1 : r0 + self.Np + 1]

    def log_fields(self) -> dict[str, np.ndarray]:
        """Per-step state for the run record: the one-step acceleration residual [rad/s²],
        whether it left W, the QP's terminal constraint, and the estimate — the bias
        [N·m] (and ``bias_on``: False once the bias guard has switched it off), the payload
        or link masses [kg] and the adapted bodies' parameters — or, with
        the paper's law, its bias ``d̂`` and ``‖Θ̂ − Θ₀‖_F`` (``estimate_bias``,
        ``estimate_theta_norm``)."""
        out = {"accel_residual": self.last_accel_residual.copy(),
               "w_exit": np.asarray(self.info.w_exit), "terminal": np.asarray(self.info.terminal)}
        est = self.estimator
        if est is not None:
            out["estimate_bias"] = est.bias.copy()
            out["estimate_theta_norm"] = np.asarray(np.linalg.norm(est.theta - est.theta0))
        if self.inertial is not None:
            out["bias_estimate"] = self.inertial.bias.copy()
            if self.inertial.has_bias:
                out["bias_on"] = np.asarray(self.inertial.guard_tripped_at < 0)
            if self._adapt_ids:
                out["param_estimate"] = self.inertial.pi.copy()
                out["mass_estimate"] = self.inertial.masses()
        return out

    def settings(self) -> dict:
        cfg = asdict(self.cfg)
        cfg["qp"] = asdict(self.cfg.qp or QPSettings())
        for key, val in cfg.items():
            if isinstance(val, np.ndarray):
                cfg[key] = val.tolist()
        term = self.terminal
        return {**super().settings(), **cfg, "a_bar": self.a_bar.tolist(),
                "kf_bandwidth_used": self.kf_bandwidth,
                "adapted_joints": list(self._adapt_ids),
                "tube_state_tightening_inf": (self.hx[-1].tolist()),
                "terminal_beta": None if term is None else term.beta.tolist(),
                "terminal_status": self.terminal_status,
                "terminal_gamma": self.terminal_gamma}


class APRMPC(RobustAdaptiveMPC):
    """APRMPC: inertial-parameter and bias estimation + tube-robust MPC (the defaults of
    :class:`MPCSettings`); ``estimator="paper"`` gives the paper's eq.-16 law."""

    name = "aprmpc"


class LinearMPC(RobustAdaptiveMPC):
    """The paper's MPC baseline: the same linearised model and QP, no adaptation, no tube,
    no reference projection, no braking rows."""

    name = "mpc"

    def __init__(self, robot, reference, Ts=0.01, settings=None, **overrides):
        overrides = {"estimator": "none", "tube": False, "reference_projection": False,
                     "braking": False, **overrides}
        super().__init__(robot, reference, Ts, settings, **overrides)


class OffsetFreeMPC(RobustAdaptiveMPC):
    """Offset-free MPC (Pannocchia & Rawlings 2003): the MPC baseline plus the same torque
    bias estimate as APRMPC — no inertial adaptation, no tube — the fair baseline for the
    adaptive part."""

    name = "ofmpc"

    def __init__(self, robot, reference, Ts=0.01, settings=None, **overrides):
        overrides = {"estimator": "bias", "tube": False, "reference_projection": False,
                     "braking": False, **overrides}
        super().__init__(robot, reference, Ts, settings, **overrides)
