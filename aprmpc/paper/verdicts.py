"""The paper's qualitative claims, each checked on our numbers.

The claims about APRMPC are checked twice where both rows exist: for APRMPC as aprmpc
defines it (payload and torque-bias estimator) and for APRMPC with the paper's own
estimator (eq. 16, λ = 0.01), the algorithm the paper describes.
"""

from __future__ import annotations

import itertools

from . import experiments as paper
from .tables import column as _col

__all__ = ["build_verdicts"]

LABELS = paper.CONTROLLER_LABELS
#: the two APRMPC rows and how a claim names the second
_APRMPCS = (("aprmpc", ""), (paper.PAPER_LAW, " [APRMPC with the paper's law, λ = 0.01]"))


def _order_holds(vals: list[float]) -> bool:
    return all(a < b for a, b in itertools.pairwise(vals))


def _lambda_verdicts(add, tables: dict) -> None:
    """λ = 0.01 best, and RMSE falling with λ, on the paper's law; plus the default APRMPC
    against the paper's law at λ = 0.01 (extension)."""
    law, default = LABELS[paper.PAPER_LAW], LABELS["aprmpc"]
    for name, suffix, scen in (("table2", "", "no disturbance"),
                               ("table2_disturbed", " (extension)", "disturbed")):
        t = tables[name]
        cc, cl, cj = _col(t, "controller"), _col(t, "lambda"), _col(t, "joint")
        for key, metric in (("ours_rmse_tail", "RMSE tail"), ("ours_rmse_whole", "RMSE whole")):
            c = _col(t, key)
            per = {(r[cl], r[cj]): r[c] for r in t["rows"] if r[cc] == law}
            ref = {r[cj]: r[c] for r in t["rows"] if r[cc] == default}
            lams = paper.LAMBDAS
            best = all(per[(0.01, j)] <= min(per[(lam, j)] for lam in lams) for j in (1, 2, 3))
            mono = all(_order_holds([per[(lam, j)] for lam in (0.01, 0.1, 0.5)])
                       for j in (1, 2, 3))
            spread = max((max(per[(lam, j)] for lam in lams) - min(per[(lam, j)] for lam in lams))
                         / min(per[(lam, j)] for lam in lams) for j in (1, 2, 3))
            ev = "; ".join(f"joint {j}: " + ", ".join(f"λ={lam:g} {per[(lam, j)]:.3e}"
                                                      for lam in lams) for j in (1, 2, 3))
            best_lam = [min(lams, key=lambda lam, j=j: per[(lam, j)]) for j in (1, 2, 3)]
            ev += (f"; largest spread across λ: {100 * spread:.2g} %; lowest RMSE at λ = "
                   + ", ".join(f"{b:g} (joint {j})" for j, b in enumerate(best_lam, 1)))
            says = "yes" if not suffix else "—"
            add(f"λ = 0.01 gives the lowest RMSE on every joint, {scen}{suffix}", metric, best,
                ev, says)
            add(f"RMSE falls as λ falls (0.5 → 0.1 → 0.01) on every joint, {scen}{suffix}",
                metric, mono, "see the line above", says)
            below = all(ref[j] < per[(0.01, j)] for j in (1, 2, 3))
            add(f"{default} (payload + bias estimator) has a lower RMSE than the paper's law at "
                f"λ = 0.01 on every joint, {scen} (extension)", metric, below,
                "; ".join(f"joint {j}: {ref[j]:.3e} vs {per[(0.01, j)]:.3e}" for j in (1, 2, 3)),
                "—")


def _order3(t: dict, key: str, first: str, rows_sel=None) -> tuple[bool, str, dict]:
    """Does ``first`` < MPC < PID (paper) hold in column ``key`` of ``t``?"""
    c = _col(t, key)
    rows = [r for r in t["rows"] if rows_sel is None or rows_sel(r)]
    by = {r[_col(t, "controller")]: r[c] for r in rows}
    order = (first, *paper.TABLE3_CONTROLLERS[1:])
    vals = [by[LABELS[k]] for k in order]
    ev = " vs ".join(f"{LABELS[k]} {by[LABELS[k]]:.3e}" for k in order)
    return _order_holds(vals), ev, by


def build_verdicts(tables: dict) -> list[dict]:
    """The paper's qualitative claims, each checked on our numbers."""
    out = []

    def add(claim, metric, holds, evidence, paper_says="yes"):
        out.append({"claim": claim, "metric": metric, "paper": paper_says,
                    "holds": bool(holds), "evidence": evidence})

    _lambda_verdicts(add, tables)
    ext, s53, t3 = tables["table3_extended"], tables["sec53"], tables["table3"]

    def nominal(r):
        return r[0] == "nominal"

    def disturbed(r):
        return r[0] == "disturbed"

    for first, suffix in _APRMPCS:
        for key, metric in (("ours_rmse_tail", "RMSE tail"), ("ours_rmse_whole", "RMSE whole")):
            h, ev, _ = _order3(ext, key, first, nominal)
            add(f"No disturbance (§5.3): RMSE APRMPC < MPC < PID{suffix}", metric, h, ev)
        for key, metric in (("ours_max_abs_tail", "max |e₃| tail"),
                            ("ours_max_abs", "max |e₃| whole")):
            h, ev, _ = _order3(s53, key, first)
            add(f"No disturbance (§5.3): joint-3 error APRMPC < MPC < PID{suffix}", metric, h, ev)
    c = _col(ext, "ours_max_abs_tail")
    worst = {r[1]: r[c] for r in ext["rows"] if r[0] == "nominal"}
    tracks = all(worst[LABELS[k]] < paper.TRACKS_MAX_ERROR for k in paper.FIGURE_CONTROLLERS)
    add(f"No disturbance (§5.3): all three controllers track stably "
        f"(max |e| over the tail < {paper.TRACKS_MAX_ERROR:g} rad)", "max |e| tail", tracks,
        ", ".join(f"{LABELS[k]} {worst[LABELS[k]]:.3e}" for k in paper.FIGURE_CONTROLLERS))
    for first, suffix in _APRMPCS:
        for key, metric in (("ours_rmse_tail", "RMSE tail"), ("ours_rmse_whole", "RMSE whole")):
            h, ev, _ = _order3(ext, key, first, disturbed)
            add(f"Under disturbance (Table 3): RMSE APRMPC < MPC < PID{suffix}", metric, h, ev)
        h, ev, _ = _order3(ext, "ours_iafv_whole", first, disturbed)
        add(f"Under disturbance (Table 3): IAFV APRMPC < MPC < PID{suffix}", "IAFV whole", h, ev)
    h, ev, _ = _order3(t3, "ours_iafv_tail", "aprmpc")
    add("Under disturbance (Table 3): IAFV APRMPC < MPC < PID", "IAFV tail", h, ev)
    for first, suffix in _APRMPCS:
        for key, metric in (("ours_rmse_tail", "RMSE tail"), ("ours_rmse_whole", "RMSE whole")):
            cc = _col(ext, key)
            by = {(r[0], r[1]): r[cc] for r in ext["rows"]}
            nom, dist = by[("nominal", LABELS[first])], by[("disturbed", LABELS[first])]
            add("APRMPC is more accurate with the disturbance than without (Table 3's 5.62e-7 "
                f"against Table 2's λ = 0.01 row){suffix}", metric, dist < nom,
                f"disturbed {dist:.3e} vs no disturbance {nom:.3e}")
    n_ext = len(paper.TABLE3_EXTENDED_CONTROLLERS)
    for key, metric in (("ours_rmse_tail", "RMSE tail"), ("ours_iafv_whole", "IAFV whole")):
        cc = _col(ext, key)
        by = {r[1]: r[cc] for r in ext["rows"] if r[0] == "disturbed"}
        best = min(by, key=by.get)
        add(f"Under disturbance, with the fair baselines: APRMPC has the lowest {metric} of "
            f"all {n_ext} controllers", metric, best == LABELS["aprmpc"],
            ", ".join(f"{k} {v:.3e}" for k, v in by.items()) + f"; lowest: {best}", "—")
        add(f"Under disturbance: APRMPC's {metric} is below offset-free MPC's (the same bias "
            "estimate without payload estimate and tube)", metric,
            by[LABELS["aprmpc"]] < by[LABELS["ofmpc"]],
            f"APRMPC {by[LABELS['aprmpc']]:.3e} vs offset-free MPC {by[LABELS['ofmpc']]:.3e}",
            "—")
    sens = tables.get("sensitivity")
    if sens:
        n = len(sens["rows"])
        for metric, pre in (("RMSE tail", "rmse_tail_"), ("IAFV whole", "iafv_")):
            ca = _col(sens, pre + "aprmpc")
            others = [_col(sens, pre + c) for c in paper.GRID_CONTROLLERS if c != "aprmpc"]
            first_n = sum(all(r[ca] < r[o] for o in others) for r in sens["rows"])
            add(f"Sensitivity grid: APRMPC has the lowest {metric} in every cell", metric,
                first_n == n, f"lowest in {first_n} of {n} cells", "—")
            for c in ("mpc", "ofmpc"):
                cm = _col(sens, pre + c)
                below = sum(r[ca] < r[cm] for r in sens["rows"])
                add(f"Sensitivity grid: APRMPC's {metric} is below {LABELS[c]}'s in every cell",
                    metric, below == n, f"below {LABELS[c]} in {below} of {n} cells", "—")
    return out

