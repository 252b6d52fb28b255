"""Plots of the control step's time from ``benchmarks/results/step_time.json``.

* ``scaling_horizon.png``: median step time and its main phases against the horizon Np,
  one panel per arm (log-log, with a slope-1 guide), APRMPC solid and MPC dashed;
* ``scaling_joints.png``: median APRMPC step time and QP-alone against the number of
  joints, one line per horizon;
* ``phases.png``: where APRMPC's step goes, each phase's share per arm and horizon.

Example::

    .venv/bin/python benchmarks/plot_scaling.py                     # default paths
    .venv/bin/python benchmarks/plot_scaling.py --json other.json --outdir /tmp/plots
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.ticker import NullFormatter

RESULTS = Path(__file__).resolve().parent / "results"
SERIES = (  # key, label, colour
    ("total", "total step", "k"),
    ("qp_alone", "QP-alone (full QP, ProxQP only)", "tab:gray"),
    ("qp_solve", "QP solve phase", "tab:red"),
    ("qp_update", "condensing + QP update", "tab:blue"),
    ("model", "linearise + discretise", "tab:green"),
)
STACK = (("horizon", "tab:olive"), ("estimator", "tab:purple"), ("model", "tab:green"),
         ("qp_update", "tab:blue"), ("qp_solve", "tab:red"), ("output", "tab:orange"),
         ("other", "tab:gray"))


def value(row: dict, key: str) -> float:
    """Median [µs] of ``key`` in one result row."""
    if key == "total":
        return row["total_us"]["median"]
    if key == "qp_alone":
        return row["qp_alone_us"]["median"]
    ph = row["phases_us"]
    if key == "model" and "model" not in ph:  # step_time.json before the model-row phase
        return ph["linearize"]["median"] + ph["discretize"]["median"]
    return ph[key]["median"] if key in ph else 0.0


def mpc_rows(data: dict) -> list[dict]:
    return [r for r in data["results"] if r.get("Np") is not None]


def plot_horizon(data: dict, path: Path) -> None:
    rows = mpc_rows(data)
    robots = list(dict.fromkeys(r["robot"] for r in rows))
    fig, axes = plt.subplots(1, len(robots), figsize=(5.2 * len(robots), 4.4), squeeze=False)
    for ax, robot in zip(axes[0], robots, strict=True):
        for ctrl, style in (("aprmpc", "-"), ("mpc", "--")):
            sel = sorted((r for r in rows if r["robot"] == robot and r["controller"] == ctrl),
                         key=lambda r: r["Np"])
            if not sel:
                continue
            Np = [r["Np"] for r in sel]
            for key, label, colour in SERIES:
                ax.plot(Np, [value(r, key) for r in sel], style, marker="o", ms=3,
                        color=colour, label=f"{label} ({ctrl})" if ctrl == "aprmpc" else None)
        sel = sorted((r for r in rows if r["robot"] == robot and r["controller"] == "aprmpc"),
                     key=lambda r: r["Np"])
        if sel:  # slope-1 guide through the first condensing point
            n0, v0 = sel[0]["Np"], value(sel[0], "qp_update")
            xs = [sel[0]["Np"], sel[-1]["Np"]]
            ax.plot(xs, [v0 * x / n0 for x in xs], ":", color="tab:blue", lw=1,
                    label="slope 1 (linear in Np)")
        nv = sel[0]["nv"] if sel else "?"
        ax.set(xscale="log", yscale="log", xlabel="horizon Np", ylabel="median time [µs]",
               title=f"{robot} (nv = {nv})")
        ax.set_xticks([r["Np"] for r in sel], [str(r["Np"]) for r in sel])
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].legend(fontsize=7, loc="upper left")
    h = data["header"]
    fig.suptitle(f"Control step vs horizon (solid APRMPC, dashed MPC) — {h['cpu']}, "
                 f"{h['date'][:10]}, BLAS threads {h['blas_threads']}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_joints(data: dict, path: Path) -> None:
    rows = [r for r in mpc_rows(data) if r["controller"] == "aprmpc"]
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    horizons = sorted({r["Np"] for r in rows})
    cmap = plt.get_cmap("viridis")
    for i, Np in enumerate(horizons):
        sel = sorted((r for r in rows if r["Np"] == Np), key=lambda r: r["nv"])
        colour = cmap(i / max(len(horizons) - 1, 1))
        nv = [r["nv"] for r in sel]
        ax.plot(nv, [value(r, "total") for r in sel], "-o", color=colour, label=f"Np = {Np}")
        ax.plot(nv, [value(r, "qp_alone") for r in sel], ":s", color=colour, ms=3)
    others = [r for r in data["results"] if r.get("Np") is None and r["controller"] == "ctc"]
    if others:
        sel = sorted(others, key=lambda r: r["nv"])
        ax.plot([r["nv"] for r in sel], [r["total_us"]["median"] for r in sel], "-^",
                color="tab:red", label="computed torque")
    names = {r["nv"]: r["robot"] for r in rows}
    ax.set_xticks(sorted(names), [f"{n}\n{names[n]}" for n in sorted(names)])
    ax.set(yscale="log", xlabel="number of joints", ylabel="median time [µs]",
           title="APRMPC step (solid) and QP-alone (dotted) vs joints")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_phases(data: dict, path: Path) -> None:
    """Each phase's median as a share of the sum of the phase medians, one bar per arm and
    horizon, with the total step's median written above it."""
    rows = sorted((r for r in mpc_rows(data) if r["controller"] == "aprmpc"),
                  key=lambda r: (r["nv"], r["Np"]))
    fig, ax = plt.subplots(figsize=(max(6.0, 0.6 * len(rows) + 2.5), 4.8))
    x = list(range(len(rows)))
    sums = [sum(r["phases_us"][k]["median"] for k, _ in STACK) for r in rows]
    bottom = [0.0] * len(rows)
    for key, colour in STACK:
        vals = [100 * r["phases_us"][key]["median"] / s for r, s in zip(rows, sums, strict=True)]
        ax.bar(x, vals, bottom=bottom, color=colour, label=key, width=0.75)
        bottom = [b + v for b, v in zip(bottom, vals, strict=True)]
    for i, r in enumerate(rows):
        med = r["total_us"]["median"]
        txt = f"{med / 1000:.1f} ms" if med >= 1000 else f"{med:.0f} µs"
        ax.text(i, 101, txt, ha="center", va="bottom", fontsize=7)
    ax.set_xticks(x, [f"{r['robot']}\nNp {r['Np']}" for r in rows], fontsize=7)
    ax.set(ylim=(0, 112), ylabel="share of the step [%] (phase medians)",
           title="Where the APRMPC step goes (median total above each bar)")
    ax.legend(fontsize=7, ncol=4, loc="lower center", bbox_to_anchor=(0.5, -0.32))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", type=Path, default=RESULTS / "step_time.json")
    p.add_argument("--outdir", type=Path, default=RESULTS)
    args = p.parse_args(argv)
    data = json.loads(args.json.read_text())
    args.outdir.mkdir(parents=True, exist_ok=True)
    out = [args.outdir / "scaling_horizon.png", args.outdir / "scaling_joints.png",
           args.outdir / "phases.png"]
    plot_horizon(data, out[0])
    plot_joints(data, out[1])
    plot_phases(data, out[2])
    for o in out:
        print(f"wrote {o}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
