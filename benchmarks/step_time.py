"""Where the control step's time goes, and how it scales with the horizon and the arm.

For every arm (three_link, ur5, panda) and horizon Np, each MPC (``aprmpc``, ``mpc``) on its
Python path (``backend="python"``: the phases below are its own; the compiled step is
timed against it by ``benchmarks/backends.py``) runs a closed loop on the nominal plant
tracking ``aprmpc.default_reference(robot)`` from rest at ``q_r(0)``. After the warm-up
steps are dropped it reports, per step,

* the wall time of ``controller.step`` (``info.compute_time``, "total") and of each of
  ``RobustAdaptiveMPC.PHASES`` (``controller.timings``), median and p99;
* the LOWER BOUND "QP-alone": ProxQP alone on the very same QPs. A second closed loop,
  identical and deterministic, runs with ``controller.qp.solve`` wrapped: the wrapper
  records its arguments (state-row bounds l, u, input box l_box, u_box, warm-start x) and
  the current ``controller.qp.H, g, G``, and solves that full QP on a fresh
  ``proxsuite.proxqp.dense.QP`` (box constraints, the sizes and every setting of
  ``controller.qp.qp``: eps_abs, max_iter, WARM_START, ...), timing only ``update`` +
  ``solve``. The wrapper never touches the timed run; the second run's torques are
  compared with the first's to show that both saw the same QPs;
* "solver work": in the same second run, every proxsuite object of ``controller.qp``
  (the full QP and, where the controller has one, the screened reduced QP) is behind a
  proxy that repeats each ``init``/``update``/``solve`` call on a twin and times the twin:
  the ProxQP time the step really spends, whichever QPs it chooses to solve;
* the ratio of the medians total / QP-alone (and total / solver work).

The non-MPC controllers (``pid``, ``pid-fair``, ``ctc``) have no horizon: their total is
reported once per arm. Then it fits the log-log slope of each phase's median against Np
and checks the targets:

* three_link, Np = 10, APRMPC: median <= 2.5 x QP-alone, and median < 150 µs;
* panda, Np = 10, APRMPC: median < 1 ms, p99 < 2 ms;
* condensing + QP update (phase ``qp_update``) grows no worse than linearly in Np up to
  40 (log-log slope <= 1), for every arm (the solve's slope is shown beside it).

BLAS threads: numpy's OpenBLAS is limited to ``--blas-threads`` threads (default 1, the
setting of a single-threaded control loop; ``0`` leaves the library default). The limit
must be set before numpy is imported, so this script reads it from the command line first.

Examples::

    .venv/bin/python benchmarks/step_time.py            # full run, writes results/step_time.*
    .venv/bin/python benchmarks/step_time.py --quick    # smoke run, a few configs, ~20 s
"""

from __future__ import annotations

import sys

import _blas  # first: sets the BLAS threads before numpy is imported

_THREADS = _blas.THREADS

import argparse  # noqa: E402
import gc  # noqa: E402
import inspect  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:  # run from a checkout without relying on the editable install
    sys.path.insert(0, str(ROOT))

import proxsuite  # noqa: E402

import aprmpc  # noqa: E402
from aprmpc.control.mpc import RobustAdaptiveMPC  # noqa: E402
from aprmpc.system_info import dist_version, machine  # noqa: E402

SOLVED = proxsuite.proxqp.PROXQP_SOLVED

RESULTS = ROOT / "benchmarks" / "results"
ROBOTS = ("three_link", "ur5", "panda")
HORIZONS = (5, 10, 20, 40)
MPCS = ("aprmpc", "mpc")
OTHERS = ("pid", "pid-fair", "ctc")
TS = 0.01
PHASES = tuple(RobustAdaptiveMPC.PHASES)
PHASE_LABELS = {
    "horizon": "reference horizon + feedforward (RNEA)",
    "estimator": "estimator update",
    "model": "model rows (RNEA, ABA derivatives, ZOH) the window needs",
    "qp_update": "QP update (condensing + bounds)",
    "qp_solve": "QP solve (ProxQP update + solve)",
    "output": "tube/feedback + output",
    "other": "rest of step() (input checks, call overhead)",
}
TARGET_TL_RATIO = 2.5
TARGET_TL_US = 150.0
TARGET_PANDA_MED_US = 1000.0
TARGET_PANDA_P99_US = 2000.0
TARGET_SLOPE = 1.0


# ----------------------------------------------------------------------------- header
def _git(*args: str) -> str:
    """Output of a read-only git command in the checkout ('' when git is unavailable)."""
    try:
        out = subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True,
                             timeout=10, check=False)
        return out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def header() -> dict:
    """Machine, date and package versions of this run."""
    dirty = _git("status", "--porcelain", "--", "aprmpc")
    return {
        **machine(),
        "aprmpc": aprmpc.__version__,
        "pin": dist_version("pin"),
        "proxsuite": getattr(proxsuite, "__version__", dist_version("proxsuite")),
        "numpy": np.__version__,
        "scipy": dist_version("scipy"),
        "blas_threads": _THREADS if _THREADS != "0" else "library default",
        "git_commit": _git("rev-parse", "--short", "HEAD"),
        "aprmpc_tree_modified": bool(dirty),
    }


# ----------------------------------------------------------------------------- QP replay
def _fresh_qp_like(real):
    """A new dense ProxQP object of the same sizes, structure and settings as ``real``."""
    m = real.model
    qp = proxsuite.proxqp.dense.QP(m.dim, m.n_eq, m.n_in,
                                   box_constraints=real.is_box_constrained(),
                                   hessian_type=real.which_hessian_type(),
                                   dense_backend=real.which_dense_backend())
    src, dst = real.settings, qp.settings
    for name in dir(src):
        if name.startswith("_"):
            continue
        val = getattr(src, name)
        if callable(val):
            continue
        try:
            setattr(dst, name, val)
        except (AttributeError, TypeError):
            pass
    return qp


class LockstepQP:
    """Stands in for one of the controller's proxsuite QP objects: every call goes to the
    real object (so the controller runs unchanged) and, with the same arguments, to a fresh
    twin whose ``init``/``update``/``solve`` calls alone are timed: the solver work the step
    actually does, whatever QPs the controller chooses to solve."""

    def __init__(self, real) -> None:
        self._real = real
        self._twin = _fresh_qp_like(real)
        self.step_time = 0.0  # twin time accumulated since the last reset_step()

    def reset_step(self) -> None:
        self.step_time = 0.0

    def _both(self, name, args, kwargs):
        out = getattr(self._real, name)(*args, **kwargs)
        fn = getattr(self._twin, name)
        t0 = time.perf_counter()
        fn(*args, **kwargs)
        self.step_time += time.perf_counter() - t0
        return out

    def init(self, *args, **kwargs):
        return self._both("init", args, kwargs)

    def update(self, *args, **kwargs):
        return self._both("update", args, kwargs)

    def solve(self, *args, **kwargs):
        return self._both("solve", args, kwargs)

    def __getattr__(self, name):
        return getattr(self._real, name)


class FullQPReplay:
    """Wraps ``controller.qp.solve``: records its arguments (state-row bounds ``l, u``,
    terminal rows, input box ``lb, ub``, warm start) and the current ``controller.qp.H, g``
    and rows, then
    solves that same full QP on a fresh dense ProxQP object (sizes and settings of
    ``controller.qp.qp``), timing only ``update`` (``init`` the first time) + ``solve``:
    the brief's lower bound, the ProxQP solve alone."""

    def __init__(self, cqp) -> None:
        self.cqp = cqp
        self._orig = cqp.solve
        real = cqp.qp._real if isinstance(cqp.qp, LockstepQP) else cqp.qp
        self._fresh = _fresh_qp_like(real)
        self._init = False
        self._params = list(inspect.signature(self._orig).parameters)
        self.step_time = 0.0
        self.step_cpu = 0.0
        self.step_iter = 0
        self.max_dx = 0.0  # largest |x_full - x_controller| over the solves both finished
        cqp.solve = self

    def reset_step(self) -> None:
        self.step_time = 0.0
        self.step_cpu = 0.0
        self.step_iter = 0

    def restore(self) -> None:
        del self.cqp.solve

    def __call__(self, *args, **kwargs):
        out = self._orig(*args, **kwargs)
        bound = dict(zip(self._params, args, strict=False), **kwargs)
        lb, ub = bound["lb"], bound["ub"]
        warm = bound.get("warm_x", args[4] if len(args) > 4 else None)
        cqp, qp = self.cqp, self._fresh
        # the full QP of CondensedQP.solve: the state rows (braking rows included) and the
        # terminal rows (unbounded when the step does not enforce them)
        lt, ut = bound.get("lt"), bound.get("ut")
        if lt is None:
            lt, ut = np.full(cqp.nx, -1e20), np.full(cqp.nx, 1e20)
        C = np.vstack([cqp.C_rows, cqp.C_term])
        l, u = np.concatenate([bound["l"], lt]), np.concatenate([bound["u"], ut])
        c0 = time.thread_time()
        t0 = time.perf_counter()
        if not self._init:
            qp.init(cqp.H, cqp.g, None, None, C, l, u, lb, ub)
            self._init = True
        else:
            qp.update(H=cqp.H, g=cqp.g, C=C, l=l, u=u, l_box=lb, u_box=ub)
        qp.solve(warm, None, None)
        self.step_time += time.perf_counter() - t0
        self.step_cpu += time.thread_time() - c0
        res = qp.results
        self.step_iter += int(res.info.iter)
        ok_ctrl = bool(out[0]) if isinstance(out, tuple) else True
        if ok_ctrl and res.info.status == SOLVED and np.all(np.isfinite(res.x)):
            self.max_dx = max(self.max_dx, float(np.max(np.abs(res.x - cqp.x))))
        return out


# ----------------------------------------------------------------------------- closed loop
def closed_loop(ctrl, robot, duration: float, capture: bool = False) -> dict:
    """Run ``ctrl`` on the nominal plant for ``duration`` s from rest at ``q_r(0)``.

    Returns per-step arrays: ``total`` [s], ``phases`` [s] (MPCs), ``tau``, ``err``,
    ``qp_iter``, ``qp_status``; with ``capture`` also ``qp_alone`` [s] (the full QP on a
    fresh ProxQP object), ``qp_alone_iter``, ``solver_work`` [s] (the controller's own
    proxsuite calls, replayed) and ``replay_max_dx``.
    """
    plant = aprmpc.Plant(robot)
    N = round(duration / TS)
    n = robot.nv
    ref = ctrl.reference
    x = plant.reset(np.concatenate([ref(0.0)[0], np.zeros(n)]), 0.0)
    ctrl.reset(0.0)
    is_mpc = isinstance(ctrl, RobustAdaptiveMPC)
    full, locks = None, []
    if capture:
        cqp = ctrl.qp
        for name, val in list(vars(cqp).items()):
            if isinstance(val, proxsuite.proxqp.dense.QP):
                lock = LockstepQP(val)
                setattr(cqp, name, lock)
                locks.append((name, lock))
        full = FullQPReplay(cqp)
    out = {
        "total": np.zeros(N), "cpu": np.zeros(N), "tau": np.zeros((N, n)), "err": np.zeros((N, n)),
        "qp_iter": np.zeros(N, dtype=int), "qp_status": np.zeros(N, dtype=int),
        "phases": np.zeros((N, len(PHASES))) if is_mpc else None,
    }
    if full is not None:
        out["qp_alone"] = np.zeros(N)
        out["qp_alone_cpu"] = np.zeros(N)
        out["qp_alone_iter"] = np.zeros(N, dtype=int)
        out["solver_work"] = np.zeros(N)
    thread_time = time.thread_time
    gc.collect()
    for k in range(N):
        t = k * TS
        if full is not None:
            full.reset_step()
            for _, lock in locks:
                lock.reset_step()
        c0 = thread_time()
        tau = ctrl.step(t, x)
        out["cpu"][k] = thread_time() - c0
        info = ctrl.info
        out["total"][k] = info.compute_time
        out["qp_iter"][k], out["qp_status"][k] = info.qp_iter, info.qp_status
        if is_mpc:
            out["phases"][k] = ctrl.timings
        if full is not None:
            out["qp_alone"][k] = full.step_time
            out["qp_alone_cpu"][k] = full.step_cpu
            out["qp_alone_iter"][k] = full.step_iter
            out["solver_work"][k] = sum(lock.step_time for _, lock in locks)
        out["tau"][k] = tau
        out["err"][k] = plant.x[:n] - ref(t)[0]
        x = plant.step(tau, TS)
    if full is not None:
        out["replay_max_dx"] = full.max_dx
        full.restore()
        for name, lock in locks:
            setattr(ctrl.qp, name, lock._real)
    return out


def _stats_us(samples: np.ndarray) -> dict[str, float]:
    us = np.asarray(samples, dtype=float) * 1e6
    return {"median": float(np.median(us)), "p99": float(np.percentile(us, 99)),
            "mean": float(np.mean(us))}


def bench_mpc(name: str, robot, Np: int, duration: float, warmup: int) -> dict:
    ref = aprmpc.default_reference(robot)
    # the Python path: its phases are timed and its QP objects replayed (the compiled
    # step's times against it: benchmarks/backends.py)
    timed = closed_loop(aprmpc.make_controller(name, robot, ref, TS, Np=Np, backend="python"),
                        robot, duration)
    replay = closed_loop(aprmpc.make_controller(name, robot, ref, TS, Np=Np, backend="python"),
                         robot, duration,
                         capture=True)
    keep = slice(warmup, None)
    phases = timed["phases"][keep]
    total = timed["total"][keep]
    other = total - phases.sum(axis=1)
    res = {
        "robot": robot.name, "nv": robot.nv, "controller": name, "Np": Np,
        "samples": int(total.size),
        "total_us": _stats_us(total),
        "total_cpu_us": _stats_us(timed["cpu"][keep]),
        "qp_alone_cpu_us": _stats_us(replay["qp_alone_cpu"][keep]),
        "phases_us": {p: _stats_us(phases[:, i]) for i, p in enumerate(PHASES)},
        "qp_alone_us": _stats_us(replay["qp_alone"][keep]),
        "solver_work_us": _stats_us(replay["solver_work"][keep]),
        "qp_iter_median": float(np.median(timed["qp_iter"][keep])),
        "qp_iter_max": int(np.max(timed["qp_iter"][keep])),
        "qp_alone_iter_median": float(np.median(replay["qp_alone_iter"][keep])),
        "terminal_relaxations": int(np.sum(timed["qp_status"] == 1)),
        "fallbacks": int(np.sum(timed["qp_status"] == 2)),
        "rmse_rad": float(np.sqrt(np.mean(timed["err"] ** 2))),
        "replay_max_dx": replay["replay_max_dx"],
        "replay_tau_mismatch": float(np.max(np.abs(replay["tau"] - timed["tau"]))),
    }
    res["phases_us"]["other"] = _stats_us(other)
    med = res["total_us"]["median"]
    res["ratio_total_to_qp_alone"] = med / max(res["qp_alone_us"]["median"], 1e-9)
    res["ratio_total_to_solver_work"] = med / max(res["solver_work_us"]["median"], 1e-9)
    res["ratio_cpu_total_to_qp_alone"] = (res["total_cpu_us"]["median"]
                                          / max(res["qp_alone_cpu_us"]["median"], 1e-9))
    return res


def bench_other(name: str, robot, duration: float, warmup: int) -> dict:
    ref = aprmpc.default_reference(robot)
    timed = closed_loop(aprmpc.make_controller(name, robot, ref, TS), robot, duration)
    total = timed["total"][warmup:]
    return {"robot": robot.name, "nv": robot.nv, "controller": name, "Np": None,
            "samples": int(total.size), "total_us": _stats_us(total),
            "total_cpu_us": _stats_us(timed["cpu"][warmup:]),
            "rmse_rad": float(np.sqrt(np.mean(timed["err"] ** 2)))}


# ----------------------------------------------------------------------------- analysis
def loglog_slope(Np: list[int], values: list[float]) -> float | None:
    """Least-squares slope of log(values) against log(Np) (None with < 2 points)."""
    if len(Np) < 2:
        return None
    return float(np.polyfit(np.log(Np), np.log(values), 1)[0])


def slopes(results: list[dict]) -> list[dict]:
    out = []
    mpc_rows = [r for r in results if r["Np"] is not None]
    for robot in dict.fromkeys(r["robot"] for r in mpc_rows):
        for ctrl in dict.fromkeys(r["controller"] for r in mpc_rows):
            rows = sorted((r for r in mpc_rows if r["robot"] == robot and r["controller"] == ctrl),
                          key=lambda r: r["Np"])
            if len(rows) < 2:
                continue
            Np = [r["Np"] for r in rows]
            entry = {"robot": robot, "controller": ctrl, "Np": Np}
            for key in (*PHASES, "other"):
                entry[key] = loglog_slope(Np, [r["phases_us"][key]["median"] for r in rows])
            entry["total"] = loglog_slope(Np, [r["total_us"]["median"] for r in rows])
            entry["qp_alone"] = loglog_slope(Np, [r["qp_alone_us"]["median"] for r in rows])
            out.append(entry)
    return out


def find(results, robot, ctrl, Np):
    for r in results:
        if r["robot"] == robot and r["controller"] == ctrl and r["Np"] == Np:
            return r
    return None


def check_targets(results: list[dict], slope_rows: list[dict]) -> list[dict]:
    """The issue's targets: each with the measured value, the limit and PASS/MISS."""
    targets = []
    r = find(results, "three_link", "aprmpc", 10)
    if r:
        ratio = r["ratio_total_to_qp_alone"]
        targets.append({"target": "three_link Np=10 APRMPC median <= 2.5 x QP-alone",
                        "value": ratio, "limit": TARGET_TL_RATIO, "unit": "x",
                        "ok": ratio <= TARGET_TL_RATIO,
                        "cpu_value": r["ratio_cpu_total_to_qp_alone"]})
        med = r["total_us"]["median"]
        targets.append({"target": "three_link Np=10 APRMPC median < 150 µs",
                        "value": med, "limit": TARGET_TL_US, "unit": "µs",
                        "ok": med < TARGET_TL_US, "cpu_value": r["total_cpu_us"]["median"]})
    r = find(results, "panda", "aprmpc", 10)
    if r:
        med, p99 = r["total_us"]["median"], r["total_us"]["p99"]
        targets.append({"target": "panda Np=10 APRMPC median < 1 ms", "value": med,
                        "limit": TARGET_PANDA_MED_US, "unit": "µs",
                        "ok": med < TARGET_PANDA_MED_US,
                        "cpu_value": r["total_cpu_us"]["median"]})
        targets.append({"target": "panda Np=10 APRMPC p99 < 2 ms", "value": p99,
                        "limit": TARGET_PANDA_P99_US, "unit": "µs",
                        "ok": p99 < TARGET_PANDA_P99_US,
                        "cpu_value": r["total_cpu_us"]["p99"]})
    for s in slope_rows:
        if s["controller"] != "aprmpc" or s["qp_update"] is None:
            continue
        targets.append({
            "target": f"{s['robot']} APRMPC condensing + QP update no worse than linear in Np "
                      f"({s['Np'][0]}..{s['Np'][-1]}): log-log slope <= 1",
            "value": s["qp_update"], "limit": TARGET_SLOPE, "unit": "",
            "ok": s["qp_update"] <= TARGET_SLOPE, "solve_slope": s["qp_solve"],
            "qp_alone_slope": s["qp_alone"]})
    return targets


# ----------------------------------------------------------------------------- output
def _fmt(us: float) -> str:
    if us >= 1000:
        return f"{us / 1000:.2f} ms"
    return f"{us:.1f}" if us < 100 else f"{us:.0f}"


def markdown(hdr: dict, cfg: dict, results: list[dict], slope_rows: list[dict],
             targets: list[dict]) -> str:
    L = ["# Control-step time: phases, scaling, QP-alone lower bound", ""]
    L.append("Generated by `benchmarks/step_time.py`; times in µs unless marked ms. "
             "Medians and p99 over the closed-loop steps after warm-up.")
    L.append("")
    L.append("| header | value |")
    L.append("|---|---|")
    for k, v in hdr.items():
        L.append(f"| {k} | {v} |")
    for k, v in cfg.items():
        L.append(f"| {k} | {v} |")
    L.append("")
    L.append("## MPC step, by phase (medians)")
    L.append("")
    cols = ["robot", "nv", "ctrl", "Np", *PHASES, "other", "**total**", "total p99",
            "CPU p99", "QP-alone", "QP-alone p99", "**total / QP-alone**", "CPU-time ratio",
            "solver work", "total / solver work", "iters"]
    L.append("| " + " | ".join(cols) + " |")
    L.append("|" + "---|" * len(cols))
    for r in results:
        if r["Np"] is None:
            continue
        ph = r["phases_us"]
        row = [r["robot"], str(r["nv"]), r["controller"], str(r["Np"]),
               *(_fmt(ph[p]["median"]) for p in (*PHASES, "other")),
               f"**{_fmt(r['total_us']['median'])}**", _fmt(r["total_us"]["p99"]),
               _fmt(r["total_cpu_us"]["p99"]), _fmt(r["qp_alone_us"]["median"]),
               _fmt(r["qp_alone_us"]["p99"]),
               f"**{r['ratio_total_to_qp_alone']:.2f}**",
               f"{r['ratio_cpu_total_to_qp_alone']:.2f}", _fmt(r["solver_work_us"]["median"]),
               f"{r['ratio_total_to_solver_work']:.2f}", f"{r['qp_iter_median']:.0f}"]
        L.append("| " + " | ".join(row) + " |")
    L.append("")
    L.append("Phases: " + "; ".join(f"`{k}` = {v}" for k, v in PHASE_LABELS.items()) + ". "
             "Phase medians do not add up to the total's median exactly (medians of sums "
             "are not sums of medians). QP-alone: the same QPs (matrices, bounds, warm start) "
             "replayed on a fresh ProxQP object, `update` + `solve` only; CPU-time ratio: the "
             "same ratio from thread CPU time (`time.thread_time`), which leaves out the time "
             "the process was preempted on the shared machine. Solver work: the "
             "ProxQP calls the controller itself makes (full and screened QPs), replayed on "
             "twins.")
    L.append("")
    others = [r for r in results if r["Np"] is None]
    if others:
        L.append("## Controllers without a QP")
        L.append("")
        L.append("| robot | nv | controller | median | p99 | CPU-time median | RMSE [rad] |")
        L.append("|---|---|---|---|---|---|---|")
        for r in others:
            L.append(f"| {r['robot']} | {r['nv']} | {r['controller']} | "
                     f"{_fmt(r['total_us']['median'])} | {_fmt(r['total_us']['p99'])} | "
                     f"{_fmt(r['total_cpu_us']['median'])} | "
                     f"{r['rmse_rad']:.2e} |")
        L.append("")
    if slope_rows:
        L.append("## Log-log slopes of the medians against Np")
        L.append("")
        keys = ("model", "qp_update", "qp_solve", "qp_alone", "output", "total")
        L.append("| robot | ctrl | Np | " + " | ".join(keys) + " |")
        L.append("|---|---|---|" + "---|" * len(keys))
        for s in slope_rows:
            vals = " | ".join("—" if s[k] is None else f"{s[k]:.2f}" for k in keys)
            L.append(f"| {s['robot']} | {s['controller']} | {s['Np'][0]}–{s['Np'][-1]} | "
                     f"{vals} |")
        L.append("")
    if targets:
        L.append("## Targets")
        L.append("")
        L.append("| target | measured | limit | verdict |")
        L.append("|---|---|---|---|")
        for t in targets:
            val = f"{t['value']:.3g} {t['unit']}".strip()
            extra = ""
            if "solve_slope" in t:
                extra = (f" (solve slope {t['solve_slope']:.2f}, QP-alone slope "
                         f"{t['qp_alone_slope']:.2f})")
            if "cpu_value" in t:
                extra = f" (CPU time: {t['cpu_value']:.3g} {t['unit']})"
            L.append(f"| {t['target']} | {val}{extra} | {t['limit']:g} {t['unit']} | "
                     f"{'PASS' if t['ok'] else '**MISS**'} |")
        L.append("")
    L.append("## Consistency of the QP replay")
    L.append("")
    worst_dx = max((r["replay_max_dx"] for r in results if r["Np"] is not None), default=0.0)
    worst_tau = max((r["replay_tau_mismatch"] for r in results if r["Np"] is not None),
                    default=0.0)
    L.append(f"Largest |x_full-QP − x_controller| over all replayed solves: {worst_dx:.2e} "
             "(objective-scaled δu units; nonzero when the controller kept a screened "
             "solution, then bounded by the solver tolerance); "
             f"largest torque difference between the timed run and the replay run: "
             f"{worst_tau:.2e} N·m (0 means the two closed loops saw identical QPs).")
    L.append("")
    return "\n".join(L)


def print_targets(targets: list[dict]) -> None:
    print("\ntargets:")
    for t in targets:
        val = f"{t['value']:.3g} {t['unit']}".strip()
        verdict = "PASS" if t["ok"] else "MISS"
        extra = ""
        if "solve_slope" in t:
            extra = f"  [solve slope {t['solve_slope']:.2f}, QP-alone {t['qp_alone_slope']:.2f}]"
        if "cpu_value" in t:
            extra += f"  [CPU time {t['cpu_value']:.3g} {t['unit']}]"
        if not t["ok"] and t["unit"] in ("µs", "x"):
            extra += f"  ({t['value'] / t['limit']:.2f} x the limit)"
        print(f"  {verdict}  {t['target']}: {val} (limit {t['limit']:g} {t['unit']}){extra}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robots", nargs="+", default=None, choices=ROBOTS)
    p.add_argument("--horizons", nargs="+", type=int, default=None)
    p.add_argument("--controllers", nargs="+", default=None, choices=MPCS + OTHERS)
    p.add_argument("--duration", type=float, default=None, help="closed-loop run [s] (3)")
    p.add_argument("--warmup", type=int, default=None, help="steps dropped first (50)")
    p.add_argument("--quick", action="store_true",
                   help="smoke run: three_link and panda, Np 5 and 10, 1 s, written to "
                        "results/tmp_step_time_quick.* unless --out is given")
    p.add_argument("--blas-threads", default="1",
                   help="OpenBLAS/OpenMP threads (default 1; 0 = library default)")
    p.add_argument("--out", type=Path, default=None,
                   help="output stem (default benchmarks/results/step_time)")
    args = p.parse_args(argv)
    if args.quick:
        robots = args.robots or ["three_link", "panda"]
        horizons = args.horizons or [5, 10]
        duration = args.duration or 1.0
        warmup = args.warmup if args.warmup is not None else 20
        out = args.out or RESULTS / "tmp_step_time_quick"
    else:
        robots = args.robots or list(ROBOTS)
        horizons = args.horizons or list(HORIZONS)
        duration = args.duration or 3.0
        warmup = args.warmup if args.warmup is not None else 50
        out = args.out or RESULTS / "step_time"
    controllers = args.controllers or list(MPCS + OTHERS)
    if warmup >= round(duration / TS):
        p.error("--warmup must be smaller than the number of steps")

    hdr = header()
    cfg = {"Ts_s": TS, "duration_s": duration, "warmup_steps": warmup,
           "robots": robots, "horizons": horizons, "controllers": controllers,
           "scenario": "nominal", "reference": "aprmpc.default_reference(robot)",
           "start": "at rest at q_r(0)"}
    print("aprmpc control-step benchmark")
    for k, v in hdr.items():
        print(f"  {k:<21} {v}")
    print(f"  {duration:g} s closed loop, Ts = {TS * 1e3:g} ms, first {warmup} steps dropped\n")

    results: list[dict] = []
    wall0 = time.perf_counter()
    head = (f"{'robot':<11}{'ctrl':<9}{'Np':>4} {'total':>9} {'p99':>9} {'QP-alone':>9} "
            f"{'ratio':>6} {'model':>7} {'qp_upd':>8} {'qp_solve':>9} {'iters':>5}")
    print(head)
    for rname in robots:
        robot = aprmpc.load_robot(rname)
        for ctrl in controllers:
            if ctrl in MPCS:
                for Np in horizons:
                    r = bench_mpc(ctrl, robot, Np, duration, warmup)
                    results.append(r)
                    ph = r["phases_us"]
                    print(f"{rname:<11}{ctrl:<9}{Np:>4} {r['total_us']['median']:>9.1f} "
                          f"{r['total_us']['p99']:>9.1f} {r['qp_alone_us']['median']:>9.1f} "
                          f"{r['ratio_total_to_qp_alone']:>6.2f} "
                          f"{ph['model']['median']:>7.1f} "
                          f"{ph['qp_update']['median']:>8.1f} {ph['qp_solve']['median']:>9.1f} "
                          f"{r['qp_iter_median']:>5.0f}", flush=True)
            else:
                r = bench_other(ctrl, robot, duration, warmup)
                results.append(r)
                print(f"{rname:<11}{ctrl:<9}{'—':>4} {r['total_us']['median']:>9.1f} "
                      f"{r['total_us']['p99']:>9.1f}", flush=True)
    slope_rows = slopes(results)
    if slope_rows:
        print("\nlog-log slope of the median vs Np:")
        for s in slope_rows:
            print(f"  {s['robot']:<11}{s['controller']:<8} qp_update {s['qp_update']:.2f}  "
                  f"qp_solve {s['qp_solve']:.2f}  QP-alone {s['qp_alone']:.2f}  "
                  f"model {s['model']:.2f}  total {s['total']:.2f}")
    targets = check_targets(results, slope_rows)
    print_targets(targets)
    hdr["wall_time_s"] = round(time.perf_counter() - wall0, 1)
    out.parent.mkdir(parents=True, exist_ok=True)
    payload = {"header": hdr, "config": cfg, "phases": list(PHASES),
               "phase_labels": PHASE_LABELS, "results": results, "slopes": slope_rows,
               "targets": targets}
    out.with_suffix(".json").write_text(json.dumps(payload, indent=1) + "\n")
    out.with_suffix(".md").write_text(markdown(hdr, cfg, results, slope_rows, targets))
    print(f"\nwrote {out.with_suffix('.json')} and {out.with_suffix('.md')} "
          f"({hdr['wall_time_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
