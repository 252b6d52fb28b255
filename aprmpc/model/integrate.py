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


def rk4_sampler(model: pin.Model, compiled: bool = True):
    """``sample(x, tau, Ts, substeps=10)``: :func:`rk4_sample` of ``model`` (its inertias as
    they are at each call), by the compiled plant integrator
    (``aprmpc._hotpath.PlantRK4``, the same arithmetic) when it is built and ``compiled``,
    else in Python. ``model`` must outlive the returned function (it holds a reference)."""
    step = rk4_inplace(model, compiled)

    def sample(x, tau, Ts, substeps=10):
        out = np.array(x, dtype=float)
        step(out, np.ascontiguousarray(tau, dtype=float), Ts, substeps)
        return out

    return sample


def rk4_inplace(model: pin.Model, compiled: bool = True):
    """``step(x, tau, Ts, substeps)``: :func:`rk4_sample` of ``model`` written into ``x``
    (a contiguous float array, shape (2 nv,); ``tau`` contiguous, shape (nv,)), by the
    compiled plant integrator when it is built and ``compiled``, else in Python."""
    from ..control import hotpath

    ext = hotpath.extension_for("auto" if compiled else "python")[0]
    n = model.nv
    if ext is None or model.nq != n:
        data = model.createData()

        def step_py(x, tau, Ts, substeps, _keep=model):
            x[:] = rk4_sample(model, data, x, tau, Ts, substeps)

        return step_py
    z, zn = np.zeros(n), np.zeros((n, 0))
    integ = ext.PlantRK4(model, z, z, 1.0, zn, zn, zn, z, np.ones(n), z, z, z, np.ones(n))

    def step(x, tau, Ts, substeps, _keep=model):
        integ.rigid(0.0, x[:n], x[n:], tau, Ts, substeps)

    return step
