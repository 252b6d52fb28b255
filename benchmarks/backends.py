"""The compiled step against the Python step: time per step, scaling in Np, same records.

For each arm and horizon, APRMPC (default settings) runs the same closed loop twice per
backend — ``backend="python"`` (the readable reference path, :mod:`aprmpc.control.mpc`) and
``backend="cpp"`` (:mod:`aprmpc.control.hotpath`, one C++ call per step) — interleaved
(python, cpp, python, cpp) so that a change of the machine's load hits both alike; the
better of the two medians per backend is kept. It prints and writes
``benchmarks/results/backends.json``:

* the step's median and p99 wall time [µs] (``record.step_time``, first 50 steps dropped),
  and the ratio python / cpp;
* the largest torque difference between the two records, relative to the torque scale
  (the two paths compute the same numbers in the same order; ProxQP's tolerance is the
  bound that matters, 1e-9 relative here);
* the median of each phase of the step (``controller.timings``, ``PHASES``) on both paths
  (``qp_solve``: the unconstrained minimiser and its feasibility test, and ProxQP where that
  fails) and the share of steps that did not call ProxQP (``QPSettings.unconstrained_first``);
* the log-log slope in Np (5 … 40) of the cpp step's condensing + QP update (the target) and
  of the whole step (reported: the dense ProxQP solve grows as (Np·nu)^2–3);
* the targets of issue 12: three-link Np = 10 median ≤ 60 µs, Panda Np = 10 median ≤ 200 µs
  and p99 ≤ 2× its median, Panda Np = 40 under 2 ms, slope ≤ 1.1;
* a third run per configuration, "prepared": the cpp step with ``ctrl.prepare()`` after each
  plant step (as ``aprmpc.run`` does: the real-time iteration's preparation phase, which
  computes the next window's model rows and the part of the QP solution that needs no
  measurement).
  Its step median is the latency from measurement to torque; "cycle" is the median of that
  step plus the preparation before it (the work per sample, to compare with peers). Its
  torques must equal the unprepared cpp step's exactly.
* for three-link at Np = 10 a fourth, prepared and with ``QPSettings.unconstrained_first``
  off, so that ProxQP solves every step: the overhead of the step around ProxQP.

Scenario ``peer_task`` by default (the peer comparison's task). Timings on a shared machine
move by up to 2× between runs: the ratios of one run are what to read.

    python benchmarks/backends.py                  # ~6 min on 2 cores
    python benchmarks/backends.py --quick          # three-link and Panda at Np 10, 2 s
"""

from __future__ import annotations

import argparse
import io
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
WARMUP = 50


def run_once(arm: str, Np: int, backend: str, scenario: str, duration: float,
             prepared: bool = False, shortcut: bool = True) -> dict:
    """One closed loop from rest at ``q_r(0)``: the step's wall time (``info.compute_time``)
    and its phases (``controller.timings``), per step. ``prepared``: ``ctrl.prepare()`` runs
    after each plant step, as in ``aprmpc.run`` (its wall time is timed too)."""
    import aprmpc

    robot = aprmpc.load_robot(arm)
    ref = aprmpc.default_reference(robot)
    from aprmpc.control.condensed_qp import QPSettings

    ctrl = aprmpc.APRMPC(robot, ref, 0.01, Np=Np, backend=backend,
                         qp=QPSettings(unconstrained_first=shortcut))
    plant = aprmpc.Plant(robot, aprmpc.make_scenario(scenario, robot, seed=0).config)
    n, steps = robot.nv, round(duration / 0.01)
    x = plant.reset(np.concatenate([ref(0.0)[0], np.zeros(n)]), 0.0)
    ctrl.reset(0.0)
    u = np.zeros((steps, n))
    wall = np.zeros(steps)
    prep = np.zeros(steps)
    phases = np.zeros((steps, len(ctrl.PHASES)))
    err = np.zeros((steps, n))
    iters = np.zeros(steps, dtype=int)
    for k in range(steps):
        t = k * 0.01
        u[k] = ctrl.step(t, x)
        wall[k] = ctrl.info.compute_time
        phases[k] = ctrl.timings
        iters[k] = ctrl.info.qp_iter
        err[k] = plant.x[:n] - ref(t)[0]
        x = plant.step(u[k], 0.01)
        if prepared:
            c0 = time.perf_counter()
            ctrl.prepare()
            prep[k] = time.perf_counter() - c0
    us = 1e6 * wall[WARMUP:]
    ph = 1e6 * np.median(phases[WARMUP:], axis=0)
    cycle = us + 1e6 * prep[WARMUP - 1:-1]  # this step and the preparation before it
    return {"median": float(np.median(us)), "p99": float(np.percentile(us, 99)),
            "prepare_median": float(np.median(1e6 * prep[WARMUP:])),
            "cycle_median": float(np.median(cycle)),
            "phases_us": dict(zip(ctrl.PHASES, map(float, ph), strict=True)), "u": u,
            "rmse_tail": float(np.sqrt(np.mean(err[steps // 2:] ** 2))),
            "proxqp_free_share": float(np.mean(iters[WARMUP:] == 0)),
            "used_cpp": getattr(ctrl, "_hotpath", None) is not None}


def bench(arm: str, Np: int, scenario: str, duration: float) -> dict:
    runs = {"python": [], "cpp": [], "prepared": []}
    for backend in ("python", "cpp", "prepared", "python", "cpp", "prepared"):
        runs[backend].append(run_once(arm, Np, "cpp" if backend == "prepared" else backend,
                                      scenario, duration, prepared=backend == "prepared"))
    if (arm, Np) == ("three_link", 10):  # ProxQP at every step: the overhead around it
        for _ in range(2):
            runs.setdefault("proxqp", []).append(run_once(arm, Np, "cpp", scenario, duration,
                                                          prepared=True, shortcut=False))
    best = {b: min(r, key=lambda x: x["median"]) for b, r in runs.items()}
    u_py, u_cpp = runs["python"][0]["u"], runs["cpp"][0]["u"]
    pr = best["prepared"]
    scale = float(np.max(np.abs(u_py))) + 1e-12
    row = {"arm": arm, "Np": Np, "n": int(u_py.shape[1]), "scenario": scenario,
           "python_median_us": best["python"]["median"], "python_p99_us": best["python"]["p99"],
           "cpp_median_us": best["cpp"]["median"], "cpp_p99_us": best["cpp"]["p99"],
           "python_phases_us": best["python"]["phases_us"],
           "cpp_phases_us": best["cpp"]["phases_us"],
           "prepared_median_us": pr["median"], "prepared_p99_us": pr["p99"],
           "prepare_median_us": pr["prepare_median"], "cycle_median_us": pr["cycle_median"],
           "prepared_phases_us": pr["phases_us"],
           "proxqp_free_share": pr["proxqp_free_share"],
           "prepared_torques_equal": bool(np.array_equal(runs["prepared"][0]["u"], u_cpp)),
           "speedup": best["python"]["median"] / best["cpp"]["median"],
           "max_rel_torque_difference": float(np.max(np.abs(u_py - u_cpp))) / scale,
           "rmse_tail_python": runs["python"][0]["rmse_tail"],
           "rmse_tail_cpp": runs["cpp"][0]["rmse_tail"],
           "cpp_used": all(r["used_cpp"] for r in runs["cpp"])}
    if "proxqp" in best:
        fq = best["proxqp"]
        row.update(proxqp_every_step_latency_us=fq["median"],
                   proxqp_every_step_solve_us=fq["phases_us"]["qp_solve"],
                   proxqp_every_step_prepare_us=fq["prepare_median"],
                   proxqp_every_step_cycle_us=fq["cycle_median"])
    print(f"{arm:>10} Np={Np:>2}: python {row['python_median_us']:8.1f} µs "
          f"(p99 {row['python_p99_us']:7.1f})  cpp {row['cpp_median_us']:7.1f} µs "
          f"(p99 {row['cpp_p99_us']:7.1f})  ×{row['speedup']:4.1f}  prepared "
          f"{pr['median']:6.1f} + {pr['prepare_median']:5.1f} µs  "
          f"max |Δu|/|u| {row['max_rel_torque_difference']:.1e}  without ProxQP "
          f"{100 * pr['proxqp_free_share']:.0f} %", flush=True)
    return row


def slope(rows: list[dict], arm: str, key=lambda r: r["cpp_median_us"]) -> float | None:
    """Log-log least-squares slope in Np of ``key`` (the cpp step's median by default)."""
    pts = sorted((r["Np"], key(r)) for r in rows if r["arm"] == arm)
    if len(pts) < 2:
        return None
    Np, us = zip(*pts, strict=True)
    return float(np.polyfit(np.log(Np), np.log(us), 1)[0])


def _update(r: dict) -> float:
    """Condensing + QP update [µs] of the cpp step (phase 'qp_update': condensing, bounds,
    the terminal rows and the warm start)."""
    return r["cpp_phases_us"]["qp_update"]


def _update_prepared(r: dict) -> float:
    """The same phase of the prepared step: what needs the measurement (E_free, g, bounds)."""
    return r["prepared_phases_us"]["qp_update"]


def targets(rows: list[dict], arms: list[str]) -> list[dict]:
    def find(arm, Np):
        return next((r for r in rows if r["arm"] == arm and r["Np"] == Np), None)

    out = []
    r = find("three_link", 10)
    if r:
        out.append(("three_link Np=10 cpp median <= 60 µs", r["cpp_median_us"], 60.0))
        # the solve phase: the unconstrained minimiser (with H's factorisation unless
        # prepare() did it) and its test, ProxQP on the steps where that fails
        out.append(("three_link Np=10 cpp median <= 1.5 x its solve phase",
                    r["cpp_median_us"] / r["cpp_phases_us"]["qp_solve"], 1.5))
        out.append(("three_link Np=10 prepared step (latency) <= 1.5 x its solve phase",
                    r["prepared_median_us"] / r["prepared_phases_us"]["qp_solve"], 1.5))
        if "proxqp_every_step_latency_us" in r:
            out.append(("three_link Np=10, ProxQP at every step (unconstrained_first off): "
                        "prepared latency <= 1.5 x its ProxQP solve",
                        r["proxqp_every_step_latency_us"] / r["proxqp_every_step_solve_us"],
                        1.5))
    r = find("panda", 10)
    if r:
        out.append(("panda Np=10 cpp median <= 200 µs", r["cpp_median_us"], 200.0))
        out.append(("panda Np=10 cpp p99 <= 2 x median", r["cpp_p99_us"] / r["cpp_median_us"],
                    2.0))
    r = find("panda", 40)
    if r:
        out.append(("panda Np=40 cpp median < 2000 µs", r["cpp_median_us"], 2000.0))
    for arm in arms:
        s = slope(rows, arm, _update)
        if s is not None:
            out.append((f"{arm} cpp condensing + QP update log-log slope in Np <= 1.1", s,
                        1.1))
        s = slope(rows, arm, _update_prepared)
        if s is not None:
            out.append((f"{arm} prepared step's condensing + QP update (after the measurement) "
                        "log-log slope in Np <= 1.1", s, 1.1))
        s = slope(rows, arm, lambda r: r["prepare_median_us"])
        if s is not None:
            print(f"      {arm}: prepare() log-log slope in Np {s:.2f}")
    for arm in arms:  # reported, not a target: the dense solve is O((Np nu)^3)
        s = slope(rows, arm)
        if s is not None:
            print(f"      {arm}: whole cpp step log-log slope in Np {s:.2f}")
    out.append(("records equal to 1e-9 of the torque scale",
                max(r["max_rel_torque_difference"] for r in rows), 1e-9))
    out.append(("prepared torques differing from the unprepared cpp step's (configurations)",
                sum(not r["prepared_torques_equal"] for r in rows), 0))
    return [{"target": n, "value": v, "limit": lim, "ok": bool(v <= lim)} for n, v, lim in out]


def _markdown(rows: list[dict], tg: list[dict], args) -> str:
    import datetime

    import aprmpc
    from aprmpc.system_info import cpu_model

    when = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    lines = [
        "# The compiled step against the Python step",
        "",
        f"Generated by `python benchmarks/backends.py` on {when} ({cpu_model()}; aprmpc "
        f"{aprmpc.__version__}); scenario `{args.scenario}`, {args.duration:g} s per run, first "
        f"{WARMUP} steps dropped, BLAS on one thread; each backend run twice, interleaved, the "
        "better median kept. Times in µs.",
        "",
        "| arm | Np | python median | p99 | cpp median | p99 | speed-up | cpp row + estimator "
        "| cpp condensing + update | cpp solve | max abs(Δu) / max abs(u) | prepared step "
        "| its condensing + update | prepare() | cycle | steps without ProxQP |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ph = r["cpp_phases_us"]
        lines.append(
            f"| {r['arm']} | {r['Np']} | {r['python_median_us']:.0f} | {r['python_p99_us']:.0f} "
            f"| **{r['cpp_median_us']:.0f}** | {r['cpp_p99_us']:.0f} | {r['speedup']:.1f}× "
            f"| {ph['estimator'] + ph['model']:.1f} | {ph['qp_update']:.1f} "
            f"| {ph['qp_solve']:.1f} | {r['max_rel_torque_difference']:.1e} "
            f"| **{r['prepared_median_us']:.0f}** | {r['prepared_phases_us']['qp_update']:.1f} "
            f"| {r['prepare_median_us']:.1f} | {r['cycle_median_us']:.0f} "
            f"| {100 * r['proxqp_free_share']:.0f} % |")
    lines += ["", "| target (issue 12) | value | limit | |", "|---|---|---|---|"]
    for t in tg:
        lines.append(f"| {t['target']} | {t['value']:.3g} | {t['limit']:.3g} "
                     f"| {'PASS' if t['ok'] else 'MISS'} |")
    return "\n".join(lines) + "\n"


def _plot(rows: list[dict], path: Path) -> None:
    """Step time against Np per arm (log-log): the Python step, the compiled step, its
    latency with the preparation phase and the work per sample (step + prepare), and a
    reference line of slope 1; beside it the same at Np = 10 against the arm's joints."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from aprmpc.records.atomic import atomic_write

    series = (("python_median_us", "Python step", ":"), ("cpp_median_us", "compiled step", "-"),
              ("prepared_median_us", "latency (after prepare)", "--"),
              ("cycle_median_us", "step + prepare", "-."))
    arms = list(dict.fromkeys(r["arm"] for r in rows))
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2))
    for i, arm in enumerate(arms):
        pts = sorted((r for r in rows if r["arm"] == arm), key=lambda r: r["Np"])
        Np = [r["Np"] for r in pts]
        for key, label, ls in series:
            ax.loglog(Np, [r[key] for r in pts], ls, marker="o", ms=3, color=f"C{i}",
                      label=f"{arm}: {label}")
    lo = min(r["Np"] for r in rows)
    hi = max(r["Np"] for r in rows)
    base = min(r["prepared_median_us"] for r in rows)
    ax.loglog([lo, hi], [base, base * hi / lo], color="0.6", lw=0.8, label="slope 1")
    ax.set_xlabel("horizon Np")
    ax.set_ylabel("median per step [µs]")
    ax.legend(fontsize=6, ncol=2)
    at10 = sorted((r for r in rows if r["Np"] == 10), key=lambda r: r["n"])
    if at10:
        for key, label, ls in series:
            bx.semilogy([r["n"] for r in at10], [r[key] for r in at10], ls, marker="o",
                        color="k", label=label)
        for r in at10:
            bx.annotate(r["arm"], (r["n"], r["cpp_median_us"]), fontsize=7)
        bx.set_xlabel("joints (Np = 10)")
        bx.legend(fontsize=7)
    fig.suptitle(f"APRMPC step, scenario {rows[0]['scenario']} (benchmarks/backends.py)")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, dpi=110, format="png")
    plt.close(fig)
    atomic_write(path, lambda f: f.write(buf.getvalue()))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--arms", nargs="+", default=["three_link", "ur5", "panda"])
    ap.add_argument("--horizons", nargs="+", type=int, default=[5, 10, 20, 40])
    ap.add_argument("--scenario", default="peer_task")
    ap.add_argument("--duration", type=float, default=3.0)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks/results/backends.json")
    args = ap.parse_args(argv)
    if args.quick:
        args.arms, args.horizons, args.duration = ["three_link", "panda"], [10], 2.0
    logging.getLogger("aprmpc").setLevel(logging.ERROR)
    from threadpoolctl import threadpool_limits

    import aprmpc
    from aprmpc.control import hotpath
    from aprmpc.records.atomic import atomic_write
    from aprmpc.system_info import machine

    ext, reason = hotpath.extension()
    if ext is None:
        print(f"backends: the compiled step is not available ({reason})", file=sys.stderr)
        return 1
    rows = []
    with threadpool_limits(1):
        for arm in args.arms:
            for Np in args.horizons:
                rows.append(bench(arm, Np, args.scenario, args.duration))
    tg = targets(rows, args.arms)
    print()
    for t in tg:
        print(f"{'PASS' if t['ok'] else 'MISS'}  {t['target']}: {t['value']:.3g} "
              f"(limit {t['limit']:.3g})")
    md = _markdown(rows, tg, args)
    md_path = args.out.with_suffix(".md")
    atomic_write(md_path, lambda f: f.write(md.encode()))
    print(f"wrote {md_path}")
    doc = {"aprmpc": aprmpc.__version__, "machine": machine(), "scenario": args.scenario,
           "duration": args.duration, "rows": rows, "targets": tg}
    text = json.dumps(doc, indent=1, default=str)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(args.out, lambda f: f.write(text.encode()))
    print(f"wrote {args.out}")
    if len(args.horizons) > 1:
        png = args.out.with_name("backends_scaling.png")
        _plot(rows, png)
        print(f"wrote {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
