"""The run record: everything a closed-loop run produced, as arrays sampled at ``t[k]``.

:class:`RunRecord` is the in-memory form. On disk a record is a folder of chunks written
while the run goes (:mod:`aprmpc.records.writer`, :mod:`aprmpc.records.reader`,
layout in :mod:`aprmpc.records.format`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

from .atomic import atomic_write as _atomic_write  # noqa: F401  (kept for older imports)
from .format import EXTRA_PREFIX

#: arrays every record holds, shape (N, ...)
ARRAY_FIELDS = (
    "t", "x", "x_true", "u", "u_applied", "q_ref", "v_ref", "a_ref", "disturbance",
    "step_time", "qp_status", "qp_iter", "fallback", "pred_error", "pred_error_nominal",
)
#: arrays a record may hold (None when the run did not produce them)
OPTIONAL_FIELDS = ("u_demand", "predicted")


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
    predicted : ndarray, shape (N, Np, nx), optional
        The MPC's predicted states ``x(k+j|k)``, ``j = 1..Np`` (NaN where the step fell back);
        recorded when ``run(..., record_predictions=True)``.
    extras : dict of str to ndarray, shape (N, ...)
        The controller's own logged fields (its ``log_fields()``, one fixed-shape array
        per step), e.g. an adaptive MPC's ``estimate_bias`` (N, nx) and
        ``estimate_theta_norm`` (N,).
    meta : dict
        Robot, configuration, versions, git commit, metrics, status.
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
    predicted: np.ndarray | None = None
    extras: dict[str, np.ndarray] = field(default_factory=dict)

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

    @property
    def v_true(self) -> np.ndarray:
        """True joint velocities [rad/s], shape (N, nv)."""
        return self.x_true[:, self.nq :]

    def __len__(self) -> int:
        return len(self.t)

    @property
    def estimate_bias(self) -> np.ndarray | None:
        """``extras["estimate_bias"]`` (the field's name in format version 1), or None."""
        return self.extras.get("estimate_bias")

    @property
    def estimate_theta_norm(self) -> np.ndarray | None:
        """``extras["estimate_theta_norm"]`` (the field's name in format version 1), or None."""
        return self.extras.get("estimate_theta_norm")

    def arrays(self) -> dict[str, np.ndarray]:
        """The core and optional array fields by name (without :attr:`extras`)."""
        return {f.name: getattr(self, f.name) for f in fields(self)
                if f.name not in ("meta", "extras") and getattr(self, f.name) is not None}

    def columns(self) -> dict[str, np.ndarray]:
        """Every array as stored on disk: :meth:`arrays` plus ``extra/<name>`` per extra."""
        return {**self.arrays(), **{EXTRA_PREFIX + k: v for k, v in self.extras.items()}}

    @classmethod
    def concatenate(cls, parts: list[dict[str, np.ndarray]], meta: dict) -> RunRecord:
        """A record from consecutive chunks of :meth:`columns`; ``parts`` is not empty."""
        first = parts[0]
        cat = {k: (np.concatenate([p[k] for p in parts]) if len(parts) > 1 else first[k])
               for k in first}
        n = len(EXTRA_PREFIX)
        extras = {k[n:]: v for k, v in cat.items() if k.startswith(EXTRA_PREFIX)}
        core = {k: v for k, v in cat.items() if not k.startswith(EXTRA_PREFIX)}
        return cls(**core, meta=meta, extras=extras)
