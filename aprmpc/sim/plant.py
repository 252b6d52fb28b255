r"""The simulated robot: true nonlinear dynamics that may differ from the controller's model.

The plant integrates

.. math::

    M_p(q)\,\ddot q + C_p(q,\dot q)\dot q + G_p(q)
        = \mathrm{sat}(\tau) - B_v \dot q - \tau_c \tanh(\dot q/\epsilon) + \omega(t, q, \dot q)

with classical RK4 at a fixed substep (1 ms by default); the commanded torque is held
constant over each control sample (zero-order hold) and the disturbance ``ω`` is
evaluated at every RK4 stage. ``M_p, C_p, G_p`` come from a copy of the robot's Pinocchio
model with per-link mass scaling and an optional point payload at the end effector.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from .._validation import as_vector, broadcast_vector
from ..exceptions import DimensionError, NonFiniteError
from ..model.robot import RobotModel

DisturbanceFn = Callable[[float, np.ndarray, np.ndarray], np.ndarray]


@dataclass
class PlantConfig:
    """How the plant differs from the nominal model.

    Attributes
    ----------
    mass_scale : dict[int, float] or array_like or None
        Factor on the mass *and* rotational inertia of each moving link: a dict
        ``{joint index (1-based, Pinocchio numbering): factor}`` or an array of ``nv``
        factors. ``{3: 1.2}`` makes link 3 of the paper's arm 20 % heavier.
    payload_mass : float
        Point mass [kg] added at the end-effector frame.
    viscous : float or array_like, shape (nv,)
        Viscous friction coefficients ``B_v`` [N·m·s/rad].
    coulomb : float or array_like, shape (nv,)
        Coulomb friction levels ``τ_c`` [N·m], smoothed by ``tanh(v / coulomb_eps)``.
    coulomb_eps : float
        Velocity scale of the Coulomb smoothing [rad/s].
    disturbance : callable ``(t, q, v) -> tau`` or None
        Additive torque disturbance ``ω`` [N·m], shape (nv,).
    saturate : bool
        Clip the commanded torque at the URDF effort limits.
    noise_q, noise_v : float or array_like
        Standard deviation of Gaussian measurement noise on ``q`` [rad] and ``v`` [rad/s].
    dt : float
        RK4 substep [s].
    seed : int
        Seed of the torque- and measurement-noise generators.
    """

    mass_scale: dict[int, float] | np.ndarray | None = None
    payload_mass: float = 0.0
    viscous: float | np.ndarray = 0.0
    coulomb: float | np.ndarray = 0.0
    coulomb_eps: float = 0.01
    disturbance: DisturbanceFn | None = None
    saturate: bool = True
    torque_noise: float | np.ndarray = 0.0
    noise_q: float | np.ndarray = 0.0
    noise_v: float | np.ndarray = 0.0
    dt: float = 1e-3
    seed: int = 0
    extra: dict = field(default_factory=dict)  # free-form metadata kept in run records


def perturbed_model(robot: RobotModel, config: PlantConfig) -> pin.Model:
    """Return a copy of ``robot.model`` with the mass scaling and payload of ``config``."""
    model = robot.model.copy()
    scale = config.mass_scale
    if scale is not None:
        if isinstance(scale, dict):
            items = scale.items()
        else:
            arr = broadcast_vector(scale, robot.nv, "mass_scale")
            items = ((j, arr[j - 1]) for j in range(1, model.njoints))
        for j, f in items:
            j = int(j)
            if not 1 <= j < model.njoints:
                raise ValueError(f"mass_scale joint index {j} outside 1..{model.njoints - 1}")
            if not (np.isfinite(f) and f > 0):
                raise ValueError(f"mass_scale factor for joint {j} must be > 0, got {f}")
            inertia = model.inertias[j]
            model.inertias[j] = pin.Inertia(
                inertia.mass * f, inertia.lever.copy(), inertia.inertia * f
            )
    if config.payload_mass:
        if not config.payload_mass > 0:
            raise ValueError(f"payload_mass must be >= 0, got {config.payload_mass}")
        frame = model.frames[model.getFrameId(robot.ee_frame)]
        joint = frame.parentJoint
        placement = frame.placement
        point = pin.Inertia(config.payload_mass, placement.translation.copy(), np.zeros((3, 3)))
        model.inertias[joint] = model.inertias[joint] + point
    return model


class Plant:
    """Closed-loop plant: call :meth:`reset`, then :meth:`step` once per control sample.

    Parameters
    ----------
    robot : RobotModel
        The nominal robot; the plant builds its own perturbed ``pinocchio`` model and data.
    config : PlantConfig, optional
        Mismatch, friction, disturbance, noise; the nominal plant by default.

    Attributes
    ----------
    t : float
        Current time [s].
    x : ndarray, shape (2 nv,)
        True state ``[q; v]``.
    last_torque : ndarray, shape (nv,)
        Torque applied over the last sample (after saturation) [N·m].
    last_disturbance : ndarray, shape (nv,)
        Disturbance torque (callable plus per-sample random torque, without friction)
        at the start of the last sample [N·m].
    """

    def __init__(self, robot: RobotModel, config: PlantConfig | None = None) -> None:
        self.robot = robot
        self.config = config = config or PlantConfig()
        if not config.dt > 0:
            raise ValueError(f"PlantConfig.dt must be > 0, got {config.dt}")
        self.model = perturbed_model(robot, config)
        self.data = self.model.createData()
        n = robot.nv
        self.nv = n
        self._viscous = broadcast_vector(config.viscous, n, "viscous")
        self._coulomb = broadcast_vector(config.coulomb, n, "coulomb")
        self._torque_noise = broadcast_vector(config.torque_noise, n, "torque_noise")
        self._noise_q = broadcast_vector(config.noise_q, n, "noise_q")
        self._noise_v = broadcast_vector(config.noise_v, n, "noise_v")
        self._has_friction = bool(np.any(self._viscous) or np.any(self._coulomb))
        self._has_noise = bool(np.any(self._noise_q) or np.any(self._noise_v))
        self.reset(np.zeros(2 * n))

    def reset(self, x0: np.ndarray, t0: float = 0.0) -> np.ndarray:
        """Set the true state to ``x0 = [q; v]`` at time ``t0``; returns the measurement."""
        self.x = as_vector(x0, 2 * self.nv, "x0").copy()
        self.t = float(t0)
        self._rng = np.random.default_rng(self.config.seed)
        self._torque_rng = np.random.default_rng([self.config.seed, 1])
        self.last_torque = np.zeros(self.nv)
        self.last_disturbance = np.zeros(self.nv)
        return self.measure()

    def measure(self) -> np.ndarray:
        """The measured state: the true state plus the configured noise."""
        if not self._has_noise:
            return self.x.copy()
        n = self.nv
        noise = self._rng.standard_normal(2 * n)
        noise[:n] *= self._noise_q
        noise[n:] *= self._noise_v
        return self.x + noise

    def disturbance_torque(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The disturbance callable's torque at ``(t, q, v)`` [N·m] (zeros without one)."""
        if self.config.disturbance is None:
            return np.zeros(self.nv)
        w = np.array(self.config.disturbance(t, q, v), dtype=float)
        if w.shape != (self.nv,):
            raise DimensionError(f"disturbance must return shape ({self.nv},), got {w.shape}")
        return w

    def friction_torque(self, v: np.ndarray) -> np.ndarray:
        """Viscous plus smoothed Coulomb friction torque at speed ``v`` [N·m]."""
        return -(self._viscous * v + self._coulomb * np.tanh(v / self.config.coulomb_eps))

    def external_torque(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Friction plus disturbance torque at ``(t, q, v)`` [N·m] (without the
        per-sample random torque)."""
        tau = self.disturbance_torque(t, q, v)
        if self._has_friction:
            tau += self.friction_torque(v)
        return tau

    def _f(self, t: float, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        # hot path of the integrator: the disturbance's shape was checked at the sample start
        dist = self.config.disturbance
        if dist is not None:
            tau = tau + dist(t, q, v)
        if self._has_friction:
            tau = tau - self._viscous * v - self._coulomb * np.tanh(v / self.config.coulomb_eps)
        return pin.aba(self.model, self.data, q, v, tau)

    def step(self, tau: np.ndarray, Ts: float) -> np.ndarray:
        """Hold torque ``tau`` [N·m] for ``Ts`` [s] and return the measured state.

        Raises
        ------
        NonFiniteError
            If ``tau`` holds NaN/inf, or the integration diverged.
        """
        if not (np.isfinite(Ts) and Ts > 0):
            raise ValueError(f"Ts must be a finite number > 0, got {Ts}")
        tau = as_vector(tau, self.nv, "tau").copy()
        if self.config.saturate:
            tm = self.robot.tau_max
            tau = np.clip(tau, -tm, tm)
        self.last_torque = tau
        n = self.nv
        steps = max(1, round(Ts / self.config.dt))
        h = Ts / steps
        q, v = self.x[:n].copy(), self.x[n:].copy()
        t = self.t
        held = self._torque_noise * self._torque_rng.uniform(-1.0, 1.0, n)
        self.last_disturbance = self.disturbance_torque(t, q, v) + held
        tau = tau + held
        f = self._f
        for _ in range(steps):
            a1 = f(t, q, v, tau)
            q2, v2 = q + 0.5 * h * v, v + 0.5 * h * a1
            a2 = f(t + 0.5 * h, q2, v2, tau)
            q3, v3 = q + 0.5 * h * v2, v + 0.5 * h * a2
            a3 = f(t + 0.5 * h, q3, v3, tau)
            q4, v4 = q + h * v3, v + h * a3
            a4 = f(t + h, q4, v4, tau)
            q = q + (h / 6.0) * (v + 2.0 * v2 + 2.0 * v3 + v4)
            v = v + (h / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
            t += h
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            raise NonFiniteError(f"plant state diverged at t = {t:.3f} s")
        self.x[:n], self.x[n:] = q, v
        self.t = self.t + Ts
        return self.measure()

    def energy(self) -> float:
        """Total mechanical energy of the true state [J]."""
        n = self.nv
        q, v = self.x[:n], self.x[n:]
        return float(
            pin.computeKineticEnergy(self.model, self.data, q, v)
            + pin.computePotentialEnergy(self.model, self.data, q)
        )
