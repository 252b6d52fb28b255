"""Run records: everything a closed-loop run produced, saved and loaded atomically.

A record on disk is one ``.npz`` file (the arrays, plus the metadata as embedded JSON) and
a human-readable copy of the metadata beside it (same stem, ``.json``). Both files are
written to a temporary name in the same folder and renamed into place, so an interrupted
save never leaves a half-written record.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
import zipfile
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from ..exceptions import RecordError

FORMAT = "aprmpc-run"
FORMAT_VERSION = 1

ARRAY_FIELDS = (
    "t", "x", "x_true", "u", "u_applied", "q_ref", "v_ref", "a_ref", "disturbance",
    "step_time", "qp_status", "qp_iter", "fallback", "pred_error", "pred_error_nominal",
)
#: arrays a record may hold (None when the controller has no such state)
OPTIONAL_FIELDS = ("u_demand", "estimate_bias", "estimate_theta_norm", "predicted")


@dataclass
class RunRecord:
    """One closed-loop run, sampled at the control instants ``t[k] = k Ts``.

    Attributes
    ----------
    t : ndarray, shape (N,)
        Sample times [s].
    x : ndarray, shape (N, nx)
        Measured state ``[q; v]`` given to the controller at ``t[k]``.
    x_true : ndarray, shape (N, nx)
        True plant state at ``t[k]``.
    u : ndarray, shape (N, nu)
        Torque commanded by the controller for ``[t[k], t[k] + Ts)`` [N·m].
    u_applied : ndarray, shape (N, nu)
        Torque the plant applied (after saturation) [N·m].
    q_ref, v_ref, a_ref : ndarray, shape (N, nq)
        Reference at ``t[k]`` [rad, rad/s, rad/s²].
    disturbance : ndarray, shape (N, nv)
        Friction plus disturbance torque on the plant at ``t[k]`` [N·m].
    step_time : ndarray, shape (N,)
        Wall time of ``controller.step`` [s].
    qp_status : ndarray of int, shape (N,)
        0: solved (or no QP); 1: solved after relaxing the terminal set; 2: QP failed,
        fallback plan applied.
    qp_iter : ndarray of int, shape (N,)
        QP solver iterations (0 without a QP).
    fallback : ndarray of bool, shape (N,)
        The applied torque came from the fallback (shifted previous plan).
    pred_error, pred_error_nominal : ndarray, shape (N,)
        Norm of the one-step prediction error with and without adaptation (NaN where
        the controller has no prediction model).
    u_demand : ndarray, shape (N, nu), optional
        Torque the control law demanded before clipping to the limits [N·m].
    estimate_bias : ndarray, shape (N, nx), optional
        The estimator's bias ``d̂`` after the update at ``t[k]`` (adaptive MPC only).
    estimate_theta_norm : ndarray, shape (N,), optional
        ``‖Θ̂ − Θ₀‖_F`` of the scaled ``[ΔA ΔB]`` estimate after the update at ``t[k]``.
    predicted : ndarray, shape (N, Np, nx), optional
        The MPC's predicted states ``x(k+j|k)``, ``j = 1..Np`` (NaN where the step fell back);
        recorded when ``run(..., record_predictions=True)``.
    meta : dict
        Robot, controller settings, scenario, seed, versions, metrics, status.
    """

    t: np.ndarray
    x: np.ndarray
    x_true: np.ndarray
    u: np.ndarray
    u_applied: np.ndarray
    q_ref: np.ndarray
    v_ref: np.ndarray
    a_ref: np.ndarray
    disturbance: np.ndarray
    step_time: np.ndarray
    qp_status: np.ndarray
    qp_iter: np.ndarray
    fallback: np.ndarray
    pred_error: np.ndarray
    pred_error_nominal: np.ndarray
    meta: dict = field(default_factory=dict)
    u_demand: np.ndarray | None = None
    estimate_bias: np.ndarray | None = None
    estimate_theta_norm: np.ndarray | None = None
    predicted: np.ndarray | None = None

    @property
    def nq(self) -> int:
        """Number of joints."""
        return self.q_ref.shape[1]

    @property
    def q(self) -> np.ndarray:
        """Measured joint positions [rad], shape (N, nq)."""
        return self.x[:, : self.nq]

    @property
    def v(self) -> np.ndarray:
        """Measured joint velocities [rad/s], shape (N, nv)."""
        return self.x[:, self.nq :]

    @property
    def q_true(self) -> np.ndarray:
        """True joint positions [rad], shape (N, nq)."""
        return self.x_true[:, : self.nq]

    def __len__(self) -> int:
        return len(self.t)

    def arrays(self) -> dict[str, np.ndarray]:
        """The array fields by name."""
        return {f.name: getattr(self, f.name) for f in fields(self)
                if f.name != "meta" and getattr(self, f.name) is not None}


def _atomic_write(path: Path, write) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the file normal permissions
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    return repr(obj)


def save_record(record: RunRecord, path: str | Path) -> Path:
    """Write ``record`` to ``path`` (``.npz`` added if missing) and its metadata to the
    ``.json`` beside it, each atomically. Returns the ``.npz`` path."""
    path = Path(path)
    if path.suffix != ".npz":
        path = path.with_suffix(path.suffix + ".npz") if path.suffix else path.with_suffix(".npz")
    meta = {"format": FORMAT, "format_version": FORMAT_VERSION, **record.meta}
    meta_json = json.dumps(meta, default=_json_default, indent=2, sort_keys=True)
    arrays = record.arrays()
    arrays["_meta"] = np.frombuffer(meta_json.encode(), dtype=np.uint8)

    def write_npz(fh):
        buf = io.BytesIO()
        np.savez_compressed(buf, **arrays)
        fh.write(buf.getvalue())

    _atomic_write(path, write_npz)
    _atomic_write(path.with_suffix(".json"), lambda fh: fh.write(meta_json.encode()))
    return path


def load_record(path: str | Path) -> RunRecord:
    """Read a record written by :func:`save_record`.

    Raises
    ------
    RecordError
        The file is missing, truncated or damaged, or of another format version.
    """
    path = Path(path)
    if not path.is_file():
        raise RecordError(f"run record not found: {path}")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, OSError, ValueError, EOFError) as exc:
        raise RecordError(f"run record {path} is damaged or truncated: {exc}") from exc
    if "_meta" not in data:
        raise RecordError(f"{path} is not an aprmpc run record (no metadata)")
    try:
        meta = json.loads(data.pop("_meta").tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RecordError(f"run record {path} has damaged metadata: {exc}") from exc
    if meta.get("format") != FORMAT or meta.get("format_version") != FORMAT_VERSION:
        raise RecordError(
            f"{path} has format {meta.get('format')!r} version {meta.get('format_version')!r}; "
            f"this aprmpc reads {FORMAT!r} version {FORMAT_VERSION}"
        )
    missing = [k for k in ARRAY_FIELDS if k not in data]
    if missing:
        raise RecordError(f"run record {path} lacks arrays {missing}")
    optional = {k: data[k] for k in OPTIONAL_FIELDS if k in data}
    return RunRecord(**{k: data[k] for k in ARRAY_FIELDS}, meta=meta, **optional)
