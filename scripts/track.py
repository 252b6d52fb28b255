"""Track a joint reference with one controller in closed loop and report the metrics.

Example::

    python scripts/track.py --controller aprmpc
    python scripts/track.py --controller mpc --scenario disturbed --duration 10 --json mpc.json
    python scripts/track.py --controller aprmpc --robot panda --plot panda.png --out runs/

The run record (``.npz`` + ``.json``) is written to ``--out`` (default ``runs/``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

# allow running from a source checkout without installing
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import aprmpc
from aprmpc.records.record import _atomic_write


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--controller", default="aprmpc", choices=sorted(aprmpc.CONTROLLERS),
                   help="controller (default: aprmpc)")
    p.add_argument("--scenario", default="disturbed", choices=aprmpc.SCENARIOS,
                   help="plant scenario (default: disturbed)")
    p.add_argument("--robot", default="three_link",
                   help="three_link, ur5, panda or the path of a URDF file (default: three_link)")
    p.add_argument("--duration", type=float, default=10.0, help="run length [s] (default: 10)")
    p.add_argument("--Ts", type=float, default=0.01, help="sampling time [s] (default: 0.01)")
    p.add_argument("--Np", type=int, default=None, help="MPC horizon (default: 10)")
    p.add_argument("--lam", type=float, default=None, help="APRMPC estimator gain λ (default 0.01)")
    p.add_argument("--seed", type=int, default=0, help="seed of the scenario's random torque")
    p.add_argument("--start", choices=("rest", "reference"), default="rest",
                   help="start at rest at q_r(0) (default) or on the reference state")
    p.add_argument("--json", type=Path, default=None, help="write the summary JSON here")
    p.add_argument("--plot", type=Path, default=None, help="write a PNG of q, error, torque")
    p.add_argument("--out", type=Path, default=Path("runs"),
                   help="folder of the run record (default: runs/)")
    p.add_argument("--no-record", action="store_true", help="do not write the run record")
    p.add_argument("--replay", action="store_true",
                   help="replay the run in meshcat (browser) after it finishes")
    p.error = fail  # one-line reason, no usage dump
    return p


def fail(msg: str) -> None:
    print(f"track.py: error: {msg}", file=sys.stderr)
    raise SystemExit(2)


def summary(record: aprmpc.RunRecord) -> dict:
    m = record.meta["metrics"]
    return {
        "controller": record.meta["controller"],
        "robot": record.meta["robot"],
        "scenario": record.meta["scenario"]["name"],
        "seed": record.meta["seed"],
        "Ts": record.meta["Ts"],
        "duration": record.meta["duration"],
        "status": record.meta["status"],
        "rmse": m["rmse"],
        "rmse_tail": m["rmse_tail"],
        "tail_window": m["tail_window"],
        "rmse_per_joint": m["rmse_per_joint"],
        "rmse_tail_per_joint": m["rmse_tail_per_joint"],
        "max_abs_error": m["max_abs_error"],
        "iafv": m["iafv"],
        "effort": m["effort"],
        "step_time_us": m["step_time_us"],
        "qp_failures": m["qp_failures"],
        "terminal_relaxations": m["terminal_relaxations"],
        "constraint_violations": m["constraint_violations"],
        "settings": record.meta["controller_settings"],
    }


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not (np.isfinite(args.duration) and args.duration > 0):
        fail(f"--duration must be > 0, got {args.duration}")
    if not (np.isfinite(args.Ts) and args.Ts > 0):
        fail(f"--Ts must be > 0, got {args.Ts}")
    if args.Np is not None and args.Np < 1:
        fail(f"--Np must be >= 1, got {args.Np}")
    if args.lam is not None and not 0 < args.lam < 2:
        fail(f"--lam must be in (0, 2), got {args.lam}")
    options = {}
    if args.controller in ("aprmpc", "mpc"):
        if args.Np is not None:
            options["Np"] = args.Np
        if args.lam is not None:
            options["lam"] = args.lam
    elif args.Np is not None or args.lam is not None:
        fail(f"--Np/--lam apply to aprmpc and mpc, not {args.controller}")
    try:
        robot = aprmpc.load_robot(args.robot)
    except (aprmpc.AprmpcError, OSError) as exc:
        fail(str(exc))
    reference = aprmpc.default_reference(robot)
    scenario = aprmpc.make_scenario(args.scenario, robot, seed=args.seed)
    try:
        controller = aprmpc.make_controller(args.controller, robot, reference, args.Ts, **options)
    except (ValueError, TypeError) as exc:
        fail(str(exc))
    plant = aprmpc.Plant(robot, scenario.config)
    q0, v0, _ = reference(0.0)
    x0 = np.concatenate([q0, v0 if args.start == "reference" else np.zeros(robot.nv)])
    record = aprmpc.run(controller, plant, args.duration, x0=x0,
                        meta={"scenario": scenario.meta(), "seed": args.seed,
                              "start": args.start, "command": "track.py " + " ".join(
                                  argv if argv is not None else sys.argv[1:])})
    out = summary(record)
    rec_path = None
    if not args.no_record:
        stem = f"{robot.name}_{args.controller}_{args.scenario}_seed{args.seed}"
        rec_path = aprmpc.save_record(record, args.out / stem)
    if args.json:
        text = json.dumps(out, indent=2, default=float)
        _atomic_write(args.json, lambda fh: fh.write(text.encode()))
    if args.plot:
        from aprmpc.viz.plotting import plot_record

        plot_record(record, args.plot, title=f"{robot.name} · {args.controller} · {args.scenario}")
    print_table(out, rec_path)
    if args.replay:
        from aprmpc.viz.viewer import Replay

        rp = Replay(robot, record)
        print(f"replay at {rp.serve()}  (Ctrl-C to stop)")
        try:
            import time

            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
        finally:
            rp.close()
    return 0 if record.meta["status"] == "complete" else 1


def print_table(out: dict, rec_path) -> None:
    st = out["step_time_us"]
    rows = [
        ("controller", out["controller"]), ("robot", out["robot"]),
        ("scenario", out["scenario"]), ("status", out["status"]),
        ("RMSE [rad]", f"{out['rmse']:.3e}"),
        (f"RMSE tail {out['tail_window'][0]:g}-{out['tail_window'][1]:g} s [rad]",
         f"{out['rmse_tail']:.3e}"),
        ("RMSE per joint [rad]", " ".join(f"{v:.2e}" for v in out["rmse_per_joint"])),
        ("max |error| [rad]", f"{out['max_abs_error']:.3e}"),
        ("IAFV [N·m]", f"{out['iafv']:.4g}"),
        ("step time median / p99 [µs]", f"{st['median']:.0f} / {st['p99']:.0f}"),
        ("QP failures (fallback)", str(out["qp_failures"])),
        ("terminal-set relaxations", str(out["terminal_relaxations"])),
        ("constraint violations", str(out["constraint_violations"])),
    ]
    if rec_path is not None:
        rows.append(("run record", str(rec_path)))
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{width}}  {v}")


if __name__ == "__main__":
    sys.exit(main())
