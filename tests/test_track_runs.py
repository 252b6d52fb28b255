"""``aprmpc track`` runs end to end: configuration files and --set, exact reruns from a
record, records that survive SIGKILL with bounded memory, Ctrl-C, a dying replay server."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import aprmpc
from aprmpc.records.format import chunk_name

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

BIN = Path(sys.executable).parent


def _cmd() -> list[str]:
    exe = BIN / "aprmpc"
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "aprmpc.cli.main"]


def track(*args, cwd, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run([*_cmd(), "track", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd, stdin=subprocess.DEVNULL)


def start(*args, cwd) -> subprocess.Popen:
    return subprocess.Popen([*_cmd(), "track", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=cwd,
                            stdin=subprocess.DEVNULL)


def wait_for_chunks(folder: Path, n: int, proc: subprocess.Popen, timeout: float = 120) -> int:
    """Wait until ``folder`` holds at least ``n`` chunk files; returns how many it has."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        count = len(list(folder.glob("chunk-*.npz"))) if folder.is_dir() else 0
        if count >= n:
            return count
        if proc.poll() is not None:
            raise AssertionError(f"track exited early: {proc.communicate()}")
        time.sleep(0.02)
    raise AssertionError(f"no {n} chunks in {folder} within {timeout} s")


def rss_bytes(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise AssertionError("no VmRSS")


def test_config_file_flags_and_set_are_layered(tmp_path):
    """A TOML file, a flag and --set reach the run in that order, and the record holds the
    resolved configuration; --print-config prints the same configuration as TOML."""
    (tmp_path / "run.toml").write_text(
        'duration = 0.5\nseed = 2\n[controller]\nname = "mpc"\nNp = 8\n'
        '[plant]\nviscous = 1.0\npayload_mass = 0.5\n[scenario]\nname = "peer_task"\n')
    args = ("--config", "run.toml", "--Np", "7", "--set", "controller.Np=9",
            "--set", "controller.qp.eps_abs=1e-7", "--out", "runs", "--name", "cfg")
    res = track(*args, cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    cfg = aprmpc.open_record(tmp_path / "runs" / "cfg").meta["config"]
    assert cfg["controller"]["name"] == "mpc" and cfg["controller"]["Np"] == 9
    assert cfg["controller"]["qp"]["eps_abs"] == 1e-7 and cfg["controller"]["estimator"] == "none"
    assert cfg["plant"]["viscous"] == 1.0 and cfg["plant"]["payload_mass"] == 0.5
    assert cfg["scenario"]["name"] == "peer_task" and cfg["seed"] == 2
    assert cfg["duration"] == 0.5
    printed = track(*args, "--print-config", cwd=tmp_path)
    assert printed.returncode == 0, printed.stderr
    assert tomllib.loads(printed.stdout) == json.loads(json.dumps(cfg), parse_constant=float) \
        or _same_config(tomllib.loads(printed.stdout), cfg)


def _same_config(toml_doc: dict, cfg: dict) -> bool:
    """TOML has no null: the printed configuration equals ``cfg`` without its None values."""
    def drop_none(d):
        return {k: drop_none(v) if isinstance(v, dict) else v for k, v in d.items()
                if v is not None}
    return toml_doc == drop_none(cfg)


def test_rerun_from_a_record_reproduces_the_torques_exactly(tmp_path):
    """APRMPC on the disturbed plant with options set by --set, rerun from its record in a
    new process, applies the same torques and reaches the same states to round-off.

    Not bit for bit: ProxQP's and OpenBLAS's SIMD kernels take alignment-dependent paths, and
    the CI machine gave last-bit differences (1e-13 relative) between two processes."""
    first = track("--controller", "aprmpc", "--duration", "1.0", "--seed", "3",
                  "--set", "controller.bias_bandwidth=12", "--set", "plant.payload_mass=1.5",
                  "--set", "scenario.mass_factor=1.3", "--out", "runs", "--name", "orig",
                  "--json", "orig.json", cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    again = track("--from-record", "runs/orig", "--out", "runs", "--name", "rerun",
                  "--json", "rerun.json", cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    a = aprmpc.load_record(tmp_path / "runs" / "orig")
    b = aprmpc.load_record(tmp_path / "runs" / "rerun")
    assert len(a) == len(b) == 100
    for name, x, y in (("u", a.u, b.u), ("x_true", a.x_true, b.x_true),
                       ("bias_estimate", a.extras["bias_estimate"], b.extras["bias_estimate"]),
                       ("mass_estimate", a.extras["mass_estimate"], b.extras["mass_estimate"])):
        scale = float(np.max(np.abs(x))) + 1e-12
        assert np.max(np.abs(x - y)) <= 1e-8 * scale, name
    assert a.meta["config"] == b.meta["config"]
    assert a.meta["config"]["controller"]["bias_bandwidth"] == 12
    assert a.meta["versions"]["aprmpc"] == aprmpc.__version__
    summary = json.loads((tmp_path / "orig.json").read_text())
    assert summary["rmse"] == a.meta["metrics"]["rmse"] and summary["config"] == a.meta["config"]


def test_rerun_beside_its_source_does_not_overwrite_it(tmp_path):
    """--from-record into the same folder and name writes NAME_rerun instead."""
    assert track("--controller", "ctc", "--duration", "0.3", "--out", "runs", "--name", "r",
                 cwd=tmp_path).returncode == 0
    before = {p.name: p.read_bytes() for p in (tmp_path / "runs" / "r").iterdir()}
    res = track("--from-record", "runs/r", "--out", "runs", "--name", "r", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert {p.name: p.read_bytes() for p in (tmp_path / "runs" / "r").iterdir()} == before
    assert (tmp_path / "runs" / "r_rerun" / "meta.json").is_file()


def test_record_of_version_1_cannot_be_rerun(tmp_path):
    """--from-record of a record without a configuration is a usage error naming it."""
    from test_record import make_record

    path = aprmpc.save_record(make_record(n=5), tmp_path / "old")
    res = track("--from-record", path, cwd=tmp_path)
    assert res.returncode == 2 and "holds no run configuration" in res.stderr
    assert str(path) in res.stderr


def test_sigkill_keeps_every_finished_chunk_with_bounded_memory(tmp_path):
    """A run of 1e9 s (1e11 samples: 28 TiB in memory at once) streams its record: after
    30 chunks the process holds no more memory than after 5, and SIGKILL leaves a
    record readable up to its last chunk, still holding its configuration."""
    folder = tmp_path / "runs" / "long"
    proc = start("--controller", "ctc", "--scenario", "nominal", "--duration", "1e9",
                 "--chunk-samples", "100", "--out", "runs", "--name", "long", "-q",
                 cwd=tmp_path)
    try:
        wait_for_chunks(folder, 5, proc)
        early = rss_bytes(proc.pid)
        wait_for_chunks(folder, 30, proc)
        late = rss_bytes(proc.pid)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert late - early < 8 * 2**20, (early, late)
    assert late < 600 * 2**20
    n_chunks = len(list(folder.glob("chunk-*.npz")))
    rec = aprmpc.load_record(folder)
    assert len(rec) == 100 * n_chunks and n_chunks >= 30
    assert rec.meta["finalized"] is False and rec.meta["status"].startswith("incomplete")
    np.testing.assert_allclose(rec.t, 0.01 * np.arange(len(rec)), rtol=0, atol=1e-9)
    assert np.isfinite(rec.u).all() and np.isfinite(rec.x_true).all()
    assert rec.meta["config"]["duration"] == 1e9
    check = track("--from-record", folder, "--duration", "1", "--check", cwd=tmp_path)
    assert check.returncode == 0, check.stderr


def test_ctrl_c_finalises_the_record_and_exits_130(tmp_path):
    """SIGINT (Ctrl-C) mid-run: exit code 130, the record finalised with status
    'interrupted ...' and its metrics, and the --json summary written."""
    folder = tmp_path / "runs" / "int"
    proc = start("--controller", "ctc", "--duration", "1e6", "--chunk-samples", "100",
                 "--out", "runs", "--name", "int", "--json", "int.json", cwd=tmp_path)
    try:
        wait_for_chunks(folder, 3, proc)
        proc.send_signal(signal.SIGINT)
        _out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    stored = aprmpc.open_record(folder)
    assert stored.finalized and stored.meta["status"].startswith("interrupted at t =")
    assert stored.meta["metrics"]["samples"] == stored.samples >= 300
    summary = json.loads((tmp_path / "int.json").read_text())
    assert summary["status"].startswith("interrupted") and summary["rmse"] > 0


def _server_children(parent: int) -> set[int]:
    pids = set()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmd = (entry / "cmdline").read_bytes()
        except (OSError, ValueError, IndexError):
            continue
        if ppid == parent and b"meshcat.servers.zmqserver" in cmd:
            pids.add(int(entry.name))
    return pids


def test_replay_notices_that_the_server_died(tmp_path):
    """track --replay serves the run; when the meshcat server dies the command says so and
    exits 1 instead of waiting forever."""
    proc = start("--controller", "ctc", "--duration", "0.5", "--no-record", "--replay",
                 cwd=tmp_path)
    try:
        url = None
        deadline = time.monotonic() + 120
        while url is None and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            m = re.search(r"replay at (http://127\.0\.0\.1:\d+/static/)", line)
            url = m.group(1) if m else None
        assert url is not None, proc.stderr.read() if proc.poll() is not None else "no URL"
        servers = _server_children(proc.pid)
        assert len(servers) == 1, servers
        for pid in servers:
            os.kill(pid, signal.SIGKILL)
        _out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 1, err
    assert "the meshcat server stopped" in err and "Traceback" not in err


@pytest.mark.parametrize(("args", "needle"), [
    (("--chunk-samples", "0"), "--chunk-samples"),
    (("--json", "."), "--json"),
    (("--name", "a/b"), "--name"),
    (("--set", "nonsense"), "key=value"),
    (("--config", "missing.toml"), "missing.toml"),
])
def test_output_and_configuration_options_are_checked(tmp_path, args, needle):
    res = track("--duration", "0.2", *args, cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0]
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


def test_out_folder_that_is_not_a_record_is_never_replaced(tmp_path):
    (tmp_path / "runs" / "x").mkdir(parents=True)
    (tmp_path / "runs" / "x" / "notes.txt").write_text("keep me")
    res = track("--duration", "0.2", "--name", "x", cwd=tmp_path)
    assert res.returncode == 2 and "not a run record folder" in res.stderr
    assert (tmp_path / "runs" / "x" / "notes.txt").read_text() == "keep me"
    assert not (tmp_path / "runs" / "x" / chunk_name(0)).exists()
