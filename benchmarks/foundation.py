"""Benchmark of the aprmpc foundation: linearisation, ZOH discretisation and plant simulation.

For each arm (three_link, ur5, panda), at a state on the paper's reference with the
inverse-dynamics torque, it times

  (a) robot.linearize(q, v, tau, check=False),
  (b) ZOHDiscretizer(nx, nu, Ts)(A_l, B_l),
  (c) the two together (one MPC model update),

and reports the median and 99th percentile in microseconds; then it measures the time
spent in Plant.step for 10 s of simulated motion (1000 samples of Ts = 10 ms, RK4
substeps of 1 ms) under a computed-torque tracking law, for the nominal plant and for a
plant with viscous + Coulomb friction and a disturbance callable.

Targets checked for the three-link arm: linearize + discretize median < 50 µs, and
10 s of simulation < 1 s.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # run from a checkout without relying on the editable install
    sys.path.insert(0, str(ROOT))

import pinocchio as pin  # noqa: E402
import proxsuite  # noqa: E402

import aprmpc  # noqa: E402
from aprmpc.model.discretize import ZOHDiscretizer  # noqa: E402
from aprmpc.system_info import cpu_model  # noqa: E402

ROBOTS = ("three_link", "ur5", "panda")
TS = 0.01
T_SIM = 10.0
TARGET_MODEL_US = 50.0
TARGET_SIM_S = 1.0


def header() -> dict[str, str]:
    """Machine and library versions for the report."""
    return {
        "date": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
        "cpu": cpu_model(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "pinocchio": pin.__version__,
        "proxsuite": getattr(proxsuite, "__version__", "unknown"),
        "aprmpc": aprmpc.__version__,
    }


def _stats(samples_ns: list[int]) -> dict[str, float]:
    us = np.asarray(samples_ns, dtype=float) / 1e3
    return {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99))}


def time_calls(fn, reps: int, warmup: int) -> dict[str, float]:
    """Median and p99 of the wall time of ``fn()`` in µs, over ``reps`` calls after warm-up."""
    for _ in range(warmup):
        fn()
    clock = time.perf_counter_ns
    out = []
    for _ in range(reps):
        t0 = clock()
        fn()
        out.append(clock() - t0)
    return _stats(out)


def bench_model_update(robot: aprmpc.RobotModel, reps: int, warmup: int) -> dict[str, dict]:
    """Time linearize, discretise and both at a state on the default reference."""
    ref = aprmpc.default_reference(robot)
    q, v, a = ref(1.3)
    tau = robot.inverse_dynamics(q, v, a)
    disc = ZOHDiscretizer(robot.nx, robot.nv, TS)
    A_l, B_l = robot.linearize(q, v, tau, check=False)
    A_l, B_l = A_l.copy(), B_l.copy()
    lin = robot.linearize

    def both():
        A, B = lin(q, v, tau, check=False)
        disc(A, B)

    return {
        "linearize": time_calls(lambda: lin(q, v, tau, check=False), reps, warmup),
        "discretize": time_calls(lambda: disc(A_l, B_l), reps, warmup),
        "linearize+discretize": time_calls(both, reps, warmup),
    }


def bench_simulation(robot: aprmpc.RobotModel, config: aprmpc.PlantConfig) -> dict[str, float]:
    """Seconds spent in Plant.step for T_SIM s of computed-torque tracking of the reference.

    Only the ``plant.step`` calls are timed; the control law (one RNEA call) is not.
    """
    plant = aprmpc.Plant(robot, config)
    ref = aprmpc.default_reference(robot)
    n_steps = round(T_SIM / TS)
    q_r, v_r, a_r = ref.sample(np.arange(n_steps) * TS)
    Kp, Kd = 100.0, 20.0  # [1/s²], [1/s]: critically damped error dynamics
    n = robot.nv
    y = plant.reset(np.concatenate((q_r[0], v_r[0])))
    clock = time.perf_counter
    in_step = 0.0
    wall0 = clock()
    for k in range(n_steps):
        a_cmd = a_r[k] + Kp * (q_r[k] - y[:n]) + Kd * (v_r[k] - y[n:])
        tau = robot.inverse_dynamics(y[:n], y[n:], a_cmd)
        t0 = clock()
        y = plant.step(tau, TS)
        in_step += clock() - t0
    wall = clock() - wall0
    err = float(np.max(np.abs(plant.x[:n] - ref(plant.t)[0])))
    return {"step_s": in_step, "loop_s": wall, "steps": n_steps, "final_error_rad": err}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--reps", type=int, default=2000, help="timed calls per figure")
    parser.add_argument("--warmup", type=int, default=200, help="untimed calls first")
    parser.add_argument("--robots", nargs="+", default=list(ROBOTS), choices=ROBOTS)
    parser.add_argument("--json", type=Path, metavar="FILE", help="also write the results")
    args = parser.parse_args(argv)

    info = header()
    print("aprmpc foundation benchmark")
    for key, val in info.items():
        print(f"  {key:<10} {val}")
    print(f"  Ts = {TS * 1e3:.0f} ms, {args.reps} timed calls after {args.warmup} warm-up calls")
    print()

    results: dict[str, dict] = {}
    robots = {name: aprmpc.load_robot(name) for name in args.robots}
    print(f"{'robot':<11} {'nv':>3} {'operation':<22} {'median µs':>10} {'p99 µs':>10}")
    for name, robot in robots.items():
        res = bench_model_update(robot, args.reps, args.warmup)
        results[name] = {"nv": robot.nv, "model_update": res}
        for op, st in res.items():
            med, p99 = st["median_us"], st["p99_us"]
            print(f"{name:<11} {robot.nv:>3} {op:<22} {med:>10.1f} {p99:>10.1f}")
    print()

    print(f"{'robot':<11} {'plant':<30} {'Plant.step s':>12} {'loop s':>8} {'final err rad':>14}")
    for name, robot in robots.items():
        amp = 0.02 * robot.tau_max

        def disturbance(t, q, v, amp=amp):
            return amp * np.sin(2.0 * t + np.arange(amp.size))

        configs = {
            "nominal": aprmpc.PlantConfig(),
            "friction+disturbance": aprmpc.PlantConfig(
                viscous=0.5, coulomb=0.2, disturbance=disturbance
            ),
        }
        results[name]["simulation"] = {}
        for label, cfg in configs.items():
            sim = bench_simulation(robot, cfg)
            results[name]["simulation"][label] = sim
            print(f"{name:<11} {label:<30} {sim['step_s']:>12.3f} {sim['loop_s']:>8.3f} "
                  f"{sim['final_error_rad']:>14.2e}")
    print()

    targets = {}
    if "three_link" in results:
        r = results["three_link"]
        med = r["model_update"]["linearize+discretize"]["median_us"]
        targets["three_link linearize+discretize median < 50 µs"] = (med, med < TARGET_MODEL_US)
        for label, sim in r["simulation"].items():
            s = sim["step_s"]
            targets[f"three_link 10 s simulation ({label}) < 1 s"] = (s, s < TARGET_SIM_S)
        print("targets (three_link):")
        for text, (val, ok) in targets.items():
            unit = "µs" if "µs" in text else "s"
            print(f"  {'PASS' if ok else 'FAIL'}  {text}: {val:.3g} {unit}")

    if args.json:
        payload = {
            "header": info,
            "Ts": TS,
            "reps": args.reps,
            "results": results,
            "targets": {k: {"value": v, "met": ok} for k, (v, ok) in targets.items()},
        }
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(payload, indent=2) + "\n")
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
