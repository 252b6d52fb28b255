"""``aprmpc replay``: run records in meshcat (browser), as a static page, or as a figure."""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

from .common import EXIT_FAILURE, EXIT_OK, UsageError, make_parser, run_main, say

PROG = "aprmpc replay"

DETAILS = """
The robot is the one named in the record's metadata (meta["robot"]). With --html the
replay is written as one self-contained HTML page that opens offline; with --plot the
joint positions, tracking errors and torques are written as a PNG figure. Without either
(and without --no-serve) a meshcat server is started on 127.0.0.1, its URL printed, and
the replay served until Ctrl-C (exit 0) or until the server dies (exit 1). --compare adds
more records of the same robot: they are drawn side by side in the replay and overlaid
in the figure. A record is a folder written by aprmpc track (or a version-1 .npz file).

Exit codes: 0 done, 1 the server failed, 2 usage error (bad option, damaged record,
unknown robot).
"""

EXAMPLES = """
aprmpc replay runs/three_link_aprmpc_disturbed_seed0
aprmpc replay runs/a --compare runs/b --html out/replay.html
aprmpc replay runs/a --plot out/a.png --no-serve
"""


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``aprmpc replay``."""
    p = make_parser(PROG, "Replay saved run records in meshcat, or write them as a static "
                          "page or a figure.", DETAILS, EXAMPLES)
    p.add_argument("record", type=Path, metavar="RECORD", help="run record (folder)")
    p.add_argument("--speed", type=float, default=1.0, metavar="S",
                   help="playback speed, 1 = real time (default: 1)")
    p.add_argument("--html", type=Path, metavar="FILE",
                   help="write the replay as a self-contained HTML page")
    p.add_argument("--plot", type=Path, metavar="FILE.png",
                   help="write the figure (q vs reference, error, torque) as a PNG")
    p.add_argument("--no-serve", action="store_true",
                   help="do not start the live meshcat server")
    p.add_argument("--compare", type=Path, nargs="+", default=[], metavar="RECORD2",
                   help="more records of the same robot to show beside the first")
    p.add_argument("--ghost", action="store_true",
                   help="superpose the compared runs as ghosts instead of side by side")
    p.add_argument("--salvage", action="store_true",
                   help="read a damaged record up to its last intact chunk")
    return p


def _labels(records) -> list[str]:
    labels = []
    for i, rec in enumerate(records):
        base = str(rec.meta.get("controller") or f"run{i + 1}")
        label, k = base, 2
        while label in labels:
            label, k = f"{base}-{k}", k + 1
        labels.append(label)
    return labels


def _run(args: argparse.Namespace) -> int:
    import aprmpc

    if not (math.isfinite(args.speed) and args.speed > 0):
        raise UsageError(f"--speed must be a positive number, got {args.speed}")
    paths = [args.record, *args.compare]
    records = [aprmpc.load_record(p, salvage=args.salvage) for p in paths]
    robot_names = []
    for p, rec in zip(paths, records, strict=True):
        name = rec.meta.get("robot")
        if not name:
            raise aprmpc.RecordError(f"run record {p} has no meta['robot'] naming its robot")
        robot_names.append(str(name))
    if len(set(robot_names)) > 1:
        raise UsageError("--compare needs records of one robot, got "
                         + ", ".join(f"{p}: {n}" for p, n in zip(paths, robot_names,
                                                                 strict=True)))
    labels = _labels(records)
    serve = args.html is None and args.plot is None and not args.no_serve
    if args.plot is not None:
        from aprmpc.viz.plotting import plot_record, plot_records

        if len(records) == 1:
            plot_record(records[0], args.plot)
        else:
            plot_records(dict(zip(labels, records, strict=True)), args.plot)
        say(args, f"wrote {args.plot}")
    if args.html is None and not serve:
        return EXIT_OK

    from aprmpc.viz.replay import Replay

    try:
        robot = aprmpc.load_robot(robot_names[0])
    except (aprmpc.RobotNotFound, aprmpc.RobotFileError) as exc:
        raise UsageError(f"the robot of {paths[0]}: {exc}") from exc
    replay = Replay(robot, records, speed=args.speed, labels=labels,
                    layout="ghost" if args.ghost else "side")
    if args.html is not None:
        replay.write_html(args.html)
        say(args, f"wrote {args.html}")
    if not serve:
        return EXIT_OK
    try:
        replay.serve()
        say(args, "serving; press Ctrl-C to stop")
        while replay.serving:
            time.sleep(0.5)
        print(f"{PROG}: error: the meshcat server stopped", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        say(args, "\nstopping")
        return EXIT_OK
    finally:
        replay.close()


def main(argv: list[str] | None = None) -> int:
    """Run ``aprmpc replay`` with ``argv``; returns the exit code."""
    return run_main(PROG, build_parser(), argv, _run)


if __name__ == "__main__":
    sys.exit(main())
