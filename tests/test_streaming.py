"""The runner's recording: run_streamed against run, metrics from the chunks, the
controller's log_fields() hook, the in-memory guard for absurd durations."""

from __future__ import annotations

import numpy as np
import pytest
from _factories import TS

import aprmpc
from aprmpc.sim.runner import record_metrics, run, run_streamed
from aprmpc.sim.streaming_metrics import _Quantiles, stored_record_metrics


@pytest.fixture(scope="module")
def ref(three_link):
    return aprmpc.default_reference(three_link)


def _plant(robot, scenario="disturbed", seed=2):
    return aprmpc.Plant(robot, aprmpc.make_scenario(scenario, robot, seed=seed).config)


def test_streamed_record_equals_the_in_memory_one(three_link, ref, tmp_path):
    """The same computed-torque run, in memory and streamed in chunks of 37 samples, has
    identical arrays (timings aside); the streamed metrics are those of record_metrics."""
    mem = run(aprmpc.ComputedTorque(three_link, ref, TS), _plant(three_link), 2.0)
    stored = run_streamed(aprmpc.ComputedTorque(three_link, ref, TS), _plant(three_link), 2.0,
                          tmp_path / "rec", chunk_samples=37)
    assert len(stored.chunk_files) == 6 and stored.finalized
    disk = stored.load()
    for name, arr in mem.arrays().items():
        if name != "step_time":
            assert disk.arrays()[name].tobytes() == arr.tobytes(), name
    m_disk, m_ref = stored.meta["metrics"], record_metrics(disk, three_link)
    assert m_disk.keys() == m_ref.keys()
    for key, value in m_ref.items():
        if isinstance(value, float):
            assert m_disk[key] == pytest.approx(value, rel=1e-12, abs=1e-15), key
        else:
            assert m_disk[key] == pytest.approx(value, rel=1e-12), key
    assert stored.meta["status"] == "complete" and stored.meta["metrics"]["samples"] == 200


def test_streamed_metrics_cover_noise_demand_and_violations(three_link, ref, tmp_path):
    """With measurement noise and a gain that demands more than the limits, the streamed
    metrics (measured RMSE, limit hits, violations) equal the in-memory ones."""
    ctrl = aprmpc.ComputedTorque(three_link, aprmpc.Constant(np.zeros(3)), TS, kp=1e6, kd=1e3)
    plant = aprmpc.Plant(three_link, aprmpc.PlantConfig(noise_q=1e-3, seed=3))
    stored = run_streamed(ctrl, plant, 0.5, tmp_path / "r", chunk_samples=7,
                          x0=np.r_[0.5, 0.5, 0.5, 0, 0, 0])
    m, ref_m = stored.meta["metrics"], record_metrics(stored.load(), three_link)
    assert m["input_limit_hits"] == ref_m["input_limit_hits"] > 0
    assert m["rmse_measured"] == pytest.approx(ref_m["rmse_measured"], rel=1e-12)
    assert m["constraint_violation_detail"] == ref_m["constraint_violation_detail"]


def test_step_time_quantiles_switch_to_a_histogram_beyond_the_exact_limit(monkeypatch):
    """Beyond EXACT_QUANTILE_SAMPLES the median and p99 come from the log histogram,
    within its resolution, flagged approximate; the maximum stays exact."""
    import aprmpc.sim.streaming_metrics as sm

    monkeypatch.setattr(sm, "EXACT_QUANTILE_SAMPLES", 1000)
    rng = np.random.default_rng(0)
    x = rng.lognormal(np.log(2e-4), 0.5, 20_000)
    q = _Quantiles()
    for part in np.array_split(x, 17):
        q.add(part)
    r = q.result()
    assert r["approximate"] is True and r["max"] == x.max() * 1e6
    assert r["median"] == pytest.approx(np.median(x) * 1e6, rel=2 * sm.HISTOGRAM_RESOLUTION)
    assert r["p99"] == pytest.approx(np.percentile(x, 99) * 1e6, rel=5e-3)


class _Logged(aprmpc.ComputedTorque):
    """Computed torque that logs its position error and a step counter."""

    name = "logged"

    def reset(self, t0=0.0):
        super().reset(t0)
        self.k = 0

    def _step(self, t, x):
        self.k += 1
        self.err = self.reference(t)[0] - x[:3]
        return super()._step(t, x)

    def log_fields(self):
        return {"position_error": self.err, "count": self.k}


def test_log_fields_are_recorded_as_extras(three_link, ref, tmp_path):
    """Whatever log_fields() returns is recorded per step under extras, saved and loaded,
    in memory and streamed."""
    rec = run(_Logged(three_link, ref, TS), _plant(three_link), 0.5)
    np.testing.assert_array_equal(rec.extras["count"], np.arange(1, 51))
    np.testing.assert_allclose(rec.extras["position_error"], rec.q_ref - rec.q, atol=1e-15)
    stored = run_streamed(_Logged(three_link, ref, TS), _plant(three_link), 0.5,
                          tmp_path / "x", chunk_samples=16)
    assert "extra/position_error" in stored.field_names()
    np.testing.assert_array_equal(stored.load().extras["count"], np.arange(1, 51))


class _Shifty(_Logged):
    def log_fields(self):
        return {"grows": np.zeros(1 + self.k // 10)}


def test_log_fields_that_change_shape_fail_the_run_keeping_the_samples(three_link, ref,
                                                                       tmp_path):
    """A logged field whose shape changes ends the run with status 'failed' naming the
    field; the samples before are kept."""
    rec = run(_Shifty(three_link, ref, TS), _plant(three_link), 0.5)
    assert rec.meta["status"].startswith("failed") and "'grows'" in rec.meta["status"]
    assert len(rec) == 9
    stored = run_streamed(_Shifty(three_link, ref, TS), _plant(three_link), 0.5,
                          tmp_path / "s", chunk_samples=4)
    assert stored.samples == 9 and stored.meta["status"].startswith("failed")


def test_adaptive_mpc_logs_its_estimator(three_link):
    """APRMPC with the paper's law records its bias and ‖Θ̂ − Θ0‖ per step (the names of
    aprmpc 0.1); computed torque records no extras."""
    from _factories import closed_loop

    _, apr = closed_loop(three_link, "aprmpc", options=(("estimator", "paper"),))
    assert apr.extras["estimate_bias"].shape == (len(apr), three_link.nx)
    assert apr.estimate_theta_norm is apr.extras["estimate_theta_norm"]
    _, ctc = closed_loop(three_link, "ctc")
    assert ctc.extras == {}


def test_in_memory_run_refuses_a_record_larger_than_memory(three_link, ref):
    """run() with 1e9 s (1e11 samples) refuses at once, pointing to run_streamed."""
    with pytest.raises(ValueError, match="run_streamed"):
        run(aprmpc.ComputedTorque(three_link, ref, TS), _plant(three_link), 1e9)


def test_streamed_run_of_a_failing_first_step_keeps_an_empty_record(three_link, ref,
                                                                    tmp_path):
    """A controller failing at the first step leaves a finalised empty record."""
    class Broken(aprmpc.ComputedTorque):
        def _step(self, t, x):
            raise RuntimeError("broken at once")

    stored = run_streamed(Broken(three_link, ref, TS), _plant(three_link), 0.2, tmp_path / "b")
    assert stored.finalized and stored.samples == 0
    assert "broken at once" in stored.meta["status"]
    assert stored.load().x.shape == (0, 6)
    assert stored_record_metrics(stored, three_link) == {"samples": 0}
