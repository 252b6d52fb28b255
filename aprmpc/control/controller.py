"""The interface every controller shares: ``reset()`` then ``step(t, x) -> tau``.

A controller is built from a robot model, a reference ``t -> (q_r, v_r, a_r)`` (so an MPC
can look ahead) and a sampling time. ``step`` is the single call of a closed loop; after
it, :attr:`Controller.info` holds the diagnostics of that step.

What :meth:`Controller.step` does with a bad call (the same for every controller):

=============================== ==========================================================
call                            behaviour
=============================== ==========================================================
``x`` of the wrong shape        :class:`~aprmpc.exceptions.DimensionError` naming ``x``
``x`` not numeric (or complex)  ``TypeError`` naming ``x``
``x`` with NaN/inf entries, or  **safe torque**: gravity compensation ``G(q)`` of the last
implausible: ``q`` more than    valid measurement (of ``q_r(t)`` before any), clipped; the
2π outside its limits, ``|v|``  control law is not run and ``info.measurement_rejected``
above 10× its limit             is set
control law returns NaN/inf     the same safe torque, ``info.output_rejected`` set
``t`` not a real scalar         ``DimensionError`` / ``TypeError`` naming ``t``
``t`` NaN/inf                   :class:`~aprmpc.exceptions.NonFiniteError` naming ``t``
``t`` equal to the last step's  the last torque again (a copy), nothing recomputed,
                                ``info.repeated`` set
``t`` before the last step's    :class:`~aprmpc.exceptions.TimeOrderError` (call
                                ``reset(t0)`` to start a new run)
a **stale** joint: its ``q``    ``info.measurement_stale`` set; the observer (if any)
and ``v`` bitwise equal to the  predicts the joint instead of correcting by it; an MPC
last accepted sample's while    predicts it by its model and pauses its estimator
it moved (``|v| Ts`` above      (:mod:`~aprmpc.control.mpc`); other laws get the held
the resolution of ``q``)        value
=============================== ==========================================================

Gravity compensation rather than the last torque: the last torque may be accelerating the
arm along the reference and would keep doing so for as long as the sensor is lost; ``G(q)``
lets the arm coast (friction slows it). An implausible measurement is no state of the arm
(a sensor glitch); passing it to an MPC made ProxQP iterate for seconds on 1e300-sized
data. Joints without finite limits are bounded by ±1e3 rad and ±1e4 rad/s instead.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from ..exceptions import DimensionError, NonFiniteError, TimeOrderError
from ..model.reference import Reference, ReferenceFn, as_reference
from ..model.robot import RobotModel
from .noise_estimator import SensorNoiseEstimator
from .observer import StateObserver, check_sensor_noise
from .timing import TimingCompensator


@dataclass
class StepInfo:
    """Diagnostics of the last control step (overwritten in place every step).

    Attributes
    ----------
    compute_time : float
        Wall time of ``step`` [s].
    qp_status : int
        0: solved or no QP; 1: solved without the terminal set (not yet reached, or
        relaxed); 2: QP failed and the fallback plan was applied; 3: solved with soft
        state constraints.
    qp_iter : int
        Solver iterations (0 without a QP).
    fallback : bool
        The torque came from the fallback (shifted previous plan).
    pred_error : float
        ‖one-step prediction error‖ of the model in use (NaN without a model).
    pred_error_nominal : float
        The same for the nominal model without adaptation (NaN without a model).
    predicted : ndarray or None
        Predicted states ``[x(k|k), …, x(k+Np|k)]``, shape (Np+1, nx), or None.
    demand : ndarray or None
        The torque the control law asked for before clipping to the limits [N·m],
        shape (nv,) (a view, overwritten by the next step).
    w_exit : bool
        The one-step residual of the model fell outside the tube's disturbance set ``W``
        (the tube's assumption did not hold over the last sample).
    terminal : bool
        The terminal set was enforced in this step's QP.
    slack : float
        Slack of the soft-constrained QP (0 unless ``qp_status == 3``).
    measurement_rejected : bool
        The measurement held NaN/inf or was implausible: the safe torque was returned
        (module docstring).
    output_rejected : bool
        The control law returned a NaN/inf torque: the safe torque was returned.
    repeated : bool
        ``t`` equalled the previous step's: the previous torque was returned again.
    measurement_stale : bool
        A moving joint's measurement repeated the last one bit for bit (a held sensor;
        module docstring).
    """

    compute_time: float = 0.0
    qp_status: int = 0
    qp_iter: int = 0
    fallback: bool = False
    pred_error: float = float("nan")
    pred_error_nominal: float = float("nan")
    predicted: np.ndarray | None = None
    demand: np.ndarray | None = None
    w_exit: bool = False
    terminal: bool = False
    slack: float = 0.0
    measurement_rejected: bool = False
    output_rejected: bool = False
    repeated: bool = False
    measurement_stale: bool = False


def _as_time(t: object) -> float:
    """``t`` as a finite float, or a typed error naming ``t``."""
    if isinstance(t, (bool, np.bool_)) or isinstance(t, (str, bytes)):
        raise TypeError(f"t must be a real number of seconds, got {t!r}")
    arr = np.asarray(t)
    if arr.shape != ():
        raise DimensionError(f"t must be a scalar time [s], got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.number) or np.iscomplexobj(arr):
        raise TypeError(f"t must be a real number of seconds, got {t!r}")
    value = float(arr)
    if not np.isfinite(value):
        raise NonFiniteError(f"t must be finite, got {value}")
    return value


class Controller(ABC):
    """Base class of the controllers.

    Parameters
    ----------
    robot : RobotModel
        The controller's model of the arm (it owns its own Pinocchio data).
    reference : Reference or callable ``t -> (q_r, v_r, a_r)``
        Joint reference [rad, rad/s, rad/s²].
    Ts : float
        Sampling time [s].
    measurement_delay : int
        Known delay of the measurement [whole samples]; compensated by a predictor
        (:mod:`~aprmpc.control.timing`). 0: none.
    actuator_lag : float or array_like, shape (nv,)
        Known first-order actuator time constant per joint [s]; compensated by inverting
        it (:mod:`~aprmpc.control.timing`). 0: none.
    sensor_noise_q, sensor_noise_v : float or array_like, shape (nv,), or "auto"
        Std of the position [rad] and velocity [rad/s] measurement noise; when not zero the
        control law gets the state of an observer on the controller's model instead of the
        measurement (:mod:`~aprmpc.control.observer`). 0: none. ``"auto"`` (both): the
        controller estimates the noise from its measurements and runs the observer with
        the estimate (:mod:`~aprmpc.control.noise_estimator`).

    Notes
    -----
    Every controller clips its command to the robot's torque limits ``robot.tau_max``,
    so a returned torque is always admissible and finite. Subclasses implement
    :meth:`_step` (and call ``super().reset(t0)`` from their ``reset``); :meth:`step`
    validates the call and applies the safe behaviour of the module docstring.
    """

    name = "controller"

    def __init__(self, robot: RobotModel, reference: Reference | ReferenceFn, Ts: float = 0.01,
                 *, measurement_delay: int = 0, actuator_lag: float | np.ndarray = 0.0,
                 sensor_noise_q: float | np.ndarray | str = 0.0,
                 sensor_noise_v: float | np.ndarray | str = 0.0):
        if not (isinstance(Ts, (int, float)) and np.isfinite(Ts) and Ts > 0):
            raise ValueError(f"Ts must be a positive number of seconds, got {Ts!r}")
        self.robot = robot
        self.reference = as_reference(reference, robot.nq)
        self.Ts = float(Ts)
        self.nq, self.nv, self.nx = robot.nq, robot.nv, robot.nx
        self.tau_max = robot.tau_max.copy()
        self._tau_min = -self.tau_max
        self.info = StepInfo()
        q_lo, q_hi = robot.q_min - 2 * np.pi, robot.q_max + 2 * np.pi
        v_hi = np.where(np.isfinite(robot.v_max) & (robot.v_max > 0), 10 * robot.v_max, 1e4)
        self._plausible_lo = np.concatenate([np.where(np.isfinite(q_lo), q_lo, -1e3), -v_hi])
        self._plausible_hi = np.concatenate([np.where(np.isfinite(q_hi), q_hi, 1e3), v_hi])
        self._forget_steps()
        self.timing: TimingCompensator | None = None
        self.observer: StateObserver | None = None
        self.noise_estimator: SensorNoiseEstimator | None = None
        self.set_timing(measurement_delay, actuator_lag)
        self.set_observer(sensor_noise_q, sensor_noise_v)

    def set_timing(self, measurement_delay: int = 0,
                   actuator_lag: float | np.ndarray = 0.0) -> None:
        """Compensate a known measurement delay [samples] and actuator lag [s] from now on
        (:mod:`~aprmpc.control.timing`; both 0: none). The predictor integrates
        ``self.model`` when the controller has its own (an adaptive MPC's estimate), else
        ``robot.model``. Raises ``ValueError``/``TypeError`` naming the argument."""
        comp = TimingCompensator(self.robot, self.Ts, measurement_delay, actuator_lag,
                                 self.tau_max, getattr(self, "model", None))
        self.timing = comp if comp.active else None
        if self.noise_estimator is not None:  # its torque history follows the delay
            self.set_observer("auto", "auto")
        elif self.observer is not None:  # the observer's torque history follows the delay
            self.set_observer(self.observer.noise_q, self.observer.noise_v)

    def set_observer(self, sensor_noise_q: float | np.ndarray | str = 0.0,
                     sensor_noise_v: float | np.ndarray | str = 0.0) -> None:
        """Filter the measurement by a state observer on the controller's model from now on
        (:mod:`~aprmpc.control.observer`), for sensors with noise std ``sensor_noise_q``
        [rad], ``sensor_noise_v`` [rad/s] (both 0: none, the law gets the measurement);
        both ``"auto"``: estimate the noise from the measurements from now on
        (:mod:`~aprmpc.control.noise_estimator`) and filter with the estimate. Raises
        ``ValueError`` naming the argument."""
        if any(isinstance(a, str) for a in (sensor_noise_q, sensor_noise_v)):
            for name, val in (("sensor_noise_q", sensor_noise_q),
                              ("sensor_noise_v", sensor_noise_v)):
                if not (isinstance(val, str) and val == "auto"):
                    raise ValueError(f"{name} must be a noise std >= 0 or, with the other "
                                     f"also 'auto', 'auto'; got {val!r}")
            self.observer = None
            self.noise_estimator = None
            if self.nq == self.nv:  # the residuals difference positions
                self.noise_estimator = SensorNoiseEstimator(self._observer_model(), self.Ts,
                                                            self._delay())
            return
        nq, nv = check_sensor_noise(sensor_noise_q, sensor_noise_v, self.nv)
        self.noise_estimator = None
        self.observer = self._make_observer(nq, nv)

    def _delay(self) -> int:
        """The known measurement delay [samples] (0 without timing compensation)."""
        return self.timing.delay if self.timing is not None else 0

    def _make_observer(self, nq: np.ndarray, nv: np.ndarray) -> StateObserver | None:
        """An observer for noise std ``nq`` [rad], ``nv`` [rad/s] (shape (nv,)); None
        without noise."""
        if not (nq.any() or nv.any()):
            return None
        return StateObserver(self._observer_model(), self.Ts, nq, nv, self._delay())

    def _noise_estimated(self) -> None:
        """The noise estimator made a new estimate: run the observer with it (keeping its
        state), or none where no joint has noise."""
        old = self.observer
        self.observer = self._make_observer(self.noise_estimator.noise_q,
                                            self.noise_estimator.noise_v)
        if self.observer is not None and old is not None:
            self.observer.take_state(old)
        self._bind_step()

    def _bind_step(self) -> None:  # noqa: B027 (optional hook)
        """Hook: the filtering of the measurement changed (a compiled step rebinds)."""

    def _forget_steps(self) -> None:
        self._step_last_t: float | None = None
        self._step_last_tau: np.ndarray | None = None
        self._step_last_q: np.ndarray | None = None
        self._step_last_x: np.ndarray | None = None  # the last accepted measurement
        self._stale: np.ndarray | None = None  # this step's stale joints (bool, (nv,))

    def reset(self, t0: float = 0.0) -> None:
        """Forget the past (integrators, estimates, warm starts) before a new run."""
        self.info = StepInfo()
        self._forget_steps()
        if self.timing is not None:
            self.timing.reset()
        if self.noise_estimator is not None:  # a new run: estimate afresh, no filter yet
            self.noise_estimator.reset()
            self.observer = None
            self._bind_step()
        if self.observer is not None:
            self.observer.reset()

    def prepare(self) -> None:
        """Work for the next step that needs no measurement, to call between steps (while
        the actuators hold the torque): the preparation phase of a real-time iteration,
        which takes it out of the step's latency. ``step`` does whatever it left undone, so
        calling it or not never changes a torque. A no-op here; the MPCs compute the next
        window's model rows and, with the compiled step, the part of the QP solution
        that needs no measurement (``aprmpc.run`` calls it after each sample and records
        its time)."""
        return None  # a control law without a preparation phase

    def step(self, t: float, x: np.ndarray) -> np.ndarray:
        """Torque [N·m], shape (nv,), to hold over ``[t, t + Ts)`` given the measured
        state ``x = [q; v]``, shape (2 nv,). Always finite and within ``±tau_max``.

        Raises
        ------
        DimensionError
            If ``x`` does not have shape (2 nv,) or ``t`` is not a scalar.
        TypeError
            If ``x`` or ``t`` is not real-valued.
        NonFiniteError
            If ``t`` is NaN/inf (a NaN/inf ``x`` gets the safe torque instead).
        TimeOrderError
            If ``t`` is before the previous step's time.
        """
        start = time.perf_counter()
        t = _as_time(t)
        x = self._as_state(x)
        info = self.info
        last = self._step_last_t
        if last is not None:
            tol = 1e-12 * max(1.0, abs(last))
            if t < last - tol:
                raise TimeOrderError(f"t = {t!r} s is before the previous step's t = {last!r} s; "
                                     "call reset(t0) to start a new run")
            if t <= last + tol:
                info.repeated = True
                info.compute_time = time.perf_counter() - start
                return self._step_last_tau.copy()
        info.repeated = False
        if np.all((x >= self._plausible_lo) & (x <= self._plausible_hi)):  # False for NaN too
            info.measurement_rejected = False
            stale = self._stale = self._stale_joints(x)
            info.measurement_stale = stale is not None
            self._step_last_x = x.copy()
            est = self.noise_estimator
            collecting = est is not None and est.active
            offset = None
            if collecting or self.observer is not None:
                offset = self._model_torque_offset()  # writes the estimate into the model
            if collecting:
                if stale is not None:
                    est.interrupt()
                elif est.add(x):
                    self._noise_estimated()
                elif not est.active:  # the last milestone, with no block to estimate
                    self._bind_step()
            obs = self.observer
            if obs is not None:
                x = obs.update(x, offset, stale)
            if self.timing is not None:
                x = self.timing.current_state(x)
            tau = self._step(t, x)
            self._step_last_q = x[: self.nq].copy()
            info.output_rejected = not np.isfinite(tau).all()
            if info.output_rejected:
                tau = self._safe_torque(t)
        else:
            if self.observer is not None:
                self.observer.forget()
            if self.noise_estimator is not None:
                self.noise_estimator.interrupt()
            self._on_rejected_measurement(t)
            info.measurement_rejected, info.output_rejected = True, False
            tau = self._safe_torque(t)
        if self.timing is not None:
            tau, demand = self.timing.command(tau)
            if demand is not None:
                info.demand = demand
        if self.observer is not None or self.noise_estimator is not None:
            delivered = self.timing.delivered if self.timing is not None else tau
            if self.observer is not None:
                self.observer.delivered(delivered)
            if self.noise_estimator is not None:
                self.noise_estimator.delivered(delivered)
        self._step_last_t = t
        self._step_last_tau = tau.copy()
        info.compute_time = time.perf_counter() - start
        return tau

    def _as_state(self, x: object) -> np.ndarray:
        try:
            arr = np.asarray(x)
        except (TypeError, ValueError) as exc:  # ragged sequences
            raise DimensionError(f"x must have shape ({self.nx},): {exc}") from None
        if arr.shape != (self.nx,):
            raise DimensionError(f"x must have shape ({self.nx},), got {arr.shape}")
        if not (np.issubdtype(arr.dtype, np.number) or arr.dtype == bool) \
                or np.iscomplexobj(arr):
            raise TypeError(f"x must hold real numbers, got dtype {arr.dtype}")
        return arr.astype(float, copy=False)

    def _stale_joints(self, x: np.ndarray) -> np.ndarray | None:
        """The joints whose ``q`` and ``v`` equal the last accepted sample's bit for bit
        while it moved (bool, shape (nv,)), or None (module docstring)."""
        prev = self._step_last_x
        if prev is None or self.nq != self.nv:
            return None
        n = self.nv
        same = (x[:n] == prev[:n]) & (x[n:] == prev[n:])
        if not same.any():
            return None
        moving = np.abs(prev[n:]) * self.Ts > 1e-12 * (1.0 + np.abs(prev[:n]))
        stale = same & moving
        return stale if stale.any() else None

    def _safe_torque(self, t: float) -> np.ndarray:
        """Gravity compensation of the last valid measured ``q`` (``q_r(t)`` before any),
        clipped; the step's diagnostics say no QP ran."""
        q = self._step_last_q if self._step_last_q is not None else self.reference(t)[0]
        info = self.info
        info.qp_status, info.qp_iter, info.fallback = 0, 0, False
        info.pred_error = info.pred_error_nominal = float("nan")
        info.predicted = None
        g = self.robot.gravity(q)
        if not np.isfinite(g).all():  # cannot happen with a finite q; never return NaN
            g = np.zeros(self.nv)
        return self._clip(g)

    def _observer_model(self):
        """The Pinocchio model the observer integrates: ``self.model`` when the controller
        has its own, else ``robot.model``."""
        return getattr(self, "model", self.robot.model)

    def _model_torque_offset(self) -> np.ndarray | None:
        """Torque [N·m], shape (nv,), the controller's model adds to the delivered torque
        to predict the plant (an estimated bias), for the observer; None: nothing."""
        return None

    def _on_rejected_measurement(self, t: float) -> None:  # noqa: B027 (optional hook)
        """Hook: a measurement was rejected at ``t`` and :meth:`_step` is skipped.
        Controllers that pair consecutive steps (e.g. an estimator comparing the
        prediction of step k−1 with the measurement of step k) override it to forget the
        pending prediction. The default does nothing."""

    @abstractmethod
    def _step(self, t: float, x: np.ndarray) -> np.ndarray:
        """Compute the torque; ``x`` is already validated."""

    def settings(self) -> dict:
        """The controller's settings, for the run record."""
        out = {"name": self.name, "Ts": self.Ts}
        if self.timing is not None:
            out["timing"] = self.timing.settings()
        if self.observer is not None:
            out["observer"] = self.observer.settings()
        if self.noise_estimator is not None:
            out["noise_estimate"] = self.noise_estimator.settings()
        return out

    def _clip(self, tau: np.ndarray) -> np.ndarray:
        """Clip to ``±tau_max`` (two ufunc calls: cheaper than ``np.clip`` on small arrays);
        the unclipped demand is kept in :attr:`info` ``.demand``."""
        self.info.demand = tau
        out = np.minimum(tau, self.tau_max)
        return np.maximum(out, self._tau_min, out=out)
