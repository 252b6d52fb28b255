"""Known sensing and actuation timing, compensated around any control law.

A controller computes its torque as if the measured state were the state now and the
torque acted at once. Two parts of a real loop break that, and every controller of the
toolkit is thrown off by them (an MPC tuned for 1e-6 rad loses the arm to one sample of
delay at ``Ts = 10 ms``; docs/ROBUSTNESS.md):

* a **measurement delay** of ``d`` whole samples: the measurement at step ``k`` is the
  state of step ``k − d``;
* a first-order **actuator lag** ``T τ̇_a = τ − τ_a`` per joint (a hydraulic or
  current-controlled drive).

When the controller is told them (``measurement_delay``, ``actuator_lag`` of every
controller), :class:`TimingCompensator` wraps the control law:

* **Predictor** (a Smith-predictor state estimate): the measured ``x_{k−d}`` is integrated
  ``d`` samples forward by the controller's own model (RK4 on ABA,
  :func:`~aprmpc.model.integrate.rk4_sampler`) under the torques the actuators delivered
  over those samples, which the compensator remembers. On a plant equal to the model the
  prediction is the true state to integration accuracy (tests/test_timing.py); with
  mismatch the error is that of ``d`` samples of open-loop prediction. Before ``d``
  samples have passed the plant's delay line repeats its first value, and the predictor
  integrates the torques applied since the start.
* **Lag inversion**: with ``a = exp(−Ts/T)``, the command ``c_k = (u_k − a τ_a,k) / (1 − a)``
  (clipped to the limits) brings the actuator's output to the law's torque ``u_k`` at the
  end of the sample (``τ_a,k+1 = u_k`` when ``c_k`` is not clipped); the compensator tracks
  ``τ_a`` by the same exact discretisation of its commands, starting from gravity
  compensation at the first measurement (the plant's actuators start there). Matching the
  sample's *mean* torque instead would need ``1/(1 − β)`` with ``β = (T/Ts)(1 − a)``
  (6.7 at T = 30 ms, Ts = 10 ms) and makes ``τ_a`` ring with ratio
  ``a − (1 − a) β/(1 − β)`` (−0.9 there): the end-point inverse is the stable one. What
  remains is a fractional delay of ``β`` samples within each sample, which the
  predictor's torque history holds exactly (the mean ``c + (τ_a − c) β`` of each sample).

The command is more aggressive than the law's torque (×``1/(1 − a)`` on its changes: 1.2
at T = 5 ms, 3.5 at 30 ms); the actuator's output is what the law asked for. Elastic joints
are not compensated (their state is not measured).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from .._validation import broadcast_vector
from ..model.robot import RobotModel

__all__ = ["TimingCompensator", "check_timing"]


def check_timing(measurement_delay: object, actuator_lag: object, n: int
                 ) -> tuple[int, np.ndarray]:
    """Validated ``(measurement_delay, actuator_lag)``: an integer number of samples ≥ 0 and
    per-joint time constants ≥ 0 [s], shape (n,). Raises ``ValueError``/``TypeError``
    naming the argument."""
    if isinstance(measurement_delay, bool) or not isinstance(measurement_delay,
                                                             (int, np.integer)):
        raise TypeError(f"measurement_delay must be an integer number of samples, got "
                        f"{measurement_delay!r}")
    if measurement_delay < 0:
        raise ValueError(f"measurement_delay must be >= 0 samples, got {measurement_delay}")
    lag = broadcast_vector(actuator_lag, n, "actuator_lag")
    if not (np.isfinite(lag).all() and (lag >= 0).all()):
        raise ValueError(f"actuator_lag must be finite and >= 0 [s], got {actuator_lag!r}")
    return int(measurement_delay), lag


class TimingCompensator:
    """Predictor for a known measurement delay and inverse of a known actuator lag.

    Parameters
    ----------
    robot : RobotModel
        The controller's model (the predictor integrates it as its inertias are at each
        call, so an adapted model predicts with its estimate).
    Ts : float
        Sampling time [s].
    measurement_delay : int
        Whole samples between the state and its measurement.
    actuator_lag : float or array_like, shape (nv,)
        First-order actuator time constant per joint [s] (0: none).
    tau_max : ndarray, shape (nv,)
        Torque limits the command is clipped to [N·m].
    model : pinocchio.Model, optional
        The model the predictor integrates (default ``robot.model``; an adaptive MPC
        passes its own copy, which holds its inertial estimate).
    """

    def __init__(self, robot: RobotModel, Ts: float, measurement_delay: int,
                 actuator_lag, tau_max: np.ndarray, model=None) -> None:
        from ..model.integrate import rk4_sampler

        n = robot.nv
        self.robot = robot
        self.Ts = float(Ts)
        self.delay, self.lag = check_timing(measurement_delay, actuator_lag, n)
        self.tau_max = np.asarray(tau_max, dtype=float)
        self._lagged = self.lag > 0
        self._any_lag = bool(self._lagged.any())
        T = np.where(self._lagged, self.lag, 1.0)
        self._a = np.where(self._lagged, np.exp(-self.Ts / T), 0.0)
        self._gain = 1.0 / (1.0 - self._a)
        self._beta = np.where(self._lagged, T / self.Ts * (1.0 - self._a), 0.0)
        self._sample = rk4_sampler(robot.model if model is None else model) \
            if self.delay else None
        self.reset()

    @property
    def actuator_state(self) -> np.ndarray | None:
        """The lagged actuators' output the compensator expects now [N·m], shape (nv,)
        (None before the first step or without lag)."""
        return None if self._tau_a is None else np.where(self._lagged, self._tau_a, 0.0)

    @property
    def active(self) -> bool:
        """Whether there is anything to compensate."""
        return bool(self.delay or self._any_lag)

    def reset(self) -> None:
        """Forget the torque history and the actuator state (a new run)."""
        self._history: deque = deque(maxlen=max(self.delay, 1))
        self._tau_a: np.ndarray | None = None
        self.prediction: np.ndarray | None = None
        self.requested: np.ndarray | None = None
        self.delivered: np.ndarray | None = None

    def current_state(self, x: np.ndarray) -> np.ndarray:
        """The state now, shape (2 nv,), from the measured (delayed) ``x``: ``x`` itself
        without delay, else ``x`` integrated over the remembered samples (``x`` when the
        prediction is not finite)."""
        if self._tau_a is None and self._any_lag:
            self._tau_a = np.where(self._lagged, self.robot.gravity(x[: self.robot.nq]), 0.0)
        if not self.delay or not self._history:
            self.prediction = x
            return x
        xp = x
        for tau in self._history:
            xp = self._sample(xp, tau, self.Ts)
        if not np.isfinite(xp).all():
            xp = x
        self.prediction = xp
        return xp

    def command(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """The command that makes the actuators deliver ``u`` [N·m], shape (nv,), and its
        demand before clipping (None without lag: the law's own demand stands); remembers
        what the actuators deliver over the sample (:attr:`delivered`) and the law's
        torque (:attr:`requested`)."""
        self.requested = u
        if self._any_lag:  # a joint without lag has a = 0, gain 1, beta 0: cmd = u
            tau_a = self._tau_a if self._tau_a is not None else u
            demand = (u - self._a * tau_a) * self._gain
            cmd = np.clip(demand, -self.tau_max, self.tau_max)
            delivered = cmd + (tau_a - cmd) * self._beta
            self._tau_a = self._a * tau_a + (1.0 - self._a) * cmd
        else:  # the command is the law's own torque: its demand stays the law's
            cmd = delivered = u
            demand = None
        self.delivered = delivered
        if self.delay:
            self._history.append(np.array(delivered, dtype=float))
        return cmd, demand

    def settings(self) -> dict:
        """The compensated timing, for the run record."""
        return {"measurement_delay": self.delay, "actuator_lag": self.lag.tolist()}
