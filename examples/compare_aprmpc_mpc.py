"""APRMPC against linear MPC on the paper's arm under the disturbed scenario.

Loads an arm, runs both controllers on the same plant (the last link 20 % heavier than
the model, a sinusoidal and a random torque disturbance, friction), prints their
metrics, plots both runs in one figure and writes the side-by-side browser replay as a
self-contained HTML page. With --serve it also serves the replay live (Ctrl-C stops).

    python examples/compare_aprmpc_mpc.py
    python examples/compare_aprmpc_mpc.py --robot ur5 --duration 4 --out /tmp/cmp --serve

The same steps, cell by cell, are in examples/compare_aprmpc_mpc.ipynb.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import aprmpc
from aprmpc.viz.plotting import plot_records
from aprmpc.viz.replay import Replay


def compare(robot_name: str, duration: float, seed: int = 0) -> tuple:
    """Run APRMPC and MPC on the disturbed plant; returns ``(robot, {name: record})``."""
    robot = aprmpc.load_robot(robot_name)
    reference = aprmpc.default_reference(robot)
    scenario = aprmpc.make_scenario("disturbed", robot, seed=seed)
    records = {}
    for name in ("aprmpc", "mpc"):
        controller = aprmpc.make_controller(name, robot, reference, Ts=0.01)
        plant = aprmpc.Plant(robot, scenario.config)
        records[name] = aprmpc.run(controller, plant, duration,
                                   meta={"scenario": scenario.meta(), "seed": seed})
    return robot, records


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robot", default="three_link", help="a known robot or a URDF file")
    p.add_argument("--duration", type=float, default=6.0, help="run length [s] (default 6)")
    p.add_argument("--out", type=Path, default=Path("examples_out"),
                   help="folder of the figure and the replay page (default examples_out/)")
    p.add_argument("--serve", action="store_true", help="serve the replay live in meshcat")
    args = p.parse_args()

    robot, records = compare(args.robot, args.duration)
    print(f"{'controller':<10}  {'RMSE tail [rad]':>15}  {'IAFV [N·m]':>11}  "
          f"{'median step [µs]':>16}")
    for name, rec in records.items():
        m = rec.meta["metrics"]
        print(f"{name:<10}  {m['rmse_tail']:15.3e}  {m['iafv']:11.4g}  "
              f"{m['step_time_us']['median']:16.0f}")

    args.out.mkdir(parents=True, exist_ok=True)
    plot_records(records, args.out / "comparison.png")
    replay = Replay(robot, list(records.values()), labels=list(records))
    replay.write_html(args.out / "replay.html")
    print(f"wrote {args.out / 'comparison.png'} and {args.out / 'replay.html'}")
    if args.serve:
        with replay:
            print(f"replay at {replay.serve()} (Ctrl-C to stop)")
            try:
                while replay.serving:
                    time.sleep(0.5)
            except KeyboardInterrupt:
                pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
