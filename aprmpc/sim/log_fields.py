"""What a controller adds to its run record: the ``log_fields()`` hook.

A controller may define ``log_fields() -> dict[str, array_like]``; the runner calls it
after every ``step`` and records each entry under ``RunRecord.extras[name]`` (on disk
``extra/<name>``), one row per sample. Each entry keeps the shape and dtype of its first
step (a scalar is a row of shape ``()``).

Controllers written before the hook that carry a
:class:`~aprmpc.control.estimator.GradientEstimator` as ``controller.estimator`` (the
adaptive MPC of aprmpc 0.1) are logged as they were then: ``estimate_bias`` (the bias
``d̂``, shape (nx,)) and ``estimate_theta_norm`` (``‖Θ̂ − Θ₀‖_F``). This fallback applies
only to a controller without ``log_fields`` and goes away once the MPC defines the hook.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..control.controller import Controller

__all__ = ["field_source"]


def _estimator_fields(controller: Controller) -> dict[str, np.ndarray]:
    est = controller.estimator  # type: ignore[attr-defined]
    return {"estimate_bias": est.bias,
            "estimate_theta_norm": np.linalg.norm(est.theta - est.theta0)}


def field_source(controller: Controller) -> Callable[[], dict[str, object]] | None:
    """The function giving ``controller``'s logged fields after a step, or None.

    Call it after ``controller.reset()`` (an estimator may be created there).
    """
    hook = getattr(controller, "log_fields", None)
    if callable(hook):
        return hook
    est = getattr(controller, "estimator", None)
    if est is not None and all(hasattr(est, a) for a in ("bias", "theta", "theta0")):
        return lambda: _estimator_fields(controller)
    return None
