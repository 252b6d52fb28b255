"""A plant disturbance that fails mid-run, importable by subprocesses (``PYTHONPATH=tests``)
as a configuration's ``plant.disturbance = {factory = "_exploding:ExplodingDisturbance"}``."""

from __future__ import annotations

import numpy as np


class ExplodingDisturbance:
    """Zero torque until ``t_fail`` [s], then RuntimeError (a sensor model that breaks)."""

    def __init__(self, t_fail: float, nv: int = 3) -> None:
        self.t_fail = float(t_fail)
        self.nv = int(nv)

    def __call__(self, t: float, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        if t >= self.t_fail:
            raise RuntimeError(f"disturbance model broke at t = {t:.3f} s")
        return np.zeros(self.nv)
