"""scripts/track.py (the wrapper of aprmpc track) end to end: the summary JSON against the
saved record, the plot, and one-line errors with exit code 2 for bad options."""

from __future__ import annotations

import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

import aprmpc
from aprmpc.sim import metrics

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "track.py"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
FIELDS = ("controller", "robot", "scenario", "rmse", "rmse_tail", "rmse_per_joint",
          "max_abs_error", "iafv", "step_time_us", "qp_failures", "constraint_violations")


def track(*args, cwd=ROOT) -> subprocess.CompletedProcess:
    """Run scripts/track.py with the test interpreter (the venv's python)."""
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], capture_output=True,
                          text=True, timeout=300, cwd=cwd, stdin=subprocess.DEVNULL)


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """One short APRMPC run on the peer task with --json, --plot and --out."""
    tmp = tmp_path_factory.mktemp("track")
    out, js, png = tmp / "runs", tmp / "summary.json", tmp / "plot.png"
    res = track("--controller", "aprmpc", "--scenario", "peer_task", "--duration", "1.0",
                "--seed", "3", "--json", js, "--plot", png, "--out", out)
    return res, out, js, png


@pytest.fixture(scope="module")
def summary_and_record(good):
    """The summary JSON and the run record loaded from the --out folder."""
    res, out, js, _ = good
    assert res.returncode == 0, res.stderr
    records = sorted(p.parent for p in out.glob("*/meta.json"))
    assert len(records) == 1, records
    return json.loads(js.read_text()), aprmpc.load_record(records[0])


def test_run_succeeds_and_prints_the_table(good):
    """A complete run exits 0, prints its table on stdout and nothing on stderr."""
    res, *_ = good
    assert res.returncode == 0, res.stderr
    assert "RMSE [rad]" in res.stdout and "QP failures" in res.stdout
    assert "Traceback" not in res.stderr


def test_json_has_the_required_fields(summary_and_record):
    """The --json summary holds every field the issue asks for."""
    summary, _ = summary_and_record
    for name in FIELDS:
        assert name in summary, name
    assert set(summary["step_time_us"]) >= {"median", "p99"}
    assert (summary["controller"], summary["robot"], summary["scenario"]) == (
        "aprmpc", "three_link", "peer_task")


def test_json_agrees_with_the_saved_record(summary_and_record, three_link):
    """The summary's values are those recomputed from the saved record's arrays."""
    s, rec = summary_and_record
    assert rec.meta["controller"] == s["controller"] and rec.meta["robot"] == s["robot"]
    assert rec.meta["scenario"]["name"] == s["scenario"] and rec.meta["seed"] == 3
    t, q, qr = rec.t, rec.q, rec.q_ref
    assert len(t) == 100
    T = t[-1] + (t[1] - t[0])
    assert s["rmse"] == pytest.approx(metrics.rmse(q, qr), rel=1e-12)
    assert s["rmse_tail"] == pytest.approx(metrics.rmse(q, qr, t, (T / 2, T + 1)), rel=1e-12)
    assert s["rmse_per_joint"] == pytest.approx(metrics.rmse_per_joint(q, qr), rel=1e-12)
    assert s["max_abs_error"] == pytest.approx(metrics.max_abs_error(q, qr), rel=1e-12)
    assert s["iafv"] == pytest.approx(metrics.iafv(rec.u), rel=1e-12)
    assert s["step_time_us"]["median"] == pytest.approx(np.median(rec.step_time) * 1e6)
    assert s["step_time_us"]["p99"] == pytest.approx(np.percentile(rec.step_time, 99) * 1e6)
    assert s["qp_failures"] == int(np.sum(rec.qp_status == 2))
    q_true, v_true = rec.x_true[:, :3], rec.x_true[:, 3:]
    bad = (np.any(np.abs(rec.u) > three_link.tau_max, axis=1)
           | np.any((q_true < three_link.q_min) | (q_true > three_link.q_max), axis=1)
           | np.any(np.abs(v_true) > three_link.v_max, axis=1))
    assert s["constraint_violations"] == int(bad.sum())


def test_plot_is_a_png(good):
    """--plot writes a PNG image."""
    *_, png = good
    data = png.read_bytes()
    assert data[:8] == PNG_SIGNATURE and len(data) > 10_000


def test_no_record_writes_nothing(tmp_path):
    """--no-record with a computed-torque run leaves the --out folder absent."""
    res = track("--controller", "ctc", "--scenario", "nominal", "--duration", "0.2",
                "--no-record", "--out", tmp_path / "runs")
    assert res.returncode == 0, res.stderr
    assert not (tmp_path / "runs").exists()


BAD_OPTIONS = {
    "unknown controller": (("--controller", "lqg"), "lqg"),
    "unknown robot": (("--robot", "r2d2"), "r2d2"),
    "negative duration": (("--duration", "-1"), "--duration"),
    "zero horizon": (("--Np", "0"), "--Np"),
    "lambda out of range": (("--lam", "5"), "--lam"),
    "horizon for a PID": (("--controller", "pid", "--Np", "5"), "--Np"),
}


@pytest.fixture(scope="module")
def bad_runs(tmp_path_factory):
    """Each bad option run once (in parallel), with an --out folder that must stay empty."""
    tmp = tmp_path_factory.mktemp("bad")

    def launch(item):
        key, (args, _) = item
        out = tmp / key.replace(" ", "_")
        extra = () if "--duration" in args else ("--duration", "0.2")
        return key, (track(*args, *extra, "--out", out), out)

    with ThreadPoolExecutor(max_workers=3) as pool:
        return dict(pool.map(launch, BAD_OPTIONS.items()))


@pytest.mark.parametrize("case", list(BAD_OPTIONS))
def test_bad_option_is_refused_with_its_reason(bad_runs, case):
    """A bad option exits with 2, its last stderr line "aprmpc track: error: ..." names the
    culprit, there is no traceback and no run record is written."""
    res, out = bad_runs[case]
    needle = BAD_OPTIONS[case][1]
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert lines and lines[-1].startswith("aprmpc track: error:") and needle in lines[-1]
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.parametrize("case", [
    pytest.param(k)
    if k == "unknown controller" else k for k in BAD_OPTIONS])
def test_bad_option_reason_is_one_line(bad_runs, case):
    """The reason for refusing a bad option is a single line on stderr."""
    res, _ = bad_runs[case]
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr


def test_help_uses_the_module_docstring():
    """--help prints the script's docstring and the controller choices."""
    res = track("--help")
    assert res.returncode == 0
    assert "Track a joint reference" in res.stdout
    for name in aprmpc.CONTROLLERS:
        assert name in res.stdout
