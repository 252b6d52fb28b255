"""The plant's compiled RK4 (``Plant(backend="cpp")``, ``aprmpc._hotpath.PlantRK4``) against
its Python integration (``backend="python"``, the reference): the same trajectories and
delivered torques on every arm and plant feature, and the documented choice of backend."""

from __future__ import annotations

import os

import numpy as np
import pytest

import aprmpc
from aprmpc.control import hotpath
from aprmpc.sim import faults as F
from aprmpc.sim.disturbances import MultiSineDisturbance
from aprmpc.sim.plant import Plant, PlantConfig
from aprmpc.sim.scenarios import SinusoidalDisturbance

# as in tests/test_hotpath.py: a missing extension fails unless APRMPC_ALLOW_NO_HOTPATH=1
pytestmark = pytest.mark.skipif(
    not hotpath.available() and os.environ.get("APRMPC_ALLOW_NO_HOTPATH", "") == "1",
    reason="APRMPC_ALLOW_NO_HOTPATH=1 and aprmpc._hotpath is not built")

TS = 0.01


def _dist(n: int, seed: int) -> MultiSineDisturbance:
    rng = np.random.default_rng(seed)
    return MultiSineDisturbance(rng.uniform(0, 3, (n, 3)), rng.uniform(1, 20, (n, 3)),
                                rng.uniform(0, 6, (n, 3)))


def _configs(n: int) -> dict[str, PlantConfig]:
    return {
        "nominal": PlantConfig(),
        "friction+multisine+pickup": PlantConfig(
            viscous=0.5, coulomb=1.0, coulomb_eps=0.05, disturbance=_dist(n, 1),
            payload_mass=1.0, payload_pickup=0.105, payload_release=0.2, mass_scale=1.2),
        "sinusoid": PlantConfig(disturbance=SinusoidalDisturbance(
            np.linspace(1, 3, n), np.linspace(2, 9, n), np.linspace(0, 1, n))),
        "lag+elastic+faults": PlantConfig(
            actuator_lag=np.linspace(0.0, 0.02, n), joint_stiffness=np.linspace(500, 3000, n),
            joint_damping=5.0, motor_inertia=0.5, disturbance=_dist(n, 2), viscous=0.3,
            faults=(F.TorqueLoss(start=0.055, duration=0.1, joint=0, factor=0.5),
                    F.TorqueSpike(start=0.125, duration=0.013, joint=n - 1, torque=3.0))),
    }


def _trajectory(robot, cfg: PlantConfig, backend: str):
    n = robot.nv
    plant = Plant(robot, cfg, backend=backend)
    assert plant.backend == backend
    plant.reset(np.concatenate([robot.q_home + 0.1 * np.cos(np.arange(n)), 0.2 * np.ones(n)]))
    xs, delivered = [], []
    for k in range(30):
        plant.step(0.1 * robot.tau_max * np.sin(0.3 * k + np.arange(n)), TS)
        xs.append(plant.x.copy())
        delivered.append(plant.last_torque.copy())
    return np.array(xs), np.array(delivered)


@pytest.mark.parametrize("arm", ["three_link", "ur5", "panda"])
@pytest.mark.parametrize("case", ["nominal", "friction+multisine+pickup", "sinusoid",
                                  "lag+elastic+faults"])
def test_compiled_integration_equals_python(arm, case):
    robot = aprmpc.load_robot(arm)
    cfg = _configs(robot.nv)[case]
    x_py, d_py = _trajectory(robot, cfg, "python")
    x_cpp, d_cpp = _trajectory(robot, cfg, "cpp")
    assert np.all(np.isfinite(x_py))
    np.testing.assert_allclose(x_cpp, x_py, rtol=0, atol=1e-12 * np.max(np.abs(x_py)))
    np.testing.assert_allclose(d_cpp, d_py, rtol=0, atol=1e-12 * max(np.max(np.abs(d_py)), 1))


def test_auto_takes_the_compiled_integration_when_it_can(three_link, monkeypatch):
    assert Plant(three_link).backend == "cpp"
    # a disturbance the extension does not know is called from Python
    other = PlantConfig(disturbance=lambda t, q, v: np.zeros(3))
    assert Plant(three_link, other).backend == "python"
    with pytest.raises(RuntimeError, match="disturbance"):
        Plant(three_link, other, backend="cpp")
    monkeypatch.setenv(hotpath.ENV_DISABLE, "1")
    assert Plant(three_link).backend == "python"


def test_bad_backend_is_named(three_link):
    with pytest.raises(ValueError, match="backend"):
        Plant(three_link, backend="fortran")


@pytest.mark.parametrize("arm", ["three_link", "panda"])
def test_compiled_rk4_sampler_equals_python(arm):
    """``rk4_sampler`` (the controllers' one-sample RK4 of their own model) by the compiled
    integrator equals :func:`rk4_sample`, and follows edits of the model's inertias."""
    from aprmpc.model.inertial import set_body_parameters
    from aprmpc.model.integrate import rk4_sample, rk4_sampler

    robot = aprmpc.load_robot(arm)
    model = robot.model.copy()
    n = robot.nv
    fast, slow = rk4_sampler(model), rk4_sampler(model, compiled=False)
    rng = np.random.default_rng(3)
    for _ in range(3):
        x = np.concatenate([robot.q_home + rng.uniform(-0.3, 0.3, n), rng.uniform(-1, 1, n)])
        tau = 0.1 * robot.tau_max * rng.uniform(-1, 1, n)
        ref = rk4_sample(model, model.createData(), x, tau, TS)
        np.testing.assert_allclose(fast(x, tau, TS), ref, rtol=0, atol=1e-13 * np.abs(ref).max())
        np.testing.assert_allclose(slow(x, tau, TS), ref, rtol=0, atol=0)
        j = model.njoints - 1
        pi = model.inertias[j].toDynamicParameters()
        pi[0] *= 1.5
        set_body_parameters(model, (j,), pi)
