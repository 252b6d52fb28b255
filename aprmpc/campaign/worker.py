"""One campaign run: build the arm, reference, plant and controller of a run spec, run the
closed loop, and return one row (never raise: a failure is a row with its status).

A run spec is a JSON-friendly dict ``{"arm", "controller", "options", "index", "duration",
"Ts", "params"}`` (``params`` from :func:`aprmpc.campaign.sampler.sample_params`); its id
is :func:`run_id`. Statuses:

============== ===========================================================
``complete``   the run reached its end
``diverged``   the plant's state went to NaN/inf (the arm was driven unstable)
``exception``  something raised inside the closed loop (controller or plant)
``setup_error`` the controller or plant refused to be built (e.g. the tube leaves no
               admissible input)
``timeout``    the run used more wall time than its budget (``max_wall_s``)
``lost``       the measured tracking error stayed above ``lost_error`` [rad] for
               ``lost_after`` [s]: the run was stopped (a lost arm; its metrics are of
               the samples run)
``worker_died`` the process running it died (set by the engine)
============== ===========================================================

The wall-time budget is checked at every control step (a proxy of the controller raises
:class:`RunTimeout` inside the closed loop, which the runner records as a failure), so a
controller stuck in very slow steps cannot hold a worker for ever; a single step that never
returns is not caught.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import socket
import time
import traceback
from functools import lru_cache

import numpy as np

from ..control.factory import make_controller
from ..model.reference import ReferenceGrid
from ..model.robot import RobotModel, load_robot
from ..records.record import RunRecord
from ..sim.plant import Plant
from ..sim.runner import run
from ..system_info import package_versions
from . import inside_w, sampler


def canonical(obj: object) -> str:
    """Canonical JSON (sorted keys, NaN as the string "nan") used for hashes and storage."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False,
                      default=str)


def run_id(spec: dict) -> str:
    """16-hex-digit id of a run: the hash of everything that defines it."""
    keys = ("arm", "controller", "options", "index", "duration", "Ts", "params")
    for key in ("declare_w", "known_timing", "known_noise"):  # only when set: older ids kept
        if spec.get(key):
            keys += (key,)
    return hashlib.sha256(canonical({k: spec[k] for k in keys}).encode()).hexdigest()[:16]


@lru_cache(maxsize=16)
def _robot(arm: str) -> RobotModel:
    return load_robot(arm)


class RunTimeout(RuntimeError):
    """A run exceeded its wall-time budget."""


class RunLost(RuntimeError):
    """The run's tracking error stayed above the campaign's ``lost_error``."""


class _Budgeted:
    """The controller, with a wall-time budget and the lost-run rule checked before every
    step (``lost_error`` 0: no rule)."""

    def __init__(self, controller, budget_s: float | None, lost_error: float = 0.0,
                 lost_after: float = 1.0) -> None:
        self._inner = controller
        self._deadline = time.perf_counter() + budget_s if budget_s else float("inf")
        self._budget = budget_s
        self._lost_error, self._lost_after = float(lost_error), float(lost_after)
        self._lost_since: float | None = None
        self._nq = controller.nq
        self._grid: ReferenceGrid | None = None  # the reference on the run's sample grid

    def __getattr__(self, name):
        return getattr(self._inner, name)

    def step(self, t, x):
        if time.perf_counter() > self._deadline:
            raise RunTimeout(f"wall-time budget of {self._budget:g} s exceeded")
        if self._lost_error > 0:
            err = np.abs(np.asarray(x[: self._nq]) - self._reference_q(t)).max()
            if err > self._lost_error:  # NaN (a rejected measurement) compares False
                if self._lost_since is None:
                    self._lost_since = t
                elif t - self._lost_since >= self._lost_after - 1e-9:
                    raise RunLost(f"tracking error above {self._lost_error:g} rad for "
                                  f"{self._lost_after:g} s (max |q - q_r| = {err:.3g} rad)")
            elif err == err:
                self._lost_since = None
        return self._inner.step(t, x)

    def _reference_q(self, t: float) -> np.ndarray:
        grid = self._grid
        if grid is None:
            grid = self._grid = ReferenceGrid(self._inner.reference, t, self._inner.Ts)
        k = round((t - grid.t0) / grid.Ts)
        if k >= 0 and grid.time(k) == t:
            return grid(k)[0]
        return self._inner.reference(t)[0]  # off the grid (never in aprmpc.run)


_FAILED = re.compile(r"failed at t = ([0-9.eE+-]+) s: (\w+): (.*)", re.S)


def _classify(status: str) -> tuple[str, str | None, float | None]:
    if status == "complete":
        return "complete", None, None
    m = _FAILED.match(status)
    if not m:
        return "exception", status, None
    t, kind, msg = float(m.group(1)), m.group(2), m.group(3)
    if kind == "NonFiniteError" and "plant state diverged" in msg:
        return "diverged", f"{kind}: {msg}", t
    if kind == "RunTimeout":
        return "timeout", f"{kind}: {msg}", t
    if kind == "RunLost":
        return "lost", f"{kind}: {msg}", t
    return "exception", f"{kind}: {msg}", t


def _bias_off_at(record: RunRecord) -> float | None:
    """When [s] the bias guard switched the bias off (None: it did not, or no bias)."""
    on = record.extras.get("bias_on")
    if on is None or bool(np.all(on)):
        return None
    return float(record.t[int(np.argmin(on))])


def _metrics(record: RunRecord) -> dict:
    m = record.meta["metrics"]
    if m.get("samples", 0) < 2:
        return {"samples": int(m.get("samples", 0))}
    det = m["constraint_violation_detail"]
    x = record.x
    st = m["step_time_us"]
    return {
        "samples": int(m["samples"]), "rmse": m["rmse"], "rmse_tail": m["rmse_tail"],
        "max_abs_error": m["max_abs_error"], "iafv": m["iafv"], "effort": m["effort"],
        "qp_failures": int(m["qp_failures"]),
        "terminal_relaxations": int(m["terminal_relaxations"]),
        "input_limit_hits": int(m["input_limit_hits"]),
        "constraint_violations": int(m["constraint_violations"]),
        "violations_position": int(det["position"]), "violations_velocity": int(det["velocity"]),
        "violations_input": int(det["input"]), "nonfinite_torques": int(m["nonfinite_torques"]),
        "fallbacks": int(np.sum(record.fallback)),
        "rejected_measurements": int(np.sum(~np.isfinite(x).all(axis=1))),
        "bias_off_at": _bias_off_at(record),
        "step_time_median_us": st["median"], "step_time_p99_us": st["p99"],
    }


def execute(spec: dict, *, record_predictions: bool = False) -> tuple[dict, RunRecord | None]:
    """Run ``spec``; returns ``(row, record)`` (record None when setup failed)."""
    start = time.perf_counter()
    params = spec["params"]
    row = {"run_id": run_id(spec), "spec_hash": spec.get("spec_hash", ""),
           "campaign": spec.get("campaign", ""), "arm": spec["arm"],
           "controller": spec["controller"], "index": int(spec["index"]),
           "seed": int(params["seed"]), "duration": float(spec["duration"]),
           "Ts": float(spec["Ts"]), "spec_json": canonical(spec),
           "worker": f"{socket.gethostname()}:{os.getpid()}",
           "versions": canonical(package_versions())}
    record = None
    try:
        robot = _robot(spec["arm"])
        reference = sampler.build_reference(robot, params)
        config = sampler.build_plant_config(robot, params)
        kinds = sampler.structural(params)
        row["faults"] = ",".join(sorted({f["kind"] for f in params["faults"]}))
        row["structural"] = ",".join(kinds)
        bound = inside_w.acceleration_bound(robot, params, config, reference,
                                            spec["duration"], spec["Ts"])
        options = dict(spec.get("options", {}))
        if spec.get("known_timing"):  # the campaign's own options for a controller win
            options = {**sampler.told_timing(params), **options}
        if spec.get("known_noise"):
            options = {**sampler.told_noise(params), **options}
        aprmpc_options = dict(spec.get("aprmpc_options", {}))
        if spec.get("declare_w"):
            options = inside_w.declared_options(spec["controller"], options, bound)
            aprmpc_options = inside_w.declared_options("aprmpc", aprmpc_options, bound)
        a_bar = inside_w.aprmpc_a_bar(robot, reference, spec["Ts"], aprmpc_options)
        ratio = inside_w.w_ratio(bound, a_bar)
        row["w_ratio"] = ratio
        row["in_w"] = bool(ratio <= 1.0 + 1e-9 and not kinds)
        controller = make_controller(spec["controller"], robot, reference, spec["Ts"],
                                     **options)
        plant = Plant(robot, config)
        row["substeps"] = int(plant.substeps(spec["Ts"]))
    except Exception as exc:
        row.update(status="setup_error", exception=f"{type(exc).__name__}: {exc}\n"
                   + traceback.format_exc(limit=4))
        row["wall_s"] = time.perf_counter() - start
        row["finished_at"] = time.time()
        return row, None
    budget, lost = spec.get("max_wall_s"), float(spec.get("lost_error") or 0.0)
    if budget or lost:
        controller = _Budgeted(controller, budget and float(budget), lost,
                               float(spec.get("lost_after", 1.0)))
    record = run(controller, plant, spec["duration"], record_predictions=record_predictions,
                 meta={"campaign_run": row["run_id"], "spec": spec})
    status, text, t_fail = _classify(record.meta["status"])
    row.update(status=status, exception=text, failed_at=t_fail, **_metrics(record))
    row["wall_s"] = time.perf_counter() - start
    row["finished_at"] = time.time()
    return row, record


def run_one(spec: dict) -> dict:
    """The row of ``spec`` (what the engine maps over the cluster). Never raises."""
    try:
        return execute(spec)[0]
    except Exception as exc:  # a bug outside the guarded parts: still a row
        return {"run_id": run_id(spec), "arm": spec.get("arm"),
                "controller": spec.get("controller"), "index": spec.get("index"),
                "spec_json": canonical(spec), "status": "exception",
                "exception": f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=6)}",
                "finished_at": time.time()}
