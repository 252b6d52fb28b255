"""The paper's tracking task solved in one run by aprmpc and by peer libraries.

The task (``docs/PAPER.md``, "The comparison task ... and what other libraries do on it"): the
paper's three-link arm, the paper's reference (``aprmpc.PaperReference``), Ts = 0.01 s,
horizon 10, torques within ±500 N·m, 10 s from rest at ``q_r(0)``, on the same
``aprmpc.Plant`` in two scenarios: ``nominal`` (plant = model) and ``peer_task``
(``aprmpc.make_scenario("peer_task", robot)``: link 3 ×1.2, sinusoidal torque disturbance,
uniform torque noise). Every MPC uses the same weights: 1e4 on the position error, 1e2 on
the velocity error, 1e-4 on ``u − u_ff`` (``u_ff`` the nominal inverse-dynamics torque).

Peers (each through its own public API, one module each in ``benchmarks/peers/``):

* qpmpc: LTV MPC on qpsolvers' ProxQP backend;
* TinyMPC: ADMM on a fixed linear error model;
* do-mpc: NMPC on CasADi + IPOPT with the arm written by hand in CasADi;
* Crocoddyl: Box-FDDP NMPC on the same Pinocchio model (Euler and RK4);
* mim-solvers: CSQP NMPC on the same Crocoddyl problem (RK4).

Before a peer runs, its model of the arm is checked against Pinocchio's (``pinocchio.aba``
at random states, gravity included); a peer that does not import, build or pass its check
is reported with its error and not run. aprmpc's APRMPC, MPC, computed torque and PIDs run
in the same process, on the same plant, for the ratios.

For each controller and scenario: median and p99 step time (``Controller.step``, first
20 steps dropped), RMSE (whole run and tail = last 5 s), max error, IAFV. Written to
``benchmarks/results/peers.{md,json}``.

Run in the peers' venv (see ``benchmarks/requirements-peers.txt``)::

    .venv-peers/bin/python benchmarks/peers.py
    .venv-peers/bin/python benchmarks/peers.py --quick      # 2 s per run, smoke test
"""

from __future__ import annotations

import os
import sys

import _blas  # first: sets the BLAS threads before numpy is imported

_THREADS = _blas.THREADS

import argparse  # noqa: E402
import contextlib  # noqa: E402
import importlib  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
for _p in (str(ROOT), str(HERE)):
    if _p not in sys.path:
        sys.path.insert(0, _p)

from peers import Task  # noqa: E402

import aprmpc  # noqa: E402
from aprmpc.sim import metrics  # noqa: E402
from aprmpc.system_info import dist_version, machine  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
DURATION = 10.0
TAIL = 5.0  # the last 5 s
WARMUP = 20  # steps dropped from the step-time statistics
TIE = 0.10  # step-time medians this close (relative) are called a tie in the verdict
SCENARIOS = ("nominal", "peer_task")

#: key, label, module, keyword arguments of build() and check()
PEERS = (
    ("qpmpc", "qpmpc LTV-MPC (qpsolvers, ProxQP)", "peers.qpmpc_peer", {}),
    ("tinympc", "TinyMPC, fixed linear error model", "peers.tinympc_peer", {}),
    ("do-mpc", "do-mpc NMPC (CasADi + IPOPT, collocation)", "peers.dompc_peer", {}),
    ("crocoddyl-fddp-euler", "Crocoddyl Box-FDDP NMPC, Euler", "peers.crocoddyl_peer",
     {"solver": "fddp", "integrator": "euler"}),
    ("crocoddyl-fddp-rk4", "Crocoddyl Box-FDDP NMPC, RK4", "peers.crocoddyl_peer",
     {"solver": "fddp", "integrator": "rk4"}),
    ("mim-csqp-rk4", "mim-solvers CSQP NMPC (Crocoddyl problem), RK4",
     "peers.crocoddyl_peer", {"solver": "csqp", "integrator": "rk4"}),
)
#: aprmpc's own controllers: key, label, make_controller name, options
OURS = (
    ("aprmpc", "aprmpc APRMPC (this toolkit)", "aprmpc", {}),
    ("mpc", "aprmpc linear MPC (this toolkit)", "mpc", {}),
    ("ctc", "aprmpc computed torque (Kp 400, Kd 40)", "ctc", {}),
    ("pid-fair", "aprmpc fair PID (gravity comp., 15 rad/s)", "pid-fair", {}),
    ("pid", "paper's PID (107/50/10)", "pid", {}),
)
PEER_PACKAGES = ("qpmpc", "qpsolvers", "tinympc", "do-mpc", "casadi", "crocoddyl",
                 "mim-solvers", "pin", "proxsuite", "numpy", "scipy", "aprmpc")


# ----------------------------------------------------------------------------- header
def header() -> dict:
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT,
                                capture_output=True, text=True, timeout=10,
                                check=False).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    return {
        **machine(),
        "venv": sys.prefix,
        "blas_threads": _THREADS if _THREADS != "0" else "library default",
        "git_commit": commit,
        "versions": {d: dist_version(d) for d in PEER_PACKAGES},
    }


@contextlib.contextmanager
def stdout_fd_to_devnull():
    """Point file descriptor 1 at /dev/null (for C++ code that prints at every solve)."""
    sys.stdout.flush()
    saved = os.dup(1)
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)
        os.close(null)


def _error(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}".strip()


# ----------------------------------------------------------------------------- runs
def evaluate(record, duration: float, tail_s: float = TAIL) -> dict:
    """The task's metrics of one closed-loop record."""
    t, q, q_ref, u = record.t, record.q, record.q_ref, record.u
    meta = record.meta
    out = {"status": meta.get("status", "?"), "samples": len(t)}
    if len(t) < WARMUP + 2:
        return out
    st = np.asarray(record.step_time[WARMUP:]) * 1e6
    prep = record.extras.get("prepare_time")
    if prep is not None:  # the work per sample: this step and the preparation before it
        latency = st
        st = latency + np.asarray(prep[WARMUP - 1:-1]) * 1e6
        out["latency_us"] = {"median": float(np.median(latency)),
                             "p99": float(np.percentile(latency, 99))}
    tail = (duration - tail_s - 1e-9, duration + 1.0)
    out.update({
        "step_us": {"median": float(np.median(st)), "p99": float(np.percentile(st, 99)),
                    "max": float(np.max(st))},
        "rmse": metrics.rmse(q, q_ref),
        "rmse_tail": metrics.rmse(q, q_ref, t, tail),
        "rmse_tail_per_joint": metrics.rmse_per_joint(q, q_ref, t, tail).tolist(),
        "max_abs_error": metrics.max_abs_error(q, q_ref),
        "max_abs_error_tail": metrics.max_abs_error(q, q_ref, t, tail),
        "iafv": metrics.iafv(u),
        "solver_iter_median": float(np.median(record.qp_iter)),
        "solver_failures": int(np.sum(record.qp_status == 2)),
        "torque_limit_exceeded": int(np.sum(np.abs(u) > 500.0 + 1e-9)),
        "finite": bool(np.all(np.isfinite(u))),
    })
    return out


def run_one(ctrl, robot, scenario: str, duration: float, tail_s: float, quiet: bool) -> dict:
    plant = aprmpc.Plant(robot, aprmpc.make_scenario(scenario, robot).config)
    ctx = stdout_fd_to_devnull() if quiet else contextlib.nullcontext()
    wall = time.perf_counter()
    with ctx:
        record = aprmpc.run(ctrl, plant, duration)
    res = evaluate(record, duration, tail_s)
    res["wall_s"] = round(time.perf_counter() - wall, 2)
    return res


def prepare_peer(key, label, module, kwargs, robot, ref, task) -> tuple[dict, object]:
    """Import, check and build one peer; the entry says what happened."""
    entry = {"key": key, "label": label, "kind": "peer", "module": module}
    try:
        mod = importlib.import_module(module)
        entry["versions"] = (mod.versions(kwargs["solver"]) if "solver" in kwargs
                             else mod.versions())
    except Exception as exc:  # the library is missing or broken
        entry["status"] = f"not installed: {_error(exc)}"
        return entry, None
    try:
        if key.startswith(("crocoddyl", "mim")):
            check = mod.check(robot, **kwargs)
        elif key in ("qpmpc", "tinympc"):
            check = mod.check(robot, ref)
        else:
            check = mod.check(robot)
    except Exception as exc:
        entry["status"] = f"dynamics check raised: {_error(exc)}"
        entry["traceback"] = traceback.format_exc(limit=4)
        return entry, None
    entry["check"] = check
    if not check.get("ok"):
        entry["status"] = "FAILED its dynamics check against pinocchio.aba: not run"
        return entry, None
    try:
        t0 = time.perf_counter()
        ctrl = mod.build(robot, ref, task, **kwargs)
        entry["setup_s"] = round(time.perf_counter() - t0, 2)
    except Exception as exc:
        entry["status"] = f"build failed: {_error(exc)}"
        entry["traceback"] = traceback.format_exc(limit=4)
        return entry, None
    entry["status"] = "ok"
    return entry, ctrl


# ----------------------------------------------------------------------------- report
def _f(x, fmt=".2e"):
    return "—" if x is None else format(x, fmt)


def _ms(us):
    if us is None:
        return "—"
    return f"{us / 1000:.2f} ms" if us >= 1000 else f"{us:.0f} µs"


def ratios(entries: list[dict], scenario: str) -> None:
    """Add the peer / APRMPC and peer / MPC ratios of step time and tail RMSE."""
    base = {e["key"]: e["runs"].get(scenario) for e in entries if e.get("runs")}
    for e in entries:
        r = e.get("runs", {}).get(scenario)
        if not r or "step_us" not in r:
            continue
        for ref in ("aprmpc", "mpc"):
            b = base.get(ref)
            if not b or "step_us" not in b:
                continue
            r[f"step_ratio_to_{ref}"] = r["step_us"]["median"] / b["step_us"]["median"]
            r[f"rmse_tail_ratio_to_{ref}"] = r["rmse_tail"] / b["rmse_tail"]


def verdicts(entries: list[dict], scenario: str) -> dict:
    """Is APRMPC faster per step than every peer, and is its RMSE no worse than qpmpc's?"""
    by = {e["key"]: e for e in entries}
    ap = by.get("aprmpc", {}).get("runs", {}).get(scenario)
    lin = by.get("qpmpc", {}).get("runs", {}).get(scenario)
    peers = [e for e in entries if e["kind"] == "peer" and e.get("runs", {}).get(scenario)
             and "step_us" in e["runs"][scenario]]
    out = {"scenario": scenario, "peers_run": [e["key"] for e in peers],
           "peers_not_run": [e["key"] for e in entries if e["kind"] == "peer"
                             and not e.get("runs")]}
    if not ap or "step_us" not in ap:
        out["note"] = "APRMPC did not run"
        return out
    med = ap["step_us"]["median"]
    slower = [e["key"] for e in peers if e["runs"][scenario]["step_us"]["median"] <= med]
    out["aprmpc_median_us"] = med
    out["peers_faster_than_aprmpc"] = slower
    # on a shared machine a few per cent is noise: name the peers that close
    out["peers_within_10_percent"] = [
        e["key"] for e in peers
        if abs(e["runs"][scenario]["step_us"]["median"] / med - 1.0) < TIE]
    out["aprmpc_faster_than_every_peer"] = not slower
    if lin and "rmse" in lin:
        out["qpmpc_rmse"], out["qpmpc_rmse_tail"] = lin["rmse"], lin["rmse_tail"]
        out["aprmpc_rmse"], out["aprmpc_rmse_tail"] = ap["rmse"], ap["rmse_tail"]
        out["aprmpc_rmse_no_worse_than_qpmpc"] = ap["rmse"] <= lin["rmse"]
        out["aprmpc_rmse_tail_no_worse_than_qpmpc"] = ap["rmse_tail"] <= lin["rmse_tail"]
        # reading (a): APRMPC beats every peer on time, with an RMSE (tail) <= qpmpc's
        out["a_faster_than_all_and_rmse_tail_no_worse"] = (
            out["aprmpc_faster_than_every_peer"] and out["aprmpc_rmse_tail_no_worse_than_qpmpc"])
        # reading (b): APRMPC beats on time every peer whose RMSE (tail) <= qpmpc's
        good = [e["key"] for e in peers
                if e["runs"][scenario]["rmse_tail"] <= lin["rmse_tail"]]
        out["peers_as_accurate_as_qpmpc"] = good
        out["b_faster_than_every_peer_as_accurate_as_qpmpc"] = not [k for k in good
                                                                   if k in slower]
    return out


def markdown(hdr: dict, cfg: dict, entries: list[dict], verdict: list[dict]) -> str:
    tail_s = cfg["tail_s"]
    L = ["# The paper's task: aprmpc and peer libraries in one run", ""]
    L.append("Generated by `benchmarks/peers.py`. Step time: wall time of `Controller.step` "
             "plus, for aprmpc's MPCs, their `prepare()` between steps (the work per sample; "
             "the step alone, the latency, is `latency_us` in peers.json) "
             f"(first {WARMUP} steps dropped). RMSE [rad] over the whole run and over the "
             f"tail (last {tail_s:g} s); max error [rad] over the whole run; IAFV [N·m] = "
             "Σ|u(t) − u(t−1)|. Ratios are the row's value over APRMPC's / MPC's in this "
             "same run (step ratio > 1: APRMPC is faster).")
    L.append("")
    L.append("| header | value |")
    L.append("|---|---|")
    for k, v in hdr.items():
        if k == "versions":
            v = ", ".join(f"{a} {b}" for a, b in v.items())
        L.append(f"| {k} | {v} |")
    for k, v in cfg.items():
        L.append(f"| {k} | {v} |")
    L.append("")
    for sc in cfg["scenarios"]:
        L.append(f"## Scenario `{sc}`")
        L.append("")
        L.append("| controller | status | median step | p99 step | RMSE | RMSE tail | max err | "
                 "IAFV | step / APRMPC | step / MPC | RMSE tail / APRMPC | RMSE tail / MPC | "
                 "solver iters |")
        L.append("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for e in entries:
            r = e.get("runs", {}).get(sc)
            if not r:
                L.append(f"| {e['label']} | {e['status']} |" + " — |" * 11)
                continue
            if "step_us" not in r:
                L.append(f"| {e['label']} | {r['status']} |" + " — |" * 11)
                continue
            status = "ok" if r["status"] == "complete" else r["status"]
            if r.get("solver_failures"):
                status += f" ({r['solver_failures']} solver failures)"
            L.append(
                f"| {e['label']} | {status} | {_ms(r['step_us']['median'])} | "
                f"{_ms(r['step_us']['p99'])} | {_f(r['rmse'])} | {_f(r['rmse_tail'])} | "
                f"{_f(r['max_abs_error'])} | {_f(r['iafv'])} | "
                f"{_f(r.get('step_ratio_to_aprmpc'), '.2f')} | "
                f"{_f(r.get('step_ratio_to_mpc'), '.2f')} | "
                f"{_f(r.get('rmse_tail_ratio_to_aprmpc'), '.2f')} | "
                f"{_f(r.get('rmse_tail_ratio_to_mpc'), '.2f')} | "
                f"{r['solver_iter_median']:.0f} |")
        L.append("")
    L.append("## Dynamics checks against Pinocchio")
    L.append("")
    L.append("| peer | status | check | result |")
    L.append("|---|---|---|---|")
    for e in entries:
        if e["kind"] != "peer":
            continue
        c = e.get("check")
        if not c:
            L.append(f"| {e['label']} | {e['status']} | — | — |")
            continue
        nums = ", ".join(f"{k} = {v:.1e}" for k, v in c.items()
                         if isinstance(v, float))
        L.append(f"| {e['label']} | {e['status']} | {c['what']} | "
                 f"{'PASS' if c['ok'] else 'FAIL'}: {nums} |")
    L.append("")
    L.append("## Verdicts")
    L.append("")
    for v in verdict:
        L.append(f"- `{v['scenario']}`: " + verdict_text(v))
    L.append("")
    return "\n".join(L)


def verdict_text(v: dict) -> str:
    if "aprmpc_median_us" not in v:
        return v.get("note", "no verdict")
    s = (f"APRMPC median step {_ms(v['aprmpc_median_us'])}; faster per step than every peer "
         f"that ran: **{'yes' if v['aprmpc_faster_than_every_peer'] else 'no'}**")
    if v["peers_faster_than_aprmpc"]:
        s += f" (faster than APRMPC: {', '.join(v['peers_faster_than_aprmpc'])})"
    if v.get("peers_within_10_percent"):
        s += (f" (within ±{TIE:.0%} of APRMPC's median, i.e. a tie on this machine: "
              f"{', '.join(v['peers_within_10_percent'])})")
    if "qpmpc_rmse_tail" in v:
        s += (f"; APRMPC RMSE whole/tail {v['aprmpc_rmse']:.2e}/{v['aprmpc_rmse_tail']:.2e} vs "
              f"qpmpc's {v['qpmpc_rmse']:.2e}/{v['qpmpc_rmse_tail']:.2e}: no worse (tail): "
              f"**{'yes' if v['aprmpc_rmse_tail_no_worse_than_qpmpc'] else 'no'}**; "
              f"both at once: **{'yes' if v['a_faster_than_all_and_rmse_tail_no_worse'] else 'no'}"
              "**; faster than every peer whose tail RMSE is no worse than qpmpc's "
              f"({', '.join(v['peers_as_accurate_as_qpmpc']) or 'none'}): "
              f"**{'yes' if v['b_faster_than_every_peer_as_accurate_as_qpmpc'] else 'no'}**")
    if v["peers_not_run"]:
        s += f". Not run: {', '.join(v['peers_not_run'])}"
    return s


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--duration", type=float, default=None, help=f"run length [s] ({DURATION:g})")
    p.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), choices=SCENARIOS)
    p.add_argument("--only", nargs="+", default=None,
                   help="run only these keys (aprmpc and mpc always run, for the ratios)")
    p.add_argument("--quick", action="store_true",
                   help="2 s runs, written to results/tmp_peers_quick.* unless --out is given")
    p.add_argument("--blas-threads", default="1",
                   help="OpenBLAS/OpenMP threads (default 1; 0 = library default)")
    p.add_argument("--out", type=Path, default=None,
                   help="output stem (default benchmarks/results/peers)")
    args = p.parse_args(argv)
    duration = args.duration or (2.0 if args.quick else DURATION)
    out = args.out or RESULTS / ("tmp_peers_quick" if args.quick else "peers")
    if duration <= TAIL and not args.quick:
        p.error(f"--duration must exceed the {TAIL:g} s tail")
    tail_s = TAIL if duration > TAIL else duration / 2
    warnings.filterwarnings("ignore", category=FutureWarning)
    warnings.filterwarnings("ignore", category=DeprecationWarning)

    robot = aprmpc.load_robot("three_link")
    ref = aprmpc.PaperReference(3)
    task = Task()
    if np.any(np.abs(robot.tau_max - 500.0) > 0):
        raise SystemExit(f"the arm's torque limits are {robot.tau_max}, the task says ±500")
    hdr = header()
    cfg = {"robot": "three_link (robots/three_link_arm.urdf)",
           "reference": "PaperReference: q_r = [0.5 sin 1.5t, 0.3 sin 1.2t, 0.4 sin 1.6t]",
           "scenarios": args.scenarios, "duration_s": duration, "tail_s": tail_s,
           "Ts_s": task.Ts, "horizon": task.Np, "torque_limit_Nm": 500.0,
           "weights": {"q": task.w_q, "v": task.w_v, "u_minus_uff": task.w_u},
           "start": "at rest at q_r(0)", "warmup_steps_dropped": WARMUP}
    print("aprmpc vs peer libraries on the paper's task")
    for k, v in hdr.items():
        print(f"  {k:<14} {v}")
    print()

    entries: list[dict] = []
    ctrls: dict[str, object] = {}
    for key, label, name, opts in OURS:
        if args.only and key not in args.only and key not in ("aprmpc", "mpc"):
            continue
        entries.append({"key": key, "label": label, "kind": "aprmpc", "status": "ok"})
        ctrls[key] = aprmpc.make_controller(name, robot, ref, task.Ts, **opts)
    for key, label, module, kwargs in PEERS:
        if args.only and key not in args.only:
            continue
        entry, ctrl = prepare_peer(key, label, module, kwargs, robot, ref, task)
        entries.append(entry)
        chk = entry.get("check")
        print(f"{key:<22} {entry['status']}"
              + (f"  [check: {'PASS' if chk['ok'] else 'FAIL'}]" if chk else ""), flush=True)
        if ctrl is not None:
            ctrls[key] = ctrl
    print()
    print(f"{'controller':<22}{'scenario':<11}{'median':>10}{'p99':>10}{'RMSE':>10}"
          f"{'tail':>10}{'max err':>10}{'IAFV':>10}{'iters':>6}{'wall':>7}")
    wall0 = time.perf_counter()
    for sc in args.scenarios:
        for e in entries:
            ctrl = ctrls.get(e["key"])
            if ctrl is None:
                continue
            try:
                r = run_one(ctrl, robot, sc, duration, tail_s, quiet=e["key"] == "tinympc")
            except Exception as exc:  # a peer that crashes mid-run is reported, not hidden
                r = {"status": f"run failed: {_error(exc)}"}
            e.setdefault("runs", {})[sc] = r
            if "step_us" in r:
                print(f"{e['key']:<22}{sc:<11}{r['step_us']['median']:>10.1f}"
                      f"{r['step_us']['p99']:>10.1f}{r['rmse']:>10.2e}{r['rmse_tail']:>10.2e}"
                      f"{r['max_abs_error']:>10.2e}{r['iafv']:>10.2e}"
                      f"{r['solver_iter_median']:>6.0f}{r['wall_s']:>7.1f}"
                      + ("" if r["status"] == "complete" else f"  {r['status']}"), flush=True)
            else:
                print(f"{e['key']:<22}{sc:<11} {r['status']}", flush=True)
        ratios(entries, sc)
    verdict = [verdicts(entries, sc) for sc in args.scenarios]
    print()
    for v in verdict:
        print(f"{v['scenario']}: " + verdict_text(v).replace("**", ""))
    hdr["wall_time_s"] = round(time.perf_counter() - wall0, 1)
    out.parent.mkdir(parents=True, exist_ok=True)
    payload = {"header": hdr, "config": cfg, "controllers": entries, "verdicts": verdict}
    out.with_suffix(".json").write_text(json.dumps(payload, indent=1, default=str) + "\n")
    out.with_suffix(".md").write_text(markdown(hdr, cfg, entries, verdict))
    print(f"\nwrote {out.with_suffix('.json')} and {out.with_suffix('.md')} "
          f"({hdr['wall_time_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
