"""Computed-torque control (inverse dynamics + PD), the textbook reference.

``tau = M(q) (a_r + Kp (q_r - q) + Kd (v_r - v)) + C(q, v) v + G(q)``, evaluated with one
RNEA call on the controller's (nominal) model.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .._validation import broadcast_vector
from .controller import Controller


class ComputedTorque(Controller):
    """Computed-torque controller.

    Parameters
    ----------
    robot, reference, Ts
        See :class:`~aprmpc.control.controller.Controller`.
    kp, kd : float or array_like, shape (nv,)
        Outer-loop gains [1/s², 1/s]; defaults 400 and 40 (critically damped, 20 rad/s).
    measurement_delay, actuator_lag, sensor_noise_q, sensor_noise_v
        Known timing to compensate and sensor noise to filter
        (:class:`~aprmpc.control.controller.Controller`).
    """

    name = "ctc"

    def __init__(self, robot, reference, Ts=0.01, *, kp=400.0, kd=40.0,
                 measurement_delay: int = 0, actuator_lag: float | np.ndarray = 0.0,
                 sensor_noise_q: float | np.ndarray | str = 0.0,
                 sensor_noise_v: float | np.ndarray | str = 0.0):
        super().__init__(robot, reference, Ts, measurement_delay=measurement_delay,
                         actuator_lag=actuator_lag, sensor_noise_q=sensor_noise_q,
                         sensor_noise_v=sensor_noise_v)
        self.kp = broadcast_vector(kp, self.nv, "kp")
        self.kd = broadcast_vector(kd, self.nv, "kd")

    def _step(self, t, x):
        n = self.nq
        q_r, v_r, a_r = self.reference(t)
        q, v = x[:n], x[n:]
        a = a_r + self.kp * (q_r - q) + self.kd * (v_r - v)
        tau = pin.rnea(self.robot.model, self.robot.data, q, v, a)
        return self._clip(np.asarray(tau))

    def settings(self):
        return {**super().settings(), "kp": self.kp.tolist(), "kd": self.kd.tolist()}
