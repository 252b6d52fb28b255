"""scripts/replay.py (= aprmpc replay) end to end: files out, one-line errors with exit code
2 for bad input, clean Ctrl-C of the server."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from aprmpc import RunRecord, load_record, save_record

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "replay.py"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def make_record(robot: str = "three_link", nq: int = 3, T: float = 1.0, Ts: float = 0.01,
                controller: str = "test") -> RunRecord:
    t = np.arange(round(T / Ts)) * Ts
    amp = np.linspace(0.6, 0.3, nq)
    q_ref = amp * np.sin(np.pi * t)[:, None]
    q = amp * np.sin(np.pi * (t[:, None] - 0.1))
    v = np.gradient(q, Ts, axis=0)
    n = len(t)
    zeros = np.zeros((n, nq))
    u = 40 * np.sin(np.pi * t)[:, None] * np.ones(nq)
    return RunRecord(
        t=t, x=np.hstack([q, v]), x_true=np.hstack([q, v]), u=u, u_applied=u.copy(),
        q_ref=q_ref, v_ref=zeros, a_ref=zeros, disturbance=zeros, step_time=np.zeros(n),
        qp_status=np.zeros(n, int), qp_iter=np.zeros(n, int), fallback=np.zeros(n, bool),
        pred_error=np.full(n, np.nan), pred_error_nominal=np.full(n, np.nan),
        meta={"robot": robot, "controller": controller, "scenario": "sine"},
    )


def run_script(*args, timeout=180) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT,
                          stdin=subprocess.DEVNULL)


def assert_one_line_error(res: subprocess.CompletedProcess, *needles: str) -> None:
    assert res.returncode == 2, (res.returncode, res.stderr)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr
    assert "Traceback" not in res.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]


@pytest.fixture
def saved(tmp_path) -> Path:
    return save_record(make_record(), tmp_path / "run")


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_html_and_plot_are_written(saved, tmp_path):
    html, png = tmp_path / "out" / "replay.html", tmp_path / "out" / "replay.png"
    res = run_script(saved, "--html", html, "--plot", png, "--speed", "2")
    assert res.returncode == 0, res.stderr
    text = html.read_text(encoding="utf-8")
    assert "MeshCat.Viewer" in text and "<script src" not in text.lower()
    assert png.read_bytes()[:8] == PNG_SIGNATURE and png.stat().st_size > 10_000
    assert sorted(p.name for p in html.parent.iterdir()) == ["replay.html", "replay.png"]


def test_compare_writes_both_runs(tmp_path):
    a = save_record(make_record(controller="mpc"), tmp_path / "a")
    b = save_record(make_record(controller="rampc"), tmp_path / "b")
    html, png = tmp_path / "cmp.html", tmp_path / "cmp.png"
    res = run_script(a, "--compare", b, "--html", html, "--plot", png)
    assert res.returncode == 0, res.stderr
    text = html.read_text(encoding="utf-8")
    assert "mpc vs rampc" in text  # the page title names both runs
    assert png.read_bytes()[:8] == PNG_SIGNATURE


def test_no_serve_only_checks_the_record(saved):
    res = run_script(saved, "--no-serve")
    assert res.returncode == 0, res.stderr
    assert res.stderr.strip() == ""


def test_damaged_record_exits_with_one_line(saved, tmp_path):
    chunk = saved / "chunk-000000.npz"
    with open(chunk, "r+b") as fh:
        fh.truncate(chunk.stat().st_size // 2)
    res = run_script(saved, "--html", tmp_path / "x.html")
    assert_one_line_error(res, str(chunk))
    assert not (tmp_path / "x.html").exists()


def test_version_1_record_file_still_replays(tmp_path):
    """A single-file record of aprmpc 0.1 (format version 1) is still read."""
    import io
    import json

    rec = make_record()
    meta = {"format": "aprmpc-run", "format_version": 1, **rec.meta}
    buf = io.BytesIO()
    np.savez_compressed(buf, **rec.arrays(),
                        _meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8))
    old = tmp_path / "old.npz"
    old.write_bytes(buf.getvalue())
    res = run_script(old, "--plot", tmp_path / "old.png")
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "old.png").read_bytes()[:8] == PNG_SIGNATURE


def test_missing_record_exits_with_one_line(tmp_path):
    res = run_script(tmp_path / "absent.npz", "--plot", tmp_path / "x.png")
    assert_one_line_error(res, "absent.npz")


def test_unknown_robot_exits_with_one_line(tmp_path):
    path = save_record(make_record(robot="no_such_robot"), tmp_path / "r")
    res = run_script(path, "--html", tmp_path / "x.html")
    assert_one_line_error(res, "no_such_robot")


def test_help_uses_module_docstring():
    res = run_script("--help")
    assert res.returncode == 0
    assert "Replay saved run records" in res.stdout and "--compare" in res.stdout


def _server_children(parent: int) -> set[int]:
    """Processes started by ``parent`` that run aprmpc's meshcat server."""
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


def test_live_server_stops_on_ctrl_c(saved):
    proc = subprocess.Popen([sys.executable, str(SCRIPT), str(saved)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=ROOT, stdin=subprocess.DEVNULL)
    try:
        url = None
        deadline = time.monotonic() + 120
        while url is None and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            m = re.search(r"(http://127\.0\.0\.1:(\d+)/static/)", line)
            if m:
                url, port = m.group(1), int(m.group(2))
        assert url is not None, proc.stderr.read() if proc.poll() is not None else "no URL"
        with socket.socket() as s:
            s.settimeout(5)
            assert s.connect_ex(("127.0.0.1", port)) == 0  # it serves
        servers = _server_children(proc.pid)
        assert len(servers) == 1, servers
        proc.send_signal(signal.SIGINT)  # what Ctrl-C sends
        _out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    with socket.socket() as s:
        s.settimeout(2)
        assert s.connect_ex(("127.0.0.1", port)) != 0
    for pid in servers:
        assert not Path(f"/proc/{pid}").exists(), "the meshcat server outlived the script"


def test_saved_record_is_untouched_by_the_script(saved, tmp_path):
    before = _files(saved)
    res = run_script(saved, "--html", tmp_path / "p.html")
    assert res.returncode == 0, res.stderr
    assert _files(saved) == before
    assert load_record(saved).meta["controller"] == "test"
    assert not os.path.exists(tmp_path / "p.html.tmp")
