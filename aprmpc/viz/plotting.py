"""Figures of run records: joint positions against the reference, tracking errors, torques.

Both functions draw on a :class:`matplotlib.figure.Figure` with the Agg canvas directly,
so they neither need a display nor change pyplot's global backend, and write PNG files
atomically (a temporary file in the same folder renamed into place).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..records.atomic import atomic_write as _atomic_write
from ..records.record import RunRecord

if TYPE_CHECKING:  # matplotlib is imported by the functions only
    from matplotlib.figure import Figure

__all__ = ["plot_estimate", "plot_record", "plot_records"]

COLUMNS = (
    ("joint position", "q{j} [rad]"),
    ("tracking error q − q_ref", "e{j} [rad]"),
    ("torque", "τ{j} [N·m]"),
)
_REF_STYLE = {"color": "black", "linestyle": "--", "linewidth": 1.0}


def _new_figure(nq: int, title: str | None) -> tuple[Figure, np.ndarray]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13.0, 1.0 + 2.1 * nq), layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.asarray(fig.subplots(nq, 3, sharex=True, squeeze=False))
    for col, (name, _) in enumerate(COLUMNS):
        axes[0, col].set_title(name)
    for j in range(nq):
        for col, (_, ylabel) in enumerate(COLUMNS):
            ax = axes[j, col]
            ax.set_ylabel(ylabel.format(j=j + 1))
            ax.grid(True, alpha=0.3)
            ax.set_xlabel("time [s]" if j == nq - 1 else "")
            if j < nq - 1:
                ax.tick_params(labelbottom=False)
    if title:
        fig.suptitle(title)
    return fig, axes


def _check(record: RunRecord, name: str) -> None:
    if not isinstance(record, RunRecord):
        raise TypeError(f"{name} must be a RunRecord, got {type(record).__name__}")
    n, nq = len(record.t), record.nq
    for field in ("x", "q_ref", "u_applied"):
        arr = getattr(record, field)
        if arr.ndim != 2 or arr.shape[0] != n:
            raise ValueError(f"{name}.{field} has shape {arr.shape}, expected ({n}, ...)")
    if record.x.shape[1] < nq or record.u_applied.shape[1] < nq:
        raise ValueError(f"{name} has x {record.x.shape} / u_applied {record.u_applied.shape} "
                         f"too narrow for nq={nq}")


def _label(value) -> str:
    """A metadata entry as a short label (a scenario is stored as a dict with a name)."""
    if isinstance(value, dict):
        return str(value.get("name", "?"))
    return str(value)


def _default_title(record: RunRecord) -> str:
    meta = record.meta
    parts = [_label(meta[k]) for k in ("robot", "controller", "scenario") if meta.get(k)]
    return " · ".join(parts) if parts else "run record"


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    _atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=100))
    return path


def _draw(axes: np.ndarray, record: RunRecord, *, color, label: str | None,
          draw_ref: bool) -> None:
    t = np.asarray(record.t, dtype=float)
    q, q_ref = record.q, record.q_ref
    err = q - q_ref
    u_applied, u = record.u_applied, record.u
    name = label or "q − q_ref"
    for j in range(record.nq):
        if draw_ref:
            axes[j, 0].plot(t, q_ref[:, j], label="reference q_ref", **_REF_STYLE)
        axes[j, 0].plot(t, q[:, j], color=color, linewidth=1.4,
                        label=f"{label}: q" if label else "q (measured)")
        axes[j, 1].plot(t, err[:, j], color=color, linewidth=1.2, label=name)
        axes[j, 1].axhline(0.0, color="0.5", linewidth=0.6)
        axes[j, 2].plot(t, u_applied[:, j], color=color, linewidth=1.2,
                        label=f"{label}: applied" if label else "applied τ")
        if u.shape == u_applied.shape and not np.allclose(u[:, j], u_applied[:, j],
                                                          equal_nan=True):
            axes[j, 2].plot(t, u[:, j], color=color, linewidth=0.8, linestyle=":",
                            label=f"{label}: commanded" if label else "commanded τ")


def _legends(axes: np.ndarray) -> None:
    for col in range(3):
        handles, labels = axes[0, col].get_legend_handles_labels()
        if handles:
            axes[0, col].legend(handles, labels, loc="best", fontsize="small")


def plot_record(record: RunRecord, path: str | Path | None = None,
                title: str | None = None) -> Figure:
    """Plot one run: a row per joint, columns q vs reference [rad], tracking error
    ``q - q_ref`` [rad] and torque [N·m], against time [s].

    The measured positions ``x[:, :nq]`` are drawn (those the controller tracked and the
    metrics use); the commanded torque is added dotted where it differs from the applied
    (saturated) one. With ``path``, the figure is also written there as a PNG, atomically.
    Returns the :class:`matplotlib.figure.Figure`.
    """
    _check(record, "record")
    fig, axes = _new_figure(record.nq, title if title is not None else _default_title(record))
    _draw(axes, record, color="tab:blue", label=None, draw_ref=True)
    _legends(axes)
    if path is not None:
        _save(fig, path)
    return fig


def plot_records(records: dict[str, RunRecord], path: str | Path | None = None,
                 title: str | None = None) -> Figure:
    """Overlay several runs (e.g. one per controller) in the layout of
    :func:`plot_record`, one colour per run, the reference dashed in black (drawn per run
    only where the references differ). ``records`` maps a label to a record; all must have
    the same number of joints. With ``path``, writes the PNG atomically."""
    if not records:
        raise ValueError("plot_records needs at least one record")
    items = list(records.items())
    for label, rec in items:
        _check(rec, f"records[{label!r}]")
    nq = items[0][1].nq
    if any(rec.nq != nq for _, rec in items):
        raise ValueError(
            "records have different numbers of joints: "
            + ", ".join(f"{label}: {rec.nq}" for label, rec in items)
        )
    if title is None:
        first = items[0][1].meta
        parts = [_label(first[k]) for k in ("robot", "scenario") if first.get(k)]
        title = " · ".join([*parts, " vs ".join(label for label, _ in items)])
    fig, axes = _new_figure(nq, title)
    colors = [f"C{i}" for i in range(10)]
    drawn_refs: list[tuple[np.ndarray, np.ndarray]] = []
    for i, (label, rec) in enumerate(items):
        ref = (np.asarray(rec.t, float), np.asarray(rec.q_ref, float))
        new_ref = not any(
            r[0].shape == ref[0].shape and np.allclose(r[0], ref[0])
            and np.allclose(r[1], ref[1], equal_nan=True)
            for r in drawn_refs
        )
        if new_ref:
            drawn_refs.append(ref)
        _draw(axes, rec, color=colors[i % len(colors)], label=str(label), draw_ref=new_ref)
    _legends(axes)
    if path is not None:
        _save(fig, path)
    return fig


def plot_estimate(record: RunRecord, truth: np.ndarray | None = None,
                  path: str | Path | None = None, title: str | None = None) -> Figure:
    """Plot an adaptive run's mass estimate [kg] against time [s], with the truth.

    Parameters
    ----------
    record : RunRecord
        A run of a physically adaptive MPC (``extras["mass_estimate"]``, shape (K, m)).
    truth : ndarray, shape (K, m), optional
        The true values at the record's times (:func:`aprmpc.sim.truth.estimate_truth`),
        drawn dashed.
    path : str or Path, optional
        Write the figure there as a PNG, atomically.
    title : str, optional
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    _check(record, "record")
    est = record.extras.get("mass_estimate")
    if est is None:
        raise ValueError("record has no mass_estimate (run a physically adaptive MPC: "
                         "estimator='physical')")
    est = np.asarray(est, dtype=float).reshape(len(record.t), -1)
    if truth is not None:
        truth = np.asarray(truth, dtype=float)
        if truth.ndim == 1 and truth.size == est.shape[0]:
            truth = truth[:, None]
        if truth.shape != est.shape:
            raise ValueError(f"truth must have shape {est.shape}, got {truth.shape}")
    fig = Figure(figsize=(8.0, 3.2), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    t = np.asarray(record.t, dtype=float)
    for j in range(est.shape[1]):
        color = f"C{j}"
        name = "payload" if est.shape[1] == 1 else f"link {j + 1}"
        ax.plot(t, est[:, j], color=color, linewidth=1.4, label=f"{name}: estimate")
        if truth is not None:
            ax.plot(t, truth[:, j], color=color, linestyle="--", linewidth=1.0,
                    label=f"{name}: truth")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("mass [kg]")
    ax.grid(True, linewidth=0.4, alpha=0.5)
    ax.legend(loc="best", fontsize="small")
    ax.set_title(title if title is not None else _default_title(record), fontsize="medium")
    if path is not None:
        _save(fig, path)
    return fig
