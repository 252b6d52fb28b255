"""The state observer (aprmpc/control/observer.py): its gains against an independent Riccati
solver, its estimate against the true state, its trust following the model's accuracy, its
pass-through on contradicting measurements, its alignment with a measurement delay, and its
effect in closed loop on several arms."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.linalg
from _factories import TS, run_plant, tail

import aprmpc
from aprmpc.control.observer import StateObserver, kalman_gain
from aprmpc.sim.faults import SensorDropout
from aprmpc.sim.runner import run

NOISE_Q, NOISE_V = 1e-5, 1e-4  # the payload scenarios' sensor noise [rad], [rad/s]


def _watch(ctrl):
    """Record the observer's estimate, σ_a and pass-through flags at every update."""
    obs = ctrl.observer
    seen = {"x": [], "accel": [], "passed": [], "stale": []}
    update = obs.update

    def wrapped(y, offset, stale=None):
        x = update(y, offset, stale)
        seen["stale"].append(stale is not None and bool(stale[2 % len(stale)]))
        seen["x"].append(x.copy())
        seen["accel"].append(obs.accel.copy())
        seen["passed"].append(obs.passed.copy())
        return x

    obs.update = wrapped
    return seen


@pytest.mark.parametrize("noise_q, noise_v, accel", [
    (1e-5, 1e-4, 1e-3), (1e-5, 1e-4, 1.0), (1e-3, 1e-2, 0.1), (3e-4, 1e-4, 10.0),
    (1e-4, 3e-3, 1e2)])
def test_gain_equals_scipys_riccati_solution(noise_q, noise_v, accel):
    """The doubling algorithm's steady-state gain equals scipy's DARE solution (an
    independent solver) where that one converges."""
    A = np.array([[1.0, TS], [0.0, 1.0]])
    G = np.array([[0.5 * TS * TS], [TS]])
    R = np.diag([noise_q**2, noise_v**2])
    P = scipy.linalg.solve_discrete_are(A.T, np.eye(2), G @ G.T * accel**2, R)
    L_ref = P @ np.linalg.inv(P + R)
    L, S = kalman_gain(TS, noise_q, noise_v, accel)
    assert np.allclose(L, L_ref, rtol=1e-6, atol=1e-9)
    assert np.allclose(S, P + R, rtol=1e-6)


@pytest.mark.parametrize("noise_q, noise_v", [(0.0, 3e-4), (2e-5, 0.0)])
def test_a_channel_without_noise_is_neither_differenced_nor_unstable(noise_q, noise_v):
    """With one exact channel the gains stay finite and the error dynamics of the filter
    (I − L C) A are stable at every σ_a of the table; an exact position is not turned into
    a velocity by 2 Δq / T_s (|L_vq| well below 2 / T_s)."""
    obs = StateObserver(aprmpc.load_robot("three_link").model, TS, np.array([noise_q]),
                        np.array([noise_v]))
    A = np.array([[1.0, TS], [0.0, 1.0]])
    for j in range(len(obs.accel_grid)):
        L = obs._L[:, j].reshape(2, 2)
        assert np.isfinite(L).all()
        assert np.max(np.abs(np.linalg.eigvals((np.eye(2) - L) @ A))) < 1.0
        assert abs(L[1, 0]) < 0.25 * 2.0 / TS


def test_estimate_is_closer_to_the_true_state_than_the_measurement(ur5):
    """On a plant equal to the model (nominal, measurement noise added) the observer's
    velocity error is below half the measurement noise and its position error below the
    position noise, in closed loop with computed torque."""
    cfg = aprmpc.PlantConfig(noise_q=NOISE_Q, noise_v=NOISE_V, seed=3)
    ctrl = aprmpc.make_controller("ctc", ur5, aprmpc.default_reference(ur5), TS,
                                  sensor_noise_q=NOISE_Q, sensor_noise_v=NOISE_V)
    seen = _watch(ctrl)
    rec = run_plant(ctrl, cfg, 3.0)
    n = ur5.nv
    x = np.array(seen["x"])
    late = tail(rec)
    err_q = x[late, :n] - rec.q_true[late]
    err_v = x[late, n:] - rec.v_true[late]
    meas_v = rec.v[late] - rec.v_true[late]
    assert np.std(meas_v) == pytest.approx(NOISE_V, rel=0.1)  # the premise: noise as told
    assert np.sqrt(np.mean(err_v**2)) < 0.5 * NOISE_V
    assert np.sqrt(np.mean(err_q**2)) < NOISE_Q


def test_the_trust_follows_the_model_an_adapted_model_is_trusted_after_a_pickup(three_link):
    """After a 3-kg payload is picked up, the observer of computed torque (a model without
    the payload) assumes a model error σ_a far larger than APRMPC's (its estimate holds the
    payload): the innovations set the trust, not a setting."""
    cfg = aprmpc.make_scenario("payload_pickup", three_link, seed=0).config
    ref = aprmpc.default_reference(three_link)
    accel = {}
    for name in ("aprmpc", "ctc"):
        ctrl = aprmpc.make_controller(name, three_link, ref, TS, sensor_noise_q=NOISE_Q,
                                      sensor_noise_v=NOISE_V)
        seen = _watch(ctrl)
        rec = run_plant(ctrl, cfg, 8.0)
        late = rec.t >= 5.0  # 2 s after the pickup (one update per step)
        accel[name] = np.median(np.array(seen["accel"])[late])
    assert accel["ctc"] > 10.0 * accel["aprmpc"]


class _Rezeroed(aprmpc.Plant):
    """A plant whose joint-1 encoder reads 0.05 rad more from t = 2 s (re-zeroed)."""

    def measure(self):
        x = super().measure()
        if self.t >= 2.0:
            x[1] += 0.05
        return x


def test_contradicting_measurements_are_passed_through(three_link):
    """A measurement that jumps (an encoder re-zeroed by 0.05 rad mid-run) contradicts the
    model: the observer passes it through (L = I) instead of integrating the model, and its
    estimate is at the measurement within 0.1 s."""
    cfg = aprmpc.PlantConfig(noise_q=NOISE_Q, noise_v=NOISE_V, seed=1)
    ctrl = aprmpc.make_controller("ctc", three_link, aprmpc.default_reference(three_link),
                                  TS, sensor_noise_q=NOISE_Q, sensor_noise_v=NOISE_V)
    seen = _watch(ctrl)
    rec = run(ctrl, _Rezeroed(three_link, cfg), 3.0)
    passed = np.array(seen["passed"]).any(axis=1)
    t = rec.t  # one update per step
    assert passed[(t >= 2.0) & (t < 2.1)].any()
    assert not passed[t < 1.9][50:].any()  # no pass-through before the fault (after start-up)
    x = np.array(seen["x"])
    after = (t >= 2.1) & (t < 2.6)
    n = three_link.nv
    assert np.max(np.abs(x[after, :n] - rec.q[after])) < 20 * NOISE_Q


@pytest.mark.parametrize("name", ["ctc", "aprmpc"])
def test_a_held_sensor_is_predicted_not_followed(ur5, name):
    """While the sensor of joint 2 holds its last value (a 0.2-s dropout) the step finds
    joint 2 stale and the observer predicts the joint by the model: its estimate
    stays near the true state, 10× nearer than the held value; after the dropout it is back
    at the measurement within 0.1 s."""
    drop = SensorDropout(start=2.0, duration=0.2, joints=(2,))
    cfg = aprmpc.PlantConfig(noise_q=NOISE_Q, noise_v=NOISE_V, faults=(drop,), seed=1)
    ctrl = aprmpc.make_controller(name, ur5, aprmpc.default_reference(ur5), TS,
                                  sensor_noise_q=NOISE_Q, sensor_noise_v=NOISE_V)
    seen = _watch(ctrl)
    rec = run_plant(ctrl, cfg, 3.0)
    t = rec.t
    k = np.round(t / TS)
    window = (k >= 200) & (k < 220)  # the samples of [2.0, 2.2) s hold the one of 1.99 s
    stale = np.array(seen["stale"])  # joint 2 (sample 220 is at the window's end, to rounding)
    assert stale[window].all() and not stale[(k < 200) | (k > 220)].any()
    x = np.array(seen["x"])
    err_est = np.abs(x[window, 2] - rec.q_true[window, 2])
    err_held = np.abs(rec.q[window, 2] - rec.q_true[window, 2])
    assert err_held.max() > 1e-3  # the premise: the held value drifts off
    assert err_est.max() < 0.1 * err_held.max()
    after = (t >= 2.3) & (t < 2.6)
    assert np.max(np.abs(x[after, 2] - rec.q[after, 2])) < 20 * NOISE_Q


@pytest.mark.parametrize("delay", [1, 2])
def test_with_a_measurement_delay_the_prediction_uses_the_torque_of_the_measured_sample(
        three_link, delay):
    """With a delay of d samples the observer predicts the delayed measurement with the
    torque delivered d + 1 steps before: on a plant equal to the model its innovations are
    the measurement noise alone (σ_a stays at the table's floor for most steps); a torque
    one step off would make them the torque's change."""
    cfg = aprmpc.PlantConfig(noise_q=NOISE_Q, noise_v=NOISE_V, measurement_delay=delay,
                             seed=2)
    ctrl = aprmpc.make_controller("ctc", three_link, aprmpc.default_reference(three_link),
                                  TS, measurement_delay=delay, sensor_noise_q=NOISE_Q,
                                  sensor_noise_v=NOISE_V)
    seen = _watch(ctrl)
    run_plant(ctrl, cfg, 2.0)
    accel = np.array(seen["accel"])[100:]
    floor = ctrl.observer.accel_grid[0]
    assert np.median(accel) <= 10 * floor
    # the premise: the same filter fed the torque of the wrong sample distrusts the model
    obs = StateObserver(three_link.model, TS, np.full(3, NOISE_Q), np.full(3, NOISE_V),
                        measurement_delay=delay - 1)
    ctrl2 = aprmpc.make_controller("ctc", three_link, aprmpc.default_reference(three_link),
                                   TS, measurement_delay=delay)
    ctrl2.observer = obs
    seen2 = _watch(ctrl2)
    run_plant(ctrl2, cfg, 2.0)
    assert np.median(np.array(seen2["accel"])[100:]) > 10 * np.median(accel)


@pytest.mark.parametrize("arm, max_iafv_ratio", [("three_link", 0.7), ("ur5", 0.95),
                                                 ("panda", 1.0)])
def test_told_the_sensor_noise_aprmpc_is_smoother_and_as_accurate(robots, arm,
                                                                   max_iafv_ratio):
    """On the payload pick-up (3-kg-class payload, 1e-5 rad / 1e-4 rad/s noise) APRMPC told
    its sensors' noise has a lower tail IAFV (a half on the paper's arm, whose heavy links
    amplify the noise most) and a tail RMSE within 1.5x."""
    robot = robots[arm]
    cfg = aprmpc.make_scenario("payload_pickup", robot, seed=0).config
    ref = aprmpc.default_reference(robot)
    out = {}
    for told in (False, True):
        opts = dict(sensor_noise_q=cfg.noise_q, sensor_noise_v=cfg.noise_v) if told else {}
        ctrl = aprmpc.make_controller("aprmpc", robot, ref, TS, **opts)
        assert (ctrl.observer is not None) == told
        out[told] = aprmpc.run(ctrl, aprmpc.Plant(robot, cfg), 8.0).meta["metrics"]
    assert out[True]["iafv_tail"] <= max_iafv_ratio * out[False]["iafv_tail"]
    assert out[True]["rmse_tail"] <= 1.5 * out[False]["rmse_tail"]


def test_both_backends_filter_alike(ur5):
    """The observer runs around either step (it is Python, outside the compiled core): the
    C++ and Python backends give the same torques with it."""
    cfg = aprmpc.make_scenario("payload_pickup", ur5, seed=0).config
    ref = aprmpc.default_reference(ur5)
    us = []
    for backend in ("cpp", "python"):
        if backend == "cpp" and aprmpc.control.hotpath.extension()[0] is None:
            pytest.skip("compiled hot path not built")
        ctrl = aprmpc.make_controller("aprmpc", ur5, ref, TS, backend=backend,
                                      sensor_noise_q=NOISE_Q, sensor_noise_v=NOISE_V)
        us.append(aprmpc.run(ctrl, aprmpc.Plant(ur5, cfg), 4.0).u)
    assert np.allclose(us[0], us[1], atol=1e-8)


def test_no_noise_no_observer_and_the_record_says_what_was_told(three_link):
    """Without noise there is no observer (the measurement goes to the law unchanged); with
    it the record's controller settings carry the noise told."""
    ref = aprmpc.default_reference(three_link)
    assert aprmpc.make_controller("aprmpc", three_link, ref, TS).observer is None
    ctrl = aprmpc.make_controller("pid-fair", three_link, ref, TS, sensor_noise_v=2e-4)
    assert ctrl.settings()["observer"]["sensor_noise_v"] == [2e-4] * 3
    assert ctrl.settings()["observer"]["sensor_noise_q"] == [0.0] * 3


@pytest.mark.parametrize("name, kwargs, words", [
    ("ctc", {"sensor_noise_q": -1e-5}, "sensor_noise_q"),
    ("aprmpc", {"sensor_noise_v": float("nan")}, "sensor_noise_v"),
    ("pid-fair", {"sensor_noise_v": [1e-4, 1e-4]}, "sensor_noise_v"),
])
def test_bad_sensor_noise_is_refused_naming_the_argument(three_link, name, kwargs, words):
    with pytest.raises((ValueError, aprmpc.AprmpcError)) as info:
        aprmpc.make_controller(name, three_link, aprmpc.default_reference(three_link), TS,
                               **kwargs)
    assert words in str(info.value)


def test_rerun_after_reset_is_identical(three_link):
    """reset() forgets the observer's estimate, running mean and torque history."""
    cfg = dataclasses.replace(aprmpc.make_scenario("payload_pickup", three_link).config)
    ctrl = aprmpc.make_controller("aprmpc", three_link, aprmpc.default_reference(three_link),
                                  TS, sensor_noise_q=NOISE_Q, sensor_noise_v=NOISE_V)
    a = aprmpc.run(ctrl, aprmpc.Plant(three_link, cfg), 1.0).u
    b = aprmpc.run(ctrl, aprmpc.Plant(three_link, cfg), 1.0).u
    assert np.array_equal(a, b)


def test_the_prediction_carries_the_bias_estimate_with_the_plants_sign(three_link):
    """Offset-free MPC on the disturbed plant (friction, a sinusoidal torque) with sensor
    noise: the observer predicting with the bias estimate (the plant's torque is the
    delivered one minus the bias) sees smaller model errors σ_a than without it, and far
    smaller than with the bias of the wrong sign."""
    cfg = dataclasses.replace(aprmpc.make_scenario("disturbed", three_link, seed=0).config,
                              noise_q=NOISE_Q, noise_v=NOISE_V)
    ref = aprmpc.default_reference(three_link)
    med = {}
    for sign in (1.0, 0.0, -1.0):
        ctrl = aprmpc.make_controller("ofmpc", three_link, ref, TS, sensor_noise_q=NOISE_Q,
                                      sensor_noise_v=NOISE_V)
        offset = ctrl._model_torque_offset
        ctrl._model_torque_offset = lambda f=offset, s=sign: (None if f() is None
                                                               else s * f())
        seen = _watch(ctrl)
        run_plant(ctrl, cfg, 3.0)
        med[sign] = np.median(np.array(seen["accel"])[150:])
    assert med[1.0] < med[0.0] < med[-1.0]


def test_the_compiled_update_is_the_python_update(ur5):
    """The C++ observer step (ObserverCore) does the Python reference's arithmetic: the same
    torques, bit for bit, on the payload pick-up with a measurement delay."""
    if aprmpc.control.hotpath.extension()[0] is None:
        pytest.skip("compiled hot path not built")
    cfg = dataclasses.replace(aprmpc.make_scenario("payload_pickup", ur5, seed=0).config,
                              measurement_delay=1)
    ref = aprmpc.default_reference(ur5)
    us = []
    for compiled in (False, True):
        ctrl = aprmpc.make_controller("aprmpc", ur5, ref, TS, measurement_delay=1,
                                      sensor_noise_q=NOISE_Q, sensor_noise_v=NOISE_V)
        obs = ctrl.observer
        ctrl.observer = StateObserver(ctrl._obs_model, TS, obs.noise_q, obs.noise_v,
                                      obs.delay, compiled=compiled)
        assert (ctrl.observer._core is not None) == compiled
        us.append(aprmpc.run(ctrl, aprmpc.Plant(ur5, cfg), 4.0).u)
    assert np.array_equal(us[0], us[1])
