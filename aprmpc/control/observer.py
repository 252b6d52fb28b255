"""A state observer on the controller's own model, for noisy joint measurements.

Every control law of the toolkit feeds the measured state straight back: measurement noise
``σ_q`` [rad], ``σ_v`` [rad/s] becomes torque noise of the size of the feedback gain times
the noise, which the arm does not need (on the paper's arm with a 3-kg payload picked up and
1e-5 rad, 1e-4 rad/s of noise, APRMPC's tail IAFV is 1191 N·m, 486 without the noise: ad
hoc runs of benchmarks/adaptation.py's scenario). When the
controller is told its sensors' noise (``sensor_noise_q``, ``sensor_noise_v`` of every
controller), :class:`StateObserver` replaces the measurement by a filtered state:

* **prediction** — the last estimate ``x̂`` integrated one sample by the controller's model
  (one RK4 step on ABA, :func:`~aprmpc.model.integrate.rk4_inplace`) under the torque
  the actuators delivered over that sample, plus the controller's torque bias estimate
  when it has one (:meth:`~aprmpc.control.controller.Controller._model_torque_offset`):
  an adapted model predicts with its estimate;
* **correction** — per joint, the steady-state Kalman gain ``L`` (2×2) of a double
  integrator whose acceleration the model misses by white noise of std ``σ_a``, measured
  in position and velocity with std ``σ_q``, ``σ_v``: ``x̂ = x⁻ + L (y − x⁻)``;
* **how much to trust the model** — ``σ_a`` is not a guess: under that model the innovation
  ``ν = y − x⁻`` has covariance ``S(σ_a) = P⁻(σ_a) + R``, so each step takes the smallest
  ``σ_a`` of a table (gains computed once) with which a running mean ``N`` of ``ν νᵀ``
  (memory ``memory``) is consistent, ``tr(S⁻¹ N) ≤ 2`` (the mean normalised innovation
  of two channels). A joint whose innovations not even the table's largest ``σ_a``
  explains — measurements that contradict each other, not only the model: a jump — gets
  its measurement, ``L = I``, until the running mean is consistent again. A joint the
  controller found stale (a sensor holding its value: ``Controller.step``) is predicted
  only: no innovation, the running mean kept.
  A model that predicts well is trusted (heavy filtering); one that does not — an
  unestimated payload, a fault, a disturbance the bias has not caught yet — gives large
  innovations, ``σ_a`` rises and the velocity gain goes to 1 (the measured velocity passes
  through; the position then follows the measured velocities and positions, not the
  model). The filter never trusts the model more than ``accel_min`` [rad/s²] allows.

The update runs in C++ when the extension is built (``aprmpc._hotpath.ObserverCore``, the
same arithmetic: bit-identical torques, ``tests/test_observer.py``), else in Python.

The law and, in an MPC, the inertial estimator both get the filtered state (tried ad hoc on
the payload pick-up with an earlier version of the σ_a rule: the estimator regressing on
the raw measurements left a tail IAFV of 757 N·m, on the filtered states 587, tail error
3.6e-6 and 3.9e-6 rad). The gains are those of independent double integrators, not of the
arm's coupled dynamics; σ_a is read from the data, not proven.

With a measurement delay of ``d`` samples the observer filters the delayed measurement
stream (the torque of the sample that ended at the measurement is ``d + 1`` steps old); the
timing predictor then integrates the filtered state forward. A rejected measurement
(NaN/inf, implausible) restarts the filter from the next valid one. Without noise on a
joint (``σ_q = σ_v = 0``) that joint's estimate is its measurement.
"""

from __future__ import annotations

from collections import deque
from functools import lru_cache

import numpy as np

from .._validation import broadcast_vector

__all__ = ["StateObserver", "check_sensor_noise", "kalman_gain"]

#: the table of process-noise levels σ_a spans accel_min .. accel_min * _SPAN [rad/s²]
_SPAN = 1e6
_GRID = 61


def check_sensor_noise(noise_q: object, noise_v: object, n: int
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Validated per-joint sensor noise std ``(σ_q [rad], σ_v [rad/s])``, shape (n,) each;
    raises ``ValueError`` naming the argument when not finite and ≥ 0."""
    out = []
    for name, val in (("sensor_noise_q", noise_q), ("sensor_noise_v", noise_v)):
        arr = broadcast_vector(val, n, name)
        if not (np.isfinite(arr).all() and (arr >= 0).all()):
            raise ValueError(f"{name} must be finite and >= 0, got {val!r}")
        out.append(arr)
    return out[0], out[1]


def kalman_gain(Ts: float, noise_q: float, noise_v: float, accel: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """Steady-state Kalman gain ``L`` (2×2) of ``[q, v]`` for a double integrator driven by
    white acceleration noise of std ``accel`` [rad/s²] held over each sample ``Ts`` [s],
    measured in ``q`` and ``v`` with std ``noise_q`` [rad], ``noise_v`` [rad/s] (not both
    zero), and the innovation's covariance ``S`` (2×2) [rad², rad²/s, rad²/s²]. A position
    without noise is given the velocity's carried over one sample, ``σ_q = σ_v T_s``: taken
    as exact, the filter would difference it (``v̂`` from ``2 Δq / T_s``, a pole at −1 that
    rings with anything the double integrator lacks). A velocity without noise is given
    ``σ_v = 0.01 σ_q / T_s``: the filter integrates it into the position (a pole at +1 the
    position measurement holds)."""
    if noise_q <= 0:
        noise_q = noise_v * Ts
    if noise_v <= 0:
        noise_v = 0.01 * noise_q / Ts
    # coordinates q / σ_q, v / σ_v: unit measurement noise
    A = np.array([[1.0, Ts * noise_v / noise_q], [0.0, 1.0]])
    g = np.array([0.5 * Ts * Ts / noise_q, Ts / noise_v]) * accel
    P = _prediction_covariance(A, np.outer(g, g))
    S = P + np.eye(2)
    L = P @ np.linalg.inv(S)
    scale = np.array([noise_q, noise_v])
    return L * scale[:, None] / scale[None, :], S * np.outer(scale, scale)


def _prediction_covariance(A: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """The a-priori covariance ``P = A P Aᵀ + Q − A P (P + I)⁻¹ P Aᵀ`` of a filter measuring
    the whole state with unit noise, by the structure-preserving doubling algorithm
    (quadratic convergence; robust where the gains are near 0 or 1)."""
    I = np.eye(2)
    Ak, Gk, Hk = A.T.copy(), I.copy(), Q.copy()
    for _ in range(60):
        W = np.linalg.inv(I + Gk @ Hk)
        A_next = Ak @ W @ Ak
        G_next = Gk + Ak @ W @ Gk @ Ak.T
        H_next = Hk + Ak.T @ Hk @ W @ Ak
        done = np.abs(H_next - Hk).max() <= 1e-14 * np.abs(H_next).max()
        Ak, Gk, Hk = A_next, G_next, H_next
        if done:
            break
    return 0.5 * (Hk + Hk.T)


def _accel_grid(accel_min: float) -> np.ndarray:
    """The table's model error levels σ_a [rad/s²], shape (_GRID,)."""
    return accel_min * np.geomspace(1.0, _SPAN, _GRID)


@lru_cache(maxsize=256)
def _gain_table(Ts: float, noise_q: float, noise_v: float, accel_min: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """One joint's table over the σ_a grid: the gains' qq, qv, vq, vv entries, shape
    (4, _GRID), and S⁻¹'s qq, 2 qv, vv entries, shape (_GRID, 3) (cached: the joints of an
    arm, and the controllers of a campaign's scenario, share their sensors' noise)."""
    L = np.zeros((4, _GRID))
    Sinv = np.zeros((_GRID, 3))
    for j, sa in enumerate(_accel_grid(accel_min)):
        Lj, S = kalman_gain(Ts, noise_q, noise_v, sa)
        L[:, j] = Lj.ravel()
        Si = np.linalg.inv(S)
        Sinv[j] = Si[0, 0], 2.0 * Si[0, 1], Si[1, 1]
    L.setflags(write=False)
    Sinv.setflags(write=False)
    return L, Sinv


class StateObserver:
    """Innovation-adaptive steady-state Kalman filter of the joint state on a model.

    Parameters
    ----------
    model : pinocchio.Model
        The controller's model, integrated as its inertias are at each call (RK4 on ABA,
        :func:`~aprmpc.model.integrate.rk4_inplace`); it must outlive the observer.
    Ts : float
        Sampling time [s].
    noise_q, noise_v : ndarray, shape (nv,)
        Std of the position [rad] and velocity [rad/s] measurement noise.
    measurement_delay : int
        Whole samples between the state and its measurement.
    accel_min : float
        Smallest model error std ``σ_a`` [rad/s²] the filter assumes.
    memory : float
        Memory [s] of the squared innovation's running mean.
    substeps : int
        RK4 substeps of the prediction.
    compiled : bool
        Run the update in C++ (``aprmpc._hotpath.ObserverCore``, the same arithmetic) when
        the extension is built, else in Python.
    """

    def __init__(self, model, Ts: float, noise_q: np.ndarray, noise_v: np.ndarray,
                 measurement_delay: int = 0, *, accel_min: float = 1e-3, memory: float = 0.2,
                 substeps: int = 1, compiled: bool = True) -> None:
        from ..model.integrate import rk4_inplace
        from . import hotpath

        for name, val in (("accel_min", accel_min), ("memory", memory)):
            if not (np.isfinite(val) and val > 0):
                raise ValueError(f"{name} must be > 0, got {val}")
        self.Ts = float(Ts)
        self.noise_q = np.asarray(noise_q, dtype=float)
        self.noise_v = np.asarray(noise_v, dtype=float)
        n = self.n = len(self.noise_q)
        self.delay = int(measurement_delay)
        self.substeps = int(substeps)
        self._on = (self.noise_q > 0) | (self.noise_v > 0)
        self.accel_grid = _accel_grid(accel_min)
        # per joint and table entry: the gain's four entries, and S⁻¹'s qq, 2 qv, vv (for
        # tr(S⁻¹ N)); entry _GRID is the pass-through L = I
        L = np.zeros((4, n, _GRID + 1))
        L[0, :, :] = L[3, :, :] = 1.0
        Sinv = np.zeros((n, _GRID, 3))
        for i in np.flatnonzero(self._on):
            L[:, i, :_GRID], Sinv[i] = _gain_table(self.Ts, float(self.noise_q[i]),
                                                   float(self.noise_v[i]), float(accel_min))
        self._L = L.reshape(4, -1)
        self._Sinv = Sinv
        self._offsets = np.arange(n) * (_GRID + 1)
        self._forget = 1.0 - np.exp(-self.Ts / memory)
        self._tau = np.zeros(n)
        self._prod = np.zeros((n, 3))
        self._idx = np.zeros(n, dtype=np.int64)
        ext = hotpath.extension_for("auto" if compiled else "python")[0]
        self._core = None
        if ext is not None and hasattr(ext, "ObserverCore") and model.nq == n:
            self._core = ext.ObserverCore(model, n, _GRID, self.Ts, self.substeps,
                                          self._forget, np.ascontiguousarray(self._L),
                                          np.ascontiguousarray(self._Sinv))
            self._model = model  # the core holds a pointer into it
        else:
            self._predict = rk4_inplace(model)
        self.reset()

    def reset(self) -> None:
        """Forget the estimate and the torque history (a new run)."""
        self._torques: deque = deque(maxlen=self.delay + 1)
        self.estimate: np.ndarray | None = None
        # start at twice the measurement noise (a mean started far above would take long
        # to come down; large innovations raise it within a few samples)
        self._N = np.zeros((self.n, 3))  # running mean of ν νᵀ: qq, qv, vv
        self._N[:, 0] = 2.0 * self.noise_q**2
        self._N[:, 2] = 2.0 * self.noise_v**2
        self._idx[:] = _GRID - 1

    @property
    def accel(self) -> np.ndarray:
        """The model error std σ_a [rad/s²] of the last update, shape (nv,)."""
        return self.accel_grid[np.minimum(self._idx, _GRID - 1)]

    @property
    def passed(self) -> np.ndarray:
        """Joints whose measurement the last update passed through, shape (nv,)."""
        return self._idx == _GRID

    def update(self, y: np.ndarray, offset: np.ndarray | None,
               stale: np.ndarray | None = None) -> np.ndarray:
        """The filtered state, shape (2 nv,), from the measurement ``y`` (finite); ``offset``
        [N·m] is added to the delivered torque in the prediction (a bias estimate, or
        None); the joints of the mask ``stale`` (bool, shape (nv,), or None) are predicted
        only (a held sensor: no innovation, the running mean kept). Returns a copy."""
        n, tq = self.n, self._torques
        if self.estimate is None or len(tq) <= self.delay:
            self.estimate = np.array(y, dtype=float)
            return self.estimate
        tau = self._tau
        if offset is None:
            tau[:] = tq[0]  # delivered over the sample that ended at the measurement
        else:
            np.add(tq[0], offset, out=tau)
        xp = self.estimate
        if self._core is not None:
            self._core.update(xp, np.ascontiguousarray(y, dtype=float), tau, self._N, self._idx,
                              stale)
            return xp.copy()
        self._predict(xp, tau, self.Ts, self.substeps)
        nu = y - xp
        nq, nvel = nu[:n], nu[n:]
        prod, N = self._prod, self._N
        if stale is not None:
            nq[stale] = nvel[stale] = 0.0
        np.multiply(nq, nq, out=prod[:, 0])
        np.multiply(nq, nvel, out=prod[:, 1])
        np.multiply(nvel, nvel, out=prod[:, 2])
        if stale is not None:
            prod[stale] = N[stale]
        N += self._forget * (prod - N)
        nis = self._Sinv @ N[:, :, None]  # (n, G, 1): tr(S⁻¹ N) per table entry
        bad = nis[:, :, 0] > 2.0  # NIS falls with σ_a: the first entries are too small
        idx = bad.sum(axis=1)     # _GRID (pass-through) where even the largest is too small
        self._idx[:] = idx
        lqq, lqv, lvq, lvv = self._L[:, self._offsets + idx]
        xp[:n] += lqq * nq + lqv * nvel
        xp[n:] += lvq * nq + lvv * nvel
        if not np.isfinite(xp).all():
            xp[:] = y
        return xp.copy()  # the caller may keep it; the estimate is updated in place

    def take_state(self, other: StateObserver) -> None:
        """Continue from another observer's estimate and torque history (the same arm,
        delay and model; new noise levels), not from the next measurement."""
        self.estimate = None if other.estimate is None else other.estimate.copy()
        self._torques = deque(other._torques, maxlen=self.delay + 1)

    def delivered(self, tau: np.ndarray) -> None:
        """The torque the actuators deliver over the sample now starting [N·m]."""
        self._torques.append(np.array(tau, dtype=float))

    def forget(self) -> None:
        """A measurement was rejected: restart from the next valid one."""
        self.estimate = None

    def settings(self) -> dict:
        """The sensor noise the observer assumes, for the run record."""
        return {"sensor_noise_q": self.noise_q.tolist(), "sensor_noise_v": self.noise_v.tolist()}
