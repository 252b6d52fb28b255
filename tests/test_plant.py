"""Tests of aprmpc.sim.plant: integration, model mismatch, friction, saturation, disturbance,
measurement noise and argument checks."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

import aprmpc
from aprmpc import DimensionError, NonFiniteError, Plant, PlantConfig, RobotModel
from aprmpc.sim.disturbances import MultiSineDisturbance

G = 9.8  # the three-link arm's gravity
TS = 0.01


def _start(robot: RobotModel) -> np.ndarray:
    """A fixed nonzero start state near home (moving, away from the limits)."""
    k = np.arange(robot.nq)
    q0 = robot.q_home + 0.3 * np.sin(1.0 + k)
    v0 = 0.5 * np.cos(2.0 + k)
    return np.concatenate((q0, v0))


def _run(plant: Plant, tau, n: int, Ts: float = TS) -> np.ndarray:
    """Step ``n`` samples with constant ``tau``; return the true states, shape (n, nx)."""
    xs = np.empty((n, plant.x.size))
    for i in range(n):
        plant.step(tau, Ts)
        xs[i] = plant.x
    return xs


def _plant_robot(plant: Plant) -> RobotModel:
    """A RobotModel view of the plant's (perturbed) Pinocchio model."""
    return RobotModel(plant.model.copy(), name="plant")


# --------------------------------------------------------------------------- integration
def test_energy_is_conserved_without_torque(robot):
    """With zero torque, no friction, dt = 1 ms, 5 s of motion drift the energy < 1e-6 rel."""
    plant = Plant(robot)
    plant.reset(_start(robot))
    E0 = plant.energy()
    assert abs(robot.kinetic_energy(*np.split(plant.x, 2))) > 0.1  # really moving
    drift = 0.0
    for _ in range(500):
        plant.step(np.zeros(robot.nv), 0.01)
        drift = max(drift, abs(plant.energy() - E0) / abs(E0))
    assert plant.t == pytest.approx(5.0)
    assert drift < 1e-6, f"{robot.name}: relative energy drift {drift:.3e}"


def test_energy_equals_robot_energies(three_link):
    """Plant.energy() of the nominal plant is the robot's kinetic + potential energy."""
    plant = Plant(three_link)
    x0 = _start(three_link)
    plant.reset(x0)
    q, v = x0[:3], x0[3:]
    expected = three_link.kinetic_energy(q, v) + three_link.potential_energy(q)
    assert plant.energy() == pytest.approx(expected, rel=1e-14)


def test_step_matches_forward_dynamics_for_small_step(robot):
    """One short step from (q, v) changes v by ≈ a·h with a = robot.forward_dynamics."""
    plant = Plant(robot)
    x0 = _start(robot)
    plant.reset(x0)
    n = robot.nv
    tau = 0.05 * robot.tau_max
    h = 1e-4
    plant.step(tau, h)
    a = robot.forward_dynamics(x0[:n], x0[n:], tau)
    np.testing.assert_allclose((plant.x[n:] - x0[n:]) / h, a, rtol=1e-2, atol=1e-2)
    np.testing.assert_allclose(plant.x[:n], x0[:n] + h * x0[n:] + 0.5 * h**2 * a, atol=1e-9)


def test_rk4_is_fourth_order(three_link):
    """Halving the substep cuts the 1-s integration error by ≈ 16 (classical RK4)."""
    x0 = _start(three_link)
    tau = np.array([20.0, 50.0, 10.0])

    def final(dt):
        p = Plant(three_link, PlantConfig(dt=dt))
        p.reset(x0)
        _run(p, tau, 10, Ts=0.1)
        return p.x.copy()

    ref = final(1e-4)
    e1 = np.abs(final(4e-3) - ref).max()
    e2 = np.abs(final(2e-3) - ref).max()
    assert e1 > 1e-8  # the comparison is not vacuous
    assert 12.0 < e1 / e2 < 20.0  # 16 for a fourth-order method


def test_one_long_sample_equals_many_short_ones(three_link):
    """step(tau, 0.01) equals ten step(tau, 0.001) calls (same 1 ms RK4 substeps)."""
    x0 = _start(three_link)
    tau = np.array([5.0, -30.0, 12.0])
    a, b = Plant(three_link), Plant(three_link)
    a.reset(x0)
    b.reset(x0)
    a.step(tau, 0.01)
    _run(b, tau, 10, Ts=0.001)
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-12)
    assert a.t == pytest.approx(b.t)


def test_reset_sets_state_and_time(three_link):
    """reset(x0, t0) sets x and t and returns the (noise-free) measurement."""
    plant = Plant(three_link)
    x0 = _start(three_link)
    y = plant.reset(x0, t0=2.5)
    np.testing.assert_array_equal(plant.x, x0)
    np.testing.assert_array_equal(y, x0)
    assert plant.t == 2.5
    x0[0] = 99.0
    assert plant.x[0] != 99.0  # the plant keeps its own copy
    plant.step(np.zeros(3), TS)
    assert plant.t == pytest.approx(2.5 + TS)


def test_default_start_is_rest_at_zero(three_link):
    """A new plant is at x = 0, t = 0."""
    plant = Plant(three_link)
    np.testing.assert_array_equal(plant.x, np.zeros(6))
    assert plant.t == 0.0


# --------------------------------------------------------------------------- mismatch
def test_mass_scale_changes_forward_dynamics(three_link, sample_state):
    """mass_scale {3: 1.2} makes link 3 20 % heavier and changes the forward dynamics."""
    plant = Plant(three_link, PlantConfig(mass_scale={3: 1.2}))
    assert plant.model.inertias[3].mass == pytest.approx(12.0)
    assert plant.model.inertias[2].mass == pytest.approx(8.0)
    assert three_link.model.inertias[3].mass == pytest.approx(10.0)  # nominal untouched
    for _ in range(5):
        q, v, tau = sample_state(three_link)
        a_p = pin.aba(plant.model, plant.data, q, v, tau)
        a_n = three_link.forward_dynamics(q, v, tau)
        assert np.max(np.abs(a_p - a_n)) > 1e-3
    # hand value: G₃(0) = −g m₃ l_c scales with m₃
    G_p = _plant_robot(plant).gravity(np.zeros(3))
    assert G_p[2] == pytest.approx(-G * 12.0 * 0.5, rel=1e-12)


def test_mass_scale_one_equals_nominal(three_link, sample_state):
    """mass_scale factor 1.0 gives exactly the nominal forward dynamics and trajectory."""
    scaled = Plant(three_link, PlantConfig(mass_scale={1: 1.0, 2: 1.0, 3: 1.0}))
    nominal = Plant(three_link)
    for _ in range(5):
        q, v, tau = sample_state(three_link)
        np.testing.assert_allclose(
            pin.aba(scaled.model, scaled.data, q, v, tau),
            three_link.forward_dynamics(q, v, tau),
            rtol=1e-13, atol=1e-12,
        )
    x0 = _start(three_link)
    scaled.reset(x0)
    nominal.reset(x0)
    tau = np.array([10.0, 100.0, 20.0])
    np.testing.assert_allclose(_run(scaled, tau, 20), _run(nominal, tau, 20), rtol=0, atol=1e-12)


def test_mass_scale_array_equals_dict(three_link, sample_state):
    """mass_scale as an array [1, 1, 1.2] equals the dict {3: 1.2}."""
    a = Plant(three_link, PlantConfig(mass_scale={3: 1.2}))
    b = Plant(three_link, PlantConfig(mass_scale=np.array([1.0, 1.0, 1.2])))
    q, v, tau = sample_state(three_link)
    np.testing.assert_allclose(
        pin.aba(a.model, a.data, q, v, tau), pin.aba(b.model, b.data, q, v, tau), rtol=1e-14
    )


def test_mass_scale_scales_rotational_inertia(three_link):
    """mass_scale multiplies the link's rotational inertia and keeps its COM."""
    plant = Plant(three_link, PlantConfig(mass_scale={2: 1.5}))
    nom, per = three_link.model.inertias[2], plant.model.inertias[2]
    np.testing.assert_allclose(per.inertia, 1.5 * nom.inertia, rtol=1e-14)
    np.testing.assert_allclose(per.lever, nom.lever, rtol=1e-14)


@pytest.mark.parametrize("scale", [{0: 1.2}, {4: 1.2}, {3: 0.0}, {3: -1.0}, {3: float("nan")}])
def test_bad_mass_scale_raises(three_link, scale):
    """A mass_scale joint index outside 1..nv or a non-positive factor raises ValueError."""
    with pytest.raises(ValueError, match="mass_scale"):
        Plant(three_link, PlantConfig(mass_scale=scale))


@pytest.mark.parametrize("m", [1.0, 2.5])
def test_payload_adds_hand_computed_gravity_torque(three_link, m):
    """A payload m at the tool adds m·g·2.75 to |G₂| and m·g·1.0 to |G₃| at q = 0."""
    plant = Plant(three_link, PlantConfig(payload_mass=m))
    q = np.zeros(3)
    dG = _plant_robot(plant).gravity(q) - three_link.gravity(q)
    np.testing.assert_allclose(np.abs(dG), [0.0, m * G * 2.75, m * G * 1.0], rtol=1e-12, atol=1e-12)
    # a heavier arm needs more torque in the same direction: |G| grows
    assert abs(_plant_robot(plant).gravity(q)[1]) > abs(three_link.gravity(q)[1])


def test_payload_changes_gravity_at_general_pose(three_link):
    """The payload's extra gravity torque equals m g times the tool's horizontal lever arm."""
    m = 2.0
    q = np.array([0.4, 0.3, -0.5])
    plant = Plant(three_link, PlantConfig(payload_mass=m))
    dG = _plant_robot(plant).gravity(q) - three_link.gravity(q)
    # V_payload = m g z_tool(q): its gradient by finite differences of ee_position
    eps = 1e-6
    grad = np.array([
        (three_link.ee_position(q + eps * e)[2] - three_link.ee_position(q - eps * e)[2])
        / (2 * eps)
        for e in np.eye(3)
    ])
    np.testing.assert_allclose(dG, m * G * grad, rtol=1e-6, atol=1e-6)


def test_negative_payload_raises(three_link):
    """A negative payload_mass raises ValueError."""
    with pytest.raises(ValueError, match="payload_mass"):
        Plant(three_link, PlantConfig(payload_mass=-1.0))


def test_plant_does_not_modify_the_robot(three_link):
    """Building a perturbed plant leaves the robot's own model unchanged."""
    q = np.array([0.1, 0.5, -0.2])
    G_before = three_link.gravity(q)
    Plant(three_link, PlantConfig(mass_scale={3: 2.0}, payload_mass=3.0))
    np.testing.assert_array_equal(three_link.gravity(q), G_before)


# --------------------------------------------------------------------------- friction
@pytest.mark.parametrize(
    "friction", [{"viscous": 2.0}, {"viscous": [0.5, 1.0, 3.0]}, {"coulomb": 1.0}]
)
def test_friction_dissipates_energy(three_link, friction):
    """With friction and zero torque the energy decreases at every sample."""
    plant = Plant(three_link, PlantConfig(**friction))
    plant.reset(_start(three_link))
    energies = [plant.energy()]
    for _ in range(200):
        plant.step(np.zeros(3), TS)
        energies.append(plant.energy())
    dE = np.diff(energies)
    assert np.all(dE < 0), f"energy rose at samples {np.flatnonzero(dE >= 0)}"
    assert energies[0] - energies[-1] > 1.0


def test_viscous_friction_torque(three_link):
    """external_torque is −B_v v − τ_c tanh(v/ε) (plus no disturbance)."""
    plant = Plant(three_link, PlantConfig(viscous=[1.0, 2.0, 3.0], coulomb=0.5, coulomb_eps=0.1))
    v = np.array([0.2, -0.05, 1.0])
    expected = -np.array([1.0, 2.0, 3.0]) * v - 0.5 * np.tanh(v / 0.1)
    np.testing.assert_allclose(plant.external_torque(0.0, np.zeros(3), v), expected, rtol=1e-14)


# --------------------------------------------------------------------------- saturation
def test_saturation_clips_at_tau_max(three_link):
    """A torque beyond tau_max is clipped: same motion as tau_max, last_torque = ±tau_max."""
    x0 = _start(three_link)
    big = np.array([2000.0, -900.0, 100.0])
    clipped = np.array([500.0, -500.0, 100.0])
    a, b = Plant(three_link), Plant(three_link)
    a.reset(x0)
    b.reset(x0)
    xa = _run(a, big, 5)
    xb = _run(b, clipped, 5)
    np.testing.assert_array_equal(a.last_torque, clipped)
    np.testing.assert_allclose(xa, xb, rtol=0, atol=0)


def test_saturation_can_be_disabled(three_link):
    """With saturate=False the full torque is applied."""
    x0 = _start(three_link)
    big = np.array([2000.0, -900.0, 100.0])
    a, b = Plant(three_link, PlantConfig(saturate=False)), Plant(three_link)
    a.reset(x0)
    b.reset(x0)
    _run(a, big, 3)
    _run(b, big, 3)
    np.testing.assert_array_equal(a.last_torque, big)
    assert np.max(np.abs(a.x - b.x)) > 1e-3


def test_last_torque_is_not_the_callers_array(three_link):
    """last_torque keeps the applied torque even if the caller later mutates its array."""
    plant = Plant(three_link, PlantConfig(saturate=False))
    tau = np.array([1.0, 2.0, 3.0])
    plant.step(tau, TS)
    tau[:] = 0.0
    np.testing.assert_array_equal(plant.last_torque, [1.0, 2.0, 3.0])


# --------------------------------------------------------------------------- disturbance
def test_constant_disturbance_equals_added_torque(three_link):
    """A constant disturbance w gives the same motion as commanding tau + w."""
    w = np.array([3.0, -40.0, 15.0])
    tau = np.array([10.0, 150.0, 30.0])
    x0 = _start(three_link)
    a = Plant(three_link, PlantConfig(disturbance=lambda t, q, v: w))
    b = Plant(three_link)
    a.reset(x0)
    b.reset(x0)
    np.testing.assert_allclose(_run(a, tau, 30), _run(b, tau + w, 30), rtol=0, atol=1e-11)
    np.testing.assert_array_equal(a.last_disturbance, w)
    np.testing.assert_array_equal(a.last_torque, tau)


def test_disturbance_sees_time_and_state(three_link):
    """The disturbance is called with (t, q, v) at the RK4 stages within the sample."""
    calls = []

    def w(t, q, v):
        calls.append((t, q.copy(), v.copy()))
        return np.zeros(3)

    plant = Plant(three_link, PlantConfig(disturbance=w))
    x0 = _start(three_link)
    plant.reset(x0, t0=1.0)
    plant.step(np.zeros(3), TS)
    ts = np.array([c[0] for c in calls])
    assert len(calls) >= 4 * 10  # four RK4 stages per 1 ms substep
    assert ts.min() == pytest.approx(1.0) and ts.max() == pytest.approx(1.0 + TS)
    assert all(c[1].shape == (3,) and c[2].shape == (3,) for c in calls)
    np.testing.assert_array_equal(calls[0][1], x0[:3])


def test_time_varying_disturbance_changes_motion(three_link):
    """A state-dependent disturbance (extra damping) behaves like viscous friction."""
    x0 = _start(three_link)
    a = Plant(three_link, PlantConfig(disturbance=lambda t, q, v: -2.0 * v))
    b = Plant(three_link, PlantConfig(viscous=2.0))
    a.reset(x0)
    b.reset(x0)
    np.testing.assert_allclose(_run(a, np.zeros(3), 20), _run(b, np.zeros(3), 20), atol=1e-12)


@pytest.mark.parametrize("out", [np.zeros(2), np.zeros((3, 1)), np.zeros(4), 0.0])
def test_disturbance_wrong_shape_raises(three_link, out):
    """A disturbance returning the wrong shape raises DimensionError at step time."""
    plant = Plant(three_link, PlantConfig(disturbance=lambda t, q, v: out))
    with pytest.raises(DimensionError, match="disturbance"):
        plant.step(np.zeros(3), TS)


def test_last_disturbance_excludes_friction(three_link):
    """last_disturbance is the disturbance ω alone, also when friction is configured."""
    w = np.array([1.0, 2.0, 3.0])
    plant = Plant(three_link, PlantConfig(viscous=5.0, disturbance=lambda t, q, v: w))
    plant.reset(_start(three_link))
    plant.step(np.zeros(3), TS)
    np.testing.assert_allclose(plant.last_disturbance, w)


# --------------------------------------------------------------------------- noise
def _noisy(robot, seed):
    return Plant(robot, PlantConfig(noise_q=0.01, noise_v=[0.1, 0.2, 0.3], seed=seed))


def test_noise_is_seeded(three_link):
    """The same seed gives identical measurements, a different seed different ones."""
    x0 = _start(three_link)
    tau = np.array([0.0, 100.0, 20.0])
    plants = [_noisy(three_link, s) for s in (7, 7, 8)]
    ys = []
    for p in plants:
        seq = [p.reset(x0)]
        seq += [p.step(tau, TS) for _ in range(20)]
        ys.append(np.array(seq))
    np.testing.assert_array_equal(ys[0], ys[1])
    assert np.all(ys[0] != ys[2])
    # reset restarts the noise sequence
    again = [plants[0].reset(x0)] + [plants[0].step(tau, TS) for _ in range(20)]
    np.testing.assert_array_equal(np.array(again), ys[0])


def test_noise_does_not_affect_true_state(three_link):
    """Measurement noise leaves the true state identical to the noise-free plant's."""
    x0 = _start(three_link)
    tau = np.array([0.0, 100.0, 20.0])
    noisy, clean = _noisy(three_link, 3), Plant(three_link)
    noisy.reset(x0)
    clean.reset(x0)
    for _ in range(20):
        y = noisy.step(tau, TS)
        clean.step(tau, TS)
        assert np.any(y != noisy.x)
    np.testing.assert_array_equal(noisy.x, clean.x)


def test_noise_has_configured_spread(three_link):
    """Measurement noise has the configured standard deviation per component."""
    plant = _noisy(three_link, 11)
    x0 = _start(three_link)
    plant.reset(x0)
    e = np.array([plant.measure() - x0 for _ in range(4000)])
    expected = np.array([0.01, 0.01, 0.01, 0.1, 0.2, 0.3])
    np.testing.assert_allclose(e.std(axis=0), expected, rtol=0.08)
    assert np.all(np.abs(e.mean(axis=0)) < 4 * expected / np.sqrt(len(e)))


def test_noise_free_measurement_is_a_copy(three_link):
    """Without noise the measurement equals the true state but is not the state buffer."""
    plant = Plant(three_link)
    y = plant.reset(_start(three_link))
    y[0] = 123.0
    assert plant.x[0] != 123.0


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_step_non_finite_torque_raises(three_link, bad):
    """Plant.step with a NaN/inf torque raises NonFiniteError naming tau."""
    plant = Plant(three_link)
    with pytest.raises(NonFiniteError, match=r"^tau"):
        plant.step(np.array([0.0, bad, 0.0]), TS)


@pytest.mark.parametrize("shape", [(2,), (4,), (3, 1)])
def test_step_wrong_torque_shape_raises(three_link, shape):
    """Plant.step with a wrongly shaped torque raises DimensionError naming tau."""
    with pytest.raises(DimensionError, match=r"^tau"):
        Plant(three_link).step(np.zeros(shape), TS)


def test_reset_checks_state(three_link):
    """reset with a wrongly sized or NaN state raises DimensionError / NonFiniteError."""
    plant = Plant(three_link)
    with pytest.raises(DimensionError, match=r"^x0"):
        plant.reset(np.zeros(5))
    with pytest.raises(NonFiniteError, match=r"^x0"):
        plant.reset(np.full(6, np.nan))


def test_diverging_plant_raises(three_link):
    """A diverging integration raises NonFiniteError instead of returning NaN states."""
    plant = Plant(three_link, PlantConfig(disturbance=lambda t, q, v: 1e300 * np.ones(3)))
    with pytest.raises(NonFiniteError, match="diverged"):
        for _ in range(10):
            plant.step(np.zeros(3), TS)


@pytest.mark.parametrize("kw", [{"viscous": [1.0, 2.0]}, {"noise_q": np.ones(4)}])
def test_config_vectors_checked(three_link, kw):
    """A friction or noise vector of the wrong size raises DimensionError."""
    with pytest.raises(DimensionError):
        Plant(three_link, PlantConfig(**kw))


def test_non_positive_substep_raises(three_link):
    """PlantConfig.dt <= 0 raises ValueError."""
    with pytest.raises(ValueError, match="dt"):
        Plant(three_link, PlantConfig(dt=0.0))


@pytest.mark.parametrize("Ts", [0.0, -0.01])
def test_step_non_positive_sample_raises(three_link, Ts):
    """Plant.step with Ts <= 0 raises ValueError instead of integrating backwards."""
    plant = Plant(three_link)
    plant.reset(_start(three_link))
    with pytest.raises(ValueError, match="Ts"):
        plant.step(np.zeros(3), Ts)


def test_load_robot_plant_roundtrip_on_panda(panda):
    """A Panda plant under gravity torque compensation stays at rest (ABA vs RNEA)."""
    plant = Plant(panda)
    q0 = panda.q_home
    plant.reset(np.concatenate((q0, np.zeros(7))))
    tau = panda.gravity(q0)
    assert np.all(np.abs(tau) < panda.tau_max)
    for _ in range(50):
        plant.step(tau, TS)
    np.testing.assert_allclose(plant.x, np.concatenate((q0, np.zeros(7))), atol=1e-9)


def test_aprmpc_exports_plant():
    """Plant and PlantConfig are exported at package level."""
    assert aprmpc.Plant is Plant and aprmpc.PlantConfig is PlantConfig


# --------------------------------------------------------------------------- inverse dynamics
@pytest.mark.parametrize("carried", [False, True])
def test_inverse_dynamics_gives_the_plant_the_asked_acceleration(three_link, carried):
    """Held over a short step, the plant's inverse-dynamics torque (payload, link-mass error,
    friction and a disturbance) produces the acceleration it was computed for."""
    n = three_link.nv
    dist = MultiSineDisturbance([[5.0], [8.0], [2.0]], [[3.0], [5.0], [7.0]],
                                       [[0.0], [1.0], [2.0]])
    cfg = PlantConfig(mass_scale={3: 1.2}, payload_mass=2.0, payload_pickup=1.0,
                      viscous=1.5, coulomb=2.0, coulomb_eps=0.05, disturbance=dist,
                      saturate=False)
    plant = Plant(three_link, cfg)
    t0 = 2.0 if carried else 0.5
    x0 = _start(three_link)
    a = np.array([0.7, -1.1, 2.0])
    tau = plant.inverse_dynamics(t0, x0[:n], x0[n:], a)
    plant.reset(x0, t0=t0)
    h = 1e-5
    plant.step(tau, h)
    np.testing.assert_allclose((plant.x[n:] - x0[n:]) / h, a, atol=2e-3)
    # the payload and the friction are really in it: the nominal RNEA differs
    nominal = pin.rnea(three_link.model, three_link.model.createData(), x0[:n], x0[n:], a)
    assert np.max(np.abs(tau - nominal)) > 1.0


def test_inverse_dynamics_names_a_bad_argument(three_link):
    plant = Plant(three_link)
    with pytest.raises(DimensionError, match="a"):
        plant.inverse_dynamics(0.0, np.zeros(3), np.zeros(3), np.zeros(2))
