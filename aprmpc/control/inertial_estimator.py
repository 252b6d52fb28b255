r"""Online estimation of an arm's inertial parameters and of a torque bias.

Over one sample ``[t_k, t_{k+1})`` with the torque ``τ_k`` held, the dynamics averaged
over the sample are, to second order in ``T_s``,

.. math::

    Y(\bar q, \bar v, \bar a)\,\pi = \tau_k + w_k, \qquad
    \bar q = \tfrac{q_k + q_{k+1}}2,\; \bar v = \tfrac{v_k + v_{k+1}}2,\;
    \bar a = \tfrac{v_{k+1} - v_k}{T_s},

with Pinocchio's joint-torque regressor ``Y`` and ``w`` what the rigid-body model does not
explain (friction, disturbances). Part of ``π`` adapts — the *adapted bodies*, whose
parameters are a function ``π_S(θ)`` of estimated coordinates — and the rest keeps its
nominal value. Two parameterisations (:class:`PayloadBlock`, :class:`BodyBlock`):

* **payload** — a point mass ``m_p`` at the end-effector frame (optionally with a first
  moment ``h_p = m_p c_p`` in that frame), added to the last link: 1 (or 4) linear
  coordinates, physically consistent when ``m_p ≥ 0`` (with an offset, the point mass's
  own inertia ``m_p(‖c_p‖²1 − c_p c_pᵀ)`` about the frame is neglected: second order);
* **bodies** — all 10 parameters of chosen links, in the log-Cholesky coordinates of their
  pseudo-inertia (:class:`~aprmpc.model.inertial.CholeskyInertia`), so every estimate is
  a physical body by construction (positive mass, positive-definite inertia, triangle
  inequalities); the update uses the Jacobian ``∂π/∂φ`` (extended RLS). (Estimating
  ``π`` directly and projecting onto the consistent set after each step was tried first:
  the projection moves the estimate along directions the data pins down, the next
  residual pushes back through weakly excited ones, and the loop diverged within 10 steps
  on the paper's arm.)

With the bias ``b = −w`` the regression is ``y_k = τ_k − Y_{\bar S} π_{\bar S} =
Y_S π_S(θ) + b``, estimated by recursive least squares with **one forgetting factor per
group** (Vahidi, Stefanopoulou & Peng 2005): ``λ = 1 − T_s/T_π`` for the parameters
(memory ``T_π``, slow: a payload is held for seconds) and ``1 − T_s/T_b`` for the bias
(fast). The covariance is capped at its prior (``P_ii ≤ P_0,ii`` by a congruence that
keeps it positive definite), so a direction the reference does not excite does not wind
up — the estimator is excitation aware: where ``Y`` carries no information the estimate
and its covariance stay put. The bias is clipped to ``±b̄``.

**The bias guard.** The bias closes a loop: it is fed back as a torque, and where the
arm has dynamics the model lacks near the filter's bandwidth (an elastic joint: a spring
between motor and link, a resonance of 5–15 Hz) that loop can lose its damping and ring —
the bias then swings through its whole range every few samples while the controller
without a bias is stable (ad hoc, the campaign's elastic UR5 runs: tail error 0.1 rad with
the bias, 1e-3 without it). A loop that diverges before the guard trips is not caught
(docs/ARCHITECTURE.md, *the bias guard*).

Two rules, either of which trips the guard:

* **swing** — the rms change of the bias per sample, ``s`` (a share of its bound, averaged
  over ``GUARD_MEMORY`` = 0.25 s), and its accumulated excess over ``GUARD_SWING`` = 30 %:
  ``S ← max(0, S + s²/GUARD_SWING² − 1)`` per sample (a CUSUM), trips at ``S·T_s`` =
  ``guard_hold`` (0.75 s by default). A swing of ``√2 · 30 %`` trips it in ``guard_hold``,
  a swing through the whole bound (``s`` near 1) in a tenth of that, and a swing that stays
  below 30 % on average — noise — only in a spell that cannot last: ``S`` drifts back to
  0. A bias that changes by 0.3 b̄ per sample, rms, within ``±b̄`` oscillates at
  ``≳ 0.3·√2/(2π T_s)`` (7 Hz at 100 Hz), far above the filter's bandwidth (3 Hz).
* **reversals** — the bias of a joint arrives at ``+u`` (or ``−u``) within ``2/ω_b``
  (0.1 s) of its arrival at the other end, ``GUARD_REVERSALS`` = 3 times in a row: a
  full-range oscillation with a half-period under ``2/ω_b``, i.e. above ``π ω_b/2``
  (5 Hz), which no estimate through the filter makes. ``u_j = min(b̄_j, M_jj·GUARD_ACCEL)``
  (``guard_unit``) is the bound or the torque that accelerates the joint's own inertia (at
  home) by ``GUARD_ACCEL`` = 100 rad/s², whichever is smaller: on light arms and wrists
  the bound (0.25 τ_max) is up to thousands of times that torque (SO-100: 11–4000×, UR3:
  2–150×, the xArm7's last joint 360×; the paper's arm, UR5 and Panda: 1–5×), and a bias
  ringing through a tenth of it already loses the arm. The rule catches in about three
  half-periods what the 0.25-s average of the swing sees too late or not at all: a loop
  that rings at 5–10 Hz and diverges in a few periods (an elastic joint's free resonance on
  a light arm, ad hoc: lost 0.3 s after the start with the swing's ``S`` still near 0). A
  square wave across the range at 2.5 Hz — a disturbance the bias can follow — stays at
  each end for 0.2 s and is no reversal. Ad hoc on the default campaign (against the swing
  rule alone): it trips in 1 more of APRMPC's 852 runs without an elastic joint and in 24
  more of offset-free MPC's, all on the UR10, whose bias-only loop rings on the wrist at
  ~4 Hz at start-up (±0.2 rad, growing) and used to settle by itself: switching it off
  gains ≥ 10 % in 11 of them and costs up to 72× in 6 (tails 1.7e-4–3.6e-3 rad). The swing
  measured in ``u`` instead of ``b̄`` tripped in 13 more of those runs still.

When it trips, the bias of every joint is set to zero and stays off until ``reset()`` (the
loops are coupled; switching one joint off left the next ringing), and the MPC slows its
own loop (``MPCSettings.guard_detune``): what rang the bias rings its feedback too.

Measured ad hoc on the default campaign's 1000 APRMPC runs with the guard held off
(``S`` per step): it reaches 0.75 s in 82 of the 148 elastic runs, and in 5 of the 852
others — runs with a measurement delay or an actuator lag that ring too (tail errors
0.06–0.5 rad, one lost). The largest ``S·T_s`` of any other run is 0.33 s (the paper's arm
with an actuator lag, at the start), and 0.31 s for differenced white noise that swings the
bias 0.27–0.29 of its bound rms (``tests/test_inertial_estimator.py``). The first rule
(30 % held for 1 s without a break) tripped elastic runs 1.2 s after the start, too late
for some (a ringing arm was lost before); held for 0.5 s it tripped on that noise, whose
spells above 30 % last up to 0.8 s. A version before it (10 % and reversals faster than
``ω_b``) tripped in 36 of the campaign's 1704 APRMPC and offset-free-MPC runs without an
elastic joint and cost up to 190× in tail error there.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ..model.inertial import N_PARAMS, CholeskyInertia, all_parameters, body_columns

#: the slow residual average of the change detection is kept below this multiple of the fast
#: one (InertialEstimator._forgetting)
FLOOR_RATIO = 4.0
#: the bias guard (InertialEstimator, ``bias_guard``): the rms change of the bias per sample,
#: as a share of its bound ``b̄``, above which the bias is ringing
GUARD_SWING = 0.3
#: and the memory [s] of that rms
GUARD_MEMORY = 0.25
#: the reversal rule's unit, per joint: the bias bound or the torque that accelerates the
#: joint's own inertia ``M_ii`` by this much [rad/s²], whichever is smaller
GUARD_ACCEL = 100.0
#: a bias that swings from one end of ``±unit`` to the other this many times in a row,
#: each within ``2/ω_b`` of the last, rings
GUARD_REVERSALS = 3


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def payload_map(placement: pin.SE3) -> np.ndarray:
    """Linear map (10, 4) from a point mass ``(m, h)`` in a frame placed at ``placement``
    in the body frame (its inertia about the frame's origin neglected) to the body's
    dynamic parameters (Pinocchio's order)."""
    R, p = placement.rotation, placement.translation
    T = np.zeros((N_PARAMS, 4))
    idx = ((0, 0), (0, 1), (1, 1), (0, 2), (1, 2), (2, 2))
    for k in range(4):
        m = 1.0 if k == 0 else 0.0
        h = np.zeros(3)
        if k:
            h[k - 1] = 1.0
        Rh = R @ h
        inertia = -m * _skew(p) @ _skew(p) - _skew(p) @ _skew(Rh) - _skew(Rh) @ _skew(p)
        T[0, k] = m
        T[1:4, k] = Rh + m * p
        T[4:, k] = [inertia[i, j] for i, j in idx]
    return T


class PayloadBlock:
    """A point-mass payload at a frame of the last link: its mass ``m_p`` and, with
    ``com=True``, its first moment ``h_p = m_p c_p`` in that frame.

    Parameters
    ----------
    model : pinocchio.Model
    frame : str
        Frame the payload is attached to (the robot's end-effector frame).
    mass_std : float
        Prior standard deviation of ``m_p`` [kg].
    com : bool
        Estimate the centre of mass offset too (4 coordinates instead of 1). Off by
        default: along the reference the offset's effect on the torques is weak in some
        directions (an offset along a pitch axis acts only through products of inertia),
        and the estimate wandered there by metres on the paper's arm.
    offset : float
        Expected offset of the centre of mass from the frame [m] (prior of ``h_p``:
        ``mass_std·offset``).
    """

    linear = True

    def __init__(self, model: pin.Model, frame: str, mass_std: float, com: bool = False,
                 offset: float = 0.1):
        f = model.frames[model.getFrameId(frame)]
        self.joint = int(f.parentJoint)
        self.joint_ids = (self.joint,)
        self.size = 4 if com else 1
        self.map = payload_map(f.placement)[:, : self.size]
        self.pi_nominal = model.inertias[self.joint].toDynamicParameters()
        self.theta0 = np.zeros(self.size)
        self.std = np.array([mass_std] + [mass_std * offset] * (self.size - 1))
        self.mass_scale = float(mass_std)

    def parameters(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(π_S, ∂π_S/∂θ)`` of the last link, shapes (10,), (10, size)."""
        return self.pi_nominal + self.map @ theta, self.map

    def constrain(self, theta: np.ndarray) -> None:
        """``m_p ≥ 0`` (and no first moment without mass), in place."""
        if theta[0] < 0.0:
            theta[:] = 0.0

    def masses(self, pi: np.ndarray) -> np.ndarray:
        """Payload mass [kg] (the adapted link's mass minus its nominal mass)."""
        return np.array([pi[0] - self.pi_nominal[0]])


class BodyBlock:
    """All 10 parameters of some links, in log-Cholesky coordinates.

    Parameters
    ----------
    model : pinocchio.Model
    joint_ids : sequence of int
        The links (Pinocchio joint indices, 1-based).
    mass_scale, length : sequence of float
        Normalisation of each link's coordinates [kg], [m].
    std : float
        Prior standard deviation of each coordinate (0.25: a quarter of the body's mass
        scale per standard deviation, since the mass is ``m_ref·exp(2φ₄)``-like).
    box : float
        The coordinates are kept within ``box`` standard deviations of the nominal body
        (:meth:`constrain`): the extended RLS linearises a nonlinear map, and far from the
        nominal body a poorly excited direction could otherwise run off (a link of 700 kg
        after 0.1 s on the paper's arm with the prior of ``std = 1``).
    """

    linear = False

    def __init__(self, model: pin.Model, joint_ids, mass_scale, length, std: float = 0.25,
                 box: float = 4.0):
        self.joint_ids = tuple(int(j) for j in joint_ids)
        self.bodies = [CholeskyInertia(float(m), float(ell))
                       for m, ell in zip(mass_scale, length, strict=True)]
        self.pi_nominal = np.concatenate([model.inertias[j].toDynamicParameters()
                                          for j in self.joint_ids])
        self.size = N_PARAMS * len(self.joint_ids)
        self.theta0 = np.concatenate([
            b.to_coordinates(self.pi_nominal[N_PARAMS * k : N_PARAMS * (k + 1)])
            for k, b in enumerate(self.bodies)])
        self.std = np.full(self.size, float(std))
        self._lo = self.theta0 - box * self.std
        self._hi = self.theta0 + box * self.std
        self.mass_scale = float(np.mean(mass_scale))

    def parameters(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(π_S, ∂π_S/∂θ)``, shapes (10·B,), (10·B, 10·B)."""
        pis, jac = [], np.zeros((self.size, self.size))
        for k, body in enumerate(self.bodies):
            sl = slice(N_PARAMS * k, N_PARAMS * (k + 1))
            pi_b, d = body.parameters(theta[sl])
            pis.append(pi_b)
            jac[sl, sl] = d
        return np.concatenate(pis), jac

    def constrain(self, theta: np.ndarray) -> None:
        """Keep ``θ`` in its box around the nominal bodies, in place (every coordinate is
        a physical body already)."""
        np.clip(theta, self._lo, self._hi, out=theta)

    def masses(self, pi: np.ndarray) -> np.ndarray:
        """Estimated mass of each link [kg]."""
        return pi[::N_PARAMS].copy()


def polynomial_filter(Ts: float, bandwidth: float, order: int
                      ) -> tuple[np.ndarray, np.ndarray]:
    """``(F, L)``: transition matrix and steady-state Kalman gain of a disturbance modelled
    as a polynomial of degree ``order − 1`` (the bias and its ``order − 1`` derivatives)
    driven by white noise in its ``order``-th derivative of intensity ``q = r T_s ω^{2·order}``
    and measured with white noise of variance ``r``, so ``ω`` is the filter's natural
    frequency. Order 1 is a random walk (exponential smoothing), 2 a ramp (α-β filter),
    3 a parabola."""
    import math

    import scipy.linalg

    if order not in (1, 2, 3):
        raise ValueError(f"bias_order must be 1, 2 or 3, got {order}")
    F = np.array([[Ts ** (j - i) / math.factorial(j - i) if j >= i else 0.0
                   for j in range(order)] for i in range(order)])
    q = Ts * bandwidth ** (2 * order)
    # Q = q ∫_0^Ts e^{A t} e_r e_rᵀ e^{Aᵀ t} dt, e^{A t} e_r = [t^{r-1-i}/(r-1-i)!]_i
    Q = np.array([[q * Ts ** (2 * order - 1 - i - j)
                   / ((2 * order - 1 - i - j) * math.factorial(order - 1 - i)
                      * math.factorial(order - 1 - j))
                   for j in range(order)] for i in range(order)])
    H = np.zeros((1, order))
    H[0, 0] = 1.0
    P = scipy.linalg.solve_discrete_are(F.T, H.T, Q, np.array([[1.0]]))
    L = (P @ H.T / (H @ P @ H.T + 1.0))[:, 0]
    return F, L


def ramp_filter_gains(Ts: float, bandwidth: float) -> tuple[float, float]:
    """``(α, β)`` of the ramp model (order 2): ``L = (α, β/T_s)``."""
    _, L = polynomial_filter(Ts, bandwidth, 2)
    return float(L[0]), float(L[1] * Ts)


class InertialEstimator:
    """RLS estimate of a parameter block, then a joint-torque bias on what it leaves.

    The parameters are fitted to the torque regression by themselves (the bias is not a
    regressor of theirs): a bias that forgets in a tenth of a second would otherwise
    explain a payload's torque before the parameters could (in a joint estimator the
    fast state takes every innovation it can follow, and a payload's torque changes with
    the configuration only at the reference's pace), and the parameters would never
    learn. The bias then tracks the residual the parameters leave, ``r = y − Y_S π̂_S``:
    what no parameter explains (its model: a polynomial in time per joint, by default a
    ramp, :func:`polynomial_filter`); when an update of the parameters explains a part of the
    torque, that part is taken off the bias at once (``b ← b − Y_S Δπ̂``), so the two never
    count it twice. Its model is a ramp per joint (``b`` and its rate ``ḃ``,
    driven by white jerk), filtered by the steady-state Kalman gain for a white residual
    noise: an α-β filter whose one knob is its bandwidth ``ω_b`` (the jerk intensity is
    ``q = r T_s ω_b⁴``, so ``ω_b`` is the filter's natural frequency). The rate lets the
    feedforward anticipate a drifting disturbance (:meth:`bias_ahead`) instead of lagging
    it by a sample.

    Parameters
    ----------
    model : pinocchio.Model
        Nominal model (not modified; the regressor is kinematic).
    block : PayloadBlock or BodyBlock or None
        What adapts (None: the bias alone).
    Ts : float
        Sampling time [s].
    memory : float
        ``T_π`` [s] of the parameters' forgetting while nothing changes.
    change_memory : float
        Memory [s] used while a change is detected (see ``change_ratio``).
    change_ratio : float
        A change (a payload picked up or released) is detected when the fast average
        (over ~3 samples) of the parameters' normalised residual energy exceeds this
        multiple of its slow average (over ~2 s); the short memory is then used for
        ``change_hold`` seconds. A disturbance that is always there raises both
        averages and is no change. The slow average is kept below ``FLOOR_RATIO`` (4)
        times the fast one, so a start-up transient does not hide a later change.
    change_hold : float
        How long [s] the short memory is kept after a detection.
    change_reset : bool
        At a detection, also reset the parameters' covariance to the prior ``P0``
        (covariance resetting): the estimate then follows the change in a few samples
        rather than after the covariance has regrown by forgetting (about a second from a
        converged estimate). While the short memory is kept the bias then holds its value
        from before the change: the parameters take the change alone. With a bias and a
        reset estimate both following it, and the hand-over between them, the seconds
        after a release tracked up to 3.8x worse than without the reset.
    bias : bool
        Estimate the bias ``b``.
    bias_bandwidth : float
        ``ω_b`` [rad/s] of the bias filter.
    bias_order : {1, 2, 3}
        Order of the bias model (:func:`polynomial_filter`).
    bias_guard : bool
        Switch the bias off when it rings (module docstring, *the bias guard*).
    guard_hold : float
        The guard's accumulated excess [s] at which it trips: how long a swing of
        ``√2 · GUARD_SWING`` takes to trip it (module docstring, *the bias guard*).
    bias_bound : ndarray, shape (nv,)
        ``b̄`` [N·m].
    noise : ndarray, shape (nv,)
        Standard deviation of the regression's residual per joint [N·m] (relative weights
        of the joints; with forgetting, the overall scale only sets the first steps).
    guard_unit : ndarray, shape (nv,), optional
        The ends ``±u`` [N·m] between which the guard's reversal rule counts the bias's
        swings, capped at ``bias_bound`` (the default); the MPC passes
        ``M_ii · GUARD_ACCEL`` (module docstring, *the bias guard*).
    """

    def __init__(self, model: pin.Model, block: PayloadBlock | BodyBlock | None, Ts: float,
                 *, memory: float = 1.0, change_memory: float | None = None,
                 change_ratio: float = 25.0, change_hold: float = 0.5,
                 change_reset: bool = False, bias: bool = True,
                 bias_bandwidth: float = 20.0, bias_order: int = 2, bias_guard: bool = True,
                 guard_hold: float = 0.75, bias_bound: np.ndarray, noise: np.ndarray,
                 guard_unit: np.ndarray | None = None) -> None:
        self.model, self.data = model, model.createData()
        self.block = block
        n = model.nv
        self.n, self.Ts = n, float(Ts)
        if not (np.isfinite(memory) and memory >= Ts):
            raise ValueError(f"memory must be >= Ts ({Ts} s), got {memory}")
        if not (np.isfinite(bias_bandwidth) and bias_bandwidth > 0):
            raise ValueError(f"bias_bandwidth must be > 0 rad/s, got {bias_bandwidth}")
        self.joint_ids = block.joint_ids if block is not None else ()
        self.cols = body_columns(self.joint_ids) if self.joint_ids else np.zeros(0, int)
        nb = model.njoints - 1
        self.rest = np.setdiff1d(np.arange(N_PARAMS * nb), self.cols)
        self.pi_all0 = all_parameters(model)
        self.pi0 = self.pi_all0[self.cols].copy()
        self.p = block.size if block is not None else 0
        self.has_bias = bool(bias)
        self.bias_bound = np.asarray(bias_bound, dtype=float)
        self.bias_bandwidth = float(bias_bandwidth)
        self._F, self._L = polynomial_filter(Ts, bias_bandwidth, bias_order)
        self.bias_order = int(bias_order)
        if not (np.isfinite(guard_hold) and guard_hold >= Ts):
            raise ValueError(f"guard_hold must be >= Ts ({Ts} s), got {guard_hold}")
        self.bias_guard = bool(bias_guard)
        self.guard_hold = float(guard_hold)
        self._guard_steps = max(1, round(guard_hold / Ts))
        self._guard_a = min(1.0, Ts / GUARD_MEMORY)
        unit = self.bias_bound if guard_unit is None else np.asarray(guard_unit, dtype=float)
        if unit.shape != (n,) or not np.all(unit >= 0):
            raise ValueError(f"guard_unit must be {n} values >= 0, got {guard_unit!r}")
        self.guard_unit = np.minimum(unit, self.bias_bound)
        self._guard_gap = max(1, round(2.0 / (self.bias_bandwidth * Ts)))
        self._forget_slow = 1.0 / (1.0 - Ts / memory)
        cm = min(memory, 0.2) if change_memory is None else float(change_memory)
        if not (np.isfinite(cm) and Ts <= cm <= memory):
            raise ValueError(f"change_memory must be in [Ts, memory], got {change_memory}")
        self._forget_fast = 1.0 / (1.0 - Ts / cm)
        self.change_ratio, self.change_hold = float(change_ratio), float(change_hold)
        self.change_reset = bool(change_reset)
        self._a_fast, self._a_slow = 1.0 - np.exp(-1.0 / 3.0), Ts / 2.0
        std = block.std if block is not None else np.zeros(0)
        self.P0 = np.diag(std**2)
        self._p0_diag = std**2
        self.R = np.diag(np.asarray(noise, dtype=float) ** 2)
        self.reset()

    def reset(self) -> None:
        """Back to the nominal parameters, zero bias and the prior covariance."""
        self.theta = (self.block.theta0 if self.block is not None else np.zeros(0)).copy()
        self._bstate = np.zeros((self.bias_order, self.n))  # b, ḃ, b̈ (rows)
        self._bias = self._bstate[0]
        # the guard (rows): mean squared change per sample / b̄², its accumulated excess
        # over GUARD_SWING², the last bias; the last end of ±unit the bias arrived at (±1,
        # 0: none yet), the update of that arrival, the reversals in a row
        self._guard = np.zeros((6, self.n))
        self.guard_tripped_at = -1  # the update that switched the bias off; -1: on
        self.P = self.P0.copy()
        self.updates = 0
        self.changes = 0
        self.last_residual = np.zeros(self.n)
        self._e_fast = self._e_slow = 0.0
        self._hold = 0
        self._refresh()

    def _refresh(self) -> None:
        if self.block is None:
            self._pi, self._dpi = np.zeros(0), np.zeros((0, 0))
        else:
            self._pi, self._dpi = self.block.parameters(self.theta)

    @property
    def pi(self) -> np.ndarray:
        """Estimated parameters of the adapted bodies (10 per body); always physically
        consistent (see the block)."""
        return self._pi

    @property
    def bias(self) -> np.ndarray:
        """Estimated torque bias ``b`` [N·m] at the middle of the last sample, shape (nv,)
        (zeros without one)."""
        return self._bias

    @property
    def bias_active(self) -> bool:
        """Whether the bias is estimated (on, and not switched off by the guard)."""
        return self.has_bias and self.guard_tripped_at < 0

    @property
    def bias_rate(self) -> np.ndarray:
        """Estimated rate ``ḃ`` [N·m/s] of the bias, shape (nv,) (zeros for order 1)."""
        return self._bstate[1] if self.bias_order > 1 else np.zeros(self.n)

    def bias_ahead(self, dt: np.ndarray) -> np.ndarray:
        """The bias extrapolated ``dt`` [s] ahead of the middle of the last sample (shape
        (K,)) by its Taylor polynomial in a time that fades at the filter's bandwidth,
        ``τ = (1 − e^{−ω_b dt})/ω_b`` (so an estimated rate is not extrapolated beyond the
        filter's memory); shape (K, nv)."""
        w = self.bias_bandwidth
        tau = (1.0 - np.exp(-w * dt)) / w
        out = np.broadcast_to(self._bias, (len(dt), self.n)).copy()
        if self.bias_order > 1:
            out += np.multiply.outer(tau, self._bstate[1])
        if self.bias_order > 2:
            out += np.multiply.outer(0.5 * tau * tau, self._bstate[2])
        return out

    def masses(self) -> np.ndarray:
        """Payload mass, or each adapted link's mass [kg]."""
        return self.block.masses(self._pi) if self.block is not None else np.zeros(0)

    def regressor(self, x0: np.ndarray, x1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(Y, τ_known)`` of the sample from state ``x0`` to ``x1``: the full regressor
        at the midpoint (shape (nv, 10·nbodies)) and the torque of the fixed bodies."""
        n = self.n
        q = 0.5 * (x0[:n] + x1[:n])
        v = 0.5 * (x0[n:] + x1[n:])
        a = (x1[n:] - x0[n:]) / self.Ts
        Y = pin.computeJointTorqueRegressor(self.model, self.data, q, v, a)
        return Y, Y[:, self.rest] @ self.pi_all0[self.rest]

    def _forgetting(self, y: np.ndarray) -> float:
        """Covariance factor ``1/λ`` of this step: the slow memory, or the short one
        while a change is detected (module docstring)."""
        e = float(y @ np.linalg.solve(self.R, y)) / self.n
        self._e_fast += self._a_fast * (e - self._e_fast)
        if self.updates > 20 and self._e_fast > self.change_ratio * self._e_slow:
            if self._hold == 0:
                self.changes += 1
                if self.change_reset:
                    self.P[:] = self.P0
            self._hold = max(1, round(self.change_hold / self.Ts))
        else:
            # the slow average learns only while no change is detected, and never stays
            # above FLOOR_RATIO times the fast one: a start-up transient (a payload held
            # from t = 0, the estimate still at its prior) left it inflated for seconds,
            # and a payload released then went unseen
            self._e_slow += self._a_slow * (e - self._e_slow) if self.updates > 0 else e
            self._e_slow = min(self._e_slow, FLOOR_RATIO * self._e_fast)
        if self._hold > 0:
            self._hold -= 1
            return self._forget_fast
        return self._forget_slow

    def _watch(self) -> None:
        """The bias guard's step with this update's bias (its change since the last update,
        hand-over included; both within ``±b̄``, so one sample moves the average by at most
        ``4 T_s/GUARD_MEMORY``)."""
        g, b, unit = self._guard, self._bstate[0], self.guard_unit
        x = (b - g[2]) / np.maximum(self.bias_bound, 1e-300)  # a zero bound: a bias that is 0
        g[2] = b
        g[0] += self._guard_a * (x * x - g[0])
        g[1] = np.maximum(g[1] + g[0] / GUARD_SWING**2 - 1.0, 0.0)
        # the reversals: the bias arrives at +unit (or −unit) within _guard_gap samples of
        # its arrival at the other end (a half-period of at most 2/ω_b)
        end = np.sign(b) * (np.abs(b) >= unit)
        flip = (end != 0.0) & (end != g[3])
        if flip.any():
            fast = (g[3][flip] != 0.0) & (self.updates - g[4][flip] <= self._guard_gap)
            g[5][flip] = np.where(fast, g[5][flip] + 1.0, 0.0)
            g[3][flip] = end[flip]
            g[4][flip] = self.updates
        if np.any(g[1] >= self._guard_steps) or np.any(g[5] >= GUARD_REVERSALS):
            self.guard_tripped_at = self.updates
            self._bstate[:] = 0.0

    def update(self, x0: np.ndarray, x1: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """One step with the sample ``x0 → x1`` under torque ``tau`` [N·m]: RLS of the
        parameters (extended for nonlinear coordinates), then the bias.

        Returns the a-priori torque residual ``y − Y_S π̂_S − b̂`` [N·m], shape (nv,).
        """
        Y, known = self.regressor(x0, x1)
        p = self.p
        y = tau - known
        if p:
            YS = Y[:, self.cols]
            y = y - YS @ self._pi  # the parameters' a-priori residual
        resid = y - self._bias
        held = False
        if p:
            H = YS @ self._dpi
            theta, P = self.theta, self.P
            PH = P @ H.T
            S = H @ PH + self.R
            G = np.linalg.solve(S, PH.T).T  # gain, (p, n)
            step = G @ y
            if not self.block.linear:
                # trust region of the extended RLS: at most a tenth of a prior standard
                # deviation per coordinate and step (the linearisation is local)
                over = float(np.max(np.abs(step) / self.block.std))
                if over > 0.1:
                    step *= 0.1 / over
            theta += step
            P -= G @ PH.T
            P *= self._forgetting(y)
            # covariance resetting: the bias stays as it was while the parameters take the
            # change alone (no hand-over, no filter step)
            held = self.change_reset and self._hold > 0
            d = np.diag(P)
            over = d > self._p0_diag
            if over.any():
                sc = np.where(over, np.sqrt(self._p0_diag / np.maximum(d, 1e-300)), 1.0)
                P *= np.multiply.outer(sc, sc)
            P[:] = 0.5 * (P + P.T)
            self.block.constrain(theta)
            pi_old = self._pi
            self._refresh()
            y = tau - known - YS @ self._pi  # what the new parameters leave
            if self.bias_active and not held:
                # what the parameters now explain is no longer the bias's: hand it over
                # at once, or bias and parameters would count it twice while the bias
                # filter catches up
                self._bstate[0] -= YS @ (self._pi - pi_old)
        if self.bias_active:
            if not held:
                st = self._bstate
                st[:] = self._F @ st  # the state at the middle of this sample
                e = y - st[0]
                st += np.multiply.outer(self._L, e)
                np.clip(st[0], -self.bias_bound, self.bias_bound, out=st[0])
            if self.bias_guard:
                self._watch()
        self.updates += 1
        self.last_residual = resid
        return resid
