"""APRMPC on every arm: start, track and beat MPC and computed torque with default settings.

For every named fixed-base arm (``aprmpc.KNOWN_ROBOTS``, plus the UR10's joint-limited URDF
loaded by path), every horizon Np ∈ {5, 10, 20, 40} and the scenarios ``nominal`` and
``disturbed`` (sized by each arm's inertia), it runs APRMPC and the MPC baseline with
default settings, and computed torque (no horizon), for ``--duration`` seconds from rest on
the arm's default reference, and writes ``docs/GENERALITY.md`` (the table) and
``benchmarks/results/generality.json``.

Columns: tail RMSE [rad] (second half, true state) of APRMPC / MPC / CTC; APRMPC's
fallbacks after 0.5 s; its terminal-set relaxations after 0.5 s (on the nominal plant
there must be none: the start-up transient, at rest behind a moving reference, is the
first 0.5 s); its step-time median [µs]; and the verdict of the issue's criteria: started,
0 fallbacks after 0.5 s, 0 relaxations after 0.5 s on ``nominal``, tail RMSE below MPC's
and CTC's on ``disturbed``.

    python benchmarks/generality.py                  # ~10 min on 2 cores
    python benchmarks/generality.py --quick          # 3 arms, Np 10, 3 s
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
ARMS = ("three_link", "ur3", "ur5", "ur10", "ur10_joint_limited", "panda", "xarm7", "z1",
        "so100", "so101", "talos_arm", "finger_edu")
HORIZONS = (5, 10, 20, 40)
SCENARIOS = ("nominal", "disturbed")


def _robot(arm: str):
    import aprmpc

    if arm == "ur10_joint_limited":
        return aprmpc.load_robot(aprmpc.load_robot("ur10").urdf_path.parent
                                 / "ur10_joint_limited_robot.urdf")
    return aprmpc.load_robot(arm)


def run_one(spec: dict) -> dict:
    """One closed-loop run; a row of the table's data (importable for the engine)."""
    import logging

    import aprmpc

    logging.getLogger("aprmpc").setLevel(logging.ERROR)
    robot = _robot(spec["arm"])
    ref = aprmpc.default_reference(robot)
    opts = {"Np": spec["Np"]} if spec["controller"] != "ctc" else {}
    row = dict(spec)
    try:
        ctrl = aprmpc.make_controller(spec["controller"], robot, ref, 0.01, **opts)
    except aprmpc.AprmpcError as exc:
        row.update(status="refused", error=f"{type(exc).__name__}: {exc}")
        return row
    plant = aprmpc.Plant(robot, aprmpc.make_scenario(spec["scenario"], robot).config)
    rec = aprmpc.run(ctrl, plant, spec["duration"])
    m = rec.meta["metrics"]
    late = rec.t >= 0.5
    row.update(status=rec.meta["status"], rmse_tail=m["rmse_tail"],
               fallbacks_late=int(np.sum(rec.qp_status[late] == 2)),
               relaxations_late=int(np.sum(rec.qp_status[late] == 1)),
               soft_late=int(np.sum(rec.qp_status[late] == 3)),
               violations=m["constraint_violations"], step_us=m["step_time_us"]["median"])
    return row


def _specs(arms, horizons, duration) -> dict[str, dict]:
    specs = {}
    for arm in arms:
        for sc in SCENARIOS:
            specs[f"{arm}-{sc}-ctc"] = {"arm": arm, "scenario": sc, "controller": "ctc",
                                        "Np": 0, "duration": duration}
            for Np in horizons:
                for c in ("aprmpc", "mpc"):
                    specs[f"{arm}-{sc}-{c}-{Np}"] = {"arm": arm, "scenario": sc,
                                                    "controller": c, "Np": Np,
                                                    "duration": duration}
    return specs


def _table(rows: dict[str, dict], arms, horizons) -> tuple[str, dict]:
    lines = ["| arm | scenario | Np | APRMPC | MPC | CTC | fallbacks | relaxations | "
             "step [µs] | verdict |", "|---|---|---|---|---|---|---|---|---|---|"]
    passed = failed = 0

    def fmt(r):
        if r is None:
            return "—"
        if r["status"] != "complete":
            return f"**{r['status'].split(':')[0]}**"
        return f"{r['rmse_tail']:.2e}"

    for arm in arms:
        for sc in SCENARIOS:
            ctc = rows.get(f"{arm}-{sc}-ctc")
            for Np in horizons:
                a = rows.get(f"{arm}-{sc}-aprmpc-{Np}")
                m = rows.get(f"{arm}-{sc}-mpc-{Np}")
                ok = a is not None and a["status"] == "complete"
                why = []
                if not ok:
                    why.append("did not complete" if a else "missing")
                else:
                    if a["fallbacks_late"] or a["soft_late"]:
                        why.append("fallback/soft after 0.5 s")
                    if sc == "nominal" and a["relaxations_late"]:
                        why.append("relaxation after 0.5 s")
                    if sc == "disturbed":
                        for name, other in (("MPC", m), ("CTC", ctc)):
                            if (other is not None and other["status"] == "complete"
                                    and a["rmse_tail"] >= other["rmse_tail"]):
                                why.append(f"not below {name}")
                verdict = "PASS" if not why else "FAIL: " + ", ".join(why)
                passed += not why
                failed += bool(why)
                lines.append(
                    f"| {arm} | {sc} | {Np} | {fmt(a)} | {fmt(m)} | {fmt(ctc)} | "
                    f"{a['fallbacks_late'] if ok else '—'} | "
                    f"{a['relaxations_late'] if ok else '—'} | "
                    f"{a['step_us']:.0f} | {verdict} |" if ok else
                    f"| {arm} | {sc} | {Np} | {fmt(a)} | {fmt(m)} | {fmt(ctc)} | — | — | — | "
                    f"{verdict}: {a.get('error', '') if a else ''} |")
    return "\n".join(lines), {"passed": passed, "failed": failed}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="3 arms, Np 10, 3 s runs")
    p.add_argument("--duration", type=float, default=6.0, help="run length [s] (default 6)")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: cores)")
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "GENERALITY.md")
    args = p.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    import aprmpc
    from aprmpc.campaign.engine import map_runs
    from aprmpc.system_info import machine

    arms, horizons, duration = ARMS, HORIZONS, args.duration
    if args.quick:
        arms, horizons, duration = ("three_link", "ur10", "xarm7"), (10,), 3.0
        args.out = ROOT / "benchmarks" / "results" / "tmp_generality_quick.md"
    rows = map_runs(run_one, _specs(arms, horizons, duration), workers=args.workers,
                    schema=None, desc="generality")
    table, score = _table(rows, arms, horizons)
    info = machine()
    text = (f"# APRMPC on every arm (default settings)\n\n"
            f"Generated by `python benchmarks/generality.py` on {info.get('date', '')} "
            f"({info.get('cpu', '')}; aprmpc {aprmpc.__version__}). {duration:g} s runs "
            f"from rest on each arm's default reference; tail = second half; fallbacks and "
            f"relaxations counted after 0.5 s. Scenarios for arms other than the paper's are "
            f"sized by the arm's inertia (`aprmpc/sim/scenarios.py`). Step medians are of "
            f"runs that shared the machine's two cores (two at a time): for timings see "
            f"docs/BENCHMARKS.md.\n\n"
            f"**{score['passed']} of {score['passed'] + score['failed']} rows pass.**\n\n"
            f"{table}\n")
    from aprmpc.records.atomic import atomic_write

    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(args.out, lambda f: f.write(text.encode()))
    out_json = args.out.with_suffix(".json") if args.quick else \
        ROOT / "benchmarks" / "results" / "generality.json"
    js = json.dumps({"machine": info, "rows": rows}, indent=1, default=str)
    atomic_write(out_json, lambda f: f.write(js.encode()))
    print(text)
    return 0 if score["failed"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
