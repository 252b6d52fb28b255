"""Tests of the plant's optional parts: payload pick-up and release, actuator lag, joint
elasticity, measurement delay, faults, and the stiffness-chosen RK4 substep."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import aprmpc
from aprmpc.exceptions import StiffPlantError
from aprmpc.sim import faults as F
from aprmpc.sim.plant import RK4_STIFFNESS_BOUND, Plant, PlantConfig

TS = 0.01


def _start(robot) -> np.ndarray:
    k = np.arange(robot.nq)
    return np.concatenate((robot.q_home + 0.3 * np.sin(1.0 + k), 0.5 * np.cos(2.0 + k)))


def _legacy_rk4(robot, config, x0, taus, Ts=TS):
    """Independent copy of the plant's rigid RK4 (the algorithm before the optional
    parts): true states after each held torque."""
    model = aprmpc.sim.plant.perturbed_model(robot, config)
    data = model.createData()
    n = robot.nv
    vis = np.broadcast_to(np.asarray(config.viscous, float), (n,))
    cou = np.broadcast_to(np.asarray(config.coulomb, float), (n,))
    rng = np.random.default_rng([config.seed, 1])
    noise = np.broadcast_to(np.asarray(config.torque_noise, float), (n,))

    def f(t, q, v, tau):
        if config.disturbance is not None:
            tau = tau + config.disturbance(t, q, v)
        tau = tau - vis * v - cou * np.tanh(v / config.coulomb_eps)
        return pin.aba(model, data, q, v, tau)

    q, v, t = x0[:n].copy(), x0[n:].copy(), 0.0
    out = []
    for tau in taus:
        tau = np.clip(tau, -robot.tau_max, robot.tau_max) + noise * rng.uniform(-1, 1, n)
        steps = max(1, round(Ts / config.dt))
        h = Ts / steps
        tt = t
        for _ in range(steps):
            a1 = f(tt, q, v, tau)
            q2, v2 = q + 0.5 * h * v, v + 0.5 * h * a1
            a2 = f(tt + 0.5 * h, q2, v2, tau)
            q3, v3 = q + 0.5 * h * v2, v + 0.5 * h * a2
            a3 = f(tt + 0.5 * h, q3, v3, tau)
            q4, v4 = q + h * v3, v + h * a3
            a4 = f(tt + h, q4, v4, tau)
            q = q + (h / 6.0) * (v + 2.0 * v2 + 2.0 * v3 + v4)
            v = v + (h / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
            tt += h
        t += Ts
        out.append(np.concatenate([q, v]))
    return np.array(out)


# --------------------------------------------------------------------------- defaults
@pytest.mark.parametrize("scenario", ["nominal", "disturbed"])
def test_default_parts_leave_the_rigid_plant_bit_identical(robot, scenario):
    """With every optional part off, the plant's states equal an independent copy of the
    rigid RK4 bit for bit (friction, disturbance and random torque included)."""
    cfg = aprmpc.make_scenario(scenario, robot, seed=4).config
    plant = Plant(robot, cfg)
    x0 = _start(robot)
    plant.reset(x0)
    rng = np.random.default_rng(1)
    taus = rng.uniform(-0.2, 0.2, (20, robot.nv)) * robot.tau_max
    got = []
    for tau in taus:
        plant.step(tau, TS)
        got.append(plant.x.copy())
    got = np.array(got)
    np.testing.assert_array_equal(got, _legacy_rk4(robot, cfg, x0, taus))


# --------------------------------------------------------------------------- payload
def _pieces(robot, cfg_switch, t_switch, x0, tau):
    """States of a switching plant vs plants without/with the payload run piecewise."""
    without = Plant(robot, PlantConfig(payload_mass=0.0))
    with_ = Plant(robot, PlantConfig(payload_mass=cfg_switch.payload_mass))
    without.reset(x0)
    without.step(tau, t_switch)
    with_.reset(without.x, t_switch)
    with_.step(tau, 2 * TS - t_switch)
    return with_.x


@pytest.mark.parametrize("t_switch", [TS, 0.5 * TS + 0.003])
def test_payload_pickup_switches_the_model_at_the_instant(three_link, t_switch):
    """Picking the payload up at t_p (on or between samples) equals the plant without
    payload up to t_p and the plant with it from t_p on, from the same state."""
    x0 = _start(three_link)
    tau = np.array([10.0, 200.0, 50.0])
    cfg = PlantConfig(payload_mass=4.0, payload_pickup=t_switch)
    plant = Plant(three_link, cfg)
    plant.reset(x0)
    plant.step(tau, TS)
    plant.step(tau, TS)
    np.testing.assert_allclose(plant.x, _pieces(three_link, cfg, t_switch, x0, tau),
                               rtol=1e-10, atol=1e-12)


def test_payload_release_restores_the_unloaded_dynamics(three_link):
    """After the release the plant's forward dynamics are the unloaded model's."""
    cfg = PlantConfig(payload_mass=4.0, payload_pickup=None, payload_release=0.02)
    plant = Plant(three_link, cfg)
    plant.reset(_start(three_link))
    loaded = plant.model
    plant.step(np.zeros(3), TS)
    assert plant.model is loaded
    plant.step(np.zeros(3), TS)
    assert plant.model is not loaded
    ref = aprmpc.sim.plant.perturbed_model(three_link, cfg, payload=False)
    for a, b in zip(plant.model.inertias, ref.inertias, strict=True):
        np.testing.assert_array_equal(a.toDynamicParameters(), b.toDynamicParameters())


def test_true_parameters_follow_the_payload(three_link):
    """true_parameters(t) of the last link add the point mass's 10 parameters while the
    payload is carried: m, m·c, and m(|c|²I − c cᵀ) about the joint origin."""
    m = 3.0
    cfg = PlantConfig(payload_mass=m, payload_pickup=1.0, payload_release=2.0)
    plant = Plant(three_link, cfg)
    before, during, after = (plant.true_parameters(t) for t in (0.5, 1.5, 2.5))
    np.testing.assert_array_equal(before, after)
    model = three_link.model
    frame = model.frames[model.getFrameId(three_link.ee_frame)]
    c = frame.placement.translation
    inertia = m * (c @ c * np.eye(3) - np.outer(c, c))
    expected = np.array([m, *(m * c), inertia[0, 0], inertia[0, 1], inertia[1, 1],
                         inertia[0, 2], inertia[1, 2], inertia[2, 2]])
    np.testing.assert_allclose(during - before, expected, atol=1e-12)
    assert plant.payload_joint == model.njoints - 1


def test_payload_release_before_pickup_is_refused(three_link):
    """A release that does not come after the pick-up raises ValueError naming it."""
    with pytest.raises(ValueError, match="payload_release"):
        Plant(three_link, PlantConfig(payload_mass=1.0, payload_pickup=2.0, payload_release=1.0))


# --------------------------------------------------------------------------- actuator lag
def test_actuator_lag_is_first_order(three_link):
    """Under a held command u the actuator output follows u + (τ0 − u) e^{−t/T} (the
    actuator's own state, independent of the arm)."""
    T = np.array([0.005, 0.02, 0.03])
    plant = Plant(three_link, PlantConfig(actuator_lag=T))
    x0 = _start(three_link)
    plant.reset(x0)
    tau0 = plant.actuator_torque.copy()
    g = pin.computeGeneralizedGravity(plant.model, plant.data, x0[:3])
    np.testing.assert_allclose(tau0, np.clip(g, -500, 500))
    u = np.array([100.0, -50.0, 20.0])
    z = -1e-3 / T  # RK4's amplification of the 1 ms substep, R(z) ≈ e^z
    rk4 = 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24
    assert plant.substeps(TS) == 10
    for k in range(1, 6):
        plant.step(u, TS)
        expected = u + (tau0 - u) * rk4 ** (10 * k)
        np.testing.assert_allclose(plant.actuator_torque, expected, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(expected, u + (tau0 - u) * np.exp(-k * TS / T), rtol=1e-4)
    assert np.all(np.abs(plant.last_torque) <= 500.0)


def test_lag_only_on_the_chosen_joints(three_link):
    """A zero time constant leaves that joint's actuator direct."""
    plant = Plant(three_link, PlantConfig(actuator_lag=[0.0, 0.02, 0.0]))
    plant.reset(_start(three_link))
    plant.step(np.array([5.0, 5.0, 5.0]), TS)
    assert plant.last_torque[0] == pytest.approx(5.0)
    assert plant.last_torque[2] == pytest.approx(5.0)
    assert plant.last_torque[1] != pytest.approx(5.0)


# --------------------------------------------------------------------------- elasticity
def _elastic(k=2e4, d=0.0, jm=1.0):
    return PlantConfig(joint_stiffness=k, joint_damping=d, motor_inertia=jm)


def test_elastic_plant_starts_in_static_equilibrium(three_link):
    """Commanding the gravity torque of the start pose keeps an elastic arm at rest: the
    motors start at the static deflection θ = q + G(q)/K."""
    plant = Plant(three_link, _elastic())
    x0 = np.concatenate([three_link.q_home + np.array([0.1, 0.4, -0.3]), np.zeros(3)])
    plant.reset(x0)
    g = pin.computeGeneralizedGravity(plant.model, plant.data, x0[:3]).copy()
    np.testing.assert_allclose(plant.motor_x[:3], x0[:3] + g / 2e4)
    for _ in range(30):
        plant.step(g, TS)
    np.testing.assert_allclose(plant.x, x0, atol=1e-8)


def test_elastic_energy_is_conserved_without_torque_or_damping(three_link):
    """Arm, motors and springs exchange energy without losing it (RK4, no damping)."""
    plant = Plant(three_link, _elastic(k=5e3, jm=0.5))
    plant.reset(_start(three_link))
    plant.motor_x[:3] += 0.01  # wind the springs
    e0 = plant.energy()
    for _ in range(50):
        plant.step(np.zeros(3), TS)
    assert plant.energy() == pytest.approx(e0, rel=1e-6)


def test_a_stiff_elastic_joint_approaches_the_rigid_arm(three_link):
    """With K → ∞ the link motion tends to the rigid arm's whose joints carry the motor
    inertia as armature (M + J_m)."""
    x0 = np.concatenate([three_link.q_home + np.array([0.1, 0.4, -0.3]), np.zeros(3)])
    tau = np.array([20.0, 250.0, 60.0])
    model = three_link.model.copy()
    model.armature = np.full(3, 0.01)
    rigid = Plant(aprmpc.RobotModel(model, name="armature"))
    errs = []
    for k in (1e4, 1e6):
        plant = Plant(three_link, _elastic(k=k, d=2 * np.sqrt(k * 0.01), jm=0.01))
        plant.reset(x0)
        rigid.reset(x0)
        for _ in range(20):
            plant.step(tau, TS)
            rigid.step(tau, TS)
        errs.append(np.abs(plant.x - rigid.x).max())
    assert errs[1] < 0.1 * errs[0]
    assert errs[1] < 1e-3


def test_elastic_joint_needs_a_motor_inertia(three_link):
    """A spring without motor inertia is refused naming motor_inertia."""
    with pytest.raises(ValueError, match="motor_inertia"):
        Plant(three_link, PlantConfig(joint_stiffness=1e4))


# --------------------------------------------------------------------------- delay
@pytest.mark.parametrize("delay", [1, 2])
def test_measurement_delay_returns_the_state_of_d_samples_ago(three_link, delay):
    """The measurement after sample k is the true state of sample k − d (the start
    state before that)."""
    plant = Plant(three_link, PlantConfig(measurement_delay=delay))
    x0 = _start(three_link)
    truth = [plant.reset(x0)]
    meas = [truth[0]]
    for _ in range(6):
        meas.append(plant.step(np.array([0.0, 300.0, 0.0]), TS))
        truth.append(plant.x.copy())
    for k in range(7):
        np.testing.assert_array_equal(meas[k], truth[max(0, k - delay)])


@pytest.mark.parametrize("delay", [1, 2])
def test_with_noise_the_samples_before_the_start_are_drawn_afresh(three_link, delay):
    """With a delay and sensor noise the first d + 1 measurements are of the start state,
    each with its own noise: no sample repeats bit for bit (a repeated one is a sensor
    holding its value to Controller.step, which then predicts the joint)."""
    plant = Plant(three_link, PlantConfig(measurement_delay=delay, noise_q=1e-5,
                                          noise_v=1e-4, seed=3))
    x0 = _start(three_link)
    meas = [plant.reset(x0)]
    for _ in range(delay):
        meas.append(plant.step(np.zeros(3), TS))
    meas = np.array(meas)
    for a in range(len(meas)):
        for b in range(a):
            assert not np.any(meas[a] == meas[b])
    np.testing.assert_allclose(meas, np.broadcast_to(x0, meas.shape), atol=1e-3)


@pytest.mark.parametrize("bad", [-1, 1.5, True])
def test_measurement_delay_must_be_whole_samples(three_link, bad):
    """A negative, fractional or boolean delay raises ValueError naming it."""
    with pytest.raises(ValueError, match="measurement_delay"):
        Plant(three_link, PlantConfig(measurement_delay=bad))


# --------------------------------------------------------------------------- faults
def _measurements(plant, n, tau=(0.0, 300.0, 0.0)):
    plant.reset(_start(plant.robot))
    out, truth = [], []
    for _ in range(n):
        out.append(plant.step(np.asarray(tau), TS))
        truth.append(plant.x.copy())
    return np.array(out), np.array(truth)


def test_sensor_dropout_holds_the_last_value_of_its_joints(three_link):
    """During the window joint 1's q and v repeat the last value before it; other joints
    and the samples outside the window are the truth."""
    fault = F.SensorDropout(start=0.03, duration=0.03, joints=(1,))
    meas, truth = _measurements(Plant(three_link, PlantConfig(faults=(fault,))), 10)
    t = TS * np.arange(1, 11)
    inside = (t >= 0.03 - 1e-12) & (t < 0.06 - 1e-12)
    held = meas[np.argmax(inside) - 1]
    for k in range(10):
        if inside[k]:
            assert meas[k][1] == held[1] and meas[k][4] == held[4]
            assert meas[k][0] == truth[k][0]
        else:
            np.testing.assert_array_equal(meas[k], truth[k])


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_measurement_burst_reads_the_value_in_its_window(three_link, value):
    """A NaN/inf burst replaces the chosen joints' readings inside the window only."""
    fault = F.MeasurementBurst(start=0.02, duration=0.02, value=value, joints=(0, 2))
    meas, truth = _measurements(Plant(three_link, PlantConfig(faults=(fault,))), 6)
    bad = ~np.isfinite(meas)
    assert bad[1].tolist() == [True, False, True, True, False, True]
    assert bad[2].tolist() == bad[1].tolist()
    assert not bad[[0, 3, 4, 5]].any()
    np.testing.assert_array_equal(meas[~bad], truth[~bad])


def test_torque_loss_halves_one_joint_inside_its_window(three_link):
    """Inside the window (edges between samples) joint 1 gets half its torque: the same
    as a plant commanded with the halved torque over the pieces of the window."""
    tau = np.array([20.0, 300.0, 40.0])
    fault = F.TorqueLoss(start=0.015, duration=0.01, joint=1, factor=0.5)
    plant = Plant(three_link, PlantConfig(faults=(fault,)))
    plant.reset(_start(three_link))
    for _ in range(3):
        plant.step(tau, TS)
    ref = Plant(three_link)
    ref.reset(_start(three_link))
    half = tau * [1.0, 0.5, 1.0]
    for u, dt in ((tau, 0.015), (half, 0.01), (tau, 0.005)):
        ref.step(u, dt)
    np.testing.assert_allclose(plant.x, ref.x, rtol=1e-10, atol=1e-12)
    # the last sample [0.02, 0.03) is half inside the window: its mean torque is 3/4
    assert plant.last_torque[1] == pytest.approx(300.0 * 0.75)


def test_torque_spike_adds_its_torque_and_is_a_disturbance(three_link):
    """A spike of S N·m on a joint equals adding S to that joint's command over its
    window; it is not clipped, and it shows in last_disturbance, not last_torque."""
    tau = np.array([0.0, 490.0, 0.0])
    fault = F.TorqueSpike(start=0.0, duration=TS, joint=1, torque=300.0)
    plant = Plant(three_link, PlantConfig(faults=(fault,)))
    plant.reset(_start(three_link))
    plant.step(tau, TS)
    ref = Plant(three_link, PlantConfig(saturate=False))
    ref.reset(_start(three_link))
    ref.step(tau + np.array([0.0, 300.0, 0.0]), TS)
    np.testing.assert_allclose(plant.x, ref.x, rtol=1e-12, atol=1e-12)
    assert plant.last_torque[1] == pytest.approx(490.0)
    assert plant.last_disturbance[1] == pytest.approx(300.0)


def test_faults_are_validated(three_link):
    """A fault on a joint that does not exist, or a non-fault object, is refused."""
    with pytest.raises(ValueError, match="joint"):
        Plant(three_link, PlantConfig(faults=(F.TorqueLoss(0.0, 1.0, joint=3),)))
    with pytest.raises(ValueError, match="duration"):
        Plant(three_link, PlantConfig(faults=(F.SensorDropout(0.0, 0.0),)))
    with pytest.raises(TypeError, match="faults"):
        Plant(three_link, PlantConfig(faults=("dropout",)))


# --------------------------------------------------------------------------- stiffness
def test_stiff_friction_gets_a_smaller_substep_and_stays_accurate(three_link):
    """A Coulomb slope far too stiff for 1 ms gets h·ρ <= the bound, and the motion
    agrees with a plant integrated at a ten times smaller nominal substep."""
    cfg = PlantConfig(coulomb=3.0, coulomb_eps=1e-3)
    plant = Plant(three_link, cfg)
    x0 = _start(three_link)
    plant.reset(x0)
    rho, why = plant.stiffness()
    steps = plant.substeps(TS)
    assert "friction" in why
    assert steps > 10 and rho * TS / steps <= RK4_STIFFNESS_BOUND
    fine = Plant(three_link, PlantConfig(coulomb=3.0, coulomb_eps=1e-3, dt=1e-4,
                                         min_substep=1e-6))
    fine.reset(x0)
    for _ in range(20):
        plant.step(np.array([0.0, 300.0, 10.0]), TS)
        fine.step(np.array([0.0, 300.0, 10.0]), TS)
    assert np.all(np.isfinite(plant.x))
    np.testing.assert_allclose(plant.x, fine.x, atol=1e-3)


def test_light_arm_with_coulomb_friction_is_refused_with_the_reason():
    """A torque-sized Coulomb friction on SO-100's light links (the first version's
    `disturbed` scenario, 0.21 N·m smoothed over 0.01 rad/s) would need a substep below
    10 µs: the plant refuses at construction, naming the friction, the joint and what to
    change; with a wider smoothing it runs."""
    so100 = aprmpc.load_robot("so100")
    cfg = aprmpc.PlantConfig(coulomb=3.0 * 35.0 / 500.0, viscous=2.0 * 35.0 / 500.0)
    with pytest.raises(StiffPlantError, match=r"friction.*coulomb_eps"):
        Plant(so100, cfg)
    wide = aprmpc.PlantConfig(coulomb=3.0 * 35.0 / 500.0, viscous=2.0 * 35.0 / 500.0)
    wide.coulomb_eps = 5.0
    plant = Plant(so100, wide)
    plant.reset(np.concatenate([so100.q_home, np.zeros(so100.nv)]))
    for _ in range(5):
        plant.step(np.zeros(so100.nv), TS)
    assert np.all(np.isfinite(plant.x))
