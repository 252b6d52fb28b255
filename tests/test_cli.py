"""The ``aprmpc`` command: dispatch, --version, plain --help, exit codes, verbosity."""

from __future__ import annotations

import importlib
import importlib.util
import os
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

import aprmpc
from aprmpc.cli import main as cli_main

BIN = Path(sys.executable).parent
RST = ("``", "::", ":func:", ":class:", ":mod:", ":meth:", ".. math")


def aprmpc_cmd(*args, cwd=None, timeout=300, env=None) -> subprocess.CompletedProcess:
    """The installed console command ``aprmpc`` (from the test interpreter's venv)."""
    exe = BIN / "aprmpc"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "aprmpc.cli.main"]
    return subprocess.run([*cmd, *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=cwd, stdin=subprocess.DEVNULL, env=env)


def test_console_command_is_installed():
    """pip install puts an ``aprmpc`` executable beside the interpreter."""
    assert (BIN / "aprmpc").exists(), "run pip install -e . (the [project.scripts] entry)"


def test_version_is_the_package_version(tmp_path):
    """``aprmpc --version`` prints the version of the installed distribution."""
    res = aprmpc_cmd("--version", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == f"aprmpc {aprmpc.__version__}"
    assert metadata.version("aprmpc") == aprmpc.__version__


def test_help_lists_every_command(capsys):
    """``aprmpc --help`` names every subcommand; without a command it exits 2."""
    assert cli_main.main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in cli_main.COMMANDS:
        assert name in out
    assert cli_main.main([]) == 2


def test_unknown_command_and_option_exit_2(capsys):
    """An unknown command or option before it is a usage error (2), on one line."""
    assert cli_main.main(["trak"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown command 'trak'" in err[0] and "track" in err[0]
    assert cli_main.main(["--frobnicate", "track"]) == 2
    assert "--frobnicate" in capsys.readouterr().err


def test_missing_subcommand_module_is_not_available(monkeypatch, capsys):
    """A command whose module is not installed says so and exits 2."""
    monkeypatch.setitem(cli_main.COMMANDS, "campaign",
                        ("aprmpc.cli.no_such_module", "a command that is not there"))
    assert cli_main.main(["campaign", "--runs", "3"]) == 2
    err = capsys.readouterr().err
    assert "not available in this version" in err and "Traceback" not in err


def test_campaign_routes_to_its_module(capsys):
    """``aprmpc campaign`` runs aprmpc.cli.campaign when it exists, else exits 2 saying
    it is not available."""
    code = cli_main.main(["campaign", "--help"])
    if importlib.util.find_spec("aprmpc.cli.campaign") is None:
        assert code == 2 and "not available" in capsys.readouterr().err
    else:
        assert code == 0


@pytest.mark.parametrize("name", [n for n in cli_main.COMMANDS if n != "campaign"])
def test_subcommand_help_is_plain_text(name, capsys):
    """Every subcommand's --help exits 0 with plain text (no reST markup), its options,
    examples and the exit codes."""
    module = importlib.import_module(cli_main.COMMANDS[name][0])
    assert module.main(["--help"]) == 0
    out = capsys.readouterr().out
    assert f"aprmpc {name}" in out and "examples:" in out and "Exit codes" in out
    assert "-q, --quiet" in out and "-v, --verbose" in out
    for mark in RST:
        assert mark not in out, mark
    assert isinstance(module.build_parser().format_help(), str)


def test_quiet_and_verbose(tmp_path):
    """-q prints nothing on a successful run; -v reports each chunk as it is written."""
    base = ("track", "--controller", "ctc", "--scenario", "nominal", "--duration", "0.5",
            "--chunk-samples", "20", "--out", tmp_path)
    quiet = aprmpc_cmd("-q", *base, cwd=tmp_path)
    assert quiet.returncode == 0 and quiet.stdout == "" and quiet.stderr == ""
    loud = aprmpc_cmd(*base, "-v", cwd=tmp_path)
    assert loud.returncode == 0, loud.stderr
    assert "50 of 50 samples (3 chunks) written" in loud.stderr
    assert "RMSE [rad]" in loud.stdout


def test_failed_run_exits_1_and_keeps_its_record(tmp_path):
    """A run whose plant fails mid-way (a user's disturbance model that raises at 0.5 s,
    reached by the RK4 stages of the sample from 0.49 s) exits 1, says why on one line,
    and keeps the record of the 49 samples before the failure."""
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parent)}
    res = aprmpc_cmd("track", "--controller", "ctc", "--duration", "2", "--chunk-samples",
                     "16", "--set",
                     'plant.disturbance={factory="_exploding:ExplodingDisturbance", t_fail=0.5}',
                     "--out", tmp_path, "--name", "bad", cwd=tmp_path, env=env)
    assert res.returncode == 1, (res.returncode, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "the run did not complete: failed at t = 0.490 s" in lines[0]
    assert "disturbance model broke" in lines[0]
    rec = aprmpc.load_record(tmp_path / "bad")
    assert rec.meta["status"].startswith("failed") and len(rec) == 49
    assert rec.meta["metrics"]["samples"] == 49


@pytest.mark.parametrize(("command", "args", "needle"), [
    ("bench", ("--controllers", "pid,lqg"), "lqg"),
    ("bench", ("--duration", "-1"), "--duration"),
    ("bench", ("--warmup", "-2"), "--warmup"),
    ("bench", ("--duration", "0.05", "--warmup", "10"), "--warmup"),
    ("bench", ("--set", "controller.nope=1", "--controllers", "ctc"), "--set controller.nope"),
    ("reproduce", ("--workers", "-1"), "--workers"),
    ("reproduce", ("--workers", "1", "--scheduler", "tcp://127.0.0.1:1"), "--scheduler"),
    ("reproduce", ("--duration", "0.01"), "--duration"),
    ("reproduce", ("--seed", "-1"), "--seed"),
    ("reproduce", ("--regenerate", "--out", "nowhere"), "results.json"),
    ("replay", ("nowhere",), "nowhere"),
    ("replay", ("nowhere", "--speed", "0"), "--speed"),
])
def test_bad_options_of_the_other_commands(command, args, needle, tmp_path, capsys,
                                           monkeypatch):
    """bench, reproduce and replay refuse bad options with exit 2 and one line naming it."""
    monkeypatch.chdir(tmp_path)
    module = importlib.import_module(cli_main.COMMANDS[command][0])
    assert module.main(list(args)) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"aprmpc {command}: error:"), lines
    assert needle in lines[0], lines[0]


def test_bench_reports_every_controller(tmp_path, capsys):
    """aprmpc bench times each controller asked for and writes the JSON with the machine
    header (the numbers themselves are the machine's, not checked here)."""
    import json

    from aprmpc.cli import bench

    out = tmp_path / "bench.json"
    assert bench.main(["--controllers", "ctc,pid", "--duration", "0.3", "--json",
                       str(out)]) == 0
    data = json.loads(out.read_text())
    assert [r["controller"] for r in data["results"]] == ["ctc", "pid"]
    assert all(r["status"] == "complete" and r["samples"] == 30 for r in data["results"])
    assert {"cpu", "cores", "date", "versions"} <= set(data["machine"])
    assert "median" in capsys.readouterr().out


def test_import_aprmpc_does_not_start_the_viewer_stack():
    """``import aprmpc`` (and the CLI dispatcher) import neither meshcat nor zmq, tornado,
    umsgpack: the replay's dependencies load only when a replay is made."""
    code = ("import sys, aprmpc, aprmpc.cli.main, aprmpc.cli.track\n"
            "print([m for m in ('meshcat', 'zmq', 'tornado', 'umsgpack') if m in sys.modules])")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "[]"
