"""Draw one run's scenario from the campaign's distributions, and build it.

Seeds: the scenario of run ``index`` on arm ``arm`` has the seed
``sha256(f"{campaign seed}/{arm}/{index}")`` (63 bits); each dimension draws from its own
generator ``default_rng([scenario seed, crc32(dimension)])``, so adding a dimension or an arm
changes no other draw, and every controller of the campaign meets the same scenario.
Torque shares (friction, disturbance, random torque, spikes) are of each joint's **torque
scale** ``τ_s,i = min(τ_max,i, J_i · A_s)`` with ``J_i`` the joint's effective inertia at
home and ``A_s`` = :data:`TORQUE_ACCELERATION` (100 rad/s²): so a share means the same
acceleration on a heavy shoulder and a light wrist, up to the joint's torque limit. (Shares
of ``τ_max`` alone, the first design, gave the xArm7's and the UR10's wrists — ``τ_max/J`` up
to 1e5 rad/s² — disturbances of thousands of rad/s², and half of the xArm7's runs were lost
by every controller, computed torque included.)
"""

from __future__ import annotations

import hashlib
import zlib

import numpy as np

from ..model.reference import default_reference
from ..model.robot import RobotModel
from ..sim.disturbances import MultiSineDisturbance
from ..sim.faults import fault_from_dict, fault_to_dict, with_reference_faults
from ..sim.plant import PlantConfig
from . import spec as S

#: sinusoids per joint in the multi-sine torque disturbance
COMPONENTS = 3
#: acceleration [rad/s²] that sizes the torque shares (module docstring)
TORQUE_ACCELERATION = 100.0


def scenario_seed(campaign_seed: int, arm: str, index: int) -> int:
    """The 63-bit seed of scenario ``index`` on ``arm``."""
    digest = hashlib.sha256(f"{campaign_seed}/{arm}/{index}".encode()).digest()
    return int.from_bytes(digest[:8], "big") >> 1


def _rng(seed: int, name: str) -> np.random.Generator:
    return np.random.default_rng([seed, zlib.crc32(name.encode())])


def effective_inertia(robot: RobotModel) -> np.ndarray:
    """``J_i = 1 / (M⁻¹(q_home))_ii`` [kg·m²] of the nominal arm."""
    return 1.0 / np.diag(np.linalg.inv(robot.mass_matrix(robot.q_home)))


def torque_scale(robot: RobotModel) -> np.ndarray:
    """``τ_s = min(τ_max, J · A_s)`` [N·m] per joint (module docstring)."""
    return np.minimum(robot.tau_max, effective_inertia(robot) * TORQUE_ACCELERATION)


def sample_params(spec: S.CampaignSpec, arm: str, robot: RobotModel, index: int) -> dict:
    """Every sampled parameter of scenario ``index`` on ``arm`` (JSON-friendly; physical
    units, already scaled to the arm)."""
    seed = scenario_seed(spec.seed, arm, index)
    n = robot.nv
    tm = torque_scale(robot)

    def draw(name, size=None):
        off = S.DIMENSIONS[name][0]
        dist = spec.scenario.get(name)
        if dist is None:
            return off if size is None else [off] * size
        return dist.sample(_rng(seed, name), size, off)

    moving_mass = sum(robot.model.inertias[j].mass for j in range(1, robot.model.njoints))
    pickup, hold = draw("payload_pickup"), draw("payload_hold")
    release = None if hold is None else (pickup or 0.0) + hold
    rng = _rng(seed, "disturbance_phase")
    share = float(draw("disturbance_share"))
    freq = np.asarray(draw("disturbance_frequency", n * COMPONENTS), float).reshape(n, COMPONENTS)
    p = {
        "seed": seed,
        "mass_factor": [float(f) for f in draw("mass_factor", n)],
        "payload_mass": float(draw("payload_fraction")) * moving_mass,
        "payload_pickup": pickup, "payload_release": release,
        "viscous": (float(draw("viscous_share")) * tm).tolist(),
        "coulomb": (float(draw("coulomb_share")) * tm).tolist(),
        "coulomb_eps": float(draw("coulomb_eps")),
        "disturbance_amplitude": np.repeat((share * tm / COMPONENTS)[:, None], COMPONENTS,
                                           axis=1).tolist(),
        "disturbance_frequency": freq.tolist(),
        "disturbance_phase": rng.uniform(0.0, 2 * np.pi, (n, COMPONENTS)).tolist(),
        "torque_noise": (float(draw("torque_noise_share")) * tm).tolist(),
        "noise_q": float(draw("noise_q")), "noise_v": float(draw("noise_v")),
        "measurement_delay": int(draw("measurement_delay")),
        "actuator_lag": float(draw("actuator_lag")),
        "reference_amplitude": float(draw("reference_amplitude")),
        "reference_frequency": float(draw("reference_frequency")),
    }
    if "lag_model_factor" in spec.scenario:  # only then: the run ids of older campaigns stay
        p["lag_model_factor"] = float(draw("lag_model_factor"))
    w_e = float(draw("elastic_frequency"))
    if w_e > 0:
        J = effective_inertia(robot)
        zeta, ratio = float(draw("elastic_damping")), float(draw("motor_inertia_ratio"))
        p["joint_stiffness"] = (w_e**2 * J).tolist()
        p["joint_damping"] = (2 * zeta * w_e * J).tolist()
        p["motor_inertia"] = (ratio * J).tolist()
    else:
        p["joint_stiffness"] = p["joint_damping"] = p["motor_inertia"] = None
    p["faults"] = _sample_faults(spec, seed, robot)
    return p


def _sample_faults(spec: S.CampaignSpec, seed: int, robot: RobotModel) -> list[dict]:
    n, out = robot.nv, []
    for kind, table in spec.faults.items():
        rng = _rng(seed, f"fault/{kind}")
        if not rng.random() < table["p"]:
            continue
        start = float(np.clip(table["start"].sample(rng), 0.0, spec.duration))
        joint = int(rng.integers(n))
        if kind == "reference_jump":
            mag = np.asarray(table["offset"].sample(rng, n), float)
            offset = mag * rng.choice([-1.0, 1.0], n)
            out.append({"kind": kind, "time": start, "offset": offset.tolist()})
            continue
        f = {"kind": kind, "start": start, "duration": float(table["duration"].sample(rng))}
        if kind == "sensor_dropout":
            f["joints"] = [joint]
        elif kind == "measurement_burst":
            f["value"] = str(float(table["value"].sample(rng)))
            f["joints"] = [joint]
        elif kind == "torque_loss":
            f.update(joint=joint, factor=float(table["factor"].sample(rng)))
        elif kind == "torque_spike":
            sign = float(rng.choice([-1.0, 1.0]))
            f.update(joint=joint,
                     torque=sign * float(table["torque_share"].sample(rng))
                     * torque_scale(robot)[joint])
        out.append(fault_to_dict(fault_from_dict(f)))  # validated, canonical
    return out


def build_faults(params: dict) -> list:
    """The fault objects of ``params``."""
    return [fault_from_dict(f) for f in params["faults"]]


def build_reference(robot: RobotModel, params: dict):
    """The run's reference: the arm's default reference with its amplitudes and frequencies
    scaled, and the reference jumps of the run's faults."""
    ref = default_reference(robot, scale=params["reference_amplitude"])
    ref.frequencies = ref.frequencies * params["reference_frequency"]
    return with_reference_faults(ref, build_faults(params), robot.nq)


def _array_or(value, default):
    return default if value is None else np.asarray(value, dtype=float)


def build_plant_config(robot: RobotModel, params: dict) -> PlantConfig:
    """The run's :class:`~aprmpc.sim.plant.PlantConfig`."""
    amp = np.asarray(params["disturbance_amplitude"], float)
    dist = None
    if np.any(amp):
        dist = MultiSineDisturbance(amp, params["disturbance_frequency"],
                                    params["disturbance_phase"])
    return PlantConfig(
        mass_scale=np.asarray(params["mass_factor"], float),
        payload_mass=params["payload_mass"], payload_pickup=params["payload_pickup"],
        payload_release=params["payload_release"],
        viscous=np.asarray(params["viscous"]), coulomb=np.asarray(params["coulomb"]),
        coulomb_eps=params["coulomb_eps"], disturbance=dist,
        torque_noise=np.asarray(params["torque_noise"]),
        noise_q=params["noise_q"], noise_v=params["noise_v"],
        actuator_lag=params["actuator_lag"],
        joint_stiffness=_array_or(params["joint_stiffness"], None),
        joint_damping=_array_or(params["joint_damping"], 0.0),
        motor_inertia=_array_or(params["motor_inertia"], 0.0),
        measurement_delay=params["measurement_delay"],
        faults=tuple(f for f in build_faults(params) if f.kind != "reference_jump"),
        seed=params["seed"] % 2**32,
    )


def told_timing(params: dict) -> dict:
    """The controller options of a ``known_timing`` campaign's run: its measurement delay
    and its actuator lag times ``lag_model_factor`` (1 when the campaign draws none)."""
    return {"measurement_delay": int(params["measurement_delay"]),
            "actuator_lag": float(params["actuator_lag"]) * float(params.get("lag_model_factor",
                                                                             1.0))}


def told_noise(params: dict) -> dict:
    """The controller options of a ``known_noise`` campaign's run: its measurement noise
    std, exactly (``sensor_noise_q`` [rad], ``sensor_noise_v`` [rad/s])."""
    return {"sensor_noise_q": float(params["noise_q"]),
            "sensor_noise_v": float(params["noise_v"])}


def structural(params: dict) -> list[str]:
    """The run's parts that no box of accelerations W describes (a run with any of them is
    not inside W, :mod:`aprmpc.campaign.inside_w`): faults, delay, lag, elasticity,
    measurement noise."""
    out = [f["kind"] for f in params["faults"]]
    if params["measurement_delay"]:
        out.append("delay")
    if params["actuator_lag"] > 0:
        out.append("lag")
    if params["joint_stiffness"] is not None:
        out.append("elastic")
    if params["noise_q"] > 0 or params["noise_v"] > 0:
        out.append("noise")
    return out
