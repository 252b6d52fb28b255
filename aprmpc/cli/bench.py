"""``aprmpc bench``: the control step's wall time of each controller, on this machine."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

from .common import EXIT_FAILURE, EXIT_OK, UsageError, make_parser, run_main, say

PROG = "aprmpc bench"

DETAILS = """
Each controller runs the same closed loop (the robot's default reference from rest on the
chosen scenario's plant, the default configuration plus --set) and the wall time of its
control step is reported: median, 99th percentile and maximum after the first --warmup
steps, with the median QP iterations and the run's status. The header states the date,
CPU, core count, load average, BLAS thread settings and package versions: timings depend
on all of them. The repository's benchmarks/ folder has the detailed studies (time per
phase, the ProxQP-alone bound, scaling with the horizon, peer libraries).

Exit codes: 0 every run completed, 1 some run did not, 2 usage error.
"""

EXAMPLES = """
aprmpc bench
aprmpc bench --robot panda --controllers aprmpc,mpc --duration 5 --json bench.json
aprmpc bench --controllers aprmpc --set controller.Np=20
"""


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``aprmpc bench``."""
    import aprmpc

    p = make_parser(PROG, "Time the control step of each controller on this machine.",
                    DETAILS, EXAMPLES)
    p.add_argument("--robot", default="three_link", metavar="NAME|URDF",
                   help="robot (default: three_link)")
    p.add_argument("--controllers", default=",".join(aprmpc.CONTROLLERS), metavar="A,B",
                   help="comma-separated controllers (default: all: "
                        + ",".join(aprmpc.CONTROLLERS) + ")")
    p.add_argument("--scenario", default="nominal", choices=list(aprmpc.SCENARIOS),
                   metavar="NAME", help="plant scenario (default: nominal)")
    p.add_argument("--duration", type=float, default=3.0, metavar="S",
                   help="length of each run [s] (default: 3)")
    p.add_argument("--warmup", type=int, default=10, metavar="N",
                   help="first steps left out of the statistics (default: 10)")
    p.add_argument("--set", dest="assignments", metavar="KEY=VALUE", action="append",
                   default=[], help="a configuration key for every controller (see aprmpc "
                                    "track --help)")
    p.add_argument("--json", type=Path, metavar="FILE", help="write the results as JSON")
    return p


def _header() -> dict:
    from aprmpc.system_info import machine, package_versions

    blas = {k: os.environ.get(k, "unset") for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    return {**machine(), "blas_threads": blas, "versions": package_versions()}


def _run(args: argparse.Namespace) -> int:
    import aprmpc
    from aprmpc.config import Layer, build_run, compose, parse_assignment, set_dotted
    from aprmpc.exceptions import ConfigError
    from aprmpc.records.atomic import write_text

    names = [n.strip() for n in args.controllers.split(",") if n.strip()]
    unknown = [n for n in names if n not in aprmpc.CONTROLLERS]
    if not names or unknown:
        raise UsageError(f"--controllers: unknown {', '.join(unknown) or 'empty list'}; known "
                         f"controllers are {', '.join(aprmpc.CONTROLLERS)}")
    if not (np.isfinite(args.duration) and args.duration > 0):
        raise UsageError(f"--duration must be > 0 s, got {args.duration}")
    if args.warmup < 0:
        raise UsageError(f"--warmup must be >= 0, got {args.warmup}")
    sets = []
    for text in args.assignments:
        key, value = parse_assignment(text)
        data: dict = {}
        set_dotted(data, key, value)
        sets.append(Layer("--set", data, {key: f"--set {key}"}))
    header = _header()
    say(args, f"# aprmpc bench — {header['date']}, {header['cpu']}, {header['cores']} cores, "
              f"load {header['load_average']}, BLAS threads {header['blas_threads']}",
        "# " + ", ".join(f"{k} {v}" for k, v in header["versions"].items()), "")
    rows, failed = [], []
    for name in names:
        base = Layer("command line", {"robot": args.robot, "controller": name,
                                      "scenario": args.scenario, "duration": args.duration},
                     {"robot.name": "--robot", "duration": "--duration"})
        config = compose([base, *sets])
        try:
            built = build_run(config)
        except ConfigError as exc:
            raise UsageError(f"{name}: {exc.label or config.label(exc.key)}: "
                             f"{exc.message}") from exc
        if built.samples <= args.warmup + 1:
            raise UsageError(f"--duration {args.duration:g} s gives {built.samples} samples, "
                             f"not more than --warmup {args.warmup} + 1")
        rec = aprmpc.run(built.controller, built.plant, built.settings.duration, x0=built.x0,
                         meta=built.meta())
        st = rec.step_time[args.warmup:] * 1e6
        row = {"controller": name, "robot": built.robot.name, "samples": len(rec),
               "median_us": float(np.median(st)) if len(st) else None,
               "p99_us": float(np.percentile(st, 99)) if len(st) else None,
               "max_us": float(st.max()) if len(st) else None,
               "qp_iter_median": float(np.median(rec.qp_iter[args.warmup:])) if len(st)
               else None, "status": rec.meta["status"]}
        rows.append(row)
        if row["status"] != "complete":
            failed.append(name)
    width = max(len(r["controller"]) for r in rows)
    say(args, f"{'controller':<{width}}  {'median':>9}  {'p99':>9}  {'max':>9}  "
              f"{'QP iter':>7}  status", f"{'':<{width}}  {'[µs]':>9}  {'[µs]':>9}  "
              f"{'[µs]':>9}")
    for r in rows:
        if r["median_us"] is None:
            say(args, f"{r['controller']:<{width}}  {'—':>9}  {'—':>9}  {'—':>9}  {'—':>7}  "
                      f"{r['status']}")
            continue
        say(args, f"{r['controller']:<{width}}  {r['median_us']:9.1f}  {r['p99_us']:9.1f}  "
                  f"{r['max_us']:9.1f}  {r['qp_iter_median']:7.1f}  {r['status']}")
    if args.json:
        write_text(args.json, json.dumps({"machine": header, "robot": args.robot,
                                          "scenario": args.scenario,
                                          "duration": args.duration, "warmup": args.warmup,
                                          "results": rows}, indent=2) + "\n")
    if failed:
        print(f"{PROG}: error: runs that did not complete: {', '.join(failed)}",
              file=sys.stderr)
        return EXIT_FAILURE
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    """Run ``aprmpc bench`` with ``argv``; returns the exit code."""
    return run_main(PROG, build_parser(), argv, _run)


if __name__ == "__main__":
    sys.exit(main())
