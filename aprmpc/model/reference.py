"""Joint-space references ``t -> (q_r, v_r, a_r)`` with analytic derivatives.

Any callable with that signature is accepted by the controllers; the classes here
are the ones the paper and the benchmarks use. Each also evaluates a whole time
grid at once (:meth:`Reference.sample`) so a controller can fill its horizon with
one vectorised call.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .._validation import as_vector
from ..exceptions import DimensionError

ReferenceFn = Callable[[float], tuple[np.ndarray, np.ndarray, np.ndarray]]


class Reference:
    """Base class: subclasses implement :meth:`sample` on a time grid."""

    nq: int

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Evaluate on times ``t`` [s], shape (N,); returns three arrays of shape (N, nq)."""
        raise NotImplementedError

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q, v, a = self.sample(np.array([float(t)]))
        return q[0], v[0], a[0]


class MultiSine(Reference):
    r"""``q_r,i(t) = c_i + Σ_k a_ik sin(ω_ik t + φ_ik)``.

    Parameters
    ----------
    amplitudes, frequencies, phases : array_like, shape (nq, K) or (nq,)
        Amplitudes [rad], angular frequencies [rad/s], phases [rad].
    offset : array_like, shape (nq,), optional
        Centre configuration ``c`` [rad]; zeros by default.
    """

    def __init__(self, amplitudes, frequencies, phases=None, offset=None) -> None:
        a = np.atleast_2d(np.asarray(amplitudes, dtype=float))
        if a.shape[0] == 1 and np.ndim(amplitudes) == 1:
            a = a.T
        w = np.asarray(frequencies, dtype=float).reshape(a.shape)
        p = np.zeros_like(a) if phases is None else np.asarray(phases, float).reshape(a.shape)
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(w)) and np.all(np.isfinite(p))):
            raise ValueError("amplitudes, frequencies and phases must be finite")
        self.nq = a.shape[0]
        self.amplitudes, self.frequencies, self.phases = a, w, p
        self.offset = np.zeros(self.nq) if offset is None else as_vector(offset, self.nq, "offset")

    def sample(self, t):
        t = np.asarray(t, dtype=float).reshape(-1, 1, 1)
        arg = self.frequencies * t + self.phases  # (N, nq, K)
        s, c = np.sin(arg), np.cos(arg)
        a, w = self.amplitudes, self.frequencies
        q = self.offset + (a * s).sum(axis=-1)
        v = (a * w * c).sum(axis=-1)
        acc = -(a * w * w * s).sum(axis=-1)
        return q, v, acc


class PaperReference(MultiSine):
    """The paper's §5.1 reference ``q_r = [0.5 sin 1.5t, 0.3 sin 1.2t, 0.4 sin 1.6t]``.

    For an arm with ``nq != 3`` the amplitude and frequency patterns repeat over the
    joints (0.5, 0.3, 0.4 rad; 1.5, 1.2, 1.6 rad/s), scaled by ``scale`` and centred on
    ``offset`` (e.g. ``robot.q_home``).
    """

    AMPLITUDES = (0.5, 0.3, 0.4)
    FREQUENCIES = (1.5, 1.2, 1.6)

    def __init__(self, nq: int = 3, offset=None, scale: float = 1.0) -> None:
        idx = np.arange(nq) % 3
        super().__init__(
            scale * np.array(self.AMPLITUDES)[idx], np.array(self.FREQUENCIES)[idx], offset=offset
        )


class MinimumJerk(Reference):
    r"""Smooth point-to-point move ``q0 → q1`` over ``[t0, t0 + T]``, at rest outside.

    ``q(s) = q0 + (q1 − q0)(10 s³ − 15 s⁴ + 6 s⁵)``, ``s = (t − t0)/T``.

    Parameters
    ----------
    q0, q1 : array_like, shape (nq,)
        Start and goal configurations [rad].
    duration : float
        Move time ``T`` [s], > 0.
    t0 : float
        Start time [s].
    """

    def __init__(self, q0, q1, duration: float, t0: float = 0.0) -> None:
        q0 = np.asarray(q0, dtype=float)
        self.nq = q0.size
        self.q0 = as_vector(q0, self.nq, "q0")
        self.q1 = as_vector(q1, self.nq, "q1")
        if not duration > 0:
            raise ValueError(f"duration must be > 0, got {duration}")
        self.duration, self.t0 = float(duration), float(t0)

    def sample(self, t):
        T = self.duration
        s = np.clip((np.asarray(t, dtype=float) - self.t0) / T, 0.0, 1.0)[:, None]
        dq = self.q1 - self.q0
        pos = 10 * s**3 - 15 * s**4 + 6 * s**5
        vel = (30 * s**2 - 60 * s**3 + 30 * s**4) / T
        acc = (60 * s - 180 * s**2 + 120 * s**3) / T**2
        return self.q0 + dq * pos, dq * vel, dq * acc


class Constant(Reference):
    """Hold a configuration ``q`` at rest (a regulation task)."""

    def __init__(self, q) -> None:
        q = np.asarray(q, dtype=float)
        self.nq = q.size
        self.q = as_vector(q, self.nq, "q")

    def sample(self, t):
        n = np.asarray(t).size
        z = np.zeros((n, self.nq))
        return self.q + z, z, z.copy()


class CallableReference(Reference):
    """Wrap a user callable ``t -> (q_r, v_r, a_r)`` and check its output sizes."""

    def __init__(self, fn: ReferenceFn, nq: int) -> None:
        if not callable(fn):
            raise TypeError(f"reference must be callable t -> (q_r, v_r, a_r), got {fn!r}")
        self.fn, self.nq = fn, nq

    def __call__(self, t):
        out = self.fn(float(t))
        if len(out) != 3:
            raise DimensionError("reference must return (q_r, v_r, a_r)")
        names = ("q_r", "v_r", "a_r")
        return tuple(as_vector(x, self.nq, name) for x, name in zip(out, names, strict=True))

    def sample(self, t):
        rows = [self(ti) for ti in np.asarray(t, dtype=float).ravel()]
        return tuple(np.array([r[i] for r in rows]) for i in range(3))


class ProjectedReference(Reference):
    r"""A reference whose positions are kept inside ``[lo, hi]`` by a smooth saturation.

    Inside ``[lo + b, hi − b]`` the reference is unchanged; beyond, each joint is bent
    towards its bound with ``σ(q) = hi − b + b \tanh((q − hi + b)/b)`` (and the mirror
    image at ``lo``), which is C², monotone and never reaches the bound. Velocity and
    acceleration follow by the chain rule, ``v' = σ'(q) v``, ``a' = σ'(q) a + σ''(q) v²``,
    so the projected reference is dynamically consistent: its feedforward is the torque
    of a motion the arm can make while staying inside the bounds. A joint with infinite
    bounds is left alone.

    Parameters
    ----------
    reference : Reference
    lo, hi : ndarray, shape (nq,)
        Bounds [rad], ``lo < hi``.
    blend : ndarray, shape (nq,)
        Width ``b`` [rad] of the bend, at most a quarter of ``hi − lo``.
    """

    def __init__(self, reference: Reference, lo, hi, blend) -> None:
        self.base, self.nq = reference, reference.nq
        self.lo = as_vector(np.where(np.isfinite(lo), lo, -1e300), self.nq, "lo")
        self.hi = as_vector(np.where(np.isfinite(hi), hi, 1e300), self.nq, "hi")
        if np.any(self.lo >= self.hi):
            raise ValueError(f"projection bounds must satisfy lo < hi, got {lo}, {hi}")
        b = np.minimum(as_vector(blend, self.nq, "blend"), 0.25 * (self.hi - self.lo))
        if np.any(b <= 0):
            raise ValueError(f"blend must be > 0, got {blend}")
        self.blend = b
        self.active = np.isfinite(np.asarray(lo, float)) | np.isfinite(np.asarray(hi, float))

    def sample(self, t):
        q, v, a = self.base.sample(t)
        q, v, a = q.copy(), v.copy(), a.copy()
        b = self.blend
        for sign, edge in ((1.0, self.hi - b), (-1.0, self.lo + b)):
            s = sign * (q - edge) / b  # > 0 beyond the inner interval
            mask = (s > 0) & self.active
            if not mask.any():
                continue
            th = np.tanh(np.where(mask, s, 0.0))
            d1 = 1.0 - th * th                    # σ'
            d2 = -2.0 * th * d1 / b * sign         # σ'' (in q)
            q = np.where(mask, edge + sign * b * th, q)
            a_new = d1 * a + d2 * v * v
            v_new = d1 * v
            a = np.where(mask, a_new, a)
            v = np.where(mask, v_new, v)
        return q, v, a


class ReferenceGrid:
    """A reference on the sample grid ``t_k = t0 + Ts k``, evaluated ``chunk`` samples per
    vectorised :meth:`Reference.sample` call (a closed loop asks for one sample per step:
    one call each cost ~30 µs of numpy overhead). ``grid(k)`` equals ``reference(t0 + Ts
    * k)`` exactly (the same float times through the same ufuncs).

    Parameters
    ----------
    reference : Reference
    t0, Ts : float
        Grid start and spacing [s].
    chunk : int
        Samples per evaluation.
    """

    def __init__(self, reference: Reference, t0: float, Ts: float, chunk: int = 256) -> None:
        self.reference, self.t0, self.Ts, self.chunk = reference, float(t0), float(Ts), chunk
        self._start = None
        self._q = self._v = self._a = None

    def time(self, k: int) -> float:
        """``t0 + Ts k`` [s], the float the grid evaluates at."""
        return self.t0 + self.Ts * k

    def __call__(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(q_r, v_r, a_r)`` at sample ``k`` (views into the chunk, shape (nq,) each)."""
        start = self._start
        if start is None or not start <= k < start + self.chunk:
            start = k
            t = self.t0 + self.Ts * np.arange(k, k + self.chunk)
            self._q, self._v, self._a = self.reference.sample(t)
            self._start = start
        i = k - start
        return self._q[i], self._v[i], self._a[i]


def as_reference(ref: Reference | ReferenceFn, nq: int) -> Reference:
    """Return ``ref`` as a :class:`Reference` of size ``nq`` (wrapping plain callables)."""
    if isinstance(ref, Reference):
        if ref.nq != nq:
            raise DimensionError(f"reference has nq={ref.nq}, robot has nq={nq}")
        return ref
    return CallableReference(ref, nq)


def default_reference(robot, scale: float = 1.0) -> Reference:
    """The paper's reference for the paper's arm; for other arms the same pattern centred
    on ``robot.q_home`` with amplitudes limited to 40 % of each joint's half range."""
    nq = robot.nq
    if robot.name == "three_link":
        return PaperReference(3, scale=scale)
    ref = PaperReference(nq, offset=robot.q_home, scale=scale)
    half = 0.4 * np.minimum(robot.q_home - robot.q_min, robot.q_max - robot.q_home)
    ref.amplitudes = np.minimum(ref.amplitudes, np.maximum(half, 0.0)[:, None])
    return ref


__all__ = [
    "CallableReference",
    "Constant",
    "MinimumJerk",
    "MultiSine",
    "PaperReference",
    "ProjectedReference",
    "Reference",
    "as_reference",
    "default_reference",
]
