"""The closed-loop runner: record contents, partial records of failed runs, metrics,
constraint-violation counts and the saved record."""

from __future__ import annotations

import json

import numpy as np
import pytest
from _factories import TS, closed_loop, run_plant

import aprmpc
from aprmpc.records.record import ARRAY_FIELDS
from aprmpc.records.writer import RESERVED_META
from aprmpc.sim import metrics
from aprmpc.sim.runner import constraint_violations, input_limit_hits, record_metrics, run


class _FailingController(aprmpc.ComputedTorque):
    """Computed torque that raises RuntimeError from the step at ``t >= t_fail``."""

    name = "failing"

    def __init__(self, robot, reference, t_fail: float):
        super().__init__(robot, reference, TS)
        self.t_fail = t_fail

    def _step(self, t, x):
        if t >= self.t_fail - 1e-9:
            raise RuntimeError("solver exploded")
        return super()._step(t, x)


@pytest.fixture(scope="module")
def ref(three_link):
    """The paper's reference (v_r(0) != 0, so "at rest" differs from "on the reference")."""
    return aprmpc.default_reference(three_link)


def test_failing_controller_leaves_a_partial_record(three_link, ref):
    """A controller that raises at t = 0.5 s leaves a record of the 50 completed steps,
    with every array of that length, finite, and status "failed ..." naming the error."""
    rec = run_plant(_FailingController(three_link, ref, 0.5), duration=1.0)
    assert rec.meta["status"].startswith("failed")
    assert "RuntimeError" in rec.meta["status"] and "solver exploded" in rec.meta["status"]
    assert "0.500" in rec.meta["status"]
    assert len(rec) == 50
    for name in ARRAY_FIELDS:
        assert len(getattr(rec, name)) == 50, name
    for name in ("x", "x_true", "u", "u_applied", "q_ref", "disturbance"):
        assert np.isfinite(getattr(rec, name)).all(), name
    assert rec.meta["metrics"]["samples"] == 50


def test_failure_at_the_first_step_gives_an_empty_record(three_link, ref, tmp_path):
    """A controller failing at the first step gives an empty, saveable record."""
    rec = run_plant(_FailingController(three_link, ref, 0.0), duration=0.2)
    assert rec.meta["status"].startswith("failed") and len(rec) == 0
    assert rec.x.shape == (0, three_link.nx)
    back = aprmpc.load_record(aprmpc.save_record(rec, tmp_path / "empty"))
    assert len(back) == 0 and back.meta["status"] == rec.meta["status"]


def test_raise_errors_re_raises_the_controller_error(three_link, ref):
    """run(..., raise_errors=True) re-raises the controller's exception."""
    with pytest.raises(RuntimeError, match="solver exploded"):
        run(_FailingController(three_link, ref, 0.1), aprmpc.Plant(three_link), 0.3,
            raise_errors=True)


def test_default_start_is_at_rest_on_the_reference(three_link, ref):
    """Without x0 the plant starts at q = q_r(0), v = 0 (not at v_r(0) != 0)."""
    _, rec = closed_loop(three_link, "ctc")
    q0, v0, _ = ref(0.0)
    assert np.linalg.norm(v0) > 0.1
    np.testing.assert_array_equal(rec.x_true[0], np.concatenate([q0, np.zeros(3)]))
    np.testing.assert_array_equal(rec.x[0], rec.x_true[0])
    assert rec.meta["x0"] == pytest.approx(np.concatenate([q0, np.zeros(3)]).tolist())


def test_explicit_start_state_and_start_time(three_link, ref):
    """x0 and t0 are honoured: the first sample is x0 at t0 and the grid steps by Ts."""
    q0, v0, _ = ref(2.0)
    x0 = np.concatenate([q0, v0])
    rec = run(aprmpc.ComputedTorque(three_link, ref), aprmpc.Plant(three_link), 0.3,
              x0=x0, t0=2.0)
    np.testing.assert_array_equal(rec.x_true[0], x0)
    np.testing.assert_allclose(rec.t, 2.0 + TS * np.arange(30), rtol=0, atol=1e-12)
    np.testing.assert_allclose(rec.q_ref, ref.sample(rec.t)[0], rtol=0, atol=1e-12)


def test_record_has_round_duration_over_ts_samples(three_link, ref):
    """A run of duration T holds round(T / Ts) samples, on the grid t0 + k Ts."""
    rec = run_plant(aprmpc.ComputedTorque(three_link, ref), duration=0.257)
    assert len(rec) == 26
    np.testing.assert_allclose(rec.t, TS * np.arange(26), rtol=0, atol=1e-15)


@pytest.mark.parametrize("duration", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_duration_is_refused(three_link, ref, duration):
    """A duration that is not a positive finite number raises ValueError naming it."""
    with pytest.raises(ValueError, match="duration"):
        run(aprmpc.ComputedTorque(three_link, ref), aprmpc.Plant(three_link), duration)


def test_record_rows_are_consistent(three_link):
    """The plant applied the commanded (admissible) torque, the state follows the
    recorded torques, and the reference arrays are the reference at t."""
    ctrl, rec = closed_loop(three_link, "aprmpc")
    np.testing.assert_array_equal(rec.u_applied, rec.u)
    q, v, a = ctrl.reference.sample(rec.t)
    np.testing.assert_allclose(rec.q_ref, q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rec.v_ref, v, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rec.a_ref, a, rtol=0, atol=1e-12)
    plant = aprmpc.Plant(three_link)
    plant.reset(rec.x_true[10], rec.t[10])
    np.testing.assert_allclose(plant.step(rec.u[10], TS), rec.x_true[11], rtol=0, atol=1e-12)


def test_metrics_agree_with_the_metrics_module(three_link):
    """The record's metrics are aprmpc.sim.metrics on its arrays (whole run and second half),
    and the counts are those of its status and step-time arrays."""
    _, rec = closed_loop(three_link, "aprmpc")
    m = rec.meta["metrics"]
    t, q, qr, u = rec.t, rec.q_true, rec.q_ref, rec.u
    T = t[-1] + TS
    window = (T / 2, T + 1.0)
    assert m["samples"] == len(t)
    assert m["rmse"] == pytest.approx(metrics.rmse(q, qr), rel=1e-12)
    assert m["rmse_per_joint"] == pytest.approx(metrics.rmse_per_joint(q, qr).tolist(), rel=1e-12)
    assert m["max_abs_error"] == pytest.approx(metrics.max_abs_error(q, qr), rel=1e-12)
    assert m["iafv"] == pytest.approx(metrics.iafv(u), rel=1e-12)
    assert m["effort"] == pytest.approx(metrics.effort(u), rel=1e-12)
    assert m["rmse_tail"] == pytest.approx(metrics.rmse(q, qr, t, window), rel=1e-12)
    assert m["iafv_tail"] == pytest.approx(metrics.iafv(u, t, window), rel=1e-12)
    assert m["tail_window"] == pytest.approx([T / 2, T])
    assert m["qp_failures"] == int(np.sum(rec.qp_status == 2))
    assert m["terminal_relaxations"] == int(np.sum(rec.qp_status == 1))
    assert m["step_time_us"]["median"] == pytest.approx(np.median(rec.step_time) * 1e6)
    assert m["step_time_us"]["p99"] == pytest.approx(np.percentile(rec.step_time, 99) * 1e6)
    assert m["step_time_us"]["max"] == pytest.approx(rec.step_time.max() * 1e6)


def test_tail_start_moves_the_tail_window(three_link):
    """record_metrics(tail_start=...) computes the tail metrics from that time."""
    _, rec = closed_loop(three_link, "ctc")
    m = record_metrics(rec, three_link, tail_start=2.0)
    assert m["tail_window"][0] == 2.0
    assert m["rmse_tail"] == pytest.approx(
        metrics.rmse(rec.q, rec.q_ref, rec.t, (2.0, 10.0)), rel=1e-12)


def _synthetic_record(robot, n=10):
    """A record inside every limit, to be broken sample by sample."""
    x = np.zeros((n, robot.nx))
    u = np.zeros((n, robot.nv))
    z = np.zeros((n, robot.nq))
    return aprmpc.RunRecord(
        t=TS * np.arange(n), x=x, x_true=x.copy(), u=u, u_applied=u.copy(), q_ref=z, v_ref=z,
        a_ref=z, disturbance=z, step_time=np.zeros(n), qp_status=np.zeros(n, np.int8),
        qp_iter=np.zeros(n, np.int32), fallback=np.zeros(n, bool),
        pred_error=np.full(n, np.nan), pred_error_nominal=np.full(n, np.nan))


def test_constraint_violations_count_samples_by_kind(three_link):
    """constraint_violations counts samples whose applied torque, true position or true
    speed is outside the limits, a sample counted once in the total."""
    rec = _synthetic_record(three_link)
    rec.u_applied[1, 0] = three_link.tau_max[0] * 1.01
    rec.x_true[2, 1] = three_link.q_max[1] + 0.01
    rec.x_true[3, 2] = three_link.q_min[2] - 0.01
    rec.x_true[4, 4] = -three_link.v_max[1] - 0.01
    rec.u_applied[4, 2] = -three_link.tau_max[2] * 2  # same sample as a speed violation
    rec.x[5, 0] = 10.0  # only the measurement: not a violation of the true system
    rec.u_applied[6] = three_link.tau_max  # on the limit: admissible
    rec.u[7] = 2 * three_link.tau_max  # commanded, not applied: no violation of the system
    assert constraint_violations(rec, three_link) == {
        "total": 4, "input": 2, "position": 2, "velocity": 1}


def test_input_limit_hits_count_the_demand_before_clipping(three_link):
    """input_limit_hits counts samples whose demanded torque (u_demand) exceeds a limit,
    even though the commanded torque was clipped onto it."""
    rec = _synthetic_record(three_link)
    rec.u_demand = rec.u.copy()
    rec.u_demand[2, 1] = three_link.tau_max[1] * 1.5
    rec.u[2, 1] = three_link.tau_max[1]
    rec.u_demand[5] = -three_link.tau_max  # on the limit: not a hit
    assert input_limit_hits(rec, three_link) == 1


def test_controller_demand_is_recorded_before_clipping(three_link):
    """A controller whose law asks for more than the limits is clipped, and the record
    keeps the demand: the hit count is positive while no applied torque leaves the box."""
    ref = aprmpc.Constant(np.zeros(3))
    ctrl = aprmpc.ComputedTorque(three_link, ref, TS, kp=1e6, kd=1e3)
    rec = run(ctrl, aprmpc.Plant(three_link), 0.2, x0=np.r_[0.5, 0.5, 0.5, 0, 0, 0])
    assert np.all(np.abs(rec.u) <= three_link.tau_max + 1e-12)
    assert rec.meta["metrics"]["input_limit_hits"] > 0
    assert np.any(np.abs(rec.u_demand) > three_link.tau_max)


def test_tracking_error_is_that_of_the_true_state(three_link):
    """With measurement noise the metrics' RMSE is computed on the true positions and the
    measured one is reported beside it (larger)."""
    ref = aprmpc.default_reference(three_link)
    ctrl = aprmpc.ComputedTorque(three_link, ref, TS)
    plant = aprmpc.Plant(three_link, aprmpc.PlantConfig(noise_q=1e-3, seed=3))
    rec = run(ctrl, plant, 2.0)
    m = rec.meta["metrics"]
    assert m["rmse"] == pytest.approx(metrics.rmse(rec.q_true, rec.q_ref), rel=1e-12)
    assert m["rmse_measured"] == pytest.approx(metrics.rmse(rec.q, rec.q_ref), rel=1e-12)
    assert m["rmse_measured"] > m["rmse"]


def test_tail_window_starts_from_t0(three_link):
    """The default tail is the second half of [t0, t_end), not of [0, t_end)."""
    ref = aprmpc.default_reference(three_link)
    rec = run(aprmpc.ComputedTorque(three_link, ref, TS), aprmpc.Plant(three_link), 2.0, t0=6.0)
    assert rec.meta["metrics"]["tail_window"] == pytest.approx([7.0, 8.0])


def _plain(obj):
    """JSON form of the numpy values a record's metadata may hold."""
    return obj.tolist() if isinstance(obj, (np.ndarray, np.generic)) else str(obj)


def test_record_saves_and_loads(three_link, tmp_path):
    """A run record saves and loads back with identical arrays and metadata."""
    _, rec = closed_loop(three_link, "aprmpc")
    path = aprmpc.save_record(rec, tmp_path / "run")
    back = aprmpc.load_record(path)
    for name, arr in rec.arrays().items():
        np.testing.assert_array_equal(getattr(back, name), arr, err_msg=name)
    assert back.extras.keys() == rec.extras.keys() >= {"bias_estimate", "mass_estimate"}
    for name, arr in rec.extras.items():
        np.testing.assert_array_equal(back.extras[name], arr, err_msg=name)
    meta = {k: v for k, v in back.meta.items() if k not in RESERVED_META}
    assert meta == json.loads(json.dumps(rec.meta, default=_plain))
    assert back.meta["metrics"]["rmse_tail"] == rec.meta["metrics"]["rmse_tail"]


def test_meta_describes_the_run(three_link):
    """The record's metadata names the robot and controller, holds its settings, Ts,
    duration, status and the package versions."""
    ctrl, rec = closed_loop(three_link, "mpc")
    meta = rec.meta
    assert meta["robot"] == "three_link" and meta["controller"] == "mpc"
    assert meta["controller_settings"]["Np"] == ctrl.Np
    assert meta["Ts"] == TS and meta["duration"] == 3.0 and meta["status"] == "complete"
    assert {"python", "pin", "proxsuite", "numpy"} <= set(meta["versions"])
    json.dumps(meta)  # JSON-friendly


def test_estimator_state_is_recorded_for_the_adaptive_mpc_only(three_link):
    """An APRMPC record carries its estimate per step (torque bias, payload mass), the
    acceleration residual and the W-exit flag; a computed-torque record carries none."""
    _, apr = closed_loop(three_link, "aprmpc")
    n = three_link.nv
    assert apr.extras["bias_estimate"].shape == (len(apr), n)
    assert apr.extras["mass_estimate"].shape == (len(apr), 1)
    assert apr.extras["accel_residual"].shape == (len(apr), n)
    assert apr.extras["w_exit"].shape == (len(apr),)
    assert np.isfinite(apr.extras["bias_estimate"]).all()
    _, ctc = closed_loop(three_link, "ctc")
    assert ctc.extras == {}


@pytest.mark.parametrize("backend", ["python", "cpp"])
def test_the_preparation_between_steps_is_timed_in_the_record(three_link, backend):
    """run() calls controller.prepare() after every plant step and records its wall time
    (extras "prepare_time" [s]); the compiled step then uses the prepared matrices at every
    step but the first. Controllers without a preparation record none (see above)."""
    from aprmpc.control import hotpath

    if backend == "cpp" and not hotpath.available():
        pytest.skip("aprmpc._hotpath is not built")
    ref = aprmpc.default_reference(three_link)
    ctrl = aprmpc.APRMPC(three_link, ref, TS, backend=backend)
    rec = run(ctrl, aprmpc.Plant(three_link), 1.0)
    prep = rec.extras["prepare_time"]
    assert prep.shape == (len(rec),) and np.all(np.isfinite(prep)) and np.all(prep > 0)
    if backend == "cpp":
        assert ctrl._hotpath.prepared_steps == len(rec) - 1


def test_predictions_are_recorded_on_request(three_link):
    """run(record_predictions=True) stores the MPC's (Np, nx) predicted trajectory per step."""
    ctrl, rec = closed_loop(three_link, "aprmpc")
    assert rec.predicted.shape == (len(rec), ctrl.Np, three_link.nx)
    ok = ~rec.fallback
    assert np.isfinite(rec.predicted[ok]).all()
    assert np.isnan(rec.predicted[~ok]).all()
    # the prediction starts where the plant goes next (within the tracking scale)
    err = np.abs(rec.predicted[:-1, 0] - rec.x_true[1:])[ok[:-1]]
    assert err.max() < 0.05
