"""Known measurement delay and actuator lag (aprmpc/control/timing.py), compensated around
every controller: the predictor against the plant's true state, the lag inverse against the
plant's actuator output, the closed loop on several arms with and without the compensation,
and the errors that name a bad argument."""

from __future__ import annotations

import numpy as np
import pytest

import aprmpc
from aprmpc.config.options import controller_options
from aprmpc.control.factory import CONTROLLERS
from aprmpc.sim.plant import Plant, PlantConfig

TS = 0.01


def _loop(ctrl, plant, steps, each=None):
    x = plant.reset(ctrl.reference(0.0)[0].tolist() + [0.0] * ctrl.nv)
    ctrl.reset(0.0)
    for k in range(steps):
        x_true = plant.x.copy()
        tau = ctrl.step(k * TS, x)
        if each is not None:
            each(k, x_true, x, tau)
        x = plant.step(tau, TS)


@pytest.mark.parametrize("arm", ["three_link", "ur5", "panda"])
@pytest.mark.parametrize("delay", [1, 2])
def test_the_predictor_recovers_the_true_state_from_a_delayed_measurement(robots, arm, delay):
    """Plant = model: the state the predictor hands the control law is the plant's true
    state to integration accuracy at every step, first samples included, while the
    measurement itself is off by the arm's motion over the delay."""
    robot = robots[arm]
    ref = aprmpc.default_reference(robot)
    ctrl = aprmpc.make_controller("ctc", robot, ref, TS, measurement_delay=delay)
    plant = Plant(robot, PlantConfig(measurement_delay=delay))
    err, stale = [], []

    def each(k, x_true, x_meas, tau):
        err.append(np.abs(ctrl.timing.prediction - x_true).max())
        stale.append(np.abs(x_meas - x_true).max())

    _loop(ctrl, plant, 150, each)
    assert max(err) < 1e-9, max(err)
    assert max(stale) > 1e-2  # the delay is not negligible on this reference


@pytest.mark.parametrize("arm", ["three_link", "panda"])
def test_the_lag_inverse_brings_the_actuators_to_the_laws_torque(robots, arm):
    """A first-order lag of different time constants per joint: after every sample whose
    command was not clipped, the plant's actuator output equals the torque the law asked
    for (to the plant's RK4 accuracy: substeps of 0.25 ms, 1/20 of the fastest lag), and
    the compensator's actuator state follows the plant's; without the inverse the output
    lags the law by a sizeable share."""
    robot = robots[arm]
    n = robot.nv
    lag = np.linspace(0.005, 0.03, n)
    ref = aprmpc.default_reference(robot)
    ctrl = aprmpc.make_controller("ctc", robot, ref, TS, actuator_lag=lag)
    plant = Plant(robot, PlantConfig(actuator_lag=lag, dt=2.5e-4))
    gaps, tracked, free = [], [], 0
    state = {}

    def each(k, x_true, x_meas, tau):
        nonlocal free
        if "want" in state and state["unclipped"]:
            scale = 1.0 + np.abs(state["want"]).max()
            gaps.append(np.abs(plant.actuator_torque - state["want"]).max() / scale)
            free += 1
        if "want" in state:  # what the compensator expected after the last command
            tracked.append(np.abs(state["expect"] - plant.actuator_torque).max()
                           / (1.0 + np.abs(plant.actuator_torque).max()))
        state["want"] = ctrl.timing.requested.copy()
        state["expect"] = ctrl.timing.actuator_state
        state["unclipped"] = bool(np.all(np.abs(ctrl.info.demand) < robot.tau_max))

    _loop(ctrl, plant, 200, each)
    assert free > 150
    assert max(gaps) < 1e-7, max(gaps)
    assert max(tracked) < 1e-7, max(tracked)
    # the same law without the inverse: the actuators do not deliver what it asks
    blind = aprmpc.make_controller("ctc", robot, ref, TS)
    lagged = []

    def each_blind(k, x_true, x_meas, tau):
        if "prev" in state:
            lagged.append(np.abs(plant.actuator_torque - state["prev"]).max()
                          / (1.0 + np.abs(state["prev"]).max()))
        state["prev"] = tau.copy()

    state.clear()
    _loop(blind, Plant(robot, PlantConfig(actuator_lag=lag)), 200, each_blind)
    assert max(lagged) > 100 * max(gaps)


@pytest.mark.parametrize("arm", ["three_link", "ur5", "panda"])
def test_one_sample_of_delay_is_lost_blind_and_tracked_when_known(robots, arm):
    """Plain MPC with one sample (10 ms) of measurement delay: more than 1e-2 rad of tail
    error blind on each arm; with the delay known, MPC, offset-free MPC and APRMPC track to
    1e-5 rad (the plant equals the model: the prediction is exact)."""
    robot = robots[arm]
    ref = aprmpc.default_reference(robot)
    plant_cfg = PlantConfig(measurement_delay=1)
    blind = aprmpc.run(aprmpc.make_controller("mpc", robot, ref, TS), Plant(robot, plant_cfg),
                       4.0)
    assert blind.meta["metrics"]["rmse_tail"] > 1e-2
    for name in ("mpc", "ofmpc", "aprmpc"):
        ctrl = aprmpc.make_controller(name, robot, ref, TS, measurement_delay=1)
        rec = aprmpc.run(ctrl, Plant(robot, plant_cfg), 4.0)
        assert rec.meta["status"] == "complete"
        assert rec.meta["metrics"]["rmse_tail"] < 1e-5, (name, rec.meta["metrics"]["rmse_tail"])
        assert rec.meta["controller_settings"]["timing"] == {"measurement_delay": 1,
                                                             "actuator_lag": [0.0] * robot.nv}


def test_a_30_ms_lag_is_lost_blind_and_tracked_when_known(panda):
    """Offset-free MPC on the Panda with a 30 ms actuator lag: the arm is lost blind (tail
    error above 0.1 rad; the bias guard off) and tracked to 1e-4 rad with the lag inverted,
    its time constant known only to 20 % (the campaign's lag_model_factor range). Blind
    with the guard on, the bias rings from end to end of its reversal range, the guard
    trips and the detuned MPC without a bias keeps the arm (measured: 8.1e-4 rad)."""
    ref = aprmpc.default_reference(panda)
    cfg = PlantConfig(actuator_lag=0.03)
    blind = aprmpc.run(aprmpc.make_controller("ofmpc", panda, ref, TS, bias_guard=False),
                       Plant(panda, cfg), 4.0)
    assert not blind.meta["metrics"]["rmse_tail"] < 0.1
    guarded = aprmpc.make_controller("ofmpc", panda, ref, TS)
    rec = aprmpc.run(guarded, Plant(panda, cfg), 4.0)
    assert guarded.inertial.guard_tripped_at > 0 and rec.meta["metrics"]["rmse_tail"] < 1e-2
    for told in (0.024, 0.036):
        ctrl = aprmpc.make_controller("ofmpc", panda, ref, TS, actuator_lag=told)
        rec = aprmpc.run(ctrl, Plant(panda, cfg), 4.0)
        assert rec.meta["metrics"]["rmse_tail"] < 1e-4, (told, rec.meta["metrics"]["rmse_tail"])


def test_the_compiled_step_with_timing_equals_the_python_step(ur5):
    """With timing the C++ core runs inside the Python step (predictor and inverse around
    it): the closed-loop records of backend cpp and python agree to solver tolerance."""
    from aprmpc.control import hotpath

    if not hotpath.available():
        pytest.skip("aprmpc._hotpath is not built")
    ref = aprmpc.default_reference(ur5)
    cfg = PlantConfig(measurement_delay=2, actuator_lag=0.02)
    recs = {}
    for backend in ("cpp", "python"):
        ctrl = aprmpc.make_controller("aprmpc", ur5, ref, TS, measurement_delay=2,
                                      actuator_lag=0.02, backend=backend)
        assert ctrl.backend == backend and "step" not in vars(ctrl)
        recs[backend] = aprmpc.run(ctrl, Plant(ur5, cfg), 2.0)
    assert np.abs(recs["cpp"].u - recs["python"].u).max() < 1e-6 * np.abs(recs["python"].u).max()
    ctrl = aprmpc.make_controller("aprmpc", ur5, ref, TS, backend="cpp")
    assert "step" in vars(ctrl)  # without timing: one C++ call per step
    ctrl.set_timing(1)
    assert "step" not in vars(ctrl)
    ctrl.set_timing(0)
    assert "step" in vars(ctrl)


def test_a_rejected_measurement_keeps_the_history_and_the_torque_finite(three_link):
    """A NaN measurement under delay and lag: the safe torque goes through the lag inverse
    (finite, within limits) and the predictor keeps integrating the torques delivered."""
    ref = aprmpc.default_reference(three_link)
    ctrl = aprmpc.make_controller("ofmpc", three_link, ref, TS, measurement_delay=2,
                                  actuator_lag=0.01)
    x = np.concatenate([ref(0.0)[0], np.zeros(3)])
    ctrl.reset(0.0)
    ctrl.step(0.0, x)
    tau = ctrl.step(TS, np.full(6, np.nan))
    assert ctrl.info.measurement_rejected and np.isfinite(tau).all()
    assert np.all(np.abs(tau) <= three_link.tau_max)
    assert len(ctrl.timing._history) == 2
    assert np.isfinite(ctrl.step(2 * TS, x)).all()


@pytest.mark.parametrize("kwargs, exc, word", [
    ({"measurement_delay": -1}, ValueError, "measurement_delay"),
    ({"measurement_delay": 1.5}, TypeError, "measurement_delay"),
    ({"measurement_delay": True}, TypeError, "measurement_delay"),
    ({"actuator_lag": -0.01}, ValueError, "actuator_lag"),
    ({"actuator_lag": float("nan")}, ValueError, "actuator_lag"),
    ({"actuator_lag": [0.01, 0.02]}, ValueError, "actuator_lag"),
])
@pytest.mark.parametrize("name", ["mpc", "ctc", "pid-fair"])
def test_bad_timing_names_the_argument(three_link, name, kwargs, exc, word):
    ref = aprmpc.default_reference(three_link)
    with pytest.raises(exc, match=word):
        aprmpc.make_controller(name, three_link, ref, TS, **kwargs)


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_every_controller_takes_the_timing_options(three_link, name):
    """Both are options of every registered controller (so --set controller.measurement_delay
    and campaign files reach them), and zero timing adds no compensator."""
    opts = controller_options(CONTROLLERS[name], name).options
    assert {"measurement_delay", "actuator_lag"} <= set(opts)
    ref = aprmpc.default_reference(three_link)
    assert aprmpc.make_controller(name, three_link, ref, TS).timing is None
    assert aprmpc.make_controller(name, three_link, ref, TS, measurement_delay=1,
                                  actuator_lag=0.02).timing is not None


def test_the_demand_before_clipping_survives_the_compensation(three_link):
    """Input-limit hits are counted on the demand before clipping: with a delay only, the
    law's own unclipped demand is kept; with a lag, the inverse's demand (beyond the limits
    where the law's torque is at them)."""
    ref = aprmpc.default_reference(three_link)
    x = np.concatenate([ref(0.0)[0] + 0.5, np.zeros(3)])  # far off: the law saturates
    for timing in ({"measurement_delay": 1}, {"actuator_lag": 0.02}):
        ctrl = aprmpc.make_controller("ctc", three_link, ref, TS, kp=4e4, **timing)
        ctrl.reset(0.0)
        tau = ctrl.step(0.0, x)
        assert np.all(np.abs(tau) <= three_link.tau_max)
        assert np.any(np.abs(ctrl.info.demand) > three_link.tau_max), timing
