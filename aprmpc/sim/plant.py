r"""The simulated robot: true nonlinear dynamics that may differ from the controller's model.

The rigid plant integrates

.. math::

    M_p(q)\,\ddot q + C_p(q,\dot q)\dot q + G_p(q)
        = \tau_a - B_v \dot q - \tau_c \tanh(\dot q/\epsilon) + \omega(t, q, \dot q)

with classical RK4; the commanded torque is held constant over each control sample
(zero-order hold), clipped at the effort limits, and the disturbance ``ω`` is evaluated
at every RK4 stage. ``M_p, C_p, G_p`` come from a copy of the robot's Pinocchio model with
per-link mass scaling and an optional point payload at the end effector, which may be
picked up and released during the run (:attr:`PlantConfig.payload_pickup`,
:attr:`~PlantConfig.payload_release`; the state is continuous at those instants).

Optional parts, all off by default (the default plant is bit-identical to the rigid,
lag-free, delay-free plant above):

- **actuator lag**: ``T_i τ̇_a,i = sat(τ)_i − τ_a,i`` (first order, per joint);
- **joint elasticity**: a spring–damper between motor and link,
  ``J_m θ̈ = τ_a − τ_s``, ``τ_s = K(θ − q) + D(θ̇ − q̇)``, and ``τ_s`` drives the link
  instead of ``τ_a``. The state grows by the motor's ``θ, θ̇``; the controller still
  measures the **link** side ``q, q̇`` (link encoders), :attr:`Plant.x` is the link state;
- **measurement delay** of whole samples;
- **faults** (:mod:`aprmpc.sim.faults`): sensor dropout, NaN/inf burst, torque loss,
  torque spike (reference jumps are applied to the reference, not here).

**Substep.** The substep is ``dt`` (1 ms) unless the plant is stiffer than RK4 can take at
that step: at every sample the plant bounds the magnitude ``ρ`` of the fastest mode of
the friction (``λ_max(S M_p⁻¹ S)``, ``S² = diag(B_v + τ_c/ε)``, the slope of the smoothed
Coulomb law at rest), of the joint springs (``√(K (M⁻¹_ii + 1/J_m)) + D (M⁻¹_ii + 1/J_m)``)
and of the actuator lag (``1/T``), and uses ``h ≤ 2/ρ`` (72 % of RK4's real-axis
stability limit 2.785). When that needs ``h < min_substep`` the plant refuses with
:class:`~aprmpc.exceptions.StiffPlantError` naming the term.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from .._validation import as_vector, broadcast_vector
from ..exceptions import DimensionError, NonFiniteError, StiffPlantError
from ..model.robot import RobotModel
from .faults import (
    MeasurementBurst,
    ReferenceJump,
    SensorDropout,
    TorqueLoss,
    TorqueSpike,
)

DisturbanceFn = Callable[[float, np.ndarray, np.ndarray], np.ndarray]

#: bound on h·ρ (fastest mode times substep): 72 % of RK4's real-axis limit 2.785
RK4_STIFFNESS_BOUND = 2.0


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
    payload_pickup : float or None
        Time [s] at which the payload is attached; None: attached from the start.
    payload_release : float or None
        Time [s] at which the payload is released; None: never.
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
    torque_noise : float or array_like
        Half-width of a uniform random torque [N·m], drawn once per sample and held.
    noise_q, noise_v : float or array_like
        Standard deviation of Gaussian measurement noise on ``q`` [rad] and ``v`` [rad/s].
    actuator_lag : float or array_like, shape (nv,)
        Time constant ``T`` of a first-order actuator per joint [s]; 0: no lag.
    joint_stiffness : float or array_like or None
        Spring ``K`` between motor and link [N·m/rad]; None or 0: rigid joint.
    joint_damping : float or array_like
        Damper ``D`` in parallel with the spring [N·m·s/rad].
    motor_inertia : float or array_like
        Motor-side inertia ``J_m`` [kg·m²] (reflected through the gear), > 0 where
        ``K > 0``.
    measurement_delay : int
        Whole samples between the state and its measurement (0: none).
    faults : sequence
        Faults of :mod:`aprmpc.sim.faults` (``ReferenceJump`` entries are ignored by the
        plant; :func:`~aprmpc.sim.faults.with_reference_faults` applies them).
    dt : float
        Nominal RK4 substep [s].
    min_substep : float
        Smallest substep the stiffness rule may choose [s]; below it the plant refuses.
    seed : int
        Seed of the torque- and measurement-noise generators.
    """

    mass_scale: dict[int, float] | np.ndarray | None = None
    payload_mass: float = 0.0
    payload_pickup: float | None = None
    payload_release: float | None = None
    viscous: float | np.ndarray = 0.0
    coulomb: float | np.ndarray = 0.0
    coulomb_eps: float = 0.01
    disturbance: DisturbanceFn | None = None
    saturate: bool = True
    torque_noise: float | np.ndarray = 0.0
    noise_q: float | np.ndarray = 0.0
    noise_v: float | np.ndarray = 0.0
    actuator_lag: float | np.ndarray = 0.0
    joint_stiffness: float | np.ndarray | None = None
    joint_damping: float | np.ndarray = 0.0
    motor_inertia: float | np.ndarray = 0.0
    measurement_delay: int = 0
    faults: tuple = ()
    dt: float = 1e-3
    min_substep: float = 1e-5
    seed: int = 0
    extra: dict = field(default_factory=dict)  # free-form metadata kept in run records

    def payload_attached(self, t: float) -> bool:
        """Whether the payload is carried at time ``t`` [s] (False without a payload)."""
        if not self.payload_mass:
            return False
        if self.payload_pickup is not None and t < self.payload_pickup:
            return False
        return self.payload_release is None or t < self.payload_release


def perturbed_model(robot: RobotModel, config: PlantConfig, *, payload: bool = True
                    ) -> pin.Model:
    """Return a copy of ``robot.model`` with the mass scaling and (when ``payload``) the
    payload of ``config``."""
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
        if not (np.isfinite(config.payload_mass) and config.payload_mass > 0):
            raise ValueError(f"payload_mass must be >= 0, got {config.payload_mass}")
        if payload:
            joint, placement = _payload_site(robot, model)
            point = pin.Inertia(config.payload_mass, placement.translation.copy(),
                                np.zeros((3, 3)))
            model.inertias[joint] = model.inertias[joint] + point
    return model


def _payload_site(robot: RobotModel, model: pin.Model) -> tuple[int, pin.SE3]:
    frame = model.frames[model.getFrameId(robot.ee_frame)]
    return frame.parentJoint, frame.placement


def _multisine(dist, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """``(amplitude, frequency, phase)``, each (n, K), of a disturbance the compiled
    integrator evaluates itself (None, a multi-sine, a sinusoid), else None."""
    from .disturbances import MultiSineDisturbance
    from .scenarios import SinusoidalDisturbance

    if dist is None:
        z = np.zeros((n, 0))
        return z, z, z
    if type(dist) is MultiSineDisturbance and dist.amplitude.shape[0] == n:
        parts = (dist.amplitude, dist.frequency, dist.phase)
    elif type(dist) is SinusoidalDisturbance and dist.amplitude.shape == (n,):
        parts = (dist.amplitude[:, None], np.broadcast_to(dist.frequency, (n,))[:, None],
                 np.broadcast_to(dist.phase, (n,))[:, None])
    else:
        return None
    return tuple(np.ascontiguousarray(p, dtype=float) for p in parts)


def _nonneg(value, n: int, name: str) -> np.ndarray:
    arr = broadcast_vector(value, n, name)
    if np.any(arr < 0):
        raise ValueError(f"{name} must be >= 0, got {arr}")
    return arr


class Plant:
    """Closed-loop plant: call :meth:`reset`, then :meth:`step` once per control sample.

    Parameters
    ----------
    robot : RobotModel
        The nominal robot; the plant builds its own perturbed ``pinocchio`` model and data.
    config : PlantConfig, optional
        Mismatch, friction, disturbance, noise, actuator, faults; the nominal plant by
        default.
    backend : {"auto", "cpp", "python"}
        Where the RK4 substeps run: the compiled extension (``aprmpc._hotpath.PlantRK4``,
        the same arithmetic as :meth:`_rk4_rigid_py` / :meth:`_rk4_aug_py`, about ten times
        faster) or Python. ``auto`` takes the compiled one when it is built and the
        disturbance is ``None``, a :class:`~aprmpc.sim.disturbances.MultiSineDisturbance` or a
        :class:`~aprmpc.sim.scenarios.SinusoidalDisturbance` (any other callable is called
        from Python); ``APRMPC_HOTPATH_DISABLE=1`` makes ``auto`` take Python.

    Attributes
    ----------
    t : float
        Current time [s].
    x : ndarray, shape (2 nv,)
        True (link-side) state ``[q; v]``.
    motor_x : ndarray, shape (2 nv,) or None
        Motor-side state ``[θ; θ̇]`` of an elastic plant (entries of rigid joints unused),
        None for a plant without elasticity or lag.
    actuator_torque : ndarray, shape (nv,)
        Output of the lagged actuators ``τ_a`` [N·m] (zeros without lag).
    last_torque : ndarray, shape (nv,)
        Torque the actuators delivered over the last sample, averaged over it (after
        saturation, lag and torque-loss faults; without the random torque and spikes)
        [N·m]. Without lag or torque faults: the saturated command.
    last_disturbance : ndarray, shape (nv,)
        Disturbance torque (callable plus per-sample random torque, without friction)
        at the start of the last sample, plus the sample's mean torque spike [N·m].
    payload_joint : int
        Pinocchio index of the joint whose body carries the payload (the end effector's
        parent joint: the last link of a serial arm).
    """

    def __init__(self, robot: RobotModel, config: PlantConfig | None = None,
                 backend: str = "auto") -> None:
        self.robot = robot
        self.config = config = config or PlantConfig()
        if not config.dt > 0:
            raise ValueError(f"PlantConfig.dt must be > 0, got {config.dt}")
        if not (config.min_substep > 0 and config.min_substep <= config.dt):
            raise ValueError(f"PlantConfig.min_substep must be in (0, dt], got "
                             f"{config.min_substep}")
        n = robot.nv
        self.nv = n
        for name in ("payload_pickup", "payload_release"):
            val = getattr(config, name)
            if val is not None and not math.isfinite(val):
                raise ValueError(f"PlantConfig.{name} must be a finite time [s] or None, "
                                 f"got {val}")
        if (config.payload_pickup is not None and config.payload_release is not None
                and not config.payload_release > config.payload_pickup):
            raise ValueError("PlantConfig.payload_release must come after payload_pickup, got "
                             f"{config.payload_release} <= {config.payload_pickup}")
        self._model_with = perturbed_model(robot, config)
        self._data_with = self._model_with.createData()
        self._switching = bool(config.payload_mass) and (
            config.payload_pickup is not None or config.payload_release is not None)
        if self._switching:
            self._model_without = perturbed_model(robot, config, payload=False)
            self._data_without = self._model_without.createData()
        self.payload_joint = _payload_site(robot, self._model_with)[0]
        self.model, self.data = self._model_with, self._data_with
        self._viscous = broadcast_vector(config.viscous, n, "viscous")
        self._coulomb = broadcast_vector(config.coulomb, n, "coulomb")
        self._torque_noise = broadcast_vector(config.torque_noise, n, "torque_noise")
        self._noise_q = broadcast_vector(config.noise_q, n, "noise_q")
        self._noise_v = broadcast_vector(config.noise_v, n, "noise_v")
        self._has_friction = bool(np.any(self._viscous) or np.any(self._coulomb))
        if not config.coulomb_eps > 0:
            raise ValueError(f"PlantConfig.coulomb_eps must be > 0, got {config.coulomb_eps}")
        self._friction_slope = np.abs(self._viscous) + np.abs(self._coulomb) / config.coulomb_eps
        self._has_noise = bool(np.any(self._noise_q) or np.any(self._noise_v))
        self._init_actuators(config, n)
        delay = config.measurement_delay
        if not (isinstance(delay, (int, np.integer)) and not isinstance(delay, bool)
                and delay >= 0):
            raise ValueError(f"PlantConfig.measurement_delay must be an integer number of "
                             f"samples >= 0, got {delay!r}")
        self._delay = int(delay)
        self._init_faults(config, n)
        self._stiff = self._has_friction or self._augmented
        self._compiled = self._make_compiled(backend)
        #: ``"cpp"`` or ``"python"``: where the integration runs
        self.backend = "cpp" if self._compiled else "python"
        self.reset(np.zeros(2 * n))

    def _make_compiled(self, backend: str) -> dict | None:
        """One ``PlantRK4`` per model of the plant (with and without the payload), or None
        for the Python integration (see ``backend``)."""
        from ..control import hotpath

        if backend not in hotpath.BACKENDS:
            raise ValueError(f"backend must be one of {hotpath.BACKENDS}, got {backend!r}")
        if backend == "python" or (backend == "auto" and hotpath.disabled()):
            return None
        ext, why = hotpath.extension()
        dist = _multisine(self.config.disturbance, self.nv)
        if ext is not None and self._model_with.nq != self._model_with.nv:
            ext, why = None, "the compiled integrator needs nq == nv"
        if ext is None or dist is None:
            if backend == "cpp":
                raise RuntimeError(why or "backend='cpp' needs a disturbance that is None, a "
                                   "MultiSineDisturbance or a SinusoidalDisturbance, got "
                                   f"{self.config.disturbance!r}")
            return None
        models = [self._model_with] + ([self._model_without] if self._switching else [])
        f = np.asarray
        return {id(m): ext.PlantRK4(m, self._viscous, self._coulomb,
                                    float(self.config.coulomb_eps), *dist,
                                    f(self._lag_mask, float), self._lag_safe,
                                    f(self._elastic, float), self._K, self._D, self._Jm_safe)
                for m in models}

    # ------------------------------------------------------------------ set-up
    def _init_actuators(self, config: PlantConfig, n: int) -> None:
        self._lag = _nonneg(config.actuator_lag, n, "actuator_lag")
        k = 0.0 if config.joint_stiffness is None else config.joint_stiffness
        self._K = _nonneg(k, n, "joint_stiffness")
        self._D = _nonneg(config.joint_damping, n, "joint_damping")
        self._Jm = _nonneg(config.motor_inertia, n, "motor_inertia")
        self._lag_mask = self._lag > 0
        self._elastic = self._K > 0
        if np.any(self._elastic & ~(self._Jm > 0)):
            raise ValueError("motor_inertia must be > 0 on every elastic joint (joint_stiffness "
                             f"> 0), got motor_inertia={self._Jm}, joint_stiffness={self._K}")
        self._lag_safe = np.where(self._lag_mask, self._lag, 1.0)
        self._Jm_safe = np.where(self._elastic, self._Jm, 1.0)
        self._any_lag = bool(self._lag_mask.any())
        self._any_elastic = bool(self._elastic.any())
        self._augmented = self._any_lag or self._any_elastic

    def _init_faults(self, config: PlantConfig, n: int) -> None:
        known = (SensorDropout, MeasurementBurst, TorqueLoss, TorqueSpike, ReferenceJump)
        for f in config.faults:
            if not isinstance(f, known):
                raise TypeError(f"PlantConfig.faults holds {f!r}; use the classes of "
                                "aprmpc.sim.faults")
            f.validate(n)
        self._meas_faults = [f for f in config.faults
                             if isinstance(f, (SensorDropout, MeasurementBurst))]
        self._torque_faults = [f for f in config.faults if isinstance(f, (TorqueLoss, TorqueSpike))]
        events = {e for f in self._torque_faults for e in (f.start, f.end)}
        if self._switching:
            events |= {e for e in (config.payload_pickup, config.payload_release)
                       if e is not None}
        self._events = np.array(sorted(events), dtype=float)

    def _set_model(self, t: float) -> None:
        if self._switching and not self.config.payload_attached(t):
            self.model, self.data = self._model_without, self._data_without
        else:
            self.model, self.data = self._model_with, self._data_with

    # ------------------------------------------------------------------ state
    def reset(self, x0: np.ndarray, t0: float = 0.0) -> np.ndarray:
        """Set the true state to ``x0 = [q; v]`` at time ``t0``; returns the measurement.

        With elasticity the motors start at the static deflection that holds ``q``
        against the plant's gravity (``θ = q + K⁻¹ G_p(q)``, ``θ̇ = v``); with lag the
        actuators start at the torque that holds the arm (``G_p(q)``, clipped).
        """
        self.x = as_vector(x0, 2 * self.nv, "x0").copy()
        self.t = float(t0)
        self._rng = np.random.default_rng(self.config.seed)
        self._torque_rng = np.random.default_rng([self.config.seed, 1])
        self._set_model(self.t)
        n = self.nv
        self.last_torque = np.zeros(n)
        self.last_disturbance = np.zeros(n)
        self.actuator_torque = np.zeros(n)
        self.motor_x = None
        if self._augmented:
            q, v = self.x[:n], self.x[n:]
            g = pin.computeGeneralizedGravity(self.model, self.data, q).copy()
            if self.config.saturate:
                g = np.clip(g, -self.robot.tau_max, self.robot.tau_max)
            self.actuator_torque = np.where(self._lag_mask, g, 0.0)
            k = np.where(self._elastic, self._K, 1.0)
            self.motor_x = np.concatenate([q + np.where(self._elastic, g / k, 0.0), v])
        self._delay_line: deque = deque(maxlen=self._delay + 1)
        self._last_meas: np.ndarray | None = None
        if self._stiff:
            self.substeps(self.config.dt)  # refuse an impossibly stiff plant at once
        return self.measure()

    def _sample(self) -> np.ndarray:
        """The true link state plus a fresh draw of the measurement noise."""
        if not self._has_noise:
            return self.x.copy()
        n = self.nv
        noise = self._rng.standard_normal(2 * n)
        noise[:n] *= self._noise_q
        noise[n:] *= self._noise_v
        return self.x + noise

    def measure(self) -> np.ndarray:
        """The measured state of this sample: the true link state plus the configured
        noise, delayed by ``measurement_delay`` samples, with the measurement faults
        active at :attr:`t`. :meth:`reset` and :meth:`step` call it once per sample;
        each call draws new noise and advances the delay line."""
        if self._delay:
            line = self._delay_line
            # at reset: the samples before t0 are of the state at reset, each with its own
            # noise (one noisy sample copied into the line repeated it bit for bit: a sensor
            # holding its value, to a controller that checks)
            while len(line) < self._delay:
                line.append(self._sample())
            line.append(self._sample())
            x = line[0].copy()
        else:
            x = self._sample()
        if self._meas_faults:
            x = self._apply_measurement_faults(x)
            self._last_meas = x.copy()
        return x

    def _apply_measurement_faults(self, x: np.ndarray) -> np.ndarray:
        n, t = self.nv, self.t
        for f in self._meas_faults:
            if not f.active(t):
                continue
            j = np.arange(n) if f.joints is None else np.asarray(f.joints, dtype=int)
            idx = np.concatenate([j, j + n])
            if isinstance(f, SensorDropout):
                if self._last_meas is not None:
                    x[idx] = self._last_meas[idx]
            else:
                x[idx] = f.value
        return x

    def true_parameters(self, t: float | None = None, joint: int | None = None) -> np.ndarray:
        """True inertial parameters of a body at time ``t`` [s] (now by default).

        Parameters
        ----------
        t : float, optional
            Time [s]; the payload counts while it is carried.
        joint : int, optional
            Pinocchio joint index of the body; default :attr:`payload_joint` (the body
            that carries the payload, the last link of a serial arm).

        Returns
        -------
        ndarray, shape (10,)
            ``[m, m c_x, m c_y, m c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz]`` in the joint
            frame (Pinocchio's ``Inertia.toDynamicParameters`` order; the rotational
            inertia about the joint frame's origin) [kg, kg·m, kg·m²].
        """
        t = self.t if t is None else float(t)
        j = self.payload_joint if joint is None else int(joint)
        model = self._model_with
        if self._switching and not self.config.payload_attached(t):
            model = self._model_without
        if not 1 <= j < model.njoints:
            raise ValueError(f"joint must be in 1..{model.njoints - 1}, got {j}")
        return np.array(model.inertias[j].toDynamicParameters(), dtype=float)

    # ------------------------------------------------------------------ torques
    def disturbance_torque(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The disturbance callable's torque at ``(t, q, v)`` [N·m] (zeros without one)."""
        if self.config.disturbance is None:
            return np.zeros(self.nv)
        w = np.array(self.config.disturbance(t, q, v), dtype=float)
        if w.shape != (self.nv,):
            raise DimensionError(f"disturbance must return shape ({self.nv},), got {w.shape}")
        return w

    def inverse_dynamics(self, t: float, q: np.ndarray, v: np.ndarray,
                         a: np.ndarray) -> np.ndarray:
        """The actuator torque [N·m] that gives the rigid plant the acceleration ``a``
        [rad/s²] at ``(t, q, v)``: the true model's RNEA (the payload counted while it is
        carried) minus friction and the disturbance (no lag, elasticity or per-sample
        random torque). Along a reference it is the torque a perfect tracker applies."""
        n = self.nv
        q, v, a = (as_vector(z, n, name) for z, name in ((q, "q"), (v, "v"), (a, "a")))
        model = self._model_with
        if self._switching and not self.config.payload_attached(t):
            model = self._model_without
        return pin.rnea(model, model.createData(), q, v, a) - self.external_torque(t, q, v)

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

    def _torque_fault_state(self, t: float) -> tuple[np.ndarray | None, np.ndarray | None]:
        factor = spike = None
        for f in self._torque_faults:
            if not f.active(t):
                continue
            if isinstance(f, TorqueLoss):
                factor = np.ones(self.nv) if factor is None else factor
                factor[f.joint] *= f.factor
            else:
                spike = np.zeros(self.nv) if spike is None else spike
                spike[f.joint] += f.torque
        return factor, spike

    # ------------------------------------------------------------------ stiffness
    def _inverse_inertia(self, q: np.ndarray) -> np.ndarray:
        """Upper triangle of ``M_p(q)⁻¹`` of the lighter model (without the payload when it
        is picked up or released during the run) [1/(kg·m²)]."""
        model = self._model_without if self._switching else self._model_with
        data = self._data_without if self._switching else self._data_with
        return pin.computeMinverse(model, data, q)

    def _elastic_rates(self, diag: np.ndarray) -> np.ndarray:
        c = diag + 1.0 / self._Jm_safe
        return np.where(self._elastic, np.sqrt(self._K * c) + self._D * c, 0.0)

    def stiffness(self, q: np.ndarray | None = None) -> tuple[float, str]:
        """Magnitude ``ρ`` [1/s] of the plant's fastest mode at ``q`` (now by default)
        and the term it comes from (see the module docstring)."""
        q = self.x[: self.nv] if q is None else q
        Minv = self._inverse_inertia(q)
        diag = Minv.diagonal().copy()
        best, why = 0.0, "none"
        if self._has_friction:
            d = self._friction_slope
            s = np.sqrt(d)
            rho = float(np.linalg.eigvalsh(s[:, None] * Minv * s[None, :], UPLO="U").max())
            if rho > best:
                j = int(np.argmax(d * diag))
                best, why = rho, (f"friction: slope B_v + τ_c/ε = {d[j]:.3g} N·m·s/rad on joint "
                                  f"{j} of inverse inertia {diag[j]:.3g} 1/(kg·m²)")
        if self._any_elastic:
            rho_e = self._elastic_rates(diag)
            if rho_e.max() > best:
                j = int(np.argmax(rho_e))
                best, why = float(rho_e[j]), f"joint spring-damper of joint {j}"
        if self._any_lag:
            rho_l = np.where(self._lag_mask, 1.0 / self._lag_safe, 0.0)
            if rho_l.max() > best:
                j = int(np.argmax(rho_l))
                best, why = float(rho_l[j]), f"actuator lag of joint {j} (T = {self._lag[j]} s)"
        return best, why

    def substeps(self, Ts: float) -> int:
        """RK4 substeps for a sample of ``Ts`` [s] at the current state: ``round(Ts/dt)``
        unless the stiffness needs more.

        Raises
        ------
        StiffPlantError
            If the stiffness needs a substep below ``min_substep``.
        """
        base = max(1, round(Ts / self.config.dt))
        if not self._stiff:
            return base
        h = Ts / base
        # cheap upper bound first: λ_max(S M⁻¹ S) <= trace, elastic and lag rates exact
        diag = self._inverse_inertia(self.x[: self.nv]).diagonal()
        bound = float(self._friction_slope @ diag) if self._has_friction else 0.0
        if self._any_elastic:
            bound = max(bound, float(self._elastic_rates(diag).max()))
        if self._any_lag:
            bound = max(bound, float(np.max(self._lag_mask / self._lag_safe)))
        if bound * h <= RK4_STIFFNESS_BOUND:
            return base
        rho, why = self.stiffness()
        if rho * h <= RK4_STIFFNESS_BOUND:
            return base
        if RK4_STIFFNESS_BOUND / rho < self.config.min_substep:
            raise StiffPlantError(
                f"the plant is too stiff for RK4: its fastest mode ({why}) has rate "
                f"{rho:.3g} 1/s and needs a substep <= {RK4_STIFFNESS_BOUND / rho:.2e} s, below "
                f"min_substep = {self.config.min_substep:g} s; raise coulomb_eps (or lower the "
                "friction), or lower PlantConfig.min_substep")
        return math.ceil(Ts * rho / RK4_STIFFNESS_BOUND - 1e-9)

    # ------------------------------------------------------------------ integration
    def _f(self, t: float, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        # hot path of the integrator: the disturbance's shape was checked at the sample start
        dist = self.config.disturbance
        if dist is not None:
            tau = tau + dist(t, q, v)
        if self._has_friction:
            tau = tau - self._viscous * v - self._coulomb * np.tanh(v / self.config.coulomb_eps)
        return pin.aba(self.model, self.data, q, v, tau)

    def _rk4_rigid(self, t, q, v, tau, length, steps):
        """``(q, v)`` after ``steps`` RK4 steps over ``length`` [s] under ``tau``."""
        if self._compiled is not None:
            q, v = np.array(q, dtype=float), np.array(v, dtype=float)
            self._compiled[id(self.model)].rigid(t, q, v, np.ascontiguousarray(tau, float),
                                                 length, steps)
            return q, v
        return self._rk4_rigid_py(t, q, v, tau, length, steps)

    def _rk4_rigid_py(self, t, q, v, tau, length, steps):
        f = self._f
        h = length / steps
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
        return q, v

    def _f_aug(self, t, y, tau_cmd, factor, ext):
        """Derivative of ``y = [q, v, θ, θ̇, τ_a]`` and the delivered actuator torque."""
        n = self.nv
        q, v, th, thd, ta = y[:n], y[n:2 * n], y[2 * n:3 * n], y[3 * n:4 * n], y[4 * n:]
        if self._any_lag:
            out = np.where(self._lag_mask, ta, tau_cmd)
            dta = np.where(self._lag_mask, (tau_cmd - ta) / self._lag_safe, 0.0)
        else:
            out, dta = tau_cmd, np.zeros(n)
        if factor is not None:
            out = out * factor
        if self._any_elastic:
            ts = self._K * (th - q) + self._D * (thd - v)
            link = np.where(self._elastic, ts, out)
            dthd = np.where(self._elastic, (out - ts) / self._Jm_safe, 0.0)
        else:
            link, dthd = out, np.zeros(n)
        a = self._f(t, q, v, link + ext)
        return np.concatenate([v, a, thd, dthd, dta]), out

    def _rk4_aug(self, t, y, tau_cmd, factor, ext, length, steps):
        """``(y, ∫ delivered torque)`` after ``steps`` RK4 steps of the augmented state."""
        if self._compiled is not None:
            y = np.array(y, dtype=float)
            delivered = np.zeros(self.nv)
            fac = None if factor is None else np.ascontiguousarray(factor, float)
            self._compiled[id(self.model)].aug(t, y, np.ascontiguousarray(tau_cmd, float), fac,
                                               np.ascontiguousarray(ext, float), length, steps,
                                               delivered)
            return y, delivered
        return self._rk4_aug_py(t, y, tau_cmd, factor, ext, length, steps)

    def _rk4_aug_py(self, t, y, tau_cmd, factor, ext, length, steps):
        f = self._f_aug
        h = length / steps
        delivered = np.zeros(self.nv)
        for _ in range(steps):
            k1, o1 = f(t, y, tau_cmd, factor, ext)
            k2, o2 = f(t + 0.5 * h, y + 0.5 * h * k1, tau_cmd, factor, ext)
            k3, o3 = f(t + 0.5 * h, y + 0.5 * h * k2, tau_cmd, factor, ext)
            k4, o4 = f(t + h, y + h * k3, tau_cmd, factor, ext)
            y = y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            delivered += (h / 6.0) * (o1 + 2.0 * o2 + 2.0 * o3 + o4)
            t += h
        return y, delivered

    def _segments(self, t: float, Ts: float, steps: int) -> list[tuple[float, float, int]]:
        """``(start, length, substeps)`` of the pieces of ``[t, t + Ts)`` between events."""
        ev = self._events
        if ev.size == 0:
            return [(t, Ts, steps)]
        tol = 1e-12 * max(1.0, abs(t))
        inner = ev[(ev > t + tol) & (ev < t + Ts - tol)]
        if inner.size == 0:
            return [(t, Ts, steps)]
        edges = [t, *inner.tolist(), t + Ts]
        h = Ts / steps
        return [(a, b - a, max(1, math.ceil((b - a) / h - 1e-9)))
                for a, b in itertools.pairwise(edges)]

    def step(self, tau: np.ndarray, Ts: float) -> np.ndarray:
        """Hold torque ``tau`` [N·m] for ``Ts`` [s] and return the measured state.

        Raises
        ------
        NonFiniteError
            If ``tau`` holds NaN/inf, or the integration diverged.
        StiffPlantError
            If the plant became too stiff for RK4 (see :meth:`substeps`).
        """
        if not (np.isfinite(Ts) and Ts > 0):
            raise ValueError(f"Ts must be a finite number > 0, got {Ts}")
        tau = as_vector(tau, self.nv, "tau").copy()
        if self.config.saturate:
            tm = self.robot.tau_max
            tau = np.clip(tau, -tm, tm)
        n = self.nv
        steps = self.substeps(Ts)
        q, v = self.x[:n].copy(), self.x[n:].copy()
        t = self.t
        held = self._torque_noise * self._torque_rng.uniform(-1.0, 1.0, n)
        self.last_disturbance = self.disturbance_torque(t, q, v) + held
        segments = self._segments(t, Ts, steps)
        if not (self._augmented or self._torque_faults or len(segments) > 1):
            if self._switching:
                self._set_model(t)
            self.last_torque = tau
            q, v = self._rk4_rigid(t, q, v, tau + held, Ts, steps)
            self._finish(q, v, t + Ts, Ts)
            if self._switching:
                self._set_model(self.t)
            return self.measure()
        delivered = np.zeros(n)
        spiked = np.zeros(n)
        if self._augmented:
            y = np.concatenate([q, v, self.motor_x, self.actuator_torque])
        for start, length, k in segments:
            self._set_model(start)
            factor, spike = self._torque_fault_state(start)
            ext = held if spike is None else held + spike
            if spike is not None:
                spiked += spike * length
            if self._augmented:
                y, out = self._rk4_aug(start, y, tau, factor, ext, length, k)
                delivered += out
            else:
                tau_seg = tau if factor is None else tau * factor
                delivered += tau_seg * length
                q, v = self._rk4_rigid(start, q, v, tau_seg + ext, length, k)
        self._set_model(t + Ts)
        if self._augmented:
            q, v = y[:n], y[n:2 * n]
            self.motor_x = y[2 * n:4 * n].copy()
            self.actuator_torque = y[4 * n:].copy()
        self.last_torque = delivered / Ts
        self.last_disturbance = self.last_disturbance + spiked / Ts
        self._finish(q, v, t + Ts, Ts)
        return self.measure()

    def _finish(self, q: np.ndarray, v: np.ndarray, t_end: float, Ts: float) -> None:
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            raise NonFiniteError(f"plant state diverged at t = {t_end:.3f} s")
        n = self.nv
        self.x[:n], self.x[n:] = q, v
        self.t = self.t + Ts

    def energy(self) -> float:
        """Total mechanical energy of the true state [J] (with elasticity: plus the
        motors' kinetic energy and the springs' potential energy)."""
        n = self.nv
        q, v = self.x[:n], self.x[n:]
        e = float(
            pin.computeKineticEnergy(self.model, self.data, q, v)
            + pin.computePotentialEnergy(self.model, self.data, q)
        )
        if self._any_elastic and self.motor_x is not None:
            th, thd = self.motor_x[:n], self.motor_x[n:]
            m = self._elastic
            e += float(0.5 * np.sum((self._Jm * thd**2 + self._K * (th - q) ** 2)[m]))
        return e
