"""The reproduction's tables, built from ``results["runs"]`` alone (so they can be
re-rendered from ``results.json`` without simulating)."""

from __future__ import annotations

from . import experiments as paper
from .queries import find_run as _find

__all__ = ["build_tables", "column", "ranking"]

LABELS = paper.CONTROLLER_LABELS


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
        for c, lam in [(paper.PAPER_LAW, lam) for lam in paper.LAMBDAS] + [("aprmpc", None)]:
            r = _find(runs, c, scen, lam=lam, duration=D)
            for j in range(3):
                p = P["table2"][lam][j] if name == "table2" and lam is not None else None
                tail = r["metrics"]["rmse_tail_per_joint"][j]
                whole = r["metrics"]["rmse_per_joint"][j]
                rows.append([LABELS[c], lam, j + 1, p, tail, whole, tail / p if p else None])
        cols = [("controller", "controller"), ("lambda", "λ"), ("joint", "joint"),
                ("paper_rmse", "paper RMSE [rad]"), ("ours_rmse_tail", "ours, tail [rad]"),
                ("ours_rmse_whole", "ours, whole run [rad]"),
                ("ratio_tail_to_paper", "ours tail / paper")]
        ext = (f"The last three rows (extension) are the default {LABELS['aprmpc']} (payload "
               "and torque-bias estimator), in which λ has no role.")
        if name == "table2":
            tables[name] = _table(
                "Table 2 — per-joint RMSE by λ of the paper's estimator (eq. 16), no "
                "disturbance", cols, rows,
                "RMSE per joint; the comparison column is the tail (second half of the run), "
                "the whole run includes the start-up transient. " + ext)
        else:
            keep = [0, 1, 2, 4, 5]
            tables[name] = _table(
                "Table 2 under disturbance (not in the paper) — per-joint RMSE by λ of the "
                "paper's estimator, disturbed scenario", [cols[i] for i in keep],
                [[r[i] for i in keep] for r in rows],
                "The paper's λ sweep has no model mismatch; this one has (see settings). "
                + ext)
    # §5.3 joint-3 error range
    rows = []
    for c in paper.TABLE3_EXTENDED_CONTROLLERS:
        r = _find(runs, c, "nominal", duration=D)["metrics"]
        pr = P["sec53_joint3"].get(paper.PAPER_NAME.get(c, c))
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
            p = P["table3"].get(paper.PAPER_NAME.get(c, c)) if scen == "disturbed" else None
            rows.append([scen, LABELS[c], p["rmse"] if p else None, r["rmse_tail"], r["rmse"],
                         r["max_abs_error_tail"], p["iafv"] if p else None, r["iafv"],
                         r["qp_failures"], r["terminal_relaxations"],
                         r["constraint_violations"], r["step_time_median_us"]])
    tables["table3_extended"] = _table(
        "Table 3 extended — with APRMPC on the paper's law (λ = 0.01), offset-free MPC, "
        "the fair PID and computed torque, both scenarios",
        [("scenario", "scenario"), ("controller", "controller"),
         ("paper_rmse", "paper RMSE [rad]"), ("ours_rmse_tail", "RMSE, tail [rad]"),
         ("ours_rmse_whole", "RMSE, whole run [rad]"),
         ("ours_max_abs_tail", "max |e|, tail [rad]"), ("paper_iafv", "paper IAFV [N·m]"),
         ("ours_iafv_whole", "IAFV, whole run [N·m]"), ("qp_failures", "QP failures"),
         ("terminal_relaxations", "terminal-set relaxations"),
         ("constraint_violations", "constraint violations"),
         ("step_time_median_us", "median step [µs]")], rows,
        "The paper's figures stand beside both APRMPC rows. Constraint violations count "
        "samples whose commanded torque or true state left the limits; step times depend "
        "on the machine and its load.")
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
                rows.append([mf, ds, *rmse.values(), ranking(rmse), *iafv.values(),
                             ranking(iafv)])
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


def ranking(values: dict[str, float]) -> str:
    """Controllers from best (lowest value) to worst, as "A < B < C"."""
    order = sorted(values, key=lambda c: values[c])
    return " < ".join(LABELS[c] for c in order)


def column(table: dict, key: str) -> int:
    """Index of column ``key`` of ``table``."""
    return table["columns"].index(key)
