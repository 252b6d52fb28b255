"""scripts/reproduce_paper.py (= aprmpc reproduce): the --quick run's files, and markdown
generated from the JSON by aprmpc.paper."""

from __future__ import annotations

import copy
import csv
import dataclasses
import json
import math
import re
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from aprmpc.control.condensed_qp import QPSettings
from aprmpc.control.mpc import MPCSettings
from aprmpc.paper import experiments as paper

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "scripts" / "reproduce_paper.py"
DOC = ROOT / "docs" / "REPRODUCTION.md"
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"

TABLE_COLUMNS = {
    "table2": ["controller", "lambda", "joint", "paper_rmse", "ours_rmse_tail",
               "ours_rmse_whole", "ratio_tail_to_paper"],
    "table2_disturbed": ["controller", "lambda", "joint", "ours_rmse_tail", "ours_rmse_whole"],
    "sec53": ["controller", "paper_bounds", "paper_max_abs", "ours_min", "ours_max",
              "ours_max_abs", "ours_min_tail", "ours_max_tail", "ours_max_abs_tail"],
    "table3": ["controller", "paper_rmse", "ours_rmse_tail", "ours_rmse_whole", "paper_iafv",
               "ours_iafv_whole", "ours_iafv_tail", "paper_mean_du", "ours_mean_du"],
    "table3_extended": ["scenario", "controller", "paper_rmse", "ours_rmse_tail",
                        "ours_rmse_whole", "ours_max_abs_tail", "paper_iafv",
                        "ours_iafv_whole", "qp_failures", "terminal_relaxations",
                        "constraint_violations", "step_time_median_us"],
    "sensitivity": ["mass_factor", "disturbance_scale",
                    *[f"rmse_tail_{c}" for c in paper.GRID_CONTROLLERS], "ranking_rmse_tail",
                    *[f"iafv_{c}" for c in paper.GRID_CONTROLLERS], "ranking_iafv"],
}
FIGURES = ("fig4", "fig4_disturbed", "fig5", "fig6", "fig7", "fig8", "fig9", "fig10",
           "fig_errors_all_nominal", "fig_errors_all_disturbed", "fig_sensitivity",
           "fig_sensitivity_ranking")


def load_script():
    """The reproduction's rendering functions (moved from the script into aprmpc.paper)."""
    from aprmpc.paper import render, tables, verdicts

    return types.SimpleNamespace(
        BLOCKS=render.BLOCKS, render_blocks=render.render_blocks,
        extract_block=render.extract_block, fill_markers=render.fill_markers,
        build_tables=tables.build_tables, build_verdicts=verdicts.build_verdicts)


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("repro")
    res = subprocess.run([sys.executable, str(SCRIPT), "--quick", "--out", str(out),
                          "--no-docs"], capture_output=True, text=True, timeout=150, cwd=ROOT,
                         stdin=subprocess.DEVNULL)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert re.search(r"\[\s*\d+/\d+\] table2", res.stdout), res.stdout[:2000]
    return out


@pytest.fixture(scope="module")
def script():
    return load_script()


def _reject_constant(name):
    raise ValueError(f"non-finite constant {name} in results.json")


def _numbers(obj):
    if isinstance(obj, bool):
        return
    if isinstance(obj, (int, float)):
        yield obj
    elif isinstance(obj, dict):
        for v in obj.values():
            yield from _numbers(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from _numbers(v)


def test_quick_run_files(quick_run):
    out = quick_run
    for name in ("settings.json", "results.json", "REPORT.md"):
        assert (out / name).is_file(), name
    results = json.loads((out / "results.json").read_text(), parse_constant=_reject_constant)
    nums = list(_numbers(results))
    assert len(nums) > 500
    assert all(math.isfinite(x) for x in nums)
    assert results["meta"]["quick"] is True
    assert not results["meta"]["failed_runs"]
    # every table as CSV (with its columns) and markdown
    for name, cols in TABLE_COLUMNS.items():
        with open(out / f"{name}.csv", newline="") as fh:
            rows = list(csv.reader(fh))
        assert rows[0] == cols, name
        assert len(rows) > 1 and all(len(r) == len(cols) for r in rows)
        assert (out / f"{name}.md").read_text().count("\n|") >= len(rows)
    with open(out / "table2.csv", newline="") as fh:
        t2 = list(csv.DictReader(fh))
    law = paper.CONTROLLER_LABELS[paper.PAPER_LAW]
    assert {float(r["lambda"]) for r in t2 if r["controller"] == law} == set(paper.LAMBDAS)
    assert [r["lambda"] for r in t2 if r["controller"] != law] == ["", "", ""]  # the default
    assert all(float(r["ours_rmse_tail"]) > 0 for r in t2)
    assert {r["paper_rmse"] for r in t2 if r["lambda"] == "0.01"} == {
        repr(v) for v in paper.PAPER_RESULTS["table2"][0.01]}
    # settings: given and chosen, written into the report's top
    settings = json.loads((out / "settings.json").read_text())
    assert settings["given"]["Ts_s"] == paper.TS and settings["given"]["Np"] == paper.NP
    assert settings["chosen"]["mpc"]["q_weight"] == paper.MPC_OPTIONS["q_weight"]
    report = (out / "REPORT.md").read_text()
    assert report.index("GENERATED: settings") < report.index("GENERATED: table2")
    # figures: valid, non-blank PNGs, with their data
    assert set(results["figures"]) == set(FIGURES)
    for name in FIGURES:
        path = out / f"{name}.png"
        assert path.read_bytes()[:8] == PNG_SIGNATURE
        with Image.open(path) as im:
            im.verify()
        with Image.open(path) as im:
            assert im.size[0] >= 600 and im.size[1] >= 300
            assert np.asarray(im.convert("L")).std() > 5
        assert (out / results["figures"][name]["data"]).is_file()
    assert any((out / "records").glob("*/meta.json"))  # run records (folders)


def test_markdown_is_generated_from_json(quick_run, script):
    out = quick_run
    results = json.loads((out / "results.json").read_text())
    report = (out / "REPORT.md").read_text()
    blocks = script.render_blocks(results)
    assert set(blocks) == set(script.BLOCKS)
    for name, body in blocks.items():
        assert script.extract_block(report, name) == body, name
        if name in TABLE_COLUMNS:
            assert (out / f"{name}.md").read_text().strip() == body.strip()
    # change one number of the JSON: the table, and the verdict built on it, follow
    changed = copy.deepcopy(results)
    key = next(k for k, r in changed["runs"].items() if r["controller"] == paper.PAPER_LAW
               and r["scenario"]["name"] == "nominal" and r["lam"] == 0.5)
    changed["runs"][key]["metrics"]["rmse_tail_per_joint"][0] = 1.234e-9
    new = script.render_blocks(changed)
    assert new["table2"] != blocks["table2"]
    assert "| APRMPC (paper's law) | 0.5 | 1 | 8.74e-04 | 1.23e-09 |" in new["table2"]
    assert "1.23e-09" not in blocks["table2"]
    claim = "λ = 0.01 gives the lowest RMSE on every joint, no disturbance"
    v = next(v for v in script.build_verdicts(script.build_tables(changed))
             if v["claim"] == claim and v["metric"] == "RMSE tail")
    assert v["holds"] is False and "λ=0.5 1.234e-09" in v["evidence"]
    assert new["settings"] == blocks["settings"]
    # the markers are rewritten in place, prose kept; missing markers are an error
    doc = ("intro\n<!-- BEGIN GENERATED: table2 -->\nold\n<!-- END GENERATED: table2 -->\n"
           "outro\n")
    filled = script.fill_markers(doc, {"table2": new["table2"]})
    assert filled.startswith("intro\n") and filled.endswith("outro\n")
    assert script.extract_block(filled, "table2") == new["table2"]
    with pytest.raises(ValueError, match="table3"):
        script.fill_markers(doc, {"table3": "x"})
    # --regenerate rewrites the tables from results.json alone
    (out / "table2.md").write_text("stale\n")
    res = subprocess.run([sys.executable, str(SCRIPT), "--regenerate", "--out", str(out),
                          "--no-docs"], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    assert (out / "table2.md").read_text().strip() == blocks["table2"].strip()


def test_docs_markers_and_prose_numbers(script):
    """docs/REPRODUCTION.md has every generated block, and its prose quotes no number in
    scientific notation that the generated blocks do not contain."""
    text = DOC.read_text()
    for name in script.BLOCKS:
        script.extract_block(text, name)
    generated = "\n".join(script.extract_block(text, n) for n in script.BLOCKS)
    prose = text
    for name in script.BLOCKS:
        prose = prose.replace(script.extract_block(text, name), "")
    sci = r"\d+(?:\.\d+)?(?:e[-+]?\d+|\s*[×x]\s*10\^?[-−]?\d+)"

    def value(tok):
        m = re.match(r"(\d+(?:\.\d+)?)\s*[×x]\s*10\^?([-−]?\d+)", tok)
        return float(m.group(1)) * 10 ** int(m.group(2).replace("−", "-")) if m else float(tok)

    have = [value(t) for t in re.findall(sci, generated)]
    for tok in re.findall(sci, prose):
        x = value(tok)
        assert any(math.isclose(x, y, rel_tol=5e-3) for y in have), tok


def test_paper_settings_are_complete():
    """Every MPC field and the QP's accuracy are written down in aprmpc/paper/experiments.py."""
    mpc_fields = {f.name for f in dataclasses.fields(MPCSettings)} - {"qp", "backend"}
    assert mpc_fields == set(paper.MPC_OPTIONS)
    assert paper.MPC_OPTIONS["Np"] == 10 and paper.MPC_OPTIONS["lam"] == 0.01  # the paper's
    # the solver's accuracy is chosen; its exact speed-ups follow the library's defaults
    assert set(paper.QP_OPTIONS) <= {f.name for f in dataclasses.fields(QPSettings)}
    assert {"eps_abs", "max_iter"} <= set(paper.QP_OPTIONS)
    import aprmpc

    robot = aprmpc.load_robot(paper.ROBOT)
    assert paper.FAIR_PID_BANDWIDTH <= paper.fair_pid_bandwidth_bound(
        robot, aprmpc.PaperReference())
    peak = paper.reference_peak_torque(robot, aprmpc.PaperReference(),
                                       max(paper.GRID["mass_factor"]))
    assert np.all(peak < robot.tau_max)
    keys = [s.key for lst in paper.main_specs().values() for s in lst]
    # Table 2: 3 λ of the paper's law + the default APRMPC, per scenario; §5.3/Table 3: 7
    # controllers per scenario, of which the paper's law at λ = 0.01 and the default APRMPC
    # are Table 2's runs
    assert len(set(keys)) == 4 + 4 + 7 + 7 - 4


def test_controllers_of_the_reproduction_are_what_the_settings_say():
    """Each controller of the reproduction is built with the settings it claims: APRMPC with
    the physical estimator and the written-out W, its paper-law variant with eq. 16 and the
    run's λ, MPC without estimator and tube, offset-free MPC with the bias alone."""
    import aprmpc
    from aprmpc.control.estimator import GradientEstimator

    robot, ref = aprmpc.load_robot(paper.ROBOT), aprmpc.PaperReference()

    def build(name, lam=None):
        return aprmpc.make_controller(paper.FACTORY[name], robot, ref, paper.TS,
                                      **paper.controller_options(name, lam))

    a = build("aprmpc")
    assert a.cfg.estimator == "physical" and a.cfg.tube and a.inertial is not None
    assert np.allclose(a.a_bar, paper.W_BOUND)
    law = build(paper.PAPER_LAW, 0.5)
    assert law.cfg.estimator == "paper" and law.cfg.lam == 0.5
    assert isinstance(law.estimator, GradientEstimator) and law.inertial is None
    m, o = build("mpc"), build("ofmpc")
    assert (m.cfg.estimator, m.cfg.tube, m.estimator, m.inertial) == ("none", False, None, None)
    assert (o.cfg.estimator, o.cfg.tube) == ("bias", False) and o.inertial.block is None
    assert type(m).__name__ == "LinearMPC" and type(o).__name__ == "OffsetFreeMPC"
    with pytest.raises(ValueError, match="lam applies"):
        paper.controller_options("aprmpc", 0.1)


def test_a_setting_that_leaves_the_library_default_is_reported(monkeypatch):
    """settings.json lists every MPC field whose value is not the library's default."""
    import aprmpc

    robot = aprmpc.load_robot(paper.ROBOT)
    monkeypatch.setitem(paper.MPC_OPTIONS, "r_weight", 1.2345e-4)
    monkeypatch.setitem(paper.MPC_OPTIONS, "w_bound", (1.0, 1.0, 1.0))
    diff = paper.library_default_differences(robot)
    assert diff["r_weight"]["reproduction"] == 1.2345e-4
    assert diff["w_bound"]["reproduction"] == [1.0, 1.0, 1.0]
    assert paper.settings(robot, aprmpc.PaperReference())["derived"][
        "library_default_differences"] == diff


def test_an_interrupted_reproduction_resumes_where_it_stopped(tmp_path):
    """SIGINT the --quick reproduction (on a one-worker LocalCluster) once a few runs are
    in its dataset: it exits 130 keeping them; the same command again runs only the rest,
    says how many it took over, and every run has exactly one row."""
    import signal
    import time

    import pyarrow.parquet as pq

    from aprmpc.campaign import dataset

    out = tmp_path / "out"
    cmd = [sys.executable, str(SCRIPT), "--quick", "--no-grid", "--out", str(out),
           "--no-docs", "--workers", "1"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, stdin=subprocess.DEVNULL)

    def rows():
        folders = list((out / "runs").glob("*/"))
        return dataset.finished_ids(folders[0]) if folders else set()

    end = time.monotonic() + 240
    while len(rows()) < 3 and time.monotonic() < end and proc.poll() is None:
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    output, _ = proc.communicate(timeout=120)
    assert proc.returncode == 130, output
    assert "run the same command again to resume" in output
    first = rows()
    n = len({s.key for lst in paper.main_specs(paper.QUICK["duration"]).values() for s in lst})
    assert 3 <= len(first) < n, (len(first), n)
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300,
                          stdin=subprocess.DEVNULL)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert f"resume: {len(first)} of {n} runs already in" in done.stdout
    folder = next((out / "runs").glob("*/"))
    raw = sum(len(pq.read_table(p, columns=["run_id"])) for p in dataset.parts(folder))
    assert raw == n and rows() >= first
    results = json.loads((out / "results.json").read_text())
    assert results["meta"]["n_runs"] == n and results["meta"]["resumed_runs"] == len(first)
    assert not results["meta"]["failed_runs"]
    assert all((out / f"{name}.png").is_file() for name in FIGURES[:10])
