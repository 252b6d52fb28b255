"""The metrics of :func:`aprmpc.sim.runner.record_metrics`, computed chunk by chunk from a
record on disk, so an hour-long run needs the memory of one chunk.

Sums (RMSE, effort, IAFV), maxima and counts are exact up to floating-point summation
order. The step-time median and 99th percentile are exact for runs of up to
:data:`EXACT_QUANTILE_SAMPLES` samples; longer runs use a logarithmic histogram of
relative bin width :data:`HISTOGRAM_RESOLUTION` and report ``"approximate": true``.
"""

from __future__ import annotations

import numpy as np

from ..model.robot import RobotModel
from ..records.reader import StoredRecord

__all__ = ["EXACT_QUANTILE_SAMPLES", "HISTOGRAM_RESOLUTION", "stored_record_metrics"]

#: step times kept for exact quantiles (8 bytes each: 32 MiB, 11.6 h at Ts = 10 ms)
EXACT_QUANTILE_SAMPLES = 1 << 22
#: relative width of the histogram bins beyond that
HISTOGRAM_RESOLUTION = 1e-3
_HIST_LO, _HIST_HI = 1e-9, 1e4  # [s]


class _Quantiles:
    """Median, 99th percentile and maximum of a stream of step times [s]."""

    def __init__(self) -> None:
        self.values: list[np.ndarray] = []
        self.count = 0
        self.max = -np.inf
        self.hist: np.ndarray | None = None
        self._edges = None

    def add(self, x: np.ndarray) -> None:
        x = np.asarray(x, dtype=float)
        if not len(x):
            return
        self.count += len(x)
        self.max = float(np.maximum(self.max, np.max(x)))
        if self.hist is None and self.count <= EXACT_QUANTILE_SAMPLES:
            self.values.append(x.copy())
            return
        if self.hist is None:
            n = int(np.ceil(np.log(_HIST_HI / _HIST_LO) / np.log1p(HISTOGRAM_RESOLUTION)))
            self._edges = _HIST_LO * np.exp(np.arange(n + 1) * np.log1p(HISTOGRAM_RESOLUTION))
            self.hist = np.zeros(n + 2, dtype=np.int64)
            for v in self.values:
                self._bin(v)
            self.values = []
        self._bin(x)

    def _bin(self, x: np.ndarray) -> None:
        idx = np.searchsorted(self._edges, x, side="right")
        self.hist += np.bincount(idx, minlength=len(self.hist))[: len(self.hist)]

    def _hist_quantile(self, q: float) -> float:
        # rank of np.percentile's 'linear' method, read off the bin's geometric centre
        rank = q / 100.0 * (self.count - 1)
        i = int(np.searchsorted(np.cumsum(self.hist), rank + 1, side="left"))
        i = min(max(i, 1), len(self._edges) - 1)
        return float(np.sqrt(self._edges[i - 1] * self._edges[i]))

    def result(self) -> dict:
        if self.hist is None:
            st = np.concatenate(self.values) if self.values else np.empty(0)
            return {"median": float(np.median(st) * 1e6),
                    "p99": float(np.percentile(st, 99) * 1e6), "max": float(self.max * 1e6)}
        return {"median": self._hist_quantile(50) * 1e6, "p99": self._hist_quantile(99) * 1e6,
                "max": float(self.max * 1e6), "approximate": True,
                "resolution": HISTOGRAM_RESOLUTION}


class _Window:
    """Tracking and torque sums over the samples of one time window."""

    def __init__(self, nq: int) -> None:
        self.sse = np.zeros(nq)
        self.n = 0
        self.max_abs = -np.inf
        self.iafv = 0.0
        self.u2 = 0.0
        self.prev_u: np.ndarray | None = None

    def add(self, e: np.ndarray, u: np.ndarray) -> None:
        if not len(e):
            return
        self.sse += np.sum(e**2, axis=0)
        self.n += len(e)
        self.max_abs = float(np.maximum(self.max_abs, np.max(np.abs(e))))
        uu = u if self.prev_u is None else np.vstack([self.prev_u, u])
        self.iafv += float(np.abs(np.diff(uu, axis=0)).sum())
        self.u2 += float(np.sum(u**2))
        self.prev_u = u[-1:].copy()

    def summary(self) -> dict:
        nq = len(self.sse)
        return {"rmse": float(np.sqrt(self.sse.sum() / (self.n * nq))),
                "rmse_per_joint": np.sqrt(self.sse / self.n).tolist(),
                "max_abs_error": self.max_abs, "iafv": self.iafv,
                "effort": float(np.sqrt(self.u2 / (self.n * nq)))}


def _time_grid(record: StoredRecord) -> tuple[int, float, float, float]:
    """``(N, t[0], t[1] - t[0], t[-1])`` from the ``t`` column, one chunk at a time."""
    n, first, second, last = 0, None, None, None
    for c in record.iter_chunks(["t"]):
        t = c["t"]
        for v in t[:2]:
            if first is None:
                first = float(v)
            elif second is None:
                second = float(v)
        if len(t):
            last = float(t[-1])
        n += len(t)
    if n < 2:
        return n, 0.0, 0.0, 0.0
    return n, first, second - first, last


def stored_record_metrics(record: StoredRecord, robot: RobotModel,
                          tail_start: float | None = None, tol: float = 1e-9) -> dict:
    """The metrics of :func:`~aprmpc.sim.runner.record_metrics` for a record on disk.

    Same keys and definitions (tracking errors of the true joint positions, tail window
    the second half of ``[t0, t_end)`` unless ``tail_start`` [s] is given, counts of
    QP failures, limit hits and constraint violations); memory: one chunk.
    """
    n_total, t0, dt, t_last = _time_grid(record)
    if n_total < 2:
        return {"samples": n_total}
    t_end = t_last + dt
    start = t0 + 0.5 * (t_end - t0) if tail_start is None else float(tail_start)
    hi = t_end + 1.0
    nq = robot.nq
    whole, tail = _Window(nq), _Window(nq)
    meas_whole, meas_tail = _Window(nq), _Window(nq)
    measured_differs = False
    steps = _Quantiles()
    counts = {"qp_failures": 0, "terminal_relaxations": 0, "input_limit_hits": 0,
              "nonfinite_torques": 0}
    viol = {"total": 0, "input": 0, "position": 0, "velocity": 0}
    fields = ["t", "x", "x_true", "u", "u_applied", "q_ref", "step_time", "qp_status"]
    has_demand = "u_demand" in record.field_names()
    if has_demand:
        fields.append("u_demand")
    for c in record.iter_chunks(fields):
        t, u, q_ref = c["t"], c["u"], c["q_ref"]
        q_true, q_meas = c["x_true"][:, :nq], c["x"][:, :nq]
        in_tail = (t >= start) & (t < hi)
        e = q_true - q_ref
        whole.add(e, u)
        tail.add(e[in_tail], u[in_tail])
        if not measured_differs and not np.array_equal(q_meas, q_true, equal_nan=True):
            measured_differs = True
        em = q_meas - q_ref
        meas_whole.add(em, u)
        meas_tail.add(em[in_tail], u[in_tail])
        steps.add(c["step_time"])
        counts["qp_failures"] += int(np.sum(c["qp_status"] == 2))
        counts["terminal_relaxations"] += int(np.sum(c["qp_status"] == 1))
        demand = c["u_demand"] if has_demand else u
        counts["input_limit_hits"] += int(np.sum(np.any(np.abs(demand) > robot.tau_max + tol,
                                                        axis=1)))
        counts["nonfinite_torques"] += int(np.sum(~np.isfinite(u).all(axis=1)))
        u_bad = np.any(np.abs(c["u_applied"]) > robot.tau_max + tol, axis=1)
        q, v = c["x_true"][:, :nq], c["x_true"][:, nq:]
        q_bad = np.any((q < robot.q_min - tol) | (q > robot.q_max + tol), axis=1)
        v_bad = np.any(np.abs(v) > robot.v_max + tol, axis=1)
        viol["total"] += int(np.sum(u_bad | q_bad | v_bad))
        viol["input"] += int(u_bad.sum())
        viol["position"] += int(q_bad.sum())
        viol["velocity"] += int(v_bad.sum())
    if tail.n == 0:
        raise ValueError(f"window {(start, hi)} holds no sample (t in [{t0}, {t_last}])")
    w, tl = whole.summary(), tail.summary()
    out = {
        "samples": n_total,
        "rmse": w["rmse"], "rmse_per_joint": w["rmse_per_joint"],
        "max_abs_error": w["max_abs_error"], "iafv": w["iafv"], "effort": w["effort"],
        "rmse_tail": tl["rmse"], "rmse_tail_per_joint": tl["rmse_per_joint"],
        "max_abs_error_tail": tl["max_abs_error"], "iafv_tail": tl["iafv"],
        "tail_window": [float(start), float(t_end)],
        "step_time_us": steps.result(),
        "qp_failures": counts["qp_failures"],
        "terminal_relaxations": counts["terminal_relaxations"],
        "input_limit_hits": counts["input_limit_hits"],
        "constraint_violations": viol["total"],
        "constraint_violation_detail": viol,
        "nonfinite_torques": counts["nonfinite_torques"],
    }
    if measured_differs:
        out["rmse_measured"] = meas_whole.summary()["rmse"]
        out["rmse_tail_measured"] = meas_tail.summary()["rmse"]
    return out

