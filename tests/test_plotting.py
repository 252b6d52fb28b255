"""Figures of run records: layout, labels with units, valid PNG files written atomically."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from aprmpc import RunRecord
from aprmpc.viz.plotting import plot_record, plot_records

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def make_record(nq: int = 3, T: float = 2.0, Ts: float = 0.01, lag: float = 0.1,
                controller: str = "test") -> RunRecord:
    """q following a lagged sine of the reference, torques that saturate."""
    t = np.arange(round(T / Ts)) * Ts
    w = 2 * np.pi * 0.5
    amp = np.linspace(0.8, 0.4, nq)
    q_ref = amp * np.sin(w * t)[:, None]
    q = amp * np.sin(w * (t[:, None] - lag))
    v = np.gradient(q, Ts, axis=0)
    u = 80 * np.sin(w * t)[:, None] * np.ones(nq)
    n = len(t)
    zeros = np.zeros((n, nq))
    return RunRecord(
        t=t, x=np.hstack([q, v]), x_true=np.hstack([q, v]), u=u,
        u_applied=np.clip(u, -60, 60), q_ref=q_ref, v_ref=np.gradient(q_ref, Ts, axis=0),
        a_ref=zeros, disturbance=zeros, step_time=np.full(n, 1e-3),
        qp_status=np.zeros(n, int), qp_iter=np.zeros(n, int), fallback=np.zeros(n, bool),
        pred_error=np.full(n, np.nan), pred_error_nominal=np.full(n, np.nan),
        meta={"robot": "three_link", "controller": controller, "scenario": "sine"},
    )


def assert_valid_png(path, min_size=(400, 300)):
    assert path.is_file()
    data = path.read_bytes()
    assert len(data) > 0
    assert data[:8] == PNG_SIGNATURE
    with Image.open(path) as im:
        im.verify()
    with Image.open(path) as im:
        assert im.format == "PNG"
        assert im.size[0] >= min_size[0] and im.size[1] >= min_size[1]
        px = np.asarray(im.convert("L"))
    assert px.std() > 5  # not a blank canvas


def check_layout(fig, nq):
    axes = fig.axes
    assert len(axes) == nq * 3
    grid = np.array(axes).reshape(nq, 3)
    units = ("[rad]", "[rad]", "[N·m]")
    for j in range(nq):
        for col in range(3):
            ax = grid[j, col]
            ylabel = ax.get_ylabel()
            assert ylabel, (j, col)
            assert units[col] in ylabel, ylabel
            assert str(j + 1) in ylabel, ylabel
            assert ax.lines, "every axes has data"
    for col in range(3):
        assert grid[-1, col].get_xlabel() == "time [s]"
        assert grid[0, col].get_title()
        assert grid[0, col].get_legend() is not None
    return grid


@pytest.mark.parametrize("nq", [3, 7])
def test_plot_record_layout_and_png(tmp_path, nq):
    rec = make_record(nq=nq)
    path = tmp_path / "figs" / "run.png"  # the folder is created
    fig = plot_record(rec, path)
    grid = check_layout(fig, nq)
    # Column 0 draws q and the reference; their data are the record's.
    ydata = [line.get_ydata() for line in grid[0, 0].lines]
    assert any(np.allclose(y, rec.q_ref[:, 0]) for y in ydata)
    assert any(np.allclose(y, rec.q[:, 0]) for y in ydata)
    err = [line.get_ydata() for line in grid[1, 1].lines if len(line.get_ydata()) == len(rec)]
    assert any(np.allclose(y, rec.q[:, 1] - rec.q_ref[:, 1]) for y in err)
    assert "three_link" in fig.get_suptitle()
    assert_valid_png(path)
    assert sorted(p.name for p in path.parent.iterdir()) == ["run.png"]  # no temp file


def test_plot_record_without_path_returns_figure(tmp_path):
    fig = plot_record(make_record(), title="custom title")
    assert fig.get_suptitle() == "custom title"
    assert not list(tmp_path.iterdir())


def test_plot_records_overlays_runs(tmp_path):
    runs = {"mpc": make_record(lag=0.05, controller="mpc"),
            "rampc": make_record(lag=0.2, controller="rampc")}
    path = tmp_path / "compare.png"
    fig = plot_records(runs, path)
    grid = check_layout(fig, 3)
    labels = [t.get_text() for t in grid[0, 1].get_legend().get_texts()]
    assert labels == ["mpc", "rampc"]
    # One reference drawn (both runs share it) plus one q line per run.
    refs = [ln for ln in grid[0, 0].lines if ln.get_linestyle() == "--"]
    assert len(refs) == 1
    assert_valid_png(path)


def test_plot_records_rejects_mixed_robots(tmp_path):
    with pytest.raises(ValueError, match="joints"):
        plot_records({"a": make_record(nq=3), "b": make_record(nq=6)}, tmp_path / "x.png")
    with pytest.raises(ValueError):
        plot_records({}, tmp_path / "x.png")


def test_failed_write_keeps_previous_png(tmp_path, monkeypatch):
    path = tmp_path / "run.png"
    plot_record(make_record(), path)
    before = path.read_bytes()
    from matplotlib.figure import Figure

    def boom(self, *args, **kwargs):
        raise RuntimeError("no space left")

    monkeypatch.setattr(Figure, "savefig", boom)
    with pytest.raises(RuntimeError, match="no space left"):
        plot_record(make_record(lag=0.3), path)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.png"]


def test_import_aprmpc_loads_neither_matplotlib_nor_meshcat():
    code = ("import sys, aprmpc; "
            "bad = [m for m in ('matplotlib', 'meshcat') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr


@pytest.fixture(scope="module")
def payload_run():
    """APRMPC on the paper's arm picking up its payload at 3 s (4 s run), with the truth."""
    import aprmpc

    robot = aprmpc.load_robot("three_link")
    ctrl = aprmpc.APRMPC(robot, aprmpc.default_reference(robot))
    plant = aprmpc.Plant(robot, aprmpc.make_scenario("payload_pickup", robot).config)
    rec = aprmpc.run(ctrl, plant, 4.0)
    return rec, aprmpc.estimate_truth(ctrl, plant, rec.t)


def test_estimate_truth_is_the_payload_schedule(payload_run):
    rec, truth = payload_run
    assert truth.shape == (len(rec.t), 1)
    assert np.all(truth[rec.t < 2.999] == 0.0)
    np.testing.assert_allclose(truth[rec.t >= 3.001], 3.0)


def test_plot_estimate_writes_a_png_with_estimate_and_truth(payload_run, tmp_path):
    from aprmpc.viz.plotting import plot_estimate

    rec, truth = payload_run
    fig = plot_estimate(rec, truth, tmp_path / "estimate.png")
    assert (tmp_path / "estimate.png").read_bytes()[:8] == PNG_SIGNATURE
    (ax,) = fig.axes
    labels = [line.get_label() for line in ax.get_lines()]
    assert labels == ["payload: estimate", "payload: truth"]
    assert ax.get_ylabel() == "mass [kg]"
    np.testing.assert_allclose(ax.get_lines()[0].get_ydata(), rec.extras["mass_estimate"][:, 0])


def test_plot_estimate_refuses_a_record_without_an_estimate(payload_run):
    from aprmpc.viz.plotting import plot_estimate

    rec, truth = payload_run
    with pytest.raises(ValueError, match="mass_estimate"):
        plot_estimate(make_record())
    with pytest.raises(ValueError, match="truth must have shape"):
        plot_estimate(rec, truth[:-1])


def test_estimate_truth_of_adapted_links_and_refusal():
    import aprmpc

    robot = aprmpc.load_robot("three_link")
    ref = aprmpc.default_reference(robot)
    plant = aprmpc.Plant(robot, aprmpc.PlantConfig(mass_scale={3: 1.5}))
    truth = aprmpc.estimate_truth(aprmpc.APRMPC(robot, ref, adapt="last"), plant, [0.0, 1.0])
    np.testing.assert_allclose(truth, [[15.0], [15.0]])
    with pytest.raises(ValueError, match="physical"):
        aprmpc.estimate_truth(aprmpc.LinearMPC(robot, ref), plant, [0.0])
