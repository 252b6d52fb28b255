"""Queries on the reproduction's results: one run's summary, and the run of a table cell."""

from __future__ import annotations

import math

from . import experiments as paper

__all__ = ["METRIC_KEYS", "find_run", "run_summary"]

LABELS = paper.CONTROLLER_LABELS

METRIC_KEYS = ("samples", "rmse", "rmse_tail", "rmse_per_joint", "rmse_tail_per_joint",
                "max_abs_error", "max_abs_error_tail", "iafv", "iafv_tail", "effort",
                "tail_window", "qp_failures", "terminal_relaxations", "constraint_violations",
                "nonfinite_torques", "error_min_per_joint", "error_max_per_joint",
                "error_min_tail_per_joint", "error_max_tail_per_joint")


def run_summary(spec: paper.RunSpec, res: dict) -> dict:
    """The JSON entry of one run in ``results["runs"]``: its spec, status and metrics."""
    m = res["metrics"]
    out = {k: m[k] for k in METRIC_KEYS if k in m}
    out["step_time_median_us"] = m["step_time_us"]["median"]
    return {"controller": spec.controller, "label": LABELS[spec.controller],
            "scenario": spec.scenario_dict(), "lam": spec.lam, "duration": spec.duration,
            "seed": spec.seed, "status": res["status"], "wall_s": res["wall_s"],
            "metrics": out}


def find_run(runs: dict, controller: str, scenario: str, lam=None, grid: tuple | None = None,
             duration: float | None = None) -> dict | None:
    """The run of ``runs`` (``results["runs"]``) with this controller, scenario, λ (of
    :data:`~aprmpc.paper.experiments.PAPER_LAW`; None: the default λ), grid cell
    ``(mass factor, disturbance scale)`` and duration."""
    for r in runs.values():
        sc = r["scenario"]
        if r["controller"] != controller or sc["name"] != scenario:
            continue
        if duration is not None and not math.isclose(r["duration"], duration):
            continue
        if controller == paper.PAPER_LAW:
            want = paper.LAMBDA if lam is None else lam
            have = paper.LAMBDA if r["lam"] is None else r["lam"]
            if not math.isclose(have, want):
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
