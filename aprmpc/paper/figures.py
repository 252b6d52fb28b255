"""The reproduction's figures (PNG, with their data as CSV): Figures 4-10 and more."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from ..model.reference import PaperReference
from ..records.atomic import atomic_write, write_text
from . import experiments as paper
from .tables import column as _col

__all__ = ["make_figures", "plot_errors", "plot_ranking", "plot_sensitivity", "plot_torques",
           "plot_tracking"]

LABELS = paper.CONTROLLER_LABELS
#: one letter per grid controller in the ranking figure
SHORT = {"aprmpc": "A", "mpc": "M", "ofmpc": "O", "ctc": "C", "pid-fair": "F"}


def _figure(nrows: int, ncols: int, size):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.asarray(fig.subplots(nrows, ncols, squeeze=False))
    return fig, axes


def _save_png(fig, path: Path) -> None:
    atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=100))


def _series_csv(path: Path, t: np.ndarray, cols: dict[str, np.ndarray]) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    names = list(cols)
    w.writerow(["t", *names])
    data = np.column_stack([t, *[cols[n] for n in names]])
    for row in data:
        w.writerow([f"{v:.9g}" for v in row])
    write_text(path, buf.getvalue())


def _curve_stats(rec, tail_start: float) -> dict:
    e = rec.q - rec.q_ref
    tail = rec.t >= tail_start
    return {"error_min_per_joint": e.min(0).tolist(), "error_max_per_joint": e.max(0).tolist(),
            "rmse_per_joint": np.sqrt(np.mean(e**2, 0)).tolist(),
            "rmse_tail_per_joint": np.sqrt(np.mean(e[tail] ** 2, 0)).tolist(),
            "torque_min_per_joint": rec.u.min(0).tolist(),
            "torque_max_per_joint": rec.u.max(0).tolist()}


def plot_errors(records: dict, path: Path, title: str, tail_start: float) -> None:
    """Rows = joints; left: e = q − q_r [rad], right: |e| on a log scale [rad]."""
    nq = 3
    fig, axes = _figure(nq, 2, (13, 8.5))
    for i, (label, rec) in enumerate(records.items()):
        e = rec.q - rec.q_ref
        for j in range(nq):
            axes[j, 0].plot(rec.t, e[:, j], color=f"C{i}", lw=1.1, label=label)
            axes[j, 1].semilogy(rec.t, np.maximum(np.abs(e[:, j]), 1e-12), color=f"C{i}",
                                lw=0.9, label=label)
    floor = [1e-10] * nq  # log-axis bottom: the 1st percentile of |e| after t = 0
    for j in range(nq):
        lows = [np.percentile(np.abs((r.q - r.q_ref)[1:, j]), 1) for r in records.values()
                if len(r.t) > 1]
        floor[j] = max(1e-10, 0.5 * min(lows)) if lows else 1e-10
        axes[j, 1].set_ylim(bottom=floor[j])
    for j in range(nq):
        axes[j, 0].set_ylabel(f"e{j + 1} = q{j + 1} − q_r,{j + 1} [rad]")
        axes[j, 1].set_ylabel(f"|e{j + 1}| [rad], log scale")
        for ax in axes[j]:
            ax.grid(True, alpha=0.3)
            ax.axvspan(tail_start, rec.t[-1] + paper.TS, color="0.9", zorder=0)
            ax.set_xlabel("time [s]")
    axes[0, 0].set_title("tracking error (shaded: tail window)")
    axes[0, 1].set_title("absolute tracking error, log scale")
    axes[0, 0].legend(loc="best", fontsize="small")
    fig.suptitle(title)
    _save_png(fig, path)


def plot_tracking(records: dict, path: Path, title: str, tail_start: float) -> None:
    """Rows = joints: q and q_r [rad] against time (left) and a zoom on 0.2 s around the
    reference's first peak in the tail (right, the window marked on the left)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    nq = 3
    fig = Figure(figsize=(14, 9), layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.asarray(fig.subplots(nq, 2, squeeze=False, width_ratios=[3, 1.3]))
    first = next(iter(records.values()))
    t = first.t
    for j in range(nq):
        ax, zoom = axes[j]
        ax.plot(t, first.q_ref[:, j], "k--", lw=1.2, label="reference q_r")
        for i, (label, rec) in enumerate(records.items()):
            ax.plot(rec.t, rec.q[:, j], color=f"C{i}", lw=1.1, label=label)
        w = PaperReference.FREQUENCIES[j]
        k = math.ceil((w * tail_start - math.pi / 2) / (2 * math.pi))
        tc = (math.pi / 2 + 2 * math.pi * k) / w
        if tc > t[-1] - 0.1:
            tc = 0.5 * (tail_start + t[-1])
        win = (t >= tc - 0.1) & (t <= tc + 0.1)
        zoom.plot(t[win], first.q_ref[win, j], "k--", lw=1.4)
        close = [first.q_ref[win, j]]
        for i, (label, rec) in enumerate(records.items()):
            zoom.plot(rec.t[win], rec.q[win, j], color=f"C{i}", lw=1.2)
            if label.startswith(("APRMPC", "MPC")):
                close.append(rec.q[win, j])
        lo, hi = min(c.min() for c in close), max(c.max() for c in close)
        pad = 0.15 * (hi - lo) + 1e-6
        zoom.set_ylim(lo - pad, hi + pad)
        zoom.set_xlim(t[win][0], t[win][-1])
        zoom.set_title(f"zoom: t = {tc:.2f} ± 0.1 s", fontsize="small")
        ax.indicate_inset([t[win][0], lo - pad, t[win][-1] - t[win][0], hi - lo + 2 * pad],
                          edgecolor="0.2")
        for a in (ax, zoom):
            a.set_ylabel(f"q{j + 1} [rad]")
            a.set_xlabel("time [s]")
            a.grid(True, alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize="small", ncol=2)
    fig.suptitle(title)
    _save_png(fig, path)


def plot_torques(records: dict, path: Path, title: str, tail_start: float) -> None:
    """Rows = joints; left: commanded torque over the run [N·m], right: the tail."""
    nq = 3
    fig, axes = _figure(nq, 2, (13, 8.5))
    for i, (label, rec) in enumerate(records.items()):
        tail = rec.t >= tail_start
        for j in range(nq):
            axes[j, 0].plot(rec.t, rec.u[:, j], color=f"C{i}", lw=1.0, label=label)
            axes[j, 1].plot(rec.t[tail], rec.u[tail, j], color=f"C{i}", lw=1.0, label=label)
    for j in range(nq):
        for col in range(2):
            axes[j, col].set_ylabel(f"τ{j + 1} [N·m]")
            axes[j, col].set_xlabel("time [s]")
            axes[j, col].grid(True, alpha=0.3)
    axes[0, 0].set_title("commanded torque, whole run")
    axes[0, 1].set_title("commanded torque, tail window")
    axes[0, 0].legend(loc="best", fontsize="small")
    fig.suptitle(title)
    _save_png(fig, path)


def plot_sensitivity(table: dict, path: Path, title: str) -> None:
    """RMSE tail and IAFV against disturbance scale, one panel per mass factor."""
    rows = table["rows"]
    mfs = sorted({r[0] for r in rows})
    fig, axes = _figure(2, len(mfs), (3.4 * len(mfs) + 1, 7))
    for col, mf in enumerate(mfs):
        sel = sorted((r for r in rows if r[0] == mf), key=lambda r: r[1])
        ds = [r[1] for r in sel]
        for i, c in enumerate(paper.GRID_CONTROLLERS):
            for row, pre in enumerate(("rmse_tail_", "iafv_")):
                k = _col(table, pre + c)
                axes[row, col].semilogy(ds, [r[k] for r in sel], "o-", color=f"C{i}",
                                        label=LABELS[c])
        axes[0, col].set_title(f"mass factor {mf:g}")
        axes[0, col].set_ylabel("RMSE, tail [rad]")
        axes[1, col].set_ylabel("IAFV, whole run [N·m]")
        for row in range(2):
            axes[row, col].set_xlabel("disturbance scale [-]")
            axes[row, col].grid(True, which="both", alpha=0.3)
    axes[0, 0].legend(loc="best", fontsize="small")
    fig.suptitle(title)
    _save_png(fig, path)


def plot_ranking(table: dict, path: Path, title: str) -> None:
    """APRMPC's rank (1 = best of 4) per grid cell, the ranking written in each cell."""
    rows = table["rows"]
    mfs = sorted({r[0] for r in rows})
    dss = sorted({r[1] for r in rows})
    fig, axes = _figure(1, 2, (15, 1.6 + 1.3 * len(mfs)))
    short = {LABELS[c]: SHORT.get(c, c[0].upper()) for c in paper.GRID_CONTROLLERS}
    for ax, rk, name in ((axes[0, 0], "ranking_rmse_tail", "RMSE, tail"),
                         (axes[0, 1], "ranking_iafv", "IAFV")):
        rank = np.zeros((len(mfs), len(dss)))
        for r in rows:
            i, j = mfs.index(r[0]), dss.index(r[1])
            order = r[_col(table, rk)].split(" < ")
            rank[i, j] = order.index(LABELS["aprmpc"]) + 1
            ax.text(j, i, "<".join(short[o] for o in order), ha="center", va="center",
                    fontsize=9)
        im = ax.imshow(rank, cmap="RdYlGn_r", vmin=1, vmax=len(paper.GRID_CONTROLLERS),
                       aspect="auto", origin="lower")
        ax.set_xticks(range(len(dss)), [f"{d:g}" for d in dss])
        ax.set_yticks(range(len(mfs)), [f"{m:g}" for m in mfs])
        ax.set_xlabel("disturbance scale [-]")
        ax.set_ylabel("mass factor of link 3 [-]")
        ax.set_title(f"APRMPC's rank by {name} (cell text: best < … < worst)")
        fig.colorbar(im, ax=ax, label="APRMPC rank (1 = best)")
    fig.suptitle(title + "   " + ", ".join(f"{short[LABELS[c]]} = {LABELS[c]}"
                                             for c in paper.GRID_CONTROLLERS))
    _save_png(fig, path)


def make_figures(recs: dict, out: Path, duration: float, tables: dict) -> dict:
    """Write every PNG (and its data CSV); returns the figures' entries for results.json."""
    tail_start = paper.TAIL_FRACTION * duration
    figs = {}
    data = out / "data"

    def lam_of(s):
        return s.lam if s.lam is not None else paper.LAMBDA

    def lam_runs(scen):
        r = {}
        for lam in paper.LAMBDAS:
            key = next(k for k, (s, _) in recs.items()
                       if s.controller == paper.PAPER_LAW and s.scenario[0] == scen
                       and lam_of(s) == lam)
            r[f"APRMPC, paper's law, λ = {lam:g}"] = recs[key][1]
        r[f"{LABELS['aprmpc']} (default estimator, no λ)"] = ctrl_runs(scen, ("aprmpc",))[
            LABELS["aprmpc"]]
        return r

    def ctrl_runs(scen, ctrls):
        r = {}
        for c in ctrls:
            key = next(k for k, (s, _) in recs.items()
                       if s.controller == c and s.scenario[0] == scen
                       and (c != paper.PAPER_LAW or lam_of(s) == paper.LAMBDA))
            r[LABELS[c]] = recs[key][1]
        return r

    specs = [
        ("fig4", "Figure 4 — tracking error per joint by λ of the paper's estimator, "
                 "no disturbance",
         plot_errors, lam_runs("nominal")),
        ("fig4_disturbed", "Figure 4 under disturbance (not in the paper) — error by λ "
                           "of the paper's estimator",
         plot_errors, lam_runs("disturbed")),
        ("fig5", "Figure 5 — tracking without disturbance", plot_tracking,
         ctrl_runs("nominal", paper.FIGURE_CONTROLLERS)),
        ("fig6", "Figure 6 — tracking errors without disturbance", plot_errors,
         ctrl_runs("nominal", paper.FIGURE_CONTROLLERS)),
        ("fig7", "Figure 7 — control inputs without disturbance", plot_torques,
         ctrl_runs("nominal", paper.FIGURE_CONTROLLERS)),
        ("fig8", "Figure 8 — tracking under disturbance", plot_tracking,
         ctrl_runs("disturbed", paper.FIGURE_CONTROLLERS)),
        ("fig9", "Figure 9 — tracking errors under disturbance", plot_errors,
         ctrl_runs("disturbed", paper.FIGURE_CONTROLLERS)),
        ("fig10", "Figure 10 — control inputs under disturbance", plot_torques,
         ctrl_runs("disturbed", paper.FIGURE_CONTROLLERS)),
        ("fig_errors_all_nominal", "Tracking errors of every controller, no disturbance",
         plot_errors, ctrl_runs("nominal", paper.TABLE3_EXTENDED_CONTROLLERS)),
        ("fig_errors_all_disturbed", "Tracking errors of every controller, disturbed",
         plot_errors, ctrl_runs("disturbed", paper.TABLE3_EXTENDED_CONTROLLERS)),
    ]
    for name, title, fn, runs in specs:
        fn(runs, out / f"{name}.png", title, tail_start)
        first = next(iter(runs.values()))
        cols = {}
        kind = "u" if fn is plot_torques else "e"
        for label, rec in runs.items():
            val = rec.u if kind == "u" else (rec.q if fn is plot_tracking else rec.q - rec.q_ref)
            for j in range(3):
                cols[f"{label} {'tau' if kind == 'u' else 'q' if fn is plot_tracking else 'e'}"
                     f"{j + 1}"] = val[:, j]
        if fn is plot_tracking:
            for j in range(3):
                cols[f"q_r{j + 1}"] = first.q_ref[:, j]
        _series_csv(data / f"{name}.csv", first.t, cols)
        figs[name] = {"title": title, "file": f"{name}.png", "data": f"data/{name}.csv",
                      "curves": {label: _curve_stats(rec, tail_start)
                                 for label, rec in runs.items()}}
        print(f"  wrote {name}.png", flush=True)
    if "sensitivity" in tables:
        t = tables["sensitivity"]
        plot_sensitivity(t, out / "fig_sensitivity.png", t["title"])
        plot_ranking(t, out / "fig_sensitivity_ranking.png", "Sensitivity — ranking per cell")
        for name, title in (("fig_sensitivity", t["title"]),
                            ("fig_sensitivity_ranking", "Sensitivity — ranking per cell")):
            figs[name] = {"title": title, "file": f"{name}.png", "data": "sensitivity.csv",
                          "curves": {}}
            print(f"  wrote {name}.png", flush=True)
    return figs
