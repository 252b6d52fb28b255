"""Additive torque disturbances a plant can be given (picklable callables ``(t, q, v) -> w``)."""

from __future__ import annotations

import numpy as np


class MultiSineDisturbance:
    r"""``w_i(t) = Σ_k a_ik sin(ω_ik t + φ_ik)`` [N·m].

    Parameters
    ----------
    amplitude, frequency, phase : array_like, shape (nv, K)
        Amplitudes [N·m], angular frequencies [rad/s], phases [rad].
    """

    def __init__(self, amplitude, frequency, phase) -> None:
        self.amplitude = np.atleast_2d(np.asarray(amplitude, dtype=float))
        self.frequency = np.asarray(frequency, dtype=float).reshape(self.amplitude.shape)
        self.phase = np.asarray(phase, dtype=float).reshape(self.amplitude.shape)

    def __call__(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        return (self.amplitude * np.sin(self.frequency * t + self.phase)).sum(axis=1)

    def bound(self) -> np.ndarray:
        """Per-joint bound ``Σ_k |a_ik|`` [N·m]."""
        return np.abs(self.amplitude).sum(axis=1)

    def __repr__(self) -> str:
        return (f"MultiSineDisturbance(amplitude={self.amplitude.tolist()}, "
                f"frequency={self.frequency.tolist()}, phase={self.phase.tolist()})")
