"""The closed loop: plant, controller and reference over a duration, into a run record."""

from __future__ import annotations

import logging
import time

import numpy as np

from .._validation import as_vector
from ..control.controller import Controller
from ..model.robot import RobotModel
from ..records.record import RunRecord
from ..system_info import package_versions
from . import metrics
from .plant import Plant

logger = logging.getLogger(__name__)


def constraint_violations(record: RunRecord, robot: RobotModel, tol: float = 1e-9) -> dict:
    """Samples where the true system's constraints were exceeded.

    Counts samples whose *true* position or speed (``record.x_true``) is outside the
    joint or velocity limits, or whose *applied* torque exceeds the torque limits (only
    possible with a plant that does not saturate). Demands beyond the limits that the
    controller clipped are counted separately, by :func:`input_limit_hits`.
    """
    n = robot.nq
    u_bad = np.any(np.abs(record.u_applied) > robot.tau_max + tol, axis=1)
    q, v = record.x_true[:, :n], record.x_true[:, n:]
    q_bad = np.any((q < robot.q_min - tol) | (q > robot.q_max + tol), axis=1)
    v_bad = np.any(np.abs(v) > robot.v_max + tol, axis=1)
    return {"total": int(np.sum(u_bad | q_bad | v_bad)), "input": int(u_bad.sum()),
            "position": int(q_bad.sum()), "velocity": int(v_bad.sum())}


def input_limit_hits(record: RunRecord, robot: RobotModel, tol: float = 1e-9) -> int:
    """Samples where the controller *demanded* more than a torque limit (before clipping).

    Uses ``record.u_demand`` when the record has it (every controller of aprmpc fills
    it); otherwise the commanded torque ``record.u``.
    """
    u = record.u_demand if record.u_demand is not None else record.u
    return int(np.sum(np.any(np.abs(u) > robot.tau_max + tol, axis=1)))


def record_metrics(record: RunRecord, robot: RobotModel, tail_start: float | None = None) -> dict:
    """The run's metrics: whole run, tail, timings, failures.

    Tracking errors are those of the plant's **true** joint positions (``x_true``); when
    the measurement differs from the truth (noise, faults) the same errors of the
    *measured* positions are reported too, under ``*_measured``. The tail window is the
    second half of the run, ``[t0 + (t_end - t0)/2, t_end)``, unless ``tail_start`` [s]
    says otherwise.
    """
    t = record.t
    if len(t) < 2:
        return {"samples": len(t)}
    t0 = float(t[0])
    t_end = float(t[-1] + (t[1] - t[0]))
    start = t0 + 0.5 * (t_end - t0) if tail_start is None else float(tail_start)
    tail = (start, t_end + 1.0)
    q_true = record.q_true
    whole = metrics.summary(t, q_true, record.q_ref, record.u)
    tail_m = metrics.summary(t, q_true, record.q_ref, record.u, window=tail)
    st = record.step_time
    violations = constraint_violations(record, robot)
    out = {
        "samples": len(t),
        "rmse": whole["rmse"],
        "rmse_per_joint": whole["rmse_per_joint"],
        "max_abs_error": whole["max_abs_error"],
        "iafv": whole["iafv"],
        "effort": whole["effort"],
        "rmse_tail": tail_m["rmse"],
        "rmse_tail_per_joint": tail_m["rmse_per_joint"],
        "max_abs_error_tail": tail_m["max_abs_error"],
        "iafv_tail": tail_m["iafv"],
        "tail_window": [float(start), float(t_end)],
        "step_time_us": {"median": float(np.median(st) * 1e6),
                         "p99": float(np.percentile(st, 99) * 1e6),
                         "max": float(np.max(st) * 1e6)},
        "qp_failures": int(np.sum(record.qp_status == 2)),
        "terminal_relaxations": int(np.sum(record.qp_status == 1)),
        "input_limit_hits": input_limit_hits(record, robot),
        "constraint_violations": violations["total"],
        "constraint_violation_detail": violations,
        "nonfinite_torques": int(np.sum(~np.isfinite(record.u).all(axis=1))),
    }
    q_meas = record.q
    if not np.array_equal(q_meas, q_true, equal_nan=True):
        out["rmse_measured"] = metrics.rmse(q_meas, record.q_ref)
        out["rmse_tail_measured"] = metrics.rmse(q_meas, record.q_ref, t, tail)
    return out


def run(controller: Controller, plant: Plant, duration: float, *, x0: np.ndarray | None = None,
        t0: float = 0.0, meta: dict | None = None, raise_errors: bool = False,
        record_predictions: bool = False) -> RunRecord:
    """Run the closed loop for ``duration`` seconds and return the record.

    Parameters
    ----------
    controller : Controller
        Reset at ``t0`` before the run.
    plant : Plant
        Reset to ``x0``.
    duration : float
        Run length [s]; ``round(duration / Ts)`` samples.
    x0 : ndarray, shape (2 nv,), optional
        True start state ``[q; v]``; by default the reference at ``t0`` at rest
        (``q = q_r(t0)``, ``v = 0``), the usual "start at rest" of the paper's task.
    t0 : float
        Start time [s].
    meta : dict, optional
        Extra metadata for the record (robot, scenario, seed, ...).
    raise_errors : bool
        Re-raise an exception from the loop after recording what was done (default:
        keep the partial record with ``meta["status"] = "failed: ..."``).
    record_predictions : bool
        Also record the MPC's predicted trajectory at every step (outside the timed step).

    Returns
    -------
    RunRecord
        With ``meta["metrics"]`` filled in (see :func:`record_metrics`).
    """
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be > 0 seconds, got {duration}")
    robot = controller.robot
    Ts = controller.Ts
    N = round(duration / Ts)
    n, nx = robot.nq, robot.nx
    ref = controller.reference
    if x0 is None:
        x0 = np.concatenate([ref(t0)[0], np.zeros(n)])
    x0 = as_vector(x0, nx, "x0")
    buf = {
        "t": t0 + Ts * np.arange(N), "x": np.full((N, nx), np.nan),
        "x_true": np.full((N, nx), np.nan), "u": np.full((N, n), np.nan),
        "u_applied": np.full((N, n), np.nan), "q_ref": np.full((N, n), np.nan),
        "v_ref": np.full((N, n), np.nan), "a_ref": np.full((N, n), np.nan),
        "disturbance": np.full((N, n), np.nan), "step_time": np.full(N, np.nan),
        "qp_status": np.zeros(N, dtype=np.int8), "qp_iter": np.zeros(N, dtype=np.int32),
        "fallback": np.zeros(N, dtype=bool), "pred_error": np.full(N, np.nan),
        "u_demand": np.full((N, n), np.nan),
        "pred_error_nominal": np.full(N, np.nan),
    }
    x = plant.reset(x0, t0)
    controller.reset(t0)
    est = getattr(controller, "estimator", None)
    if est is not None:
        buf["estimate_bias"] = np.full((N, nx), np.nan)
        buf["estimate_theta_norm"] = np.full(N, np.nan)
    predicts = record_predictions and hasattr(controller, "predicted_states")
    if predicts:
        buf["predicted"] = np.full((N, controller.Np, nx), np.nan)
    status, done = "complete", N
    wall = time.perf_counter()
    k = 0
    try:
        for k in range(N):
            t = buf["t"][k]
            x_true = plant.x.copy()
            tau = controller.step(t, x)
            info = controller.info
            q_r, v_r, a_r = ref(t)
            buf["x"][k], buf["x_true"][k], buf["u"][k] = x, x_true, tau
            buf["u_demand"][k] = tau if info.demand is None else info.demand
            buf["q_ref"][k], buf["v_ref"][k], buf["a_ref"][k] = q_r, v_r, a_r
            buf["step_time"][k] = info.compute_time
            buf["qp_status"][k], buf["qp_iter"][k] = info.qp_status, info.qp_iter
            buf["fallback"][k] = info.fallback
            buf["pred_error"][k] = info.pred_error
            buf["pred_error_nominal"][k] = info.pred_error_nominal
            if est is not None:
                buf["estimate_bias"][k] = est.bias
                buf["estimate_theta_norm"][k] = np.linalg.norm(est.theta - est.theta0)
            if predicts and not info.fallback:
                buf["predicted"][k] = controller.predicted_states()
            x = plant.step(tau, Ts)
            buf["u_applied"][k] = plant.last_torque
            buf["disturbance"][k] = plant.last_disturbance
    except Exception as exc:  # keep what was recorded
        status, done = f"failed at t = {buf['t'][k]:.3f} s: {type(exc).__name__}: {exc}", k
        logger.error("closed loop %s", status)
        if raise_errors:
            raise
    arrays = {key: val[:done] for key, val in buf.items()}
    record = RunRecord(**arrays, meta={})  # optional arrays are keyword fields too
    record.meta = {
        "robot": robot.name if robot.name in ("three_link", "ur5", "panda")
        else str(robot.urdf_path),
        "urdf": str(robot.urdf_path),
        "controller": controller.name,
        "controller_settings": controller.settings(),
        "Ts": Ts, "duration": duration, "t0": t0, "x0": x0.tolist(),
        "status": status,
        "wall_time_s": time.perf_counter() - wall,
        "versions": package_versions(),
        **(meta or {}),
    }
    record.meta["metrics"] = record_metrics(record, robot)
    return record
