"""The closed loop: plant, controller and reference over a duration, into a run record.

:func:`run` keeps the record in memory; :func:`run_streamed` writes it to disk in chunks
while the run goes (a killed run keeps every finished chunk; memory: one chunk), and
computes the metrics from the chunks at the end. Both record the same rows: the fields
of :class:`~aprmpc.records.record.RunRecord` and the controller's ``log_fields()``
(:mod:`aprmpc.sim.log_fields`) as extras.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .._validation import as_vector
from ..control.controller import Controller
from ..model.reference import ReferenceGrid
from ..model.robot import KNOWN_ROBOTS, RobotModel
from ..records.buffer import ChunkBuffer
from ..records.format import EXTRA_PREFIX
from ..records.reader import StoredRecord
from ..records.record import RunRecord
from ..records.writer import DEFAULT_CHUNK_SAMPLES, RecordWriter
from ..system_info import available_memory, git_info, package_versions
from . import metrics
from .log_fields import field_source
from .plant import Plant

logger = logging.getLogger(__name__)

__all__ = ["constraint_violations", "input_limit_hits", "record_metrics", "run",
           "run_streamed"]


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



def _samples(duration: float, Ts: float) -> int:
    if not (isinstance(duration, (int, float)) and np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be > 0 seconds, got {duration}")
    return round(duration / Ts)


def bytes_per_sample(robot: RobotModel, Np: int | None = None) -> int:
    """Memory of one recorded sample of ``robot``, without extras [bytes] (with ``Np``:
    the recorded predictions of a horizon of ``Np`` too)."""
    nx, n = robot.nx, robot.nv
    floats = 1 + 2 * nx + 7 * n + 1 + 2 + (Np * nx if Np else 0)
    return 8 * floats + 1 + 4 + 1


def _run_meta(controller: Controller, duration: float, t0: float, x0: np.ndarray,
              meta: dict | None) -> dict:
    robot = controller.robot
    return {
        "robot": robot.name if robot.name in KNOWN_ROBOTS else str(robot.urdf_path),
        "urdf": str(robot.urdf_path),
        "controller": controller.name,
        "controller_settings": controller.settings(),
        "Ts": controller.Ts, "duration": duration, "t0": t0, "x0": x0.tolist(),
        "versions": package_versions(),
        "git": git_info(),
        **(meta or {}),
    }


def _closed_loop(controller: Controller, plant: Plant, N: int, t0: float, x0: np.ndarray,
                 buffer: ChunkBuffer, record_predictions: bool, catch_interrupt: bool
                 ) -> tuple[str, BaseException | None]:
    """Run ``N`` samples into ``buffer`` (flushed at the end); returns the status and the
    exception that ended the loop early (None when it completed)."""
    robot = controller.robot
    Ts = controller.Ts
    n, nx = robot.nq, robot.nx
    ref = ReferenceGrid(controller.reference, t0, Ts)
    f64 = np.float64
    for name, shape, dtype in (
            ("t", (), f64), ("x", (nx,), f64), ("x_true", (nx,), f64), ("u", (n,), f64),
            ("u_applied", (n,), f64), ("q_ref", (n,), f64), ("v_ref", (n,), f64),
            ("a_ref", (n,), f64), ("disturbance", (n,), f64), ("step_time", (), f64),
            ("qp_status", (), np.int8), ("qp_iter", (), np.int32), ("fallback", (), bool),
            ("pred_error", (), f64), ("u_demand", (n,), f64),
            ("pred_error_nominal", (), f64)):
        buffer.declare(name, shape, dtype)
    x = plant.reset(x0, t0)
    controller.reset(t0)
    logged = field_source(controller)
    extras: dict[str, np.ndarray] | None = None
    predicts = record_predictions and hasattr(controller, "predicted_states")
    if predicts:
        buffer.declare("predicted", (controller.Np, nx), f64)
    prepare = _preparation(controller)
    if prepare is not None:
        buffer.declare(EXTRA_PREFIX + PREPARE_FIELD, (), f64)
    a = buffer.arrays
    status, k, error = "complete", 0, None
    try:
        for k in range(N):
            t = ref.time(k)  # t0 + Ts k
            i = buffer.n
            x_true = plant.x.copy()
            tau = controller.step(t, x)
            info = controller.info
            q_r, v_r, a_r = ref(k)
            a["t"][i] = t
            a["x"][i], a["x_true"][i], a["u"][i] = x, x_true, tau
            a["u_demand"][i] = tau if info.demand is None else info.demand
            a["q_ref"][i], a["v_ref"][i], a["a_ref"][i] = q_r, v_r, a_r
            a["step_time"][i] = info.compute_time
            a["qp_status"][i], a["qp_iter"][i] = info.qp_status, info.qp_iter
            a["fallback"][i] = info.fallback
            a["pred_error"][i] = info.pred_error
            a["pred_error_nominal"][i] = info.pred_error_nominal
            if logged is not None:
                extras = _log(logged(), extras, buffer, i)
            if predicts and not info.fallback:
                a["predicted"][i] = controller.predicted_states()
            x = plant.step(tau, Ts)
            a["u_applied"][i] = plant.last_torque
            a["disturbance"][i] = plant.last_disturbance
            if prepare is not None:  # the next step's preparation, while the plant ran
                c0 = time.perf_counter()
                prepare()
                a[EXTRA_PREFIX + PREPARE_FIELD][i] = time.perf_counter() - c0
            buffer.commit()
        k = N
    except Exception as exc:  # keep what was recorded
        status, error = f"failed at t = {t0 + Ts * k:.3f} s: {type(exc).__name__}: {exc}", exc
        logger.error("closed loop %s", status)
    except KeyboardInterrupt as exc:
        if not catch_interrupt:
            raise
        status, error = f"interrupted at t = {t0 + Ts * k:.3f} s (KeyboardInterrupt)", exc
        logger.warning("closed loop %s", status)
    buffer.flush()
    return status, error


PREPARE_FIELD = "prepare_time"  #: extras field: wall time of controller.prepare() [s]


def _preparation(controller) -> Callable[[], None] | None:
    """``controller.prepare`` unless it is the base class's no-op."""
    prepare = getattr(controller, "prepare", None)
    if prepare is None or getattr(prepare, "__func__", None) is Controller.prepare:
        return None
    return prepare


def _log(values: dict, extras: dict | None, buffer: ChunkBuffer, i: int) -> dict:
    """Store one step's logged fields; the first step fixes their names and shapes."""
    if not isinstance(values, dict):
        raise TypeError(f"log_fields() must return a dict, got {type(values).__name__}")
    if extras is None:
        extras = {}
        for name, val in values.items():
            arr = np.asarray(val)
            if not isinstance(name, str) or not name or "/" in name:
                raise ValueError(f"log_fields() name {name!r} must be a non-empty str "
                                 "without '/'")
            extras[name] = buffer.declare(EXTRA_PREFIX + name, arr.shape, arr.dtype)
    if values.keys() != extras.keys():
        raise ValueError(f"log_fields() returned fields {sorted(values)}, the first step "
                         f"{sorted(extras)}")
    for name, val in values.items():
        arr = np.asarray(val)
        if arr.shape != extras[name].shape[1:]:
            raise ValueError(f"log_fields()[{name!r}] has shape {arr.shape}, the first step "
                             f"{extras[name].shape[1:]}")
        buffer.arrays[EXTRA_PREFIX + name][i] = arr
    return extras


def _start(controller: Controller, x0, t0: float) -> np.ndarray:
    if x0 is None:
        x0 = np.concatenate([controller.reference(t0)[0], np.zeros(controller.robot.nv)])
    return as_vector(x0, controller.robot.nx, "x0")


def run(controller: Controller, plant: Plant, duration: float, *, x0: np.ndarray | None = None,
        t0: float = 0.0, meta: dict | None = None, raise_errors: bool = False,
        record_predictions: bool = False) -> RunRecord:
    """Run the closed loop for ``duration`` seconds and return the record (in memory).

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
        Extra metadata for the record (configuration, scenario, seed, ...).
    raise_errors : bool
        Re-raise an exception from the loop after recording what was done (default:
        keep the partial record with ``meta["status"] = "failed: ..."``).
    record_predictions : bool
        Also record the MPC's predicted trajectory at every step (outside the timed step).

    Returns
    -------
    RunRecord
        With ``meta["metrics"]`` filled in (see :func:`record_metrics`).

    Raises
    ------
    ValueError
        ``duration`` is not a positive number, or the record would not fit in the
        memory available (use :func:`run_streamed`, whose memory is bounded).
    """
    N = _samples(duration, controller.Ts)
    x0 = _start(controller, x0, t0)
    need = N * bytes_per_sample(controller.robot,
                                 getattr(controller, "Np", None) if record_predictions else None)
    avail = available_memory()
    if avail is not None and need > avail:
        raise ValueError(
            f"duration {duration:g} s is {N} samples of Ts = {controller.Ts:g} s, a record of "
            f"about {need / 2**30:.3g} GiB, more than the {avail / 2**30:.3g} GiB of memory "
            "available: use aprmpc.run_streamed (bounded memory) or a shorter duration")
    parts: list[dict[str, np.ndarray]] = []
    buffer = ChunkBuffer(max(N, 1), parts.append)
    wall = time.perf_counter()
    status, error = _closed_loop(controller, plant, N, t0, x0, buffer, record_predictions,
                                 catch_interrupt=False)
    if error is not None and raise_errors:
        raise error
    meta_all = _run_meta(controller, duration, t0, x0, meta)
    meta_all["status"] = status
    meta_all["wall_time_s"] = time.perf_counter() - wall
    if not parts:  # failed at the first step: empty arrays of the right shapes
        parts.append({k: v[:0] for k, v in buffer.arrays.items()})
    record = RunRecord.concatenate(parts, meta_all)
    record.meta["metrics"] = record_metrics(record, controller.robot)
    return record


def run_streamed(controller: Controller, plant: Plant, duration: float, path: str | Path, *,
                 x0: np.ndarray | None = None, t0: float = 0.0, meta: dict | None = None,
                 raise_errors: bool = False, record_predictions: bool = False,
                 chunk_samples: int = DEFAULT_CHUNK_SAMPLES,
                 on_chunk: Callable[[int, int], None] | None = None) -> StoredRecord:
    """Run the closed loop like :func:`run`, streaming the record to the folder ``path``.

    The metadata (``meta`` and the run's settings) is written when the run starts, each
    ``chunk_samples`` samples are written as one chunk as soon as they are done (each
    chunk atomically), and the final metadata with the metrics when the run ends. Memory
    stays that of one chunk however long the run; a killed process leaves a record
    readable up to its last chunk. Ctrl-C (``KeyboardInterrupt``) ends the run, finalises
    the record with status ``"interrupted ..."`` and is re-raised.

    Parameters
    ----------
    path : str or Path
        The record's folder (an old record there is replaced).
    chunk_samples : int
        Samples per chunk.
    on_chunk : callable ``(chunks written, samples written) -> None``, optional
        Called after each chunk is on disk (progress reports).
    (the others as in :func:`run`)

    Returns
    -------
    StoredRecord
        The record on disk, ``meta["metrics"]`` filled in from its chunks
        (:func:`~aprmpc.sim.streaming_metrics.stored_record_metrics`).
    """
    from .streaming_metrics import stored_record_metrics

    if not (isinstance(chunk_samples, (int, np.integer)) and chunk_samples >= 1):
        raise ValueError(f"chunk_samples must be an integer >= 1, got {chunk_samples!r}")
    N = _samples(duration, controller.Ts)
    x0 = _start(controller, x0, t0)
    writer = RecordWriter(path, {**_run_meta(controller, duration, t0, x0, meta),
                                 "status": "running"})

    def flush(columns: dict[str, np.ndarray]) -> None:
        writer.write_chunk(columns)
        if on_chunk is not None:
            on_chunk(writer.chunks, writer.samples)

    buffer = ChunkBuffer(min(int(chunk_samples), max(N, 1)), flush)
    wall = time.perf_counter()
    try:
        status, error = _closed_loop(controller, plant, N, t0, x0, buffer, record_predictions,
                                     catch_interrupt=True)
    except Exception as exc:  # reset failed: no sample, but a finalised record saying why
        writer.finalize({"status": f"failed before the first step: {type(exc).__name__}: "
                                   f"{exc}"}, empty=buffer.arrays)
        raise
    # finalised first, then the metrics (a second Ctrl-C while they are computed from the
    # chunks leaves a finalised record without them)
    writer.finalize({"status": status, "wall_time_s": time.perf_counter() - wall},
                    empty=buffer.arrays)
    metrics = stored_record_metrics(StoredRecord(writer.path), controller.robot)
    writer.finalize({"metrics": metrics})
    if error is not None and (raise_errors or isinstance(error, KeyboardInterrupt)):
        raise error
    return StoredRecord(writer.path)
