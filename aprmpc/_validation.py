"""Argument checks shared by the public functions (shape and finiteness)."""

from __future__ import annotations

import numpy as np

from .exceptions import DimensionError, NonFiniteError


def as_vector(value: object, size: int, name: str) -> np.ndarray:
    """Return ``value`` as a finite float vector of length ``size``.

    Raises
    ------
    DimensionError
        If the shape is not ``(size,)``.
    NonFiniteError
        If an entry is NaN or infinite.
    """
    arr = np.asarray(value, dtype=float)
    if arr.shape != (size,):
        raise DimensionError(f"{name} must have shape ({size},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise NonFiniteError(f"{name} contains NaN or infinite entries: {arr}")
    return arr


def as_matrix(value: object, shape: tuple[int, int], name: str) -> np.ndarray:
    """Return ``value`` as a finite float matrix of the given shape."""
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape:
        raise DimensionError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise NonFiniteError(f"{name} contains NaN or infinite entries")
    return arr


def broadcast_vector(value: object, size: int, name: str) -> np.ndarray:
    """Return a scalar or length-``size`` vector as a finite float vector of length ``size``."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(size, float(arr))
    return as_vector(arr, size, name)
