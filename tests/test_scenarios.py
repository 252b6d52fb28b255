"""Named scenarios: the plants of the notes' peer task, their disturbance bounds, seeds."""

from __future__ import annotations

import json

import numpy as np
import pytest

import aprmpc
from aprmpc.sim.scenarios import SCENARIOS, SinusoidalDisturbance, disturbance_bound, make_scenario

TS = 0.01


def _peer_w(t):
    """The notes' w(t) = [5 sin 2t, 10 sin(3t+1), 5 sin(4t+2)] N·m."""
    return np.array([5 * np.sin(2 * t), 10 * np.sin(3 * t + 1), 5 * np.sin(4 * t + 2)])


def _random_torques(robot, scenario, n=400):
    """The plant's per-sample random torque (disturbance minus the sinusoid) over n samples."""
    plant = aprmpc.Plant(robot, scenario.config)
    q0 = np.zeros(robot.nq)
    plant.reset(np.concatenate([q0, np.zeros(robot.nv)]))
    out = []
    for _ in range(n):
        t = plant.t
        plant.step(robot.gravity(plant.x[: robot.nq]), TS)
        out.append(plant.last_disturbance - scenario.config.disturbance(t, None, None))
    return np.array(out)


def test_scenario_names():
    """The scenarios are the paper's three and the three parametric changes."""
    assert SCENARIOS == ("nominal", "peer_task", "disturbed", "payload_pickup",
                         "payload_release", "mass_error")


@pytest.mark.parametrize("name", SCENARIOS)
def test_make_scenario_builds_each_name(three_link, name):
    """make_scenario(name) returns a Scenario of that name with a plant config and a text."""
    sc = make_scenario(name, three_link)
    assert isinstance(sc, aprmpc.Scenario) and sc.name == name
    assert isinstance(sc.config, aprmpc.PlantConfig) and sc.description
    json.dumps(sc.meta())  # JSON-friendly for run records
    assert sc.meta()["name"] == name


def test_unknown_scenario_lists_the_known_ones(three_link):
    """An unknown name raises ValueError listing every scenario."""
    with pytest.raises(ValueError, match="unknown scenario 'windy'") as err:
        make_scenario("windy", three_link)
    for name in SCENARIOS:
        assert name in str(err.value)


def test_nominal_plant_is_the_model(three_link):
    """The nominal scenario has no mismatch, friction, disturbance or noise."""
    c = make_scenario("nominal", three_link).config
    assert c.mass_scale is None and c.disturbance is None and not c.payload_mass
    assert not np.any(c.viscous) and not np.any(c.coulomb) and not np.any(c.torque_noise)


def test_peer_task_matches_the_notes(three_link):
    """peer_task on the paper's arm: link 3's mass and inertia ×1.2, w(t) of the notes,
    random torque ±2 N·m, no friction."""
    c = make_scenario("peer_task", three_link).config
    assert c.mass_scale == {3: 1.2}
    for t in (0.0, 0.37, 1.0, 2.5, 7.3):
        np.testing.assert_allclose(c.disturbance(t, None, None), _peer_w(t), rtol=1e-12,
                                   atol=1e-12)
    assert np.all(np.asarray(c.torque_noise) == 2.0)
    assert not np.any(c.viscous) and not np.any(c.coulomb)


def test_peer_task_plant_has_a_heavier_last_link(three_link):
    """The peer-task plant's link 3 has 1.2× the model's mass and rotational inertia; the
    other links are unchanged."""
    plant = aprmpc.Plant(three_link, make_scenario("peer_task", three_link).config)
    model = three_link.model
    for j in (1, 2, 3):
        f = 1.2 if j == 3 else 1.0
        assert plant.model.inertias[j].mass == pytest.approx(f * model.inertias[j].mass)
        np.testing.assert_allclose(plant.model.inertias[j].inertia, f * model.inertias[j].inertia)
    assert plant.model.inertias[3].mass == pytest.approx(12.0)


def test_peer_task_random_torque_is_uniform_within_two(three_link):
    """The per-sample random torque lies within ±2 N·m and spreads over that range."""
    noise = _random_torques(three_link, make_scenario("peer_task", three_link))
    assert np.all(np.abs(noise) <= 2.0 + 1e-12)
    assert np.all(noise.max(axis=0) > 1.8) and np.all(noise.min(axis=0) < -1.8)
    assert np.all(np.abs(noise.mean(axis=0)) < 0.25)


def test_seed_makes_the_random_torque_reproducible(three_link):
    """The same seed gives the same random torques; different seeds give different ones."""
    a = _random_torques(three_link, make_scenario("peer_task", three_link, seed=4), 50)
    b = _random_torques(three_link, make_scenario("peer_task", three_link, seed=4), 50)
    c = _random_torques(three_link, make_scenario("peer_task", three_link, seed=5), 50)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_disturbed_adds_friction(three_link):
    """disturbed is peer_task plus 2 N·m·s/rad viscous and 3 N·m Coulomb friction."""
    peer = make_scenario("peer_task", three_link).config
    c = make_scenario("disturbed", three_link).config
    assert np.all(np.asarray(c.viscous) == 2.0) and np.all(np.asarray(c.coulomb) == 3.0)
    assert c.mass_scale == peer.mass_scale
    np.testing.assert_array_equal(c.disturbance(1.3, None, None), peer.disturbance(1.3, None, None))


def test_disturbance_bounds(three_link):
    """disturbance_bound: 0 for nominal, |w| + 2 for peer_task, plus Coulomb and viscous
    friction at the speed limit for disturbed."""
    nominal = disturbance_bound(make_scenario("nominal", three_link), three_link)
    peer = disturbance_bound(make_scenario("peer_task", three_link), three_link)
    dist = disturbance_bound(make_scenario("disturbed", three_link), three_link)
    np.testing.assert_array_equal(nominal, 0.0)
    np.testing.assert_allclose(peer, [7.0, 12.0, 7.0])
    np.testing.assert_allclose(dist, peer + 3.0 + 2.0 * three_link.v_max)


def test_disturbance_bound_holds_on_the_plant(three_link):
    """The recorded disturbance of a peer-task plant never exceeds disturbance_bound."""
    sc = make_scenario("peer_task", three_link, seed=2)
    bound = disturbance_bound(sc, three_link)
    plant = aprmpc.Plant(three_link, sc.config)
    plant.reset(np.zeros(three_link.nx))
    for _ in range(300):
        plant.step(three_link.gravity(plant.x[:3]), TS)
        assert np.all(np.abs(plant.last_disturbance) <= bound)


def test_other_arms_get_the_pattern_sized_by_their_inertia(ur5):
    """On the UR5 the sinusoid pattern repeats over the six joints and every torque is
    the arm's M_ii times the acceleration the same term causes on the paper's arm (so the
    scenario is as hard for a light arm as for a heavy one); the last link is heavier."""
    c = make_scenario("peer_task", ur5).config
    Mii = np.diag(ur5.mass_matrix(ur5.q_home))
    paper = np.tile([59.65, 59.625, 10.0 / 3.0], 2)
    np.testing.assert_allclose(c.disturbance.amplitude, np.tile([5.0, 10.0, 5.0], 2) * Mii / paper)
    np.testing.assert_allclose(c.disturbance.frequency, np.tile([2.0, 3.0, 4.0], 2))
    np.testing.assert_allclose(c.disturbance.phase, np.tile([0.0, 1.0, 2.0], 2))
    np.testing.assert_allclose(c.torque_noise, 2.0 * Mii / paper)
    assert c.mass_scale == {ur5.model.njoints - 1: 1.2}
    d = make_scenario("disturbed", ur5).config
    np.testing.assert_allclose(d.viscous, 2.0 * Mii / paper)
    np.testing.assert_allclose(d.coulomb, 3.0 * Mii / paper)


def test_paper_arm_mass_matrix_is_the_one_the_sizing_uses(three_link):
    """The sizing's reference inertias are the paper's arm's M_ii at q = 0."""
    np.testing.assert_allclose(np.diag(three_link.mass_matrix(np.zeros(3))),
                               [59.65, 59.625, 10.0 / 3.0], rtol=1e-12)


@pytest.mark.parametrize("name", ["payload_pickup", "payload_release"])
def test_payload_scenarios_carry_the_payload_and_its_timing(three_link, ur5, name):
    """The payload scenarios attach 3 kg on the paper's arm (13 % of its mass on others),
    picked up at 3 s or released at 5 s, with small measurement noise."""
    c = make_scenario(name, three_link).config
    assert c.payload_mass == pytest.approx(3.0)
    assert (c.payload_pickup, c.payload_release) == ((3.0, None) if name == "payload_pickup"
                                                     else (None, 5.0))
    assert c.noise_q > 0 and c.noise_v > 0
    total = sum(ur5.model.inertias[j].mass for j in range(1, ur5.model.njoints))
    assert make_scenario(name, ur5).config.payload_mass == pytest.approx(3.0 * total / 23.0)


def test_mass_error_scales_the_second_link(three_link):
    """mass_error makes link 2's mass and inertia 1.5 times the model's."""
    c = make_scenario("mass_error", three_link).config
    assert c.mass_scale == {2: 1.5}
    plant = aprmpc.Plant(three_link, c)
    assert plant.model.inertias[2].mass == pytest.approx(1.5 * three_link.model.inertias[2].mass)


def test_scale_and_mass_factor_options(three_link):
    """disturbance_scale multiplies every torque amplitude; mass_factor sets link 3's factor."""
    c = make_scenario("peer_task", three_link, disturbance_scale=0.5, mass_factor=1.5).config
    np.testing.assert_allclose(c.disturbance(0.8, None, None), 0.5 * _peer_w(0.8), atol=1e-12)
    np.testing.assert_allclose(c.torque_noise, 1.0)
    assert c.mass_scale == {3: 1.5}


def test_sinusoidal_disturbance_bound_is_tight():
    """SinusoidalDisturbance never exceeds bound() = |amplitude| and comes close to it."""
    w = SinusoidalDisturbance([1.0, -2.0], [3.0, 5.0], [0.0, 1.0])
    vals = np.array([w(t, None, None) for t in np.linspace(0, 10, 4001)])
    assert np.all(np.abs(vals) <= w.bound())
    np.testing.assert_allclose(np.abs(vals).max(axis=0), [1.0, 2.0], rtol=1e-3)
