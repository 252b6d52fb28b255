"""Reproduce the paper's experiments (Tables 2-3, Figures 4-10) side by side with the paper.

Runs the three-link arm with the paper's settings (Ts = 0.01 s, Np = 10, the §5.1
reference, PID 107/50/10) and the choices of ``aprmpc/paper/experiments.py`` for everything
the paper
leaves open:

* §5.2  APRMPC with λ ∈ {0.5, 0.1, 0.01}, no disturbance → Table 2, Figure 4
  (and the same sweep under the disturbed scenario, which the paper does not have);
* §5.3  APRMPC, MPC, PID without disturbance → Figures 5, 6, 7, joint-3 error ranges;
* §5.4  the same under the "disturbed" scenario → Figures 8, 9, 10, Table 3;
* Table 3 again with the fair PID and computed torque added;
* a sensitivity grid of the Table 3 ranking over disturbance amplitude and payload mismatch.

Examples::

    python scripts/reproduce_paper.py                 # full run, also updates docs/
    python scripts/reproduce_paper.py --quick --out /tmp/repro
    python scripts/reproduce_paper.py --regenerate    # re-render markdown from results.json

Writes into ``--out`` (default ``reproduction/``): ``settings.json``, ``results.json``,
``REPORT.md``, a CSV and a markdown file per table, a PNG per figure with its data as CSV
under ``data/``, and the run records under ``records/``. With ``--docs`` (the default when
``--out`` is not given and ``--quick`` is not set) it copies the PNGs to ``docs/figures/``
and rewrites the generated blocks of ``docs/REPRODUCTION.md``.
"""

from __future__ import annotations

import argparse
import csv
import io
import itertools
import json
import math
import os
import re
import shlex
import sys
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # small matrices: one thread per process is fastest

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # run from a checkout without relying on the editable install
    sys.path.insert(0, str(ROOT))

import aprmpc  # noqa: E402
from aprmpc.paper import experiments as paper  # noqa: E402
from aprmpc.records.record import _atomic_write  # noqa: E402

DEFAULT_OUT = Path("reproduction")
DOCS = ROOT / "docs"
DOC_FILE = DOCS / "REPRODUCTION.md"
FIG_DIR = DOCS / "figures"
LABELS = paper.CONTROLLER_LABELS
BLOCKS = ("run", "settings", "table2", "table2_disturbed", "sec53", "table3",
          "table3_extended", "sensitivity", "verdicts")
_BEGIN = "<!-- BEGIN GENERATED: {} -->"
_END = "<!-- END GENERATED: {} -->"


# =========================================================================== CLI
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=None,
                   help=f"output folder (default: {DEFAULT_OUT}/)")
    p.add_argument("--duration", type=float, default=None,
                   help=f"length of the table/figure runs [s] (default {paper.DURATION:g}, "
                        f"--quick {paper.QUICK['duration']:g})")
    p.add_argument("--grid-duration", type=float, default=None,
                   help=f"length of the sensitivity runs [s] (default "
                        f"{paper.GRID['duration']:g}, --quick {paper.QUICK['grid']['duration']:g})")
    p.add_argument("--quick", action="store_true",
                   help="short runs and a 2 x 2 grid (what the tests run)")
    p.add_argument("--no-grid", action="store_true", help="skip the sensitivity grid")
    p.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1),
                   help="worker processes (default: min(2, CPUs)); 1 runs in this process")
    p.add_argument("--seed", type=int, default=paper.SEED, help="scenario seed (default 0)")
    docs = p.add_mutually_exclusive_group()
    docs.add_argument("--docs", dest="docs", action="store_true", default=None,
                      help="copy the PNGs to docs/figures and regenerate docs/REPRODUCTION.md")
    docs.add_argument("--no-docs", dest="docs", action="store_false",
                      help="leave docs/ alone")
    p.add_argument("--regenerate", action="store_true",
                   help="run nothing: re-render the tables and markdown from OUT/results.json")
    return p


def fail(msg: str) -> None:
    print(f"reproduce_paper.py: error: {msg}", file=sys.stderr)
    raise SystemExit(2)


# =========================================================================== running
def _cost(spec: paper.RunSpec) -> float:
    mpc = 2.5 if spec.controller in ("aprmpc", "mpc") else 1.0
    dist = 1.5 if spec.scenario[0] != "nominal" else 1.0
    return spec.duration * mpc * dist


def _progress(i: int, n: int, spec: paper.RunSpec, res: dict, uses: list[str]) -> None:
    m = res["metrics"]
    where = ", ".join(uses)
    lam = f" λ={spec.lam:g}" if spec.lam is not None else ""
    scen = spec.scenario[0] + "".join(f" {k}={v:g}" for k, v in spec.scenario[1])
    status = "" if res["status"] == "complete" else f"  [{res['status']}]"
    print(f"[{i:>3}/{n}] {where}: {LABELS[spec.controller]}{lam} · {scen} · "
          f"{spec.duration:g} s → RMSE {m['rmse']:.2e} (tail {m['rmse_tail']:.2e}), "
          f"IAFV {m['iafv']:.2e} N·m  ({res['wall_s']:.1f} s){status}", flush=True)


def run_all(specs: dict[str, list[paper.RunSpec]], jobs: int) -> dict[str, dict]:
    """Run every distinct spec once; returns results by key (progress printed)."""
    unique: dict[str, paper.RunSpec] = {}
    uses: dict[str, list[str]] = {}
    for exp, lst in specs.items():
        for s in lst:
            unique.setdefault(s.key, s)
            if s.keep and not unique[s.key].keep:  # the figure run needs the series
                unique[s.key] = s
            uses.setdefault(s.key, [])
            if exp not in uses[s.key]:
                uses[s.key].append(exp)
    todo = sorted(unique.values(), key=_cost, reverse=True)
    n = len(todo)
    out: dict[str, dict] = {}
    if jobs <= 1:
        for i, s in enumerate(todo, 1):
            out[s.key] = paper.simulate(s)
            _progress(i, n, s, out[s.key], uses[s.key])
        return out
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as pool:
        futs = {pool.submit(paper.simulate, s): s for s in todo}
        for i, fut in enumerate(as_completed(futs), 1):
            s = futs[fut]
            out[s.key] = fut.result()
            _progress(i, n, s, out[s.key], uses[s.key])
    return out


_METRIC_KEYS = ("samples", "rmse", "rmse_tail", "rmse_per_joint", "rmse_tail_per_joint",
                "max_abs_error", "max_abs_error_tail", "iafv", "iafv_tail", "effort",
                "tail_window", "qp_failures", "terminal_relaxations", "constraint_violations",
                "nonfinite_torques", "error_min_per_joint", "error_max_per_joint",
                "error_min_tail_per_joint", "error_max_tail_per_joint")


def run_summary(spec: paper.RunSpec, res: dict) -> dict:
    m = res["metrics"]
    out = {k: m[k] for k in _METRIC_KEYS if k in m}
    out["step_time_median_us"] = m["step_time_us"]["median"]
    return {"controller": spec.controller, "label": LABELS[spec.controller],
            "scenario": spec.scenario_dict(), "lam": spec.lam, "duration": spec.duration,
            "seed": spec.seed, "status": res["status"], "wall_s": res["wall_s"],
            "metrics": out}


# =========================================================================== tables
def _fmt(x, spec: str = ".2e") -> str:
    if x is None:
        return "—"
    if isinstance(x, str):
        return x
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    return format(float(x), spec)


def _find(runs: dict, controller: str, scenario: str, lam=None, grid: tuple | None = None,
          duration: float | None = None) -> dict | None:
    for r in runs.values():
        sc = r["scenario"]
        if r["controller"] != controller or sc["name"] != scenario:
            continue
        if duration is not None and not math.isclose(r["duration"], duration):
            continue
        lam_r = r["lam"] if r["lam"] is not None else paper.LAMBDA
        if controller == "aprmpc" and lam is not None and not math.isclose(lam_r, lam):
            continue
        if controller == "aprmpc" and lam is None and r["lam"] is not None:
            continue
        if grid is not None:
            mf, ds = grid
            if not (math.isclose(sc.get("mass_factor", -1), mf)
                    and math.isclose(sc.get("disturbance_scale", -1), ds)):
                continue
        elif scenario == "disturbed" and any(
                not math.isclose(sc.get(k, v), v) for k, v in paper.DISTURBED.items()
                if k != "name"):
            continue
        return r
    return None


def _table(title: str, columns: list[tuple[str, str]], rows: list[list], note: str) -> dict:
    return {"title": title, "columns": [c[0] for c in columns],
            "labels": [c[1] for c in columns], "rows": rows, "note": note}


def build_tables(results: dict) -> dict:
    """Every table as ``{title, columns, labels, rows, note}`` from ``results["runs"]``."""
    runs = results["runs"]
    D = results["meta"]["duration"]
    P = paper.PAPER_RESULTS
    tables = {}
    for name, scen in (("table2", "nominal"), ("table2_disturbed", "disturbed")):
        rows = []
        for lam in paper.LAMBDAS:
            r = _find(runs, "aprmpc", scen, lam=lam, duration=D)
            for j in range(3):
                p = P["table2"][lam][j] if name == "table2" else None
                tail = r["metrics"]["rmse_tail_per_joint"][j]
                whole = r["metrics"]["rmse_per_joint"][j]
                rows.append([lam, j + 1, p, tail, whole, tail / p if p else None])
        cols = [("lambda", "λ"), ("joint", "joint"), ("paper_rmse", "paper RMSE [rad]"),
                ("ours_rmse_tail", "ours, tail [rad]"),
                ("ours_rmse_whole", "ours, whole run [rad]"),
                ("ratio_tail_to_paper", "ours tail / paper")]
        if name == "table2":
            tables[name] = _table(
                "Table 2 — APRMPC per-joint RMSE by λ, no disturbance", cols, rows,
                "RMSE per joint; the comparison column is the tail (second half of the run), "
                "the whole run includes the start-up transient.")
        else:
            tables[name] = _table(
                "Table 2 under disturbance (not in the paper) — APRMPC per-joint RMSE by λ, "
                "disturbed scenario", cols[:2] + cols[3:5], [r[:2] + r[3:5] for r in rows],
                "The paper's λ sweep has no model mismatch; this one has (see settings).")
    # §5.3 joint-3 error range
    rows = []
    for c in paper.TABLE3_EXTENDED_CONTROLLERS:
        r = _find(runs, c, "nominal", duration=D)["metrics"]
        pr = P["sec53_joint3"].get(c)
        rows.append([LABELS[c], f"{pr[0]:.3g}, {pr[1]:.3g}" if pr else None,
                     max(pr) if pr else None,
                     r["error_min_per_joint"][2], r["error_max_per_joint"][2],
                     max(abs(r["error_min_per_joint"][2]), abs(r["error_max_per_joint"][2])),
                     r["error_min_tail_per_joint"][2], r["error_max_tail_per_joint"][2],
                     max(abs(r["error_min_tail_per_joint"][2]),
                         abs(r["error_max_tail_per_joint"][2]))])
    tables["sec53"] = _table(
        "§5.3 — joint-3 tracking error e₃ = q₃ − q_r,3 without disturbance",
        [("controller", "controller"), ("paper_bounds", "paper: range ends |·| [rad]"),
         ("paper_max_abs", "paper max |e₃| [rad]"), ("ours_min", "ours min e₃ [rad]"),
         ("ours_max", "ours max e₃ [rad]"), ("ours_max_abs", "ours max |e₃| [rad]"),
         ("ours_min_tail", "ours min e₃, tail [rad]"),
         ("ours_max_tail", "ours max e₃, tail [rad]"),
         ("ours_max_abs_tail", "ours max |e₃|, tail [rad]")], rows,
        "The paper's text lost the signs of its ranges; its magnitudes are compared with our "
        "max |e₃| over the whole run (transient included) and over the tail.")
    # Table 3
    n_steps = max(1, round(D / paper.TS) - 1)
    rows = []
    for c in paper.TABLE3_CONTROLLERS:
        r = _find(runs, c, "disturbed", duration=D)["metrics"]
        p = P["table3"][c]
        rows.append([LABELS[c], p["rmse"], r["rmse_tail"], r["rmse"], p["iafv"], r["iafv"],
                     r["iafv_tail"], p["iafv"] / (3 * n_steps), r["iafv"] / (3 * n_steps)])
    tables["table3"] = _table(
        "Table 3 — RMSE and IAFV under disturbance",
        [("controller", "controller"), ("paper_rmse", "paper RMSE [rad]"),
         ("ours_rmse_tail", "ours RMSE, tail [rad]"),
         ("ours_rmse_whole", "ours RMSE, whole run [rad]"),
         ("paper_iafv", "paper IAFV [N·m]"), ("ours_iafv_whole", "ours IAFV, whole run [N·m]"),
         ("ours_iafv_tail", "ours IAFV, tail [N·m]"),
         ("paper_mean_du", f"paper mean |Δu| per joint·sample if {D:g} s [N·m]"),
         ("ours_mean_du", "ours mean |Δu| per joint·sample [N·m]")], rows,
        "RMSE: the comparison column is the tail; IAFV: the whole run, as the paper's sum "
        f"runs over all samples. 'mean |Δu|' divides an IAFV by 3 joints × {n_steps} sample "
        "steps (for the paper's figure this assumes our run length, which it does not state).")
    # extended
    rows = []
    for scen in ("nominal", "disturbed"):
        for c in paper.TABLE3_EXTENDED_CONTROLLERS:
            rr = _find(runs, c, scen, duration=D)
            r = rr["metrics"]
            p = P["table3"].get(c) if scen == "disturbed" else None
            rows.append([scen, LABELS[c], p["rmse"] if p else None, r["rmse_tail"], r["rmse"],
                         r["max_abs_error_tail"], p["iafv"] if p else None, r["iafv"],
                         r["qp_failures"], r["terminal_relaxations"],
                         r["constraint_violations"], r["step_time_median_us"]])
    tables["table3_extended"] = _table(
        "Table 3 extended — with the fair PID and computed torque, both scenarios",
        [("scenario", "scenario"), ("controller", "controller"),
         ("paper_rmse", "paper RMSE [rad]"), ("ours_rmse_tail", "RMSE, tail [rad]"),
         ("ours_rmse_whole", "RMSE, whole run [rad]"),
         ("ours_max_abs_tail", "max |e|, tail [rad]"), ("paper_iafv", "paper IAFV [N·m]"),
         ("ours_iafv_whole", "IAFV, whole run [N·m]"), ("qp_failures", "QP failures"),
         ("terminal_relaxations", "terminal-set relaxations"),
         ("constraint_violations", "constraint violations"),
         ("step_time_median_us", "median step [µs]")], rows,
        "Constraint violations count samples whose commanded torque or true state left "
        "the limits; step times depend on the machine and its load.")
    # sensitivity
    g = results["meta"].get("grid")
    if g:
        rows = []
        for mf in g["mass_factor"]:
            for ds in g["disturbance_scale"]:
                vals = {c: _find(runs, c, "disturbed", grid=(mf, ds),
                                 duration=g["duration"]) for c in paper.GRID_CONTROLLERS}
                rmse = {c: v["metrics"]["rmse_tail"] for c, v in vals.items()}
                iafv = {c: v["metrics"]["iafv"] for c, v in vals.items()}
                rows.append([mf, ds, *rmse.values(), _ranking(rmse), *iafv.values(),
                             _ranking(iafv)])
        cols = [("mass_factor", "mass factor"), ("disturbance_scale", "disturbance scale")]
        cols += [(f"rmse_tail_{c}", f"RMSE tail {LABELS[c]} [rad]")
                 for c in paper.GRID_CONTROLLERS]
        cols += [("ranking_rmse_tail", "ranking by RMSE tail")]
        cols += [(f"iafv_{c}", f"IAFV {LABELS[c]} [N·m]") for c in paper.GRID_CONTROLLERS]
        cols += [("ranking_iafv", "ranking by IAFV")]
        tables["sensitivity"] = _table(
            "Sensitivity — the Table 3 ranking against disturbance amplitude and payload "
            "mismatch", cols, rows,
            f"Scenario 'disturbed' with the last link's mass and inertia × mass factor and "
            f"every disturbance amplitude × disturbance scale (friction unscaled); runs of "
            f"{g['duration']:g} s, RMSE over the second half, IAFV over the whole run.")
    return tables


def _ranking(values: dict[str, float]) -> str:
    order = sorted(values, key=lambda c: values[c])
    return " < ".join(LABELS[c] for c in order)


# =========================================================================== verdicts
def _order_holds(vals: list[float]) -> bool:
    return all(a < b for a, b in itertools.pairwise(vals))


def _col(table: dict, key: str) -> int:
    return table["columns"].index(key)


def build_verdicts(tables: dict) -> list[dict]:
    """The paper's qualitative claims, each checked on our numbers."""
    out = []

    def add(claim, metric, holds, evidence, paper_says="yes"):
        out.append({"claim": claim, "metric": metric, "paper": paper_says,
                    "holds": bool(holds), "evidence": evidence})

    for name, suffix, scen in (("table2", "", "no disturbance"),
                               ("table2_disturbed", " (extension)", "disturbed")):
        t = tables[name]
        for key, metric in (("ours_rmse_tail", "RMSE tail"), ("ours_rmse_whole", "RMSE whole")):
            c = _col(t, key)
            per = {(r[0], r[1]): r[c] for r in t["rows"]}
            best = all(per[(0.01, j)] <= min(per[(lam, j)] for lam in paper.LAMBDAS)
                       for j in (1, 2, 3))
            mono = all(_order_holds([per[(lam, j)] for lam in (0.01, 0.1, 0.5)])
                       for j in (1, 2, 3))
            spread = max((max(per[(lam, j)] for lam in paper.LAMBDAS)
                          - min(per[(lam, j)] for lam in paper.LAMBDAS))
                         / min(per[(lam, j)] for lam in paper.LAMBDAS) for j in (1, 2, 3))
            ev = "; ".join(
                f"joint {j}: " + ", ".join(f"λ={lam:g} {per[(lam, j)]:.3e}"
                                           for lam in paper.LAMBDAS) for j in (1, 2, 3))
            best_lam = [min(paper.LAMBDAS, key=lambda lam, j=j: per[(lam, j)]) for j in (1, 2, 3)]
            ev += (f"; largest spread across λ: {100 * spread:.2g} %; lowest RMSE at λ = "
                   + ", ".join(f"{b:g} (joint {j})" for j, b in enumerate(best_lam, 1)))
            add(f"λ = 0.01 gives the lowest RMSE on every joint, {scen}{suffix}", metric,
                best, ev, "yes" if not suffix else "—")
            add(f"RMSE falls as λ falls (0.5 → 0.1 → 0.01) on every joint, {scen}{suffix}",
                metric, mono, "see the line above", "yes" if not suffix else "—")

    def order3(t, key, rows_sel=None):
        c = _col(t, key)
        rows = [r for r in t["rows"] if rows_sel is None or rows_sel(r)]
        by = {r[_col(t, "controller")]: r[c] for r in rows}
        vals = [by[LABELS[k]] for k in paper.TABLE3_CONTROLLERS]
        ev = " vs ".join(f"{LABELS[k]} {by[LABELS[k]]:.3e}" for k in paper.TABLE3_CONTROLLERS)
        return _order_holds(vals), ev, by

    ext = tables["table3_extended"]
    for key, metric in (("ours_rmse_tail", "RMSE tail"), ("ours_rmse_whole", "RMSE whole")):
        h, ev, _ = order3(ext, key, lambda r: r[0] == "nominal")
        add("No disturbance (§5.3): RMSE APRMPC < MPC < PID", metric, h, ev)
    s53 = tables["sec53"]
    for key, metric in (("ours_max_abs_tail", "max |e₃| tail"),
                        ("ours_max_abs", "max |e₃| whole")):
        h, ev, _ = order3(s53, key)
        add("No disturbance (§5.3): joint-3 error APRMPC < MPC < PID", metric, h, ev)
    c = _col(ext, "ours_max_abs_tail")
    worst = {r[1]: r[c] for r in ext["rows"] if r[0] == "nominal"}
    tracks = all(worst[LABELS[k]] < paper.TRACKS_MAX_ERROR for k in paper.FIGURE_CONTROLLERS)
    add(f"No disturbance (§5.3): all three controllers track stably "
        f"(max |e| over the tail < {paper.TRACKS_MAX_ERROR:g} rad)", "max |e| tail", tracks,
        ", ".join(f"{LABELS[k]} {worst[LABELS[k]]:.3e}" for k in paper.FIGURE_CONTROLLERS))
    t3 = tables["table3"]
    for key, metric in (("ours_rmse_tail", "RMSE tail"), ("ours_rmse_whole", "RMSE whole")):
        h, ev, _ = order3(t3, key)
        add("Under disturbance (Table 3): RMSE APRMPC < MPC < PID", metric, h, ev)
    for key, metric in (("ours_iafv_whole", "IAFV whole"), ("ours_iafv_tail", "IAFV tail")):
        h, ev, _ = order3(t3, key)
        add("Under disturbance (Table 3): IAFV APRMPC < MPC < PID", metric, h, ev)
    t2 = tables["table2"]
    for key, metric in (("ours_rmse_tail", "RMSE tail"), ("ours_rmse_whole", "RMSE whole")):
        rows = [r for r in t2["rows"] if r[0] == paper.LAMBDA]
        jc = _col(t2, key)
        nominal = float(np.sqrt(np.mean([r[jc] ** 2 for r in rows])))
        _, _, by = order3(t3, key)
        dist = by[LABELS["aprmpc"]]
        add("APRMPC is more accurate with the disturbance than without "
            "(Table 3's 5.62e-7 against Table 2's λ = 0.01 row)", metric, dist < nominal,
            f"disturbed {dist:.3e} vs no disturbance {nominal:.3e}")
    for key, metric in (("ours_rmse_tail", "RMSE tail"), ("ours_iafv_whole", "IAFV whole")):
        cc = _col(ext, key)
        by = {r[1]: r[cc] for r in ext["rows"] if r[0] == "disturbed"}
        best = min(by, key=by.get)
        add(f"Under disturbance, with the fair baselines: APRMPC has the lowest {metric} of "
            f"all five", metric, best == LABELS["aprmpc"],
            ", ".join(f"{k} {v:.3e}" for k, v in by.items()) + f"; lowest: {best}", "—")
    sens = tables.get("sensitivity")
    if sens:
        n = len(sens["rows"])
        for metric, pre in (("RMSE tail", "rmse_tail_"), ("IAFV whole", "iafv_")):
            ca, cm = _col(sens, pre + "aprmpc"), _col(sens, pre + "mpc")
            others = [_col(sens, pre + c) for c in paper.GRID_CONTROLLERS if c != "aprmpc"]
            first = sum(all(r[ca] < r[o] for o in others) for r in sens["rows"])
            below = sum(r[ca] < r[cm] for r in sens["rows"])
            add(f"Sensitivity grid: APRMPC has the lowest {metric} in every cell", metric,
                first == n, f"lowest in {first} of {n} cells", "—")
            add(f"Sensitivity grid: APRMPC's {metric} is below MPC's in every cell", metric,
                below == n, f"below MPC in {below} of {n} cells", "—")
    return out


# =========================================================================== rendering
def _md(text) -> str:
    """Text for a markdown table cell (pipes escaped)."""
    return str(text).replace("|", "\\|")


def render_table(t: dict) -> str:
    """A table as GitHub markdown (title, header, rows, note)."""
    lines = [f"**{t['title']}**", "", "| " + " | ".join(_md(x) for x in t["labels"]) + " |",
             "|" + "|".join("---" for _ in t["labels"]) + "|"]
    for row in t["rows"]:
        cells = []
        for key, v in zip(t["columns"], row, strict=True):
            if key in ("lambda", "mass_factor", "disturbance_scale"):
                cells.append(_fmt(v, "g"))
            elif key.startswith("ratio"):
                cells.append(_fmt(v, ".3g"))
            elif key in ("step_time_median_us",):
                cells.append(_fmt(v, ".0f"))
            else:
                cells.append(_fmt(v))
        lines.append("| " + " | ".join(_md(c) for c in cells) + " |")
    lines += ["", f"*{t['note']}*"]
    return "\n".join(lines)


def render_csv(t: dict) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(t["columns"])
    for row in t["rows"]:
        w.writerow(["" if v is None else (repr(v) if isinstance(v, float) else v) for v in row])
    return buf.getvalue()


def render_verdicts(verdicts: list[dict]) -> str:
    lines = ["| claim | measured by | paper | holds in our runs | our numbers |",
             "|---|---|---|---|---|"]
    for v in verdicts:
        lines.append(f"| {_md(v['claim'])} | {_md(v['metric'])} | {v['paper']} | "
                     f"**{'yes' if v['holds'] else 'no'}** | {_md(v['evidence'])} |")
    return "\n".join(lines)


def _flatten(d: dict, prefix: str = "") -> list[tuple[str, str]]:
    out = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and v and all(not isinstance(x, dict) for x in v.values()) \
                and len(v) > 4:
            out += _flatten(v, key + ".")
        elif isinstance(v, dict):
            out.append((key, ", ".join(f"{a}={b}" for a, b in v.items())))
        else:
            out.append((key, str(v)))
    return out


def render_settings(settings: dict) -> str:
    lines = ["| | setting | value |", "|---|---|---|"]
    for group in ("given", "chosen", "derived"):
        for k, v in _flatten(settings.get(group, {})):
            lines.append(f"| {group} | `{k}` | {_md(v)} |")
    lines += ["", "Why the chosen values:", ""]
    lines += [f"- `{k}`: {v}" for k, v in settings.get("why", {}).items()]
    return "\n".join(lines)


def render_run(meta: dict) -> str:
    lines = [
        "```",
        meta["command"],
        "```",
        "",
        f"- wall time {meta['wall_time_s']:.0f} s with {meta['jobs']} worker process(es), "
        f"{meta['n_runs']} closed-loop runs; table and figure runs {meta['duration']:g} s"
        + (f", sensitivity runs {meta['grid']['duration']:g} s" if meta.get("grid") else "")
        + ("; **--quick**" if meta.get("quick") else ""),
        f"- tail window: the second half of each run (t ≥ {paper.TAIL_FRACTION:g} × duration)",
        "- versions: " + ", ".join(f"{k} {v}" for k, v in meta["versions"].items()),
    ]
    return "\n".join(lines)


def render_blocks(results: dict) -> dict[str, str]:
    """Every generated markdown block, from ``results`` (as in results.json) alone."""
    tables = build_tables(results)
    verdicts = build_verdicts(tables)
    blocks = {"run": render_run(results["meta"]),
              "settings": render_settings(results["settings"]),
              "verdicts": render_verdicts(verdicts)}
    for name in BLOCKS:
        if name in tables:
            blocks[name] = render_table(tables[name])
        elif name not in blocks:
            blocks[name] = "*not run (--no-grid)*"
    return blocks


def fill_markers(text: str, blocks: dict[str, str]) -> str:
    """Replace the content between each block's BEGIN/END markers.

    Raises
    ------
    ValueError
        A block's markers are missing.
    """
    missing = []
    for name, body in blocks.items():
        pat = re.compile(re.escape(_BEGIN.format(name)) + r".*?" + re.escape(_END.format(name)),
                         re.DOTALL)
        if not pat.search(text):
            missing.append(name)
            continue
        text = pat.sub(lambda _m, n=name, b=body: f"{_BEGIN.format(n)}\n{b}\n{_END.format(n)}",
                       text)
    if missing:
        raise ValueError(f"markers missing for blocks: {', '.join(missing)}")
    return text


def extract_block(text: str, name: str) -> str:
    """The content between a block's markers (without the marker lines)."""
    m = re.search(re.escape(_BEGIN.format(name)) + r"\n(.*?)\n" + re.escape(_END.format(name)),
                  text, re.DOTALL)
    if not m:
        raise ValueError(f"no generated block {name!r}")
    return m.group(1)


def report_markdown(results: dict) -> str:
    """OUT/REPORT.md: settings first, then every table, the verdicts and the figures."""
    blocks = render_blocks(results)
    parts = ["# Reproduction of Jiang, Wu, Sui (Processes 2025), §5", "",
             "Generated by `scripts/reproduce_paper.py`; see docs/REPRODUCTION.md for the "
             "discussion.", ""]
    titles = {"run": "Run", "settings": "Settings", "table2": "Table 2",
              "table2_disturbed": "Table 2 under disturbance", "sec53": "§5.3 error ranges",
              "table3": "Table 3", "table3_extended": "Table 3 extended",
              "sensitivity": "Sensitivity", "verdicts": "Verdicts"}
    for name in BLOCKS:
        parts += [f"## {titles[name]}", "", _BEGIN.format(name), blocks[name],
                  _END.format(name), ""]
    parts += ["## Figures", ""]
    for fig in results["figures"].values():
        parts += [f"### {fig['title']}", "", f"![{fig['title']}]({fig['file']})", ""]
    return "\n".join(parts)


# =========================================================================== figures
def _figure(nrows: int, ncols: int, size):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.asarray(fig.subplots(nrows, ncols, squeeze=False))
    return fig, axes


def _save_png(fig, path: Path) -> None:
    _atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=100))


def _write_text(path: Path, text: str) -> None:
    _atomic_write(path, lambda fh: fh.write(text.encode()))


def _series_csv(path: Path, t: np.ndarray, cols: dict[str, np.ndarray]) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    names = list(cols)
    w.writerow(["t", *names])
    data = np.column_stack([t, *[cols[n] for n in names]])
    for row in data:
        w.writerow([f"{v:.9g}" for v in row])
    _write_text(path, buf.getvalue())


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
        w = aprmpc.PaperReference.FREQUENCIES[j]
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
    short = {LABELS[c]: s for c, s in zip(paper.GRID_CONTROLLERS,
                                          ("A", "M", "C", "F"), strict=True)}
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
    fig.suptitle(title + "   A = APRMPC, M = MPC, C = CTC, F = PID (fair)")
    _save_png(fig, path)


def make_figures(recs: dict, out: Path, duration: float, tables: dict) -> dict:
    """Write every PNG (and its data CSV); returns the figures' entries for results.json."""
    tail_start = paper.TAIL_FRACTION * duration
    figs = {}
    data = out / "data"

    def lam_runs(scen):
        r = {}
        for lam in paper.LAMBDAS:
            key = next(k for k, (s, _) in recs.items()
                       if s.controller == "aprmpc" and s.scenario[0] == scen
                       and (s.lam if s.lam is not None else paper.LAMBDA) == lam)
            r[f"APRMPC λ = {lam:g}"] = recs[key][1]
        return r

    def ctrl_runs(scen, ctrls):
        r = {}
        for c in ctrls:
            key = next(k for k, (s, _) in recs.items()
                       if s.controller == c and s.scenario[0] == scen and s.lam is None)
            r[LABELS[c]] = recs[key][1]
        return r

    specs = [
        ("fig4", "Figure 4 — APRMPC tracking error per joint by λ, no disturbance",
         plot_errors, lam_runs("nominal")),
        ("fig4_disturbed", "Figure 4 under disturbance (not in the paper) — APRMPC error by λ",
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
        ("fig_errors_all_nominal", "Tracking errors of all five controllers, no disturbance",
         plot_errors, ctrl_runs("nominal", paper.TABLE3_EXTENDED_CONTROLLERS)),
        ("fig_errors_all_disturbed", "Tracking errors of all five controllers, disturbed",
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


# =========================================================================== outputs
def _check_finite(obj, where="results") -> None:
    if isinstance(obj, dict):
        for k, v in obj.items():
            _check_finite(v, f"{where}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            _check_finite(v, f"{where}[{i}]")
    elif isinstance(obj, float) and not math.isfinite(obj):
        raise ValueError(f"non-finite number at {where}")


def write_outputs(results: dict, out: Path) -> None:
    """Tables (CSV + markdown), results.json, settings.json and REPORT.md from ``results``."""
    tables = build_tables(results)
    results["tables"] = tables
    results["verdicts"] = build_verdicts(tables)
    for name, t in tables.items():
        _write_text(out / f"{name}.csv", render_csv(t))
        _write_text(out / f"{name}.md", render_table(t) + "\n")
    _check_finite(results)
    _write_text(out / "results.json", json.dumps(results, indent=1, allow_nan=False) + "\n")
    _write_text(out / "settings.json", json.dumps(results["settings"], indent=2) + "\n")
    _write_text(out / "REPORT.md", report_markdown(results))


def update_docs(results: dict, out: Path) -> None:
    """Copy the PNGs to docs/figures and fill the generated blocks of docs/REPRODUCTION.md."""
    for fig in results["figures"].values():
        src = out / fig["file"]
        data = src.read_bytes()
        _atomic_write(FIG_DIR / fig["file"], lambda fh, d=data: fh.write(d))
    if not DOC_FILE.is_file():
        raise FileNotFoundError(f"{DOC_FILE} not found: it holds the prose around the blocks")
    text = fill_markers(DOC_FILE.read_text(), render_blocks(results))
    _write_text(DOC_FILE, text)
    print(f"updated {DOC_FILE.relative_to(ROOT)} and {FIG_DIR.relative_to(ROOT)}/", flush=True)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    out = args.out if args.out is not None else DEFAULT_OUT
    docs = args.docs if args.docs is not None else (args.out is None and not args.quick)
    if args.regenerate:
        path = out / "results.json"
        if not path.is_file():
            fail(f"{path} not found: run without --regenerate first")
        results = json.loads(path.read_text())
        write_outputs(results, out)
        if docs:
            update_docs(results, out)
        print(f"re-rendered the tables and markdown of {out}/ from {path}")
        return 0
    q = paper.QUICK if args.quick else None
    duration = args.duration or (q["duration"] if q else paper.DURATION)
    grid = None if args.no_grid else dict(q["grid"] if q else paper.GRID)
    if grid is not None and args.grid_duration:
        grid["duration"] = args.grid_duration
    for name, val in (("--duration", duration),
                      ("--grid-duration", grid["duration"] if grid else 1.0)):
        if not (np.isfinite(val) and val >= 4 * paper.TS):
            fail(f"{name} must be >= {4 * paper.TS:g} s, got {val}")
    if args.jobs < 1:
        fail(f"--jobs must be >= 1, got {args.jobs}")
    if docs and not DOC_FILE.is_file():
        fail(f"{DOC_FILE} not found (needed by --docs)")

    wall = time.perf_counter()
    robot = aprmpc.load_robot(paper.ROBOT)
    reference = aprmpc.PaperReference()
    settings = paper.settings(robot, reference)
    settings["chosen"]["duration_s"] = duration
    if grid is not None:
        settings["chosen"]["grid"] = {k: list(v) if isinstance(v, tuple) else v
                                      for k, v in grid.items()}
    out.mkdir(parents=True, exist_ok=True)
    _write_text(out / "settings.json", json.dumps(settings, indent=2) + "\n")
    print(f"reproduce_paper: {paper.ROBOT}, Ts = {paper.TS} s, Np = {paper.NP}, runs of "
          f"{duration:g} s" + (f", grid runs of {grid['duration']:g} s" if grid else "")
          + f", {args.jobs} worker(s); settings in {out / 'settings.json'}", flush=True)

    specs = paper.main_specs(duration, args.seed)
    if grid is not None:
        specs["grid"] = paper.grid_specs(grid, args.seed)
    res = run_all(specs, args.jobs)
    spec_of = {s.key: s for lst in specs.values() for s in lst}
    for lst in specs.values():  # the kept version of a spec wins
        for s in lst:
            if s.keep:
                spec_of[s.key] = s
    failed = [k for k, r in res.items() if r["status"] != "complete"]
    recs = {}
    for k, r in res.items():
        if "record" in r:
            recs[k] = (spec_of[k], r["record"])
            aprmpc.save_record(r["record"], out / "records" / k)
    controller_settings = {k: r["controller_settings"] for k, r in res.items()
                           if spec_of[k].keep}
    settings["controllers"] = controller_settings
    settings["scenarios"] = {k: r["scenario"] for k, r in res.items() if spec_of[k].keep}
    command = "python scripts/reproduce_paper.py" + ("" if not argv else " " + shlex.join(argv))
    results = {
        "meta": {"command": command, "duration": duration, "quick": bool(args.quick),
                 "grid": grid and {k: list(v) if isinstance(v, tuple) else v
                                   for k, v in grid.items()},
                 "jobs": args.jobs, "seed": args.seed, "n_runs": len(res),
                 "versions": aprmpc.sim.runner.package_versions(), "wall_time_s": 0.0,
                 "failed_runs": failed},
        "settings": settings,
        "runs": {k: run_summary(spec_of[k], r) for k, r in sorted(res.items())},
    }
    print("figures:", flush=True)
    results["figures"] = make_figures(recs, out, duration, build_tables(results))
    results["meta"]["wall_time_s"] = time.perf_counter() - wall
    write_outputs(results, out)
    if docs:
        update_docs(results, out)
    print(f"\nwrote {out}/: REPORT.md, results.json, settings.json, "
          f"{len(results['tables'])} tables (CSV + md), {len(results['figures'])} figures")
    for v in results["verdicts"]:
        print(f"  [{'yes' if v['holds'] else ' no'}] {v['claim']} ({v['metric']})")
    print(f"total wall time {time.perf_counter() - wall:.1f} s")
    if failed:
        print(f"reproduce_paper.py: {len(failed)} run(s) did not complete: {', '.join(failed)}",
              file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
