"""One sample of the rigid-body dynamics under a held torque (classical RK4 on ABA)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin


def rk4_sample(model: pin.Model, data: pin.Data, x: np.ndarray, tau: np.ndarray,
               Ts: float, substeps: int = 10) -> np.ndarray:
    """State ``[q; v]`` after holding ``tau`` [N·m] for ``Ts`` [s] from ``x``, integrated by
    ``substeps`` RK4 steps of ``a = ABA(q, v, tau)``; shape (2 nv,)."""
    n = model.nv
    q, v = x[:n].copy(), x[n:].copy()
    h = Ts / substeps
    for _ in range(substeps):
        a1 = pin.aba(model, data, q, v, tau)
        q2, v2 = q + 0.5 * h * v, v + 0.5 * h * a1
        a2 = pin.aba(model, data, q2, v2, tau)
        q3, v3 = q + 0.5 * h * v2, v + 0.5 * h * a2
        a3 = pin.aba(model, data, q3, v3, tau)
        q4, v4 = q + h * v3, v + h * a3
        a4 = pin.aba(model, data, q4, v4, tau)
        q = q + (h / 6.0) * (v + 2.0 * v2 + 2.0 * v3 + v4)
        v = v + (h / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    return np.concatenate([q, v])
