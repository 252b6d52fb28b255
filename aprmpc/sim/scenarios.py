"""Named closed-loop scenarios: how the plant differs from the controller's model.

========== =====================================================================
name       plant
========== =====================================================================
nominal    the model itself: no mismatch, no friction, no disturbance
peer_task  the task of ``shared/PAPER_NOTES.md``: the last link's mass and inertia
           ×1.2, ``w(t) = [5 sin 2t, 10 sin(3t+1), 5 sin(4t+2)]`` N·m plus a uniform
           random torque in ±2 N·m per joint, drawn once per sample (seeded)
disturbed  ``peer_task`` plus viscous (2 N·m·s/rad) and Coulomb (3 N·m) friction
========== =====================================================================

For an arm other than the paper's, every torque amplitude is scaled by
``tau_max_i / 500`` (the paper's arm has 500 N·m limits) and the sinusoid pattern
repeats over the joints, so the disturbance is the same share of each joint's range.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.robot import RobotModel
from .plant import PlantConfig

SCENARIOS = ("nominal", "peer_task", "disturbed")
_REF_EFFORT = 500.0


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
    """The notes' ``w(t)``, pattern repeated over the joints and scaled to the limits."""
    idx = np.arange(robot.nv) % 3
    scale = robot.tau_max / _REF_EFFORT
    return SinusoidalDisturbance(np.array([5.0, 10.0, 5.0])[idx] * scale,
                                 np.array([2.0, 3.0, 4.0])[idx], np.array([0.0, 1.0, 2.0])[idx])


def make_scenario(name: str, robot: RobotModel, seed: int = 0, *,
                  disturbance_scale: float = 1.0, mass_factor: float = 1.2) -> Scenario:
    """Build scenario ``name`` for ``robot``.

    Parameters
    ----------
    name : {"nominal", "peer_task", "disturbed"}
    robot : RobotModel
    seed : int
        Seed of the random torque (and of any measurement noise).
    disturbance_scale : float
        Factor on every disturbance amplitude (for sensitivity studies).
    mass_factor : float
        Factor on the last link's mass and inertia.

    Raises
    ------
    ValueError
        Unknown name; the message lists the known ones.
    """
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}: known scenarios are {', '.join(SCENARIOS)}")
    if name == "nominal":
        return Scenario(name, PlantConfig(seed=seed), "plant = model, no disturbance")
    scale = robot.tau_max / _REF_EFFORT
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
