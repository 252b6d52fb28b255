"""Replay a saved run record in meshcat, or write it as a static page or a figure.

The robot is the one named in the record's metadata (meta["robot"]). With --html the
replay is written as one self-contained HTML page that opens offline; with --plot the
joint positions, tracking errors and torques are written as a PNG figure. Without either
(and without --no-serve) a meshcat server is started on 127.0.0.1, its URL printed, and
the replay served until Ctrl-C. --compare adds more records of the same robot: they are
drawn side by side in the replay and overlaid in the figure.

examples:
  python scripts/replay.py runs/rampc.npz
  python scripts/replay.py runs/rampc.npz --compare runs/mpc.npz --html out/replay.html
  python scripts/replay.py runs/rampc.npz --plot out/rampc.png --no-serve
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from pathlib import Path


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("record", type=Path, metavar="RECORD", help="run record (.npz)")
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


def run(args: argparse.Namespace) -> int:
    import aprmpc

    if not (args.speed > 0 and args.speed != float("inf")):
        raise ValueError(f"--speed must be a positive number, got {args.speed}")
    paths = [args.record, *args.compare]
    records = [aprmpc.load_record(p) for p in paths]
    robot_names = []
    for p, rec in zip(paths, records, strict=True):
        name = rec.meta.get("robot")
        if not name:
            raise aprmpc.RecordError(f"run record {p} has no meta['robot'] naming its robot")
        robot_names.append(str(name))
    if len(set(robot_names)) > 1:
        raise ValueError("--compare needs records of one robot, got "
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
        print(f"wrote {args.plot}")

    if args.html is None and not serve:
        return 0

    from aprmpc.viz.viewer import Replay

    robot = aprmpc.load_robot(robot_names[0])
    replay = Replay(robot, records, speed=args.speed, labels=labels,
                    layout="ghost" if args.ghost else "side")
    if args.html is not None:
        replay.write_html(args.html)
        print(f"wrote {args.html}")
    if not serve:
        return 0

    def _terminate(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _terminate)
    try:
        replay.serve()
        print("serving; press Ctrl-C to stop", flush=True)
        while replay.serving:
            time.sleep(0.5)
        print("replay.py: the meshcat server stopped", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("\nstopping", flush=True)
        return 0
    finally:
        replay.close()


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return run(args)
    except (OSError, ValueError, KeyError, RuntimeError) as exc:
        # aprmpc's errors (RecordError, RobotNotFound, ...) subclass these builtins.
        msg = " ".join(str(exc).split()) or type(exc).__name__
        print(f"replay.py: error: {msg}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
