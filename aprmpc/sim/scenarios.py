"""Named closed-loop scenarios: how the plant differs from the controller's model.

=============== ================================================================
name            plant
=============== ================================================================
nominal         the model itself: no mismatch, no friction, no disturbance
peer_task       the task of the peer comparison (docs/PAPER.md): the last link's mass
                and inertia ×1.2, ``w(t) = [5 sin 2t, 10 sin(3t+1), 5 sin(4t+2)]`` N·m
                plus a uniform random torque in ±2 N·m per joint, drawn once per
                sample (seeded)
disturbed       ``peer_task`` plus viscous (2 N·m·s/rad) and Coulomb (3 N·m) friction
payload_pickup  a payload (3 kg on the paper's arm) at the end effector, picked up at
                ``t = 3 s`` and held; small measurement noise
payload_release the payload held from the start and released at ``t = 5 s``
mass_error      the second link's mass and inertia ×1.5 from the start
=============== ================================================================

**Other arms.** The paper's numbers are torques on a heavy arm; on a light arm the same
torques are accelerations of thousands of rad/s² (and made every controller, and the
integrator, fail on the SO-100). So for an arm other than the paper's every torque of a
scenario is **sized by the arm's inertia**: joint ``i`` gets ``M_ii(q_home)`` times the
acceleration the same term causes on the paper's arm (``torque / M_ii`` of the paper's
joint ``i mod 3`` at its start configuration), the pattern repeating over the joints;
viscous friction likewise (``b_i = M_ii β_i``); the payload is the same share of the arm's
total mass (3 kg of 23 kg).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.robot import RobotModel
from .plant import PlantConfig

SCENARIOS = ("nominal", "peer_task", "disturbed", "payload_pickup", "payload_release",
             "mass_error")
#: diagonal of the paper's arm's mass matrix at its start configuration q = 0 [kg·m²]
_PAPER_MII = np.array([59.65, 59.625, 10.0 / 3.0])
_PAPER_MASS = 23.0  #: the paper's arm's total mass [kg]
_PAYLOAD_PAPER = 3.0  #: payload of the paper's arm [kg]
_NOISE_Q, _NOISE_V = 1e-5, 1e-4  #: "small" measurement noise [rad], [rad/s]


def _torque_scale(robot: RobotModel) -> np.ndarray:
    """Factor on the paper's per-joint torques for ``robot``: 1 on the paper's arm,
    ``M_ii(q_home) / M_ii^paper`` (pattern repeated) otherwise."""
    if robot.name == "three_link":
        return np.ones(robot.nv)
    idx = np.arange(robot.nv) % 3
    return np.diag(robot.mass_matrix(robot.q_home)) / _PAPER_MII[idx]


def _total_mass(robot: RobotModel) -> float:
    return float(sum(robot.model.inertias[j].mass for j in range(1, robot.model.njoints)))


class SinusoidalDisturbance:
    """``w_i(t) = a_i sin(ω_i t + φ_i)`` [N·m], a picklable callable ``(t, q, v) -> w``."""

    def __init__(self, amplitude, frequency, phase) -> None:
        self.amplitude = np.asarray(amplitude, dtype=float)
        self.frequency = np.asarray(frequency, dtype=float)
        self.phase = np.asarray(phase, dtype=float)

    def __call__(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        return self.amplitude * np.sin(self.frequency * t + self.phase)

    def bound(self) -> np.ndarray:
        """Half-widths of the disturbance [N·m]."""
        return np.abs(self.amplitude)

    def __repr__(self) -> str:
        return (f"SinusoidalDisturbance(amplitude={self.amplitude.tolist()}, "
                f"frequency={self.frequency.tolist()}, phase={self.phase.tolist()})")


@dataclass
class Scenario:
    """A named plant configuration and its description."""

    name: str
    config: PlantConfig
    description: str

    def meta(self) -> dict:
        """JSON-friendly description for run records."""
        c = self.config
        return {
            "name": self.name,
            "description": self.description,
            "mass_scale": c.mass_scale if isinstance(c.mass_scale, dict) or c.mass_scale is None
            else np.asarray(c.mass_scale).tolist(),
            "payload_mass": c.payload_mass,
            "payload_pickup": c.payload_pickup,
            "payload_release": c.payload_release,
            "viscous": np.asarray(c.viscous).tolist(),
            "coulomb": np.asarray(c.coulomb).tolist(),
            "disturbance": repr(c.disturbance),
            "torque_noise": np.asarray(c.torque_noise).tolist(),
            "noise_q": np.asarray(c.noise_q).tolist(),
            "noise_v": np.asarray(c.noise_v).tolist(),
            "seed": c.seed,
            "dt": c.dt,
        }


def peer_disturbance(robot: RobotModel) -> SinusoidalDisturbance:
    """The peer task's ``w(t)``, pattern repeated over the joints, sized by the arm's
    inertia (module docstring)."""
    idx = np.arange(robot.nv) % 3
    scale = _torque_scale(robot)
    return SinusoidalDisturbance(np.array([5.0, 10.0, 5.0])[idx] * scale,
                                 np.array([2.0, 3.0, 4.0])[idx], np.array([0.0, 1.0, 2.0])[idx])


def payload_mass(robot: RobotModel) -> float:
    """The scenarios' payload [kg]: 3 kg on the paper's arm, the same share of the total
    mass on other arms."""
    return _PAYLOAD_PAPER * _total_mass(robot) / _PAPER_MASS


def make_scenario(name: str, robot: RobotModel, seed: int = 0, *,
                  disturbance_scale: float = 1.0, mass_factor: float = 1.2,
                  payload: float | None = None) -> Scenario:
    """Build scenario ``name`` for ``robot``.

    Parameters
    ----------
    name : str
        One of :data:`SCENARIOS`.
    robot : RobotModel
    seed : int
        Seed of the random torque (and of any measurement noise).
    disturbance_scale : float
        Factor on every disturbance amplitude (for sensitivity studies).
    mass_factor : float
        Factor on the last link's mass and inertia (``peer_task``, ``disturbed``).
    payload : float, optional
        Payload mass [kg] of the payload scenarios (default: :func:`payload_mass`).

    Raises
    ------
    ValueError
        Unknown name; the message lists the known ones.
    """
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}: known scenarios are {', '.join(SCENARIOS)}")
    if name == "nominal":
        return Scenario(name, PlantConfig(seed=seed), "plant = model, no disturbance")
    if name in ("payload_pickup", "payload_release"):
        m = payload_mass(robot) if payload is None else float(payload)
        pick, drop = (3.0, None) if name == "payload_pickup" else (None, 5.0)
        cfg = PlantConfig(payload_mass=m, payload_pickup=pick, payload_release=drop,
                          noise_q=_NOISE_Q, noise_v=_NOISE_V, seed=seed)
        when = "picked up at t = 3 s" if pick is not None else "released at t = 5 s"
        return Scenario(name, cfg, f"payload of {m:.3g} kg at the end effector, {when}; "
                        f"measurement noise {_NOISE_Q:g} rad, {_NOISE_V:g} rad/s")
    if name == "mass_error":
        link = min(2, robot.model.njoints - 1)
        return Scenario(name, PlantConfig(mass_scale={link: 1.5}, seed=seed),
                        f"link {link}'s mass and inertia x1.5")
    scale = _torque_scale(robot)
    w = peer_disturbance(robot)
    w.amplitude = w.amplitude * disturbance_scale
    last = robot.model.njoints - 1
    cfg = PlantConfig(mass_scale={last: mass_factor}, disturbance=w,
                      torque_noise=2.0 * scale * disturbance_scale, seed=seed)
    desc = (f"last link mass and inertia x{mass_factor}, sinusoidal torque disturbance "
            f"x{disturbance_scale} and uniform per-sample torque noise")
    if name == "disturbed":
        cfg.viscous = 2.0 * scale
        cfg.coulomb = 3.0 * scale
        desc += ", viscous and Coulomb friction"
    if robot.name != "three_link":
        desc += " (sized by the arm's inertia)"
    return Scenario(name, cfg, desc)


def disturbance_bound(scenario: Scenario, robot: RobotModel) -> np.ndarray:
    """Per-joint bound of the scenario's additive torque disturbance (sinusoid plus
    random torque plus friction at the velocity limit) [N·m]."""
    c = scenario.config
    bound = np.asarray(c.torque_noise, dtype=float) * np.ones(robot.nv)
    if isinstance(c.disturbance, SinusoidalDisturbance):
        bound = bound + c.disturbance.bound()
    bound = bound + np.asarray(c.coulomb) + np.asarray(c.viscous) * robot.v_max
    return bound
