"""A stale measurement — a sensor that holds its last value — is found and not learned from.

``Controller.step`` flags a joint whose ``q`` and ``v`` repeat the last accepted sample bit
for bit while it moves; an MPC predicts that joint by its model and pauses its estimator
over the held samples (:mod:`aprmpc.control.controller`, :mod:`aprmpc.control.mpc`).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from _factories import TS, run_plant

import aprmpc
from aprmpc.sim.faults import SensorDropout


@pytest.mark.parametrize(("name", "options"), [
    ("pid-fair", {}), ("ctc", {}), ("aprmpc", {"backend": "python"}), ("aprmpc", {}),
])
def test_a_moving_joint_that_repeats_its_sample_is_stale(ur5, name, options):
    """A repeated sample is stale only on the joints that move (|v| > 0); a joint at rest may
    repeat its sample, and a new sample clears the flag. The same on the compiled step."""
    ref = aprmpc.default_reference(ur5)
    ctrl = aprmpc.make_controller(name, ur5, ref, TS, **options)
    ctrl.reset(0.0)
    x = np.concatenate([ref(0.0)[0], np.zeros(ur5.nv)])
    x[ur5.nv + 1] = 0.3  # joint 1 moves, the others rest
    ctrl.step(0.0, x)
    assert not ctrl.info.measurement_stale
    ctrl.step(TS, x.copy())
    assert ctrl.info.measurement_stale
    assert ctrl._stale.tolist() == [j == 1 for j in range(ur5.nv)]
    x2 = x.copy()
    x2[1] += 0.3 * TS
    ctrl.step(2 * TS, x2)
    assert not ctrl.info.measurement_stale
    rest = x2.copy()
    rest[ur5.nv + 1] = 0.0
    ctrl.step(3 * TS, rest)
    ctrl.step(4 * TS, rest.copy())  # every joint at rest, the sample repeated: not stale
    assert not ctrl.info.measurement_stale


@pytest.mark.parametrize(("arm", "name", "joint"), [
    ("ur5", "aprmpc", 1), ("ur5", "ofmpc", 2), ("three_link", "aprmpc", 2),
    ("panda", "aprmpc", 1), ("ur3", "aprmpc", 1), ("xarm7", "aprmpc", 1),
    ("z1", "aprmpc", 1), ("so100", "aprmpc", 1),
])
def test_an_adaptive_mpc_tracks_through_a_held_sensor(robots, arm, name, joint):
    """The sensor of one joint holds its value for 0.3 s from the moment the payload is
    picked up: the estimator pauses over the held samples and the model predicts the joint,
    so the arm is back at 1e-3 rad 0.7 s after the dropout. (With the held value taken as
    the state, checked by hand, these runs ended 1.1–130 rad off: the estimators read the
    held joint as one that does not accelerate under torque — a heavy payload. The UR10
    completes too but is at 7e-3 rad then, 5e-3 without the dropout: its pick-up alone is
    slower to settle.)"""
    robot = robots[arm] if arm in robots else aprmpc.load_robot(arm)
    cfg = aprmpc.make_scenario("payload_pickup", robot, seed=0).config
    cfg = dataclasses.replace(cfg, noise_q=0.0, noise_v=0.0,
                              faults=(SensorDropout(start=3.0, duration=0.3, joints=(joint,)),))
    ctrl = aprmpc.make_controller(name, robot, aprmpc.default_reference(robot), TS)
    rec = run_plant(ctrl, cfg, 5.0)
    held = round(0.3 / TS)
    assert ctrl.inertial.updates == round(5.0 / TS) - 1 - (held + 1)
    err = np.abs(rec.q_true - rec.q_ref).max(axis=1)
    assert err[rec.t >= 4.0].max() < 1e-3
