r"""Online estimation of the joint sensors' noise from the controller's own measurements.

A controller told ``sensor_noise_q = sensor_noise_v = "auto"`` estimates the std of its
position noise ``σ_n`` [rad] and velocity noise ``σ_m`` [rad/s], per joint, and runs the
state observer (:mod:`~aprmpc.control.observer`) with the estimate. Two residuals of
each pair of consecutive measurements ``y_k → y_{k+1}`` carry the noise:

* **position**: ``e_k = q_{k+1} − q_k − T_s (v_k + v_{k+1})/2``. The trapezoid rule is exact
  for a motion whose acceleration is constant over the sample (a torque held by the
  actuators; the state dependence of the dynamics leaves ``O(T_s³)``), so what is left is
  ``n_{k+1} − n_k − T_s (m_k + m_{k+1})/2``: no model, no process noise.
* **velocity**: ``f_k = v_{k+1} − Φ_v(y_k, τ_k)``, the measured velocity against the
  one-step prediction (RK4 on ABA) of the controller's model (with its inertial estimate)
  from the measurement under the torque delivered: ``m_{k+1} − m_k`` plus what the model
  misses — slowly varying (a payload, friction, a disturbance) or white (a random torque
  per sample: process noise, not sensor noise).

Each residual is high-passed by the residual of a local quadratic (Savitzky–Golay, 11
samples), which removes the slowly varying part, and its lag-0 and lag-1 autocovariances
``γ₀, γ₁`` are taken with outliers trimmed (beyond 5 robust standard deviations: a
Coulomb-friction reversal, a fault). A differenced white noise has lag-1 correlation
``γ₁/γ₀ ≈ −0.51`` after the high-pass, a white one ``−0.27``, a slowly varying one ``> 0``:

* velocity: ``γ = σ_m² c + σ_w² h`` with ``c``, ``h`` the autocovariances the high-pass
  gives a unit differenced white and a unit white sequence — two equations, the sensor
  noise ``σ_m`` and the process noise ``σ_w`` apart;
* position: ``γ₁ = σ_n² c₁ + (T_s²/4) σ_m² a₁`` (``a``: the high-passed ``m_k + m_{k+1}``);
* a joint whose lag-1 correlation is above ``DETECT`` (−0.35) has no detectable noise in
  that channel (0), and the position residual bounds the velocity noise,
  ``σ_m² ≤ 4 γ₀(e) / (T_s² a₀)``.

The residuals are collected from ``skip`` seconds after the start (the start-up transient
is not slowly varying) in blocks of 1 s, each block's correlations and noise solved on
its own; the estimate takes, per joint and channel, the medians over the blocks so far
(of the correlation for the detection, of the noise for its size), made after 1, 2, 4 and
8 s of residuals — its precision grows with the data (ad hoc, one block on the paper's
arm, the UR5 and the Panda: within 0.7–1.3 × the truth per joint), and a block whose model
error is not slowly varying (a payload released in it, the transient after a sensor
dropout) is outvoted. The detection is the weak point: a white process noise alone gives
a correlation of −0.27 whose spread over one block (±0.1) reaches ``DETECT``, and the
median over more blocks narrows it. Below ``FLOOR_Q`` (1e-6 rad, under a
20-bit encoder's quantisation of 1.7e-6 rad rms) and ``FLOOR_V`` (1e-5 rad/s) an estimate is
taken for what the trapezoid rule and the model leave, not sensor noise (ad hoc up to
3e-7 rad on runs without noise, with Coulomb friction), and a noise that small would not
matter to the torque. A stale joint (a held sensor) or a rejected measurement
breaks the sequence; a block whose pairs never last 11 samples is left out.
The velocity estimate assumes the model's inertia close to the arm's: a model that misses
much of it, under a feedback that reacts to the noise, makes the noise look smaller.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from ..model.integrate import rk4_inplace

__all__ = ["SensorNoiseEstimator"]

#: half width of the high-pass (local quadratic over 2 HALF + 1 samples)
HALF = 5
#: lag-1 correlation below which a channel has noise
DETECT = -0.35
#: outliers beyond this many robust standard deviations are left out
TRIM = 5.0
#: seconds of residuals after which the estimate is made; each block is the first's length
MILESTONES = (1.0, 2.0, 4.0, 8.0)
#: estimates below these are no sensor noise [rad], [rad/s]
FLOOR_Q, FLOOR_V = 1e-6, 1e-5


def _highpass_kernel() -> np.ndarray:
    """``x − (local quadratic fit of x)`` at the centre of 2 HALF + 1 samples, shape
    (2 HALF + 1,)."""
    t = np.arange(-HALF, HALF + 1, dtype=float)
    fit = np.linalg.pinv(np.vander(t, 3, increasing=True))[0]
    h = -fit
    h[HALF] += 1.0
    return h


def _autocov(kernel: np.ndarray) -> np.ndarray:
    """Lag-0 and lag-1 autocovariance of a unit white sequence filtered by ``kernel``."""
    return np.array([kernel @ kernel, kernel[1:] @ kernel[:-1]])


_H = _highpass_kernel()
_C = _autocov(np.convolve(_H, [1.0, -1.0]))  # a differenced white sequence
_W = _autocov(_H)                            # a white sequence
_A = _autocov(np.convolve(_H, [1.0, 1.0]))   # m_k + m_{k+1}


def _highpass(x: np.ndarray) -> np.ndarray:
    """The high-passed rows of ``x`` (shape (K, n)), shape (K − 2 HALF, n)."""
    K = len(x) - 2 * HALF
    out = np.zeros((K, x.shape[1]))
    for i, h in enumerate(_H):
        out += h * x[i : i + K]
    return out


def _trimmed_autocov(segments: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """``(γ₀, γ₁)`` per column over the segments (each shape (K_i, n)), outliers left out."""
    r = np.concatenate(segments)
    scale = np.median(np.abs(r), axis=0) / 0.6745
    g0 = np.zeros(r.shape[1])
    g1 = np.zeros(r.shape[1])
    n0 = np.zeros(r.shape[1])
    n1 = np.zeros(r.shape[1])
    for s in segments:
        ok = np.abs(s) <= TRIM * scale
        g0 += np.where(ok, s * s, 0.0).sum(axis=0)
        n0 += ok.sum(axis=0)
        pair = ok[1:] & ok[:-1]
        g1 += np.where(pair, s[1:] * s[:-1], 0.0).sum(axis=0)
        n1 += pair.sum(axis=0)
    return g0 / np.maximum(n0, 1), g1 / np.maximum(n1, 1)


def _block_stats(e_segments: list[np.ndarray], f_segments: list[np.ndarray], Ts: float
                 ) -> np.ndarray:
    """Per joint, the lag-1 correlations of the two residuals and the solved ``σ_n²``,
    ``σ_m²`` (not yet tested for detection), shape (4, n)."""
    ge0, ge1 = _trimmed_autocov([_highpass(s) for s in e_segments])
    gf0, gf1 = _trimmed_autocov([_highpass(s) for s in f_segments])
    tiny = 1e-300
    det = _C[1] * _W[0] - _C[0] * _W[1]
    m2 = np.maximum((gf1 * _W[0] - gf0 * _W[1]) / det, 0.0)
    m2 = np.minimum(m2, 4.0 * ge0 / (Ts * Ts * _A[0]))
    n2 = np.maximum((ge1 - 0.25 * Ts * Ts * m2 * _A[1]) / _C[1], 0.0)
    return np.array([ge1 / np.maximum(ge0, tiny), gf1 / np.maximum(gf0, tiny), n2, m2])


def _decide(stats: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(σ_n, σ_m)`` per joint from the blocks' statistics (shape (B, 4, n)): the medians
    over the blocks; a channel whose median lag-1 correlation is not below ``DETECT``, or
    whose noise is below its floor, has none (0)."""
    rho_e, rho_f, n2, m2 = np.median(stats, axis=0)
    m2 = np.where(rho_f < DETECT, m2, 0.0)
    n2 = np.where(rho_e < DETECT, n2, 0.0)
    sn, sm = np.sqrt(n2), np.sqrt(m2)
    return np.where(sn >= FLOOR_Q, sn, 0.0), np.where(sm >= FLOOR_V, sm, 0.0)


def estimate_noise(e_segments: list[np.ndarray], f_segments: list[np.ndarray], Ts: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Per-joint ``(σ_n [rad], σ_m [rad/s])`` from the position and velocity residuals of
    contiguous runs of samples (each shape (K_i, n), K_i > 2 HALF + 1), as one block
    (module docstring); 0 where none is detected."""
    return _decide(_block_stats(e_segments, f_segments, Ts)[None])


class SensorNoiseEstimator:
    """Collects the residuals of a controller's measurements and estimates its sensors'
    noise (module docstring).

    Parameters
    ----------
    model : pinocchio.Model
        The controller's model (its current inertial estimate written in by the
        controller), integrated one sample per pair; it must outlive the estimator.
    Ts : float
        Sampling time [s].
    measurement_delay : int
        Whole samples between the state and its measurement (the torque of the sample that
        ended at the measurement is ``d + 1`` steps old).
    skip : float
        Seconds after the start left out (the start-up transient).
    compiled : bool
        Integrate with the compiled plant integrator when it is built.
    """

    def __init__(self, model, Ts: float, measurement_delay: int = 0, *, skip: float = 0.3,
                 compiled: bool = True) -> None:
        self.Ts = float(Ts)
        self.n = model.nv
        self.delay = int(measurement_delay)
        self._skip = max(0, round(skip / self.Ts))
        self._predict = rk4_inplace(model, compiled)
        self._milestones = [round(m / self.Ts) for m in MILESTONES]
        self.reset()

    def reset(self) -> None:
        """Forget every residual (a new run)."""
        self._torques: deque = deque(maxlen=self.delay + 1)
        self._prev: np.ndarray | None = None
        self._e: list[np.ndarray] = []
        self._f: list[np.ndarray] = []
        self._segment: list[int] = []  # per residual: its run of contiguous samples
        self._run = 0
        self._count = 0      # residuals collected
        self._seen = 0       # measurements offered
        self._next = 0       # index of the next milestone
        self.noise_q: np.ndarray | None = None
        self.noise_v: np.ndarray | None = None
        self.estimated_at: float | None = None  # residual seconds behind the estimate

    @property
    def active(self) -> bool:
        """Still collecting (a milestone is ahead)."""
        return self._next < len(self._milestones)

    def delivered(self, tau: np.ndarray) -> None:
        """The torque the actuators deliver over the sample now starting [N·m]."""
        self._torques.append(np.array(tau, dtype=float))

    def interrupt(self) -> None:
        """The sequence breaks here (a stale joint, a rejected measurement)."""
        self._prev = None
        self._run += 1

    def add(self, y: np.ndarray) -> bool:
        """Offer the measurement ``y = [q; v]`` (finite, shape (2 nv,)); True when a new
        estimate was made (``noise_q``, ``noise_v``)."""
        self._seen += 1
        if not self.active or self._seen <= self._skip:
            return False
        prev, n = self._prev, self.n
        self._prev = np.array(y, dtype=float)
        if prev is None or len(self._torques) <= self.delay:
            return False
        x = prev.copy()
        self._predict(x, self._torques[0], self.Ts, 1)
        self._e.append(y[:n] - prev[:n] - 0.5 * self.Ts * (y[n:] + prev[n:]))
        self._f.append(y[n:] - x[n:])
        self._segment.append(self._run)
        self._count += 1
        if self._count < self._milestones[self._next]:
            return False
        self._next += 1
        E, F, seg = np.array(self._e), np.array(self._f), np.array(self._segment)
        size = self._milestones[0]
        blocks = []
        for b0 in range(0, self._count - size + 1, size):
            cuts = b0 + np.flatnonzero(np.diff(seg[b0 : b0 + size])) + 1
            pieces = [p for p in np.split(np.arange(b0, b0 + size), cuts - b0)
                      if len(p) > 2 * HALF + 1]
            if pieces:
                blocks.append(_block_stats([E[p] for p in pieces], [F[p] for p in pieces],
                                           self.Ts))
        if not blocks:
            return False
        self.noise_q, self.noise_v = _decide(np.array(blocks))
        self.estimated_at = self._count * self.Ts
        return True

    def settings(self) -> dict:
        """The estimate, for the run record."""
        return {"estimated_noise_q": None if self.noise_q is None else self.noise_q.tolist(),
                "estimated_noise_v": None if self.noise_v is None else self.noise_v.tolist(),
                "estimated_from_s": self.estimated_at}
