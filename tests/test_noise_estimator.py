"""Estimating the sensors' noise from the measurements (aprmpc/control/noise_estimator.py):
the high-pass's autocovariances against a Monte Carlo, the estimate on synthetic residuals
with slow model error and process noise, in closed loop on several arms against the noise
the plant adds, no estimate (and the same torques) without noise, and the observer it
switches on."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from _factories import TS, run_plant
from hypothesis import given, settings
from hypothesis import strategies as st

import aprmpc
from aprmpc.control import noise_estimator as ne
from aprmpc.sim.faults import SensorDropout

AUTO = {"sensor_noise_q": "auto", "sensor_noise_v": "auto"}


def _estimate(ctrl) -> tuple[np.ndarray, np.ndarray]:
    got = ctrl.settings()["noise_estimate"]
    return np.asarray(got["estimated_noise_q"]), np.asarray(got["estimated_noise_v"])


def test_the_highpass_autocovariances_are_those_of_filtered_white_noise():
    """The constants ``c``, ``h``, ``a`` of the solve are the lag-0/lag-1 autocovariances of
    a differenced, a plain and a summed unit white noise after the high-pass: checked by
    filtering 2e5 samples (an independent computation of what the kernel algebra says)."""
    rng = np.random.default_rng(0)
    w = rng.standard_normal((200_001, 1))
    for seq, want in ((w[1:] - w[:-1], ne._C), (w[1:], ne._W), (w[1:] + w[:-1], ne._A)):
        r = ne._highpass(seq)[:, 0]
        got = np.array([r @ r, r[1:] @ r[:-1]]) / len(r)
        assert np.allclose(got, want, rtol=0.03, atol=0.01)


@pytest.mark.parametrize("process", [0.0, 1.0, 3.0])
def test_synthetic_residuals_give_the_noise_apart_from_slow_error_and_process_noise(process):
    """Residuals built from known noise (σ_n = 1e-5 rad, σ_m = 1e-4 rad/s), a slowly varying
    model error 100× the noise and a white process noise ``process`` × σ_m: over 2000
    samples the estimate is within 10 % of the truth; a process noise 3× the velocity noise
    hides it (lag-1 correlation −0.32, above DETECT: the velocity channel reports none, the
    position channel, which no process noise enters, still its noise); the same residuals
    without the sensor noise give no noise."""
    rng = np.random.default_rng(1)
    K, n = 2001, 2
    t = TS * np.arange(K - 1)
    slow = 1e-2 * np.sin(1.3 * t)[:, None] * np.ones(n)
    for sn, sm in ((1e-5, 1e-4), (0.0, 0.0)):
        nq, nv = sn * rng.standard_normal((K, n)), sm * rng.standard_normal((K, n))
        e = nq[1:] - nq[:-1] - 0.5 * TS * (nv[1:] + nv[:-1]) + 1e-5 * slow
        f = nv[1:] - nv[:-1] + slow + process * 1e-4 * rng.standard_normal((K - 1, n))
        q_est, v_est = ne.estimate_noise([e], [f], TS)
        if not sn:
            assert not q_est.any() and not v_est.any()
            continue
        assert np.allclose(q_est, sn, rtol=0.1)
        if process < 3:
            assert np.allclose(v_est, sm, rtol=0.1)
        else:
            assert not v_est.any()


@pytest.mark.parametrize("arm", ["three_link", "ur5", "panda", "xarm7", "so100"])
@pytest.mark.parametrize("name", ["aprmpc", "ctc"])
def test_in_closed_loop_the_estimate_is_the_noise_the_plant_adds(robots, arm, name):
    """The payload pick-up's sensors (1e-5 rad, 1e-4 rad/s) under APRMPC (its model holds
    the payload estimate) and computed torque (the nominal model): after 8 s of residuals
    every joint's estimate is within 0.75–1.25 × the position noise and 0.6–1.4 × the
    velocity noise (measured: 0.84–1.05 and 0.64–1.20), and the observer runs with it."""
    robot = robots[arm] if arm in robots else aprmpc.load_robot(arm)
    cfg = dataclasses.replace(aprmpc.make_scenario("payload_pickup", robot, seed=1).config)
    ctrl = aprmpc.make_controller(name, robot, aprmpc.default_reference(robot), TS, **AUTO)
    run_plant(ctrl, cfg, 8.4)
    q_est, v_est = _estimate(ctrl)
    assert np.all((q_est >= 0.75 * cfg.noise_q) & (q_est <= 1.25 * cfg.noise_q)), q_est
    assert np.all((v_est >= 0.6 * cfg.noise_v) & (v_est <= 1.4 * cfg.noise_v)), v_est
    assert np.array_equal(ctrl.observer.noise_q, q_est)
    assert np.array_equal(ctrl.observer.noise_v, v_est)


@pytest.mark.parametrize("arm", ["three_link", "ur5"])
@pytest.mark.parametrize("scenario", ["nominal", "disturbed"])
def test_without_sensor_noise_there_is_no_estimate_and_the_same_torques(robots, arm,
                                                                        scenario):
    """No sensor noise (Coulomb friction and a random torque per sample in ``disturbed``):
    the estimate is 0 on every joint, no observer runs, and the torques are those of the
    controller told no noise, bit for bit."""
    robot = robots[arm]
    cfg = aprmpc.make_scenario(scenario, robot, seed=0).config
    ref = aprmpc.default_reference(robot)
    auto = aprmpc.make_controller("aprmpc", robot, ref, TS, **AUTO)
    u_auto = run_plant(auto, cfg, 9.0).u
    u_none = run_plant(aprmpc.make_controller("aprmpc", robot, ref, TS), cfg, 9.0).u
    q_est, v_est = _estimate(auto)
    assert not q_est.any() and not v_est.any()
    assert auto.observer is None
    assert np.array_equal(u_auto, u_none)


def test_the_one_call_compiled_step_is_back_once_no_noise_is_found(three_link):
    """While it collects, the estimator needs ``Controller.step`` around the compiled core;
    after the last estimate (8 s of residuals) without noise the compiled step is bound
    again, as without the option."""
    if aprmpc.control.hotpath.extension()[0] is None:
        pytest.skip("compiled hot path not built")
    ctrl = aprmpc.make_controller("aprmpc", three_link, aprmpc.default_reference(three_link),
                                  TS, backend="cpp", **AUTO)
    run_plant(ctrl, None, 2.0)
    assert "step" not in vars(ctrl) and ctrl.noise_estimator.active
    run_plant(ctrl, None, 9.0)
    assert not ctrl.noise_estimator.active and ctrl.observer is None
    assert "step" in vars(ctrl)  # the instance attribute: the one C++ call (hotpath.bind_step)


def test_noise_seen_where_there_is_none_leaves_the_run_as_it_was():
    """On the xArm7's ``disturbed`` plant (no sensor noise; a random torque per sample and
    Coulomb friction on light wrists) the estimator reports noise on some joints (up to
    ~1.6e-3 rad/s): a false detection. The observer it starts passes the measurements the
    model cannot predict, so APRMPC's tail error and IAFV stay within 2 % of the raw
    controller's (measured 0.3 %)."""
    xarm7 = aprmpc.load_robot("xarm7")
    cfg = aprmpc.make_scenario("disturbed", xarm7, seed=1).config
    ref = aprmpc.default_reference(xarm7)
    m = {}
    for key, opts in (("raw", {}), ("auto", AUTO)):
        ctrl = aprmpc.make_controller("aprmpc", xarm7, ref, TS, **opts)
        m[key] = run_plant(ctrl, cfg, 8.4).meta["metrics"]
    assert ctrl.observer is not None  # the false detection this test is about
    for k in ("rmse_tail", "iafv_tail"):
        assert abs(m["auto"][k] / m["raw"][k] - 1) <= 0.02


def test_the_estimated_noise_is_filtered_like_the_told_one(three_link):
    """On the paper's arm's payload pick-up the estimated noise cuts APRMPC's tail IAFV to
    at most 0.7 × the unfiltered one, within 15 % of what the told noise gives, at a tail
    RMSE within 1.5 × (measured 653, 1191 and 607 N·m)."""
    cfg = aprmpc.make_scenario("payload_pickup", three_link, seed=0).config
    ref = aprmpc.default_reference(three_link)
    out = {}
    for mode, opts in (("raw", {}), ("auto", AUTO),
                       ("told", {"sensor_noise_q": cfg.noise_q, "sensor_noise_v": cfg.noise_v})):
        ctrl = aprmpc.make_controller("aprmpc", three_link, ref, TS, **opts)
        out[mode] = run_plant(ctrl, cfg, 10.0).meta["metrics"]
    assert out["auto"]["iafv_tail"] <= 0.7 * out["raw"]["iafv_tail"]
    assert out["auto"]["iafv_tail"] <= 1.15 * out["told"]["iafv_tail"]
    assert out["auto"]["rmse_tail"] <= 1.5 * out["raw"]["rmse_tail"]


def test_a_dropout_interrupts_the_residuals_and_the_estimate_is_still_made(ur5):
    """A sensor dropout (one joint's sensor held for 0.3 s: stale samples) breaks the
    sequence; the blocks around it still give the noise within the bounds above."""
    drop = SensorDropout(start=1.0, duration=0.3, joints=(2,))
    cfg = aprmpc.PlantConfig(noise_q=1e-5, noise_v=1e-4, faults=(drop,), seed=2)
    ctrl = aprmpc.make_controller("ofmpc", ur5, aprmpc.default_reference(ur5), TS, **AUTO)
    rec = run_plant(ctrl, cfg, 5.5)
    assert rec.meta["status"] == "complete"
    q_est, v_est = _estimate(ctrl)
    assert np.all((q_est >= 0.75e-5) & (q_est <= 1.25e-5)), q_est
    assert np.all((v_est >= 0.6e-4) & (v_est <= 1.4e-4)), v_est


def test_with_a_known_measurement_delay_the_estimate_holds(ur5):
    """A one-sample measurement delay, told: the velocity residual takes the torque of the
    sample that ended at the measurement; the estimate stays within the bounds above."""
    cfg = dataclasses.replace(aprmpc.make_scenario("payload_pickup", ur5, seed=0).config,
                              measurement_delay=1)
    ctrl = aprmpc.make_controller("aprmpc", ur5, aprmpc.default_reference(ur5), TS,
                                  measurement_delay=1, **AUTO)
    run_plant(ctrl, cfg, 4.5)
    q_est, v_est = _estimate(ctrl)
    assert np.all((q_est >= 0.75 * cfg.noise_q) & (q_est <= 1.25 * cfg.noise_q)), q_est
    assert np.all((v_est >= 0.6 * cfg.noise_v) & (v_est <= 1.4 * cfg.noise_v)), v_est


def test_both_backends_estimate_and_filter_alike(ur5):
    """The estimator runs around either step: the C++ and Python backends give the same
    estimate and torques."""
    if aprmpc.control.hotpath.extension()[0] is None:
        pytest.skip("compiled hot path not built")
    cfg = aprmpc.make_scenario("payload_pickup", ur5, seed=0).config
    ref = aprmpc.default_reference(ur5)
    runs = []
    for backend in ("cpp", "python"):
        ctrl = aprmpc.make_controller("aprmpc", ur5, ref, TS, backend=backend, **AUTO)
        runs.append((run_plant(ctrl, cfg, 2.5).u, _estimate(ctrl)))
    assert np.allclose(runs[0][0], runs[1][0], atol=1e-8)
    assert np.allclose(runs[0][1][0], runs[1][1][0], rtol=1e-9)
    assert np.allclose(runs[0][1][1], runs[1][1][1], rtol=1e-9)


def test_reset_estimates_afresh_and_a_rerun_is_identical(three_link):
    """reset() drops the observer the estimate switched on and the residuals: a second run
    is the first again."""
    cfg = aprmpc.make_scenario("payload_pickup", three_link, seed=0).config
    ctrl = aprmpc.make_controller("ctc", three_link, aprmpc.default_reference(three_link),
                                  TS, **AUTO)
    a = run_plant(ctrl, cfg, 2.5).u
    assert ctrl.observer is not None
    b = run_plant(ctrl, cfg, 2.5).u
    assert np.array_equal(a, b)


@pytest.mark.parametrize("kwargs, words", [
    ({"sensor_noise_q": "auto"}, "sensor_noise_v"),
    ({"sensor_noise_q": 1e-5, "sensor_noise_v": "auto"}, "sensor_noise_q"),
    ({"sensor_noise_q": "estimate", "sensor_noise_v": "auto"}, "sensor_noise_q"),
])
def test_auto_is_for_both_channels_or_neither(three_link, kwargs, words):
    with pytest.raises(ValueError) as info:
        aprmpc.make_controller("pid-fair", three_link, aprmpc.default_reference(three_link),
                               TS, **kwargs)
    assert words in str(info.value)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(scale=st.sampled_from([0.0, 1e-12, 1e-3, 1.0, 1e6, 1e150]),
       seed=st.integers(0, 2**31 - 1), constant=st.booleans())
def test_any_finite_residuals_give_a_finite_estimate(scale, seed, constant):
    """Residuals of any size, white, constant or zero: the estimate is finite and ≥ 0 on
    every joint."""
    rng = np.random.default_rng(seed)
    e = scale * (np.ones((60, 3)) if constant else rng.standard_normal((60, 3)))
    f = scale * rng.standard_normal((60, 3))
    q_est, v_est = ne.estimate_noise([e, e[:20]], [f, f[:20]], TS)
    for est in (q_est, v_est):
        assert est.shape == (3,) and np.all(np.isfinite(est)) and np.all(est >= 0)


def test_wild_measurements_for_the_whole_window_keep_the_torques_admissible(three_link):
    """A controller estimating its noise fed 9 s of measurements that jump anywhere within
    the plausible range, with NaN bursts: every torque is finite and within the limits, and
    the estimate, when made, is finite and ≥ 0."""
    rng = np.random.default_rng(3)
    ctrl = aprmpc.make_controller("ofmpc", three_link, aprmpc.default_reference(three_link),
                                  TS, **AUTO)
    ctrl.reset()
    lo = np.concatenate([three_link.q_min, -three_link.v_max])
    hi = np.concatenate([three_link.q_max, three_link.v_max])
    for k in range(900):
        x = rng.uniform(lo, hi) if k % 97 else np.full(6, np.nan)
        tau = ctrl.step(k * TS, x)
        assert np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= ctrl.tau_max)
    got = ctrl.noise_estimator
    for est in (got.noise_q, got.noise_v):
        assert est is None or (np.all(np.isfinite(est)) and np.all(est >= 0))
