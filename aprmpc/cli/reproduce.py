"""``aprmpc reproduce``: the paper's experiments (Tables 2-3, Figures 4-10) beside the paper.

The orchestration only: the experiments are defined in :mod:`aprmpc.paper.experiments`,
executed by :mod:`aprmpc.paper.execution`, tabulated, checked, rendered and drawn by
:mod:`aprmpc.paper.tables`, :mod:`~aprmpc.paper.verdicts`, :mod:`~aprmpc.paper.render`,
:mod:`~aprmpc.paper.figures` and written by :mod:`~aprmpc.paper.outputs`.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import shutil
import sys
import time
from pathlib import Path

from .common import EXIT_FAILURE, EXIT_OK, Failure, UsageError, make_parser, run_main, say

PROG = "aprmpc reproduce"
DEFAULT_OUT = Path("reproduction")

DETAILS = """
Runs the three-link arm with the paper's settings (Ts = 0.01 s, Np = 10, the section 5.1
reference, PID 107/50/10) and the choices of aprmpc/paper/experiments.py for everything
the paper leaves open:

  5.2  APRMPC with the paper's estimator (eq. 16) and lambda in {0.5, 0.1, 0.01}, no
       disturbance, and the default APRMPC for reference: Table 2, Figure 4 (and the
       same sweep under the disturbed scenario, which the paper does not have);
  5.3  APRMPC, MPC, PID without disturbance: Figures 5, 6, 7, joint-3 error ranges;
  5.4  the same under the "disturbed" scenario: Figures 8, 9, 10, Table 3;
  Table 3 again with APRMPC on the paper's law, offset-free MPC, the fair PID and
  computed torque added;
  a sensitivity grid of the Table 3 ranking over disturbance amplitude and payload mismatch.

The runs go through the sweep engine of the campaigns (aprmpc.campaign.map_runs): an
embedded dask LocalCluster (--workers, default one per core; 0 runs them in this
process) or an existing cluster (--scheduler tcp://HOST:8786). Each finished run is a row
of the Parquet dataset OUT/runs/<settings hash>/, so an interrupted reproduction, run
again with the same command, resumes where it stopped (--fresh runs everything again).

Writes into --out (default reproduction/): settings.json, results.json, REPORT.md, a CSV
and a markdown file per table, a PNG per figure with its data as CSV under data/, the
run records under records/ and the dataset under runs/. With --docs (the default in a
source checkout when --out is not given and --quick is not set) it copies the PNGs to
docs/figures/ and rewrites the generated blocks of docs/REPRODUCTION.md.

Exit codes: 0 every run completed, 1 some run did not, 2 usage error, 130 interrupted
(the finished runs are kept for the next invocation).
"""

EXAMPLES = """
aprmpc reproduce                          # full run; in a checkout also updates docs/
aprmpc reproduce --quick --out /tmp/repro --workers 0
aprmpc reproduce --scheduler tcp://10.0.0.5:8786
aprmpc reproduce --regenerate             # re-render the markdown from results.json
"""


def checkout_docs() -> Path | None:
    """``docs/`` of the source checkout aprmpc runs from, or None (e.g. a wheel install)."""
    import aprmpc

    docs = Path(aprmpc.__file__).resolve().parents[1] / "docs"
    return docs if (docs / "REPRODUCTION.md").is_file() else None


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``aprmpc reproduce``."""
    from aprmpc.paper import experiments as paper

    p = make_parser(PROG, "Reproduce the paper's experiments (Tables 2-3, Figures 4-10) side "
                          "by side with the paper.", DETAILS, EXAMPLES)
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help=f"output folder (default: {DEFAULT_OUT}/)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help=f"length of the table/figure runs [s] (default {paper.DURATION:g}, "
                        f"--quick {paper.QUICK['duration']:g})")
    p.add_argument("--grid-duration", type=float, default=None, metavar="S",
                   help=f"length of the sensitivity runs [s] (default "
                        f"{paper.GRID['duration']:g}, --quick {paper.QUICK['grid']['duration']:g})")
    p.add_argument("--quick", action="store_true",
                   help="short runs and a 2 x 2 grid (what the tests run)")
    p.add_argument("--no-grid", action="store_true", help="skip the sensitivity grid")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes of the embedded dask cluster (default: one per "
                        "core); 0 runs in this process")
    p.add_argument("--scheduler", default=None, metavar="ADDR",
                   help="address of an existing dask scheduler (tcp://HOST:8786) instead of "
                        "the embedded cluster")
    p.add_argument("--fresh", action="store_true",
                   help="run every run again: remove OUT/runs/<settings hash>/ first "
                        "(default: resume, skipping the runs already there)")
    p.add_argument("--seed", type=int, default=paper.SEED, metavar="N",
                   help="scenario seed (default 0)")
    docs = p.add_mutually_exclusive_group()
    docs.add_argument("--docs", dest="docs", action="store_true", default=None,
                      help="copy the PNGs to DOCS/figures and regenerate DOCS/REPRODUCTION.md")
    docs.add_argument("--no-docs", dest="docs", action="store_false", help="leave docs/ alone")
    p.add_argument("--docs-dir", type=Path, default=None, metavar="DOCS",
                   help="the documentation folder (default: docs/ of the source checkout)")
    p.add_argument("--regenerate", action="store_true",
                   help="run nothing: re-render the tables and markdown from OUT/results.json")
    return p


def _run(args: argparse.Namespace, argv: list[str], command: str) -> int:
    import aprmpc
    from aprmpc.campaign.engine import CampaignInterrupted
    from aprmpc.paper import experiments as paper
    from aprmpc.paper.execution import run_all, runs_folder, settings_hash
    from aprmpc.paper.figures import make_figures
    from aprmpc.paper.outputs import update_docs, write_outputs
    from aprmpc.paper.queries import run_summary
    from aprmpc.paper.tables import build_tables
    from aprmpc.records.atomic import write_text
    from aprmpc.system_info import git_info, package_versions

    out = args.out if args.out is not None else DEFAULT_OUT
    docs_dir = args.docs_dir if args.docs_dir is not None else checkout_docs()
    docs = args.docs if args.docs is not None else (
        args.out is None and not args.quick and docs_dir is not None)
    if docs and (docs_dir is None or not (docs_dir / "REPRODUCTION.md").is_file()):
        where = docs_dir / "REPRODUCTION.md" if docs_dir else "docs/REPRODUCTION.md"
        raise UsageError(f"{where} not found (needed by --docs; give --docs-dir)")
    if args.regenerate:
        path = out / "results.json"
        if not path.is_file():
            raise UsageError(f"{path} not found: run without --regenerate first")
        try:
            results = json.loads(path.read_text())
        except ValueError as exc:
            raise UsageError(f"{path} is not valid JSON: {exc}") from exc
        write_outputs(results, out)
        if docs:
            update_docs(results, out, docs_dir)
        say(args, f"re-rendered the tables and markdown of {out}/ from {path}")
        return EXIT_OK
    q = paper.QUICK if args.quick else None
    duration = args.duration or (q["duration"] if q else paper.DURATION)
    grid = None if args.no_grid else dict(q["grid"] if q else paper.GRID)
    if grid is not None and args.grid_duration:
        grid["duration"] = args.grid_duration
    for name, val in (("--duration", duration),
                      ("--grid-duration", grid["duration"] if grid else 1.0)):
        if not (math.isfinite(val) and 4 * paper.TS <= val <= 1e5):
            raise UsageError(f"{name} must be between {4 * paper.TS:g} s and 1e5 s, got {val}")
    if args.workers is not None and not 0 <= args.workers <= 256:
        raise UsageError(f"--workers must be between 0 and 256, got {args.workers}")
    if args.scheduler and args.workers is not None:
        raise UsageError("--workers applies to the embedded cluster, not to --scheduler")
    if args.seed < 0:
        raise UsageError(f"--seed must be >= 0, got {args.seed}")
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")  # the workers: one BLAS thread per process

    wall = time.perf_counter()
    robot = aprmpc.load_robot(paper.ROBOT)
    reference = aprmpc.PaperReference()
    settings = paper.settings(robot, reference)
    settings["chosen"]["duration_s"] = duration
    if grid is not None:
        settings["chosen"]["grid"] = {k: list(v) if isinstance(v, tuple) else v
                                      for k, v in grid.items()}
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / "settings.json", json.dumps(settings, indent=2) + "\n")
    workers = args.workers if args.scheduler else (
        args.workers if args.workers is not None else os.cpu_count() or 1)
    where = (args.scheduler or (f"{workers} local worker process(es)" if workers
                                else "this process"))
    say(args, f"reproduce_paper: {paper.ROBOT}, Ts = {paper.TS} s, Np = {paper.NP}, runs of "
              f"{duration:g} s" + (f", grid runs of {grid['duration']:g} s" if grid else "")
              + f", on {where}; settings in {out / 'settings.json'}")

    specs = paper.main_specs(duration, args.seed)
    if grid is not None:
        specs["grid"] = paper.grid_specs(grid, args.seed)
    digest = settings_hash()
    if args.fresh:
        shutil.rmtree(runs_folder(out, digest), ignore_errors=True)
    try:
        res, info = run_all(specs, workers=workers, scheduler=args.scheduler, out=out,
                            digest=digest, print_fn=lambda line: say(args, line))
    except CampaignInterrupted as exc:
        print(f"{PROG}: interrupted after {len(exc.results)} more run(s); the finished runs "
              f"are kept in {runs_folder(out, digest)}: run the same command again to resume",
              file=sys.stderr)
        raise KeyboardInterrupt from None
    raised = {k: r for k, r in res.items() if r["metrics"] is None}
    if raised:
        first = {k: (r["exception"].strip().splitlines() or [""])[0] for k, r in raised.items()}
        raise Failure(f"{len(raised)} run(s) raised and give no numbers ("
                      + "; ".join(f"{k}: [{r['status']}] {first[k]}" for k, r in raised.items())
                      + "); after fixing the cause, run again with --fresh")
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
    settings["controllers"] = {k: r["controller_settings"] for k, r in res.items()
                               if spec_of[k].keep}
    settings["scenarios"] = {k: r["scenario"] for k, r in res.items() if spec_of[k].keep}
    results = {
        "meta": {"command": command + ("" if not argv else " " + shlex.join(argv)),
                 "duration": duration, "quick": bool(args.quick),
                 "grid": grid and {k: list(v) if isinstance(v, tuple) else v
                                   for k, v in grid.items()},
                 "workers": where, "seed": args.seed, "n_runs": len(res),
                 "resumed_runs": info["resumed"], "settings_hash": digest,
                 "versions": package_versions(), "git": git_info(), "wall_time_s": 0.0,
                 "failed_runs": failed},
        "settings": settings,
        "runs": {k: run_summary(spec_of[k], r) for k, r in sorted(res.items())},
    }
    say(args, "figures:")
    results["figures"] = make_figures(recs, out, duration, build_tables(results))
    results["meta"]["wall_time_s"] = time.perf_counter() - wall
    write_outputs(results, out)
    if docs:
        update_docs(results, out, docs_dir)
    say(args, f"\nwrote {out}/: REPORT.md, results.json, settings.json, "
              f"{len(results['tables'])} tables (CSV + md), {len(results['figures'])} figures")
    for v in results["verdicts"]:
        say(args, f"  [{'yes' if v['holds'] else ' no'}] {v['claim']} ({v['metric']})")
    say(args, f"total wall time {time.perf_counter() - wall:.1f} s")
    if failed:
        print(f"{PROG}: {len(failed)} run(s) did not complete: {', '.join(failed)}",
              file=sys.stderr)
        return EXIT_FAILURE
    return EXIT_OK


def main(argv: list[str] | None = None, *, command: str = "aprmpc reproduce") -> int:
    """Run ``aprmpc reproduce`` with ``argv``; ``command`` is how results.json names it."""
    argv = sys.argv[1:] if argv is None else list(argv)
    return run_main(PROG, build_parser(), argv, lambda args: _run(args, argv, command))


if __name__ == "__main__":
    sys.exit(main())
