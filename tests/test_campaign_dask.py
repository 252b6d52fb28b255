"""Campaigns on real dask.distributed processes on loopback: a scheduler and two workers
with one killed mid-campaign, the embedded LocalCluster, and resume after an interrupt."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from aprmpc import campaign as C
from aprmpc.campaign import dataset

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
CAMPAIGN = """
[campaign]
name = "dask"
seed = 3
runs_per_arm = {runs}
duration = {duration}
arms = ["three_link"]
controllers = ["ctc", "pid-fair"]

[scenario]
mass_factor = {{dist = "uniform", low = 0.8, high = 1.2}}
disturbance_share = {{dist = "uniform", low = 0.001, high = 0.02}}
"""

pytestmark = pytest.mark.slow


def _write(tmp_path, runs, duration):
    path = tmp_path / "c.toml"
    path.write_text(CAMPAIGN.format(runs=runs, duration=duration))
    return path


def _env():
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    return env


def _wait(pred, timeout, what):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def cluster(tmp_path):
    """A dask scheduler and two single-threaded workers (no nanny: a killed worker stays
    dead) as separate processes on 127.0.0.1."""
    sfile = tmp_path / "scheduler.json"
    procs = [subprocess.Popen([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1",
                               "--port", "0", "--no-dashboard", "--scheduler-file", str(sfile)],
                              env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        _wait(sfile.is_file, 60, "the scheduler file")
        _wait(lambda: "address" in sfile.read_text(), 10, "the scheduler address")
        address = json.loads(sfile.read_text())["address"]
        workers = [subprocess.Popen([str(BIN / "dask"), "worker", address, "--nthreads", "1",
                                     "--no-nanny", "--no-dashboard", "--name", f"w{i}"],
                                    env=_env(), stdout=subprocess.DEVNULL,
                                    stderr=subprocess.DEVNULL) for i in range(2)]
        procs += workers
        from distributed import Client

        with Client(address, timeout="30s") as client:
            client.wait_for_workers(2, timeout=60)
        yield address, workers
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


def test_a_worker_killed_mid_campaign_loses_no_run(tmp_path, cluster):
    """With a real scheduler and two workers, SIGKILL one worker while runs are in flight:
    the campaign completes on the other and every planned run has exactly one row."""
    address, workers = cluster
    cfg = _write(tmp_path, runs=16, duration=1.5)
    out = tmp_path / "out"
    spec = C.load_campaign(cfg)
    planned = set(C.plan_runs(spec))
    proc = subprocess.Popen([sys.executable, str(ROOT / "scripts" / "campaign.py"), "--config",
                             str(cfg), "--out", str(out), "--scheduler", address,
                             "--batch-size", "1", "--quiet"], env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    _wait(lambda: len(dataset.finished_ids(out / "runs")) >= 3, 240, "the first rows")
    workers[0].send_signal(signal.SIGKILL)
    at_kill = len(dataset.finished_ids(out / "runs"))
    output, _ = proc.communicate(timeout=600)
    assert proc.returncode == 0, output
    assert at_kill < len(planned), "the kill came after the campaign ended"
    ids = dataset.read_table(out / "runs").column("run_id").to_pylist()
    raw = sum(len(pq.read_table(p, columns=["run_id"])) for p in dataset.parts(out / "runs"))
    assert sorted(ids) == sorted(planned)
    assert raw == len(planned), "a run was written twice"
    rows = dataset.read_table(out / "runs").to_pylist()
    assert {r["status"] for r in rows} <= {"complete", "worker_died"}
    assert workers[0].poll() is not None, "the killed worker is still alive"


def test_embedded_cluster_gives_the_rows_of_the_in_process_run(tmp_path):
    """map_runs on an embedded LocalCluster of two worker processes gives the same rows
    (metrics) as the same runs in this process."""
    spec = C.load_campaign(_write(tmp_path, runs=2, duration=0.5))
    C.run_campaign(spec, tmp_path / "a", workers=2, progress=False, print_fn=lambda *a: None)
    C.run_campaign(spec, tmp_path / "b", workers=0, progress=False, print_fn=lambda *a: None)
    a = {r["run_id"]: r for r in dataset.read_table(tmp_path / "a" / "runs").to_pylist()}
    b = {r["run_id"]: r for r in dataset.read_table(tmp_path / "b" / "runs").to_pylist()}
    assert a.keys() == b.keys() and len(a) == 4
    for rid in a:
        for key in ("status", "rmse_tail", "iafv", "input_limit_hits", "spec_json"):
            assert a[rid][key] == b[rid][key]


def test_interrupted_campaign_resumes_where_it_stopped(tmp_path):
    """SIGINT a campaign mid-way: it exits 130 keeping the finished rows; the same command
    again runs only the rest; every run ends with exactly one row. (Sized to take ~40 s on
    one worker: 24 runs of 1.5 s once finished before the signal arrived.)"""
    cfg = _write(tmp_path, runs=60, duration=3.0)
    out = tmp_path / "out"
    cmd = [sys.executable, str(ROOT / "scripts" / "campaign.py"), "--config", str(cfg),
           "--out", str(out), "--workers", "1", "--batch-size", "2", "--quiet"]
    proc = subprocess.Popen(cmd, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    _wait(lambda: len(dataset.finished_ids(out / "runs")) >= 2, 240, "the first rows")
    proc.send_signal(signal.SIGINT)
    output, _ = proc.communicate(timeout=120)
    assert proc.returncode == 130, output
    first = dataset.finished_ids(out / "runs")
    planned = set(C.plan_runs(C.load_campaign(cfg)))
    assert 2 <= len(first) < len(planned)
    done = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
    assert f"{len(first)} already done" in done.stdout
    ids = dataset.read_table(out / "runs").column("run_id").to_pylist()
    raw = sum(len(pq.read_table(p, columns=["run_id"])) for p in dataset.parts(out / "runs"))
    assert sorted(ids) == sorted(planned) and raw == len(planned)
