"""Rows of a run record accumulated into preallocated arrays and handed on in chunks."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

__all__ = ["ChunkBuffer"]


class ChunkBuffer:
    """``capacity`` rows of named arrays, filled row by row, flushed when full.

    Parameters
    ----------
    capacity : int
        Rows held before :meth:`commit` flushes.
    flush : callable ``dict[str, ndarray] -> None``
        Receives the filled rows (views of the buffer, valid until the call returns).

    Fill ``arrays[name][buffer.n]`` for every field, then :meth:`commit` the row; a row
    left uncommitted (an exception half-way) is never flushed.
    """

    def __init__(self, capacity: int, flush: Callable[[dict[str, np.ndarray]], None]) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.arrays: dict[str, np.ndarray] = {}
        self.n = 0
        self._flush = flush

    def declare(self, name: str, row_shape: tuple[int, ...], dtype) -> np.ndarray:
        """Allocate field ``name`` (NaN-filled for floats, zeros otherwise)."""
        dtype = np.dtype(dtype)
        fill = np.nan if np.issubdtype(dtype, np.floating) else 0
        self.arrays[name] = np.full((self.capacity, *row_shape), fill, dtype=dtype)
        return self.arrays[name]

    def commit(self) -> None:
        """Count the row just filled; flush when the buffer is full."""
        self.n += 1
        if self.n == self.capacity:
            self.flush()

    def flush(self) -> None:
        """Hand on the committed rows (if any) and start a new chunk."""
        if self.n:
            self._flush({k: v[: self.n] for k, v in self.arrays.items()})
            self.n = 0
