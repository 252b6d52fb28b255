"""The paper's qualitative claims, each checked on our numbers."""

from __future__ import annotations

import itertools

import numpy as np

from . import experiments as paper
from .tables import column as _col

__all__ = ["build_verdicts"]

LABELS = paper.CONTROLLER_LABELS


def _order_holds(vals: list[float]) -> bool:
    return all(a < b for a, b in itertools.pairwise(vals))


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
