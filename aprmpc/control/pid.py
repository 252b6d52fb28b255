"""PID baselines: the paper's fixed-gain PID and a fair, inertia-scaled PID.

Both act per joint on ``e = q_r - q`` and ``ė = v_r - v``::

    tau = tau_0(q) + Kp e + Ki ∫e dt + Kd ė

with ``tau_0 = 0`` for the paper's PID and ``tau_0 = G(q)`` (gravity compensation) for
the fair one. Anti-windup: the integrator is frozen while the command saturates in
the direction that would grow it (conditional integration), and clamped so that
``|Ki ∫e| <= tau_max``.
"""

from __future__ import annotations

import numpy as np

from .._validation import broadcast_vector
from .controller import Controller


class PID(Controller):
    """Independent-joint PID with anti-windup.

    Parameters
    ----------
    robot, reference, Ts
        See :class:`~aprmpc.control.controller.Controller`.
    kp, ki, kd : float or array_like, shape (nv,)
        Gains [N·m/rad, N·m/(rad·s), N·m·s/rad]; the paper's are 107, 50, 10.
    gravity_compensation : bool
        Add ``G(q)`` from the model.
    measurement_delay, actuator_lag, sensor_noise_q, sensor_noise_v
        Known timing to compensate and sensor noise to filter
        (:class:`~aprmpc.control.controller.Controller`).
    """

    name = "pid"

    def __init__(self, robot, reference, Ts=0.01, *, kp=107.0, ki=50.0, kd=10.0,
                 gravity_compensation=False, measurement_delay: int = 0,
                 actuator_lag: float | np.ndarray = 0.0,
                 sensor_noise_q: float | np.ndarray | str = 0.0,
                 sensor_noise_v: float | np.ndarray | str = 0.0):
        super().__init__(robot, reference, Ts, measurement_delay=measurement_delay,
                         actuator_lag=actuator_lag, sensor_noise_q=sensor_noise_q,
                         sensor_noise_v=sensor_noise_v)
        n = self.nv
        self.kp = broadcast_vector(kp, n, "kp")
        self.ki = broadcast_vector(ki, n, "ki")
        self.kd = broadcast_vector(kd, n, "kd")
        self.gravity_compensation = bool(gravity_compensation)
        self._int_max = np.where(self.ki > 0, self.tau_max / np.maximum(self.ki, 1e-300), np.inf)
        self.reset()

    def reset(self, t0: float = 0.0) -> None:
        super().reset(t0)
        self._integral = np.zeros(self.nv)

    def _step(self, t, x):
        n = self.nq
        q_r, v_r, _ = self.reference(t)
        e = q_r - x[:n]
        de = v_r - x[n:]
        tau = self.kp * e + self.kd * de + self.ki * self._integral
        if self.gravity_compensation:
            tau += self.robot.gravity(x[:n])
        # conditional integration: do not integrate an error that pushes a saturated joint further
        saturated = (np.abs(tau) >= self.tau_max) & (np.sign(tau) == np.sign(e))
        self._integral = np.where(saturated, self._integral, self._integral + e * self.Ts)
        np.clip(self._integral, -self._int_max, self._int_max, out=self._integral)
        return self._clip(tau)

    def settings(self):
        return {**super().settings(), "kp": self.kp.tolist(), "ki": self.ki.tolist(),
                "kd": self.kd.tolist(), "gravity_compensation": self.gravity_compensation}


class FairPID(PID):
    """PID with gravity compensation and gains scaled to each joint's inertia.

    With the effective inertia ``J_i = 1 / (M⁻¹(q))_ii`` at the reference's start (the
    inertia joint ``i`` shows when the other joints are free; smaller than ``M_ii`` where
    links couple), the gains place the closed-loop poles of ``J s³ + Kd s² + Kp s + Ki``
    at ``-ω`` (triple pole): ``Kp = 3 J ω²``, ``Kd = 3 J ω``, ``Ki = J ω³``. The sampled
    derivative loop then has ``Kd Ts / J = 3 ω Ts`` (0.45 at the defaults), far from the
    value 2 where it oscillates at the Nyquist frequency. Scaling by ``M_ii`` instead made
    joint 3 of the paper's arm chatter at 15 rad/s (``M_33 / J_3 ≈ 3.8``).

    Parameters
    ----------
    bandwidth : float
        ``ω`` [rad/s].
    """

    name = "pid-fair"

    def __init__(self, robot, reference, Ts=0.01, *, bandwidth=15.0,
                 measurement_delay: int = 0, actuator_lag: float | np.ndarray = 0.0,
                 sensor_noise_q: float | np.ndarray | str = 0.0,
                 sensor_noise_v: float | np.ndarray | str = 0.0):
        ref = reference
        from ..model.reference import as_reference

        q0 = as_reference(ref, robot.nq)(0.0)[0]
        J = 1.0 / np.diag(np.linalg.inv(robot.mass_matrix(q0)))
        w = float(bandwidth)
        if not w > 0:
            raise ValueError(f"bandwidth must be > 0, got {bandwidth}")
        self.bandwidth = w
        super().__init__(robot, reference, Ts, kp=3 * J * w**2, ki=J * w**3, kd=3 * J * w,
                         gravity_compensation=True, measurement_delay=measurement_delay,
                         actuator_lag=actuator_lag, sensor_noise_q=sensor_noise_q,
                         sensor_noise_v=sensor_noise_v)

    def settings(self):
        return {**super().settings(), "bandwidth": self.bandwidth}
