"""Faults a plant (or its reference) can suffer during a run, each over a time window.

=================== ============================================================
fault               effect
=================== ============================================================
``SensorDropout``   the measurement of the chosen joints (``q`` and ``v``) holds the
                    last value delivered before the window
``MeasurementBurst`` the measurement of the chosen joints reads ``value`` (NaN or
                    ±inf) during the window
``TorqueLoss``      one joint's actuator delivers ``factor`` (default ½) of its torque
``TorqueSpike``     an additive torque pulse ``torque`` [N·m] on one joint (an impact
                    or an actuator glitch; not clipped by the saturation)
``ReferenceJump``   the position reference of every joint steps by ``offset`` [rad] at
                    ``time`` (applied by :func:`with_reference_faults`, not by the plant)
=================== ============================================================

Joint indices are 0-based indices into ``q`` (and ``v``, ``tau``). A window is
``start <= t < start + duration`` [s]; a measurement fault is tested at the sample
instant of the measurement, a torque fault at every instant of the integration (the
plant splits its RK4 substeps at the window's edges). Every fault is a frozen
dataclass and round-trips through :func:`fault_to_dict` / :func:`fault_from_dict`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

from ..exceptions import DimensionError
from ..model.reference import Reference, ReferenceFn, as_reference


def _check_window(start: float, duration: float, kind: str) -> None:
    if not (math.isfinite(start) and math.isfinite(duration) and duration > 0):
        raise ValueError(f"{kind}: start must be finite and duration > 0, got "
                         f"start={start}, duration={duration}")


def _check_joint(joint: int, nv: int, kind: str) -> None:
    if not (isinstance(joint, (int, np.integer)) and 0 <= joint < nv):
        raise ValueError(f"{kind}: joint must be an index in 0..{nv - 1}, got {joint!r}")


@dataclass(frozen=True)
class _Window:
    start: float
    duration: float

    @property
    def end(self) -> float:
        """End of the window [s] (exclusive)."""
        return self.start + self.duration

    def active(self, t: float) -> bool:
        """Whether ``start <= t < start + duration``."""
        return self.start <= t < self.end


@dataclass(frozen=True)
class SensorDropout(_Window):
    """The measurement of ``joints`` (all when None) holds its last value.

    Attributes
    ----------
    start, duration : float
        Window [s].
    joints : tuple of int or None
        Affected joints (their ``q`` and ``v`` entries).
    """

    joints: tuple[int, ...] | None = None
    kind = "sensor_dropout"

    def validate(self, nv: int) -> None:
        """Raise ``ValueError`` for a bad window or joint."""
        _check_window(self.start, self.duration, self.kind)
        for j in self.joints or ():
            _check_joint(j, nv, self.kind)


@dataclass(frozen=True)
class MeasurementBurst(_Window):
    """The measurement of ``joints`` (all when None) reads ``value`` (NaN or ±inf).

    Attributes
    ----------
    start, duration : float
        Window [s].
    value : float
        What the sensor reads: ``nan``, ``inf`` or ``-inf``.
    joints : tuple of int or None
        Affected joints (their ``q`` and ``v`` entries).
    """

    value: float = float("nan")
    joints: tuple[int, ...] | None = None
    kind = "measurement_burst"

    def validate(self, nv: int) -> None:
        """Raise ``ValueError`` for a bad window, joint or a finite value."""
        _check_window(self.start, self.duration, self.kind)
        if math.isfinite(self.value):
            raise ValueError(f"{self.kind}: value must be nan or ±inf, got {self.value}")
        for j in self.joints or ():
            _check_joint(j, nv, self.kind)


@dataclass(frozen=True)
class TorqueLoss(_Window):
    """Joint ``joint``'s actuator delivers ``factor`` times its torque.

    Attributes
    ----------
    start, duration : float
        Window [s].
    joint : int
        The weakened joint.
    factor : float
        Share of the torque delivered, in [0, 1] (½: loses half its torque).
    """

    joint: int = 0
    factor: float = 0.5
    kind = "torque_loss"

    def validate(self, nv: int) -> None:
        """Raise ``ValueError`` for a bad window, joint or factor."""
        _check_window(self.start, self.duration, self.kind)
        _check_joint(self.joint, nv, self.kind)
        if not 0.0 <= self.factor <= 1.0:
            raise ValueError(f"{self.kind}: factor must be in [0, 1], got {self.factor}")


@dataclass(frozen=True)
class TorqueSpike(_Window):
    """An additive torque ``torque`` [N·m] on joint ``joint`` during the window.

    Attributes
    ----------
    start, duration : float
        Window [s].
    joint : int
        The joint hit.
    torque : float
        Torque of the pulse [N·m] (signed).
    """

    joint: int = 0
    torque: float = 0.0
    kind = "torque_spike"

    def validate(self, nv: int) -> None:
        """Raise ``ValueError`` for a bad window, joint or torque."""
        _check_window(self.start, self.duration, self.kind)
        _check_joint(self.joint, nv, self.kind)
        if not math.isfinite(self.torque):
            raise ValueError(f"{self.kind}: torque must be finite, got {self.torque}")


@dataclass(frozen=True)
class ReferenceJump:
    """The position reference steps by ``offset`` [rad] at ``time`` [s] (velocity and
    acceleration references unchanged: the step's Dirac is not fed forward).

    Attributes
    ----------
    time : float
        Instant of the jump [s].
    offset : tuple of float
        Step of each joint's position reference [rad], length ``nq``.
    """

    time: float
    offset: tuple[float, ...]
    kind = "reference_jump"

    def validate(self, nv: int) -> None:
        """Raise for a non-finite time, or an offset of the wrong length."""
        if not math.isfinite(self.time):
            raise ValueError(f"{self.kind}: time must be finite, got {self.time}")
        off = np.asarray(self.offset, dtype=float)
        if off.shape != (nv,):
            raise DimensionError(f"{self.kind}: offset must have shape ({nv},), got {off.shape}")
        if not np.all(np.isfinite(off)):
            raise ValueError(f"{self.kind}: offset must be finite, got {self.offset}")


Fault = SensorDropout | MeasurementBurst | TorqueLoss | TorqueSpike | ReferenceJump
FAULT_TYPES: dict[str, type] = {cls.kind: cls for cls in
                                (SensorDropout, MeasurementBurst, TorqueLoss, TorqueSpike,
                                 ReferenceJump)}
MEASUREMENT_FAULTS = (SensorDropout, MeasurementBurst)
TORQUE_FAULTS = (TorqueLoss, TorqueSpike)


def fault_to_dict(fault: Fault) -> dict:
    """JSON-friendly form ``{"kind": ..., field: value, ...}`` (non-finite floats as str)."""
    out: dict = {"kind": fault.kind}
    for key, val in asdict(fault).items():
        if isinstance(val, float) and not math.isfinite(val):
            val = str(val)
        out[key] = list(val) if isinstance(val, tuple) else val
    return out


def fault_from_dict(data: dict) -> Fault:
    """Inverse of :func:`fault_to_dict`.

    Raises
    ------
    ValueError
        Unknown ``kind`` (the message lists the known ones) or unknown field.
    """
    data = dict(data)
    kind = data.pop("kind", None)
    if kind not in FAULT_TYPES:
        raise ValueError(f"unknown fault kind {kind!r}: known kinds are {', '.join(FAULT_TYPES)}")
    cls = FAULT_TYPES[kind]
    names = {f.name for f in fields(cls)}
    bad = set(data) - names
    if bad:
        raise ValueError(f"{kind}: unknown field(s) {sorted(bad)}; fields are {sorted(names)}")
    for key, val in data.items():
        if isinstance(val, list):
            data[key] = tuple(val)
        elif isinstance(val, str):
            data[key] = float(val)
    return cls(**data)


class JumpedReference(Reference):
    """A reference whose position steps by each jump's ``offset`` from its ``time`` on.

    Parameters
    ----------
    base : Reference or callable ``t -> (q_r, v_r, a_r)``
    jumps : sequence of ReferenceJump
    nq : int
    """

    def __init__(self, base: Reference | ReferenceFn, jumps, nq: int) -> None:
        self.base = as_reference(base, nq)
        self.nq = nq
        for j in jumps:
            j.validate(nq)
        self.jumps = tuple(jumps)
        self._times = np.array([j.time for j in self.jumps], dtype=float)
        self._offsets = np.array([j.offset for j in self.jumps], dtype=float).reshape(-1, nq)

    def sample(self, t):
        t = np.asarray(t, dtype=float).ravel()
        q, v, a = self.base.sample(t)
        on = (t[:, None] >= self._times[None, :]).astype(float)  # (N, jumps)
        return q + on @ self._offsets, v, a

    def __repr__(self) -> str:
        return f"JumpedReference({self.base!r}, {list(self.jumps)!r})"


def with_reference_faults(reference: Reference | ReferenceFn, faults, nq: int) -> Reference:
    """``reference`` with the :class:`ReferenceJump` faults of ``faults`` applied (the
    reference itself, as a :class:`Reference`, when there are none)."""
    jumps = [f for f in faults if isinstance(f, ReferenceJump)]
    if not jumps:
        return as_reference(reference, nq)
    return JumpedReference(reference, jumps, nq)
