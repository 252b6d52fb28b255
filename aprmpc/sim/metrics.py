r"""Tracking metrics of a run, each over the whole run or a time window.

With ``e_i(t) = q_i(t) - q_{r,i}(t)`` sampled at the control instants:

- ``rmse = sqrt(1/(n T) Σ_i Σ_t e_i(t)²)`` (the paper's RMSE, over joints and samples);
- ``rmse_per_joint[i] = sqrt(1/T Σ_t e_i(t)²)``;
- ``max_abs_error = max_{i,t} |e_i(t)|``;
- ``iafv = Σ_i Σ_{t≥2} |u_i(t) - u_i(t-1)|`` (the paper's integral of absolute
  fluctuation of the control variable) [N·m];
- ``effort = sqrt(1/(n T) Σ_i Σ_t u_i(t)²)`` (RMS torque) [N·m].
"""

from __future__ import annotations

import numpy as np

from ..exceptions import DimensionError


def window_mask(t: np.ndarray, window: tuple[float, float] | None) -> np.ndarray:
    """Boolean mask of the samples with ``window[0] <= t < window[1]`` (all when None)."""
    t = np.asarray(t, dtype=float)
    if window is None:
        return np.ones(t.shape, dtype=bool)
    lo, hi = window
    if not lo < hi:
        raise ValueError(f"window must have start < end, got {window}")
    mask = (t >= lo) & (t < hi)
    if not mask.any():
        raise ValueError(f"window {window} holds no sample (t in [{t.min()}, {t.max()}])")
    return mask


def _select(arr, t, window):
    if t is None:
        if window is not None:
            raise ValueError("a window needs the sample times t")
        return arr
    t = np.asarray(t, dtype=float)
    if t.shape != (arr.shape[0],):
        raise DimensionError(f"t must have shape ({arr.shape[0]},), got {t.shape}")
    return arr[window_mask(t, window)]


def _errors(q, q_ref, t, window):
    q, q_ref = np.asarray(q, float), np.asarray(q_ref, float)
    if q.shape != q_ref.shape or q.ndim != 2:
        raise DimensionError(f"q and q_ref must both be (T, nq), got {q.shape} and {q_ref.shape}")
    return _select(q - q_ref, t, window)


def rmse(q, q_ref, t=None, window=None) -> float:
    """RMSE over joints and samples [rad]."""
    e = _errors(q, q_ref, t, window)
    return float(np.sqrt(np.mean(e**2)))


def rmse_per_joint(q, q_ref, t=None, window=None) -> np.ndarray:
    """Per-joint RMSE [rad], shape (nq,)."""
    e = _errors(q, q_ref, t, window)
    return np.sqrt(np.mean(e**2, axis=0))


def max_abs_error(q, q_ref, t=None, window=None) -> float:
    """Largest absolute joint error [rad]."""
    return float(np.max(np.abs(_errors(q, q_ref, t, window))))


def iafv(u, t=None, window=None) -> float:
    """Sum over joints and samples of ``|u(t) - u(t-1)|`` [N·m]."""
    u = np.asarray(u, float)
    if u.ndim != 2:
        raise DimensionError(f"u must be (T, nu), got {u.shape}")
    u = _select(u, t, window)
    return float(np.abs(np.diff(u, axis=0)).sum())


def effort(u, t=None, window=None) -> float:
    """RMS torque over joints and samples [N·m]."""
    u = np.asarray(u, float)
    if u.ndim != 2:
        raise DimensionError(f"u must be (T, nu), got {u.shape}")
    u = _select(u, t, window)
    return float(np.sqrt(np.mean(u**2)))


def summary(t, q, q_ref, u, window=None) -> dict[str, float | list[float]]:
    """All metrics above as a JSON-friendly dict."""
    return {
        "rmse": rmse(q, q_ref, t, window),
        "rmse_per_joint": rmse_per_joint(q, q_ref, t, window).tolist(),
        "max_abs_error": max_abs_error(q, q_ref, t, window),
        "iafv": iafv(u, t, window),
        "effort": effort(u, t, window),
    }
