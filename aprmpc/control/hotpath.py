"""The compiled hot path of :class:`~aprmpc.control.mpc.RobustAdaptiveMPC`: its whole control
step in one C++ call (the extension ``aprmpc._hotpath``, built from ``cpp/``).

The Python step (``RobustAdaptiveMPC._step`` and what it calls) is the reference
implementation; the C++ step computes the same numbers in the same order — the model-table
row of the sample entering the horizon (RNEA, regressor columns, ABA derivatives, ZOH with the
affine term, ``D``, ``K``, the terminal correction, the certificate quantities, the input
tightening, ``term_ok``), the estimator update (RLS with variable forgetting, payload or
log-Cholesky blocks, polynomial bias filter, hand-over), the feedforward, condensing, bounds,
terminal rows, warm start, the screened / full / relaxed / soft ProxQP solves, the fallback and
the outputs — calling Pinocchio and ProxQP from C++ on buffers bound once per ``reset()``.
``tests/test_hotpath.py`` holds the two paths to the same torques.

What stays in Python: ``reset()`` with the certification (``_build``, ``_certify``, the terminal
LP), the reference's sampling (one vectorised call per block of samples, called from C++ when
the table needs more) and every unusual call of :meth:`Controller.step` (another type of ``t``
or ``x``, a repeated or earlier ``t``, an implausible measurement), which the C++ step hands to
the Python method unchanged. The controller remains the owner of what a user looks at: the
model table's arrays are written in place, ``info``, the counters, the estimate
(``inertial.theta``, ``.P``, ``.pi``, ``.bias``), ``last_dU``, ``plan_errors()`` and
``log_fields()`` are mirrored after every step. ``controller.qp`` (the Python QP objects) is
not used by the C++ step.

Selection (``MPCSettings.backend``): ``"auto"`` uses C++ when the extension imports, was built
against the pin and proxsuite versions of this environment and supports the configuration
(estimator ``"physical"``, ``"bias"`` or ``"none"``; no subclass overriding a method of the
step), else the Python path with one logged warning per reason; ``"cpp"`` raises instead;
``"python"`` is the reference path.
"""

from __future__ import annotations

import logging
import os
from types import ModuleType

import numpy as np

logger = logging.getLogger(__name__)

BACKENDS = ("auto", "cpp", "python")
#: methods of the step the C++ code replaces; a subclass that overrides one keeps Python
STEP_METHODS = ("step", "_step", "_grid_index", "_feedforward", "_feedforward_nominal",
                "_u_eps", "_bias_in_budget", "_push_estimate", "_check_row", "_fallback",
                "_clip", "plan_errors")
#: set to 1 to make ``backend="auto"`` use the Python path (e.g. to compare)
ENV_DISABLE = "APRMPC_HOTPATH_DISABLE"

_loaded: tuple[ModuleType | None, str | None] | None = None
_warned: set[str] = set()


def extension() -> tuple[ModuleType | None, str | None]:
    """``(module, None)`` when ``aprmpc._hotpath`` imports and was compiled against the pin
    and proxsuite of this environment, else ``(None, reason)``. Cached."""
    global _loaded
    if _loaded is None:
        _loaded = _load()
    return _loaded


def _load() -> tuple[ModuleType | None, str | None]:
    import pinocchio  # registers pin's boost.python types (the extension borrows pin.Model)
    import proxsuite

    try:
        from .. import _hotpath
    except ImportError as exc:
        return None, f"the compiled hot path aprmpc._hotpath is not built or does not load ({exc})"
    have = {"pin": pinocchio.__version__, "proxsuite": proxsuite.__version__}
    built = {"pin": _hotpath.PIN_VERSION, "proxsuite": _hotpath.PROXSUITE_VERSION}
    bad = [f"{k} {built[k]} (this environment has {have[k]})" for k in have
           if have[k] != built[k]]
    if bad:
        return None, ("aprmpc._hotpath was compiled against " + ", ".join(bad)
                      + "; rebuild it here: pip install --no-build-isolation -e .")
    return _hotpath, None


def disabled() -> bool:
    """``APRMPC_HOTPATH_DISABLE`` is set (to anything but ``""`` or ``"0"``)."""
    return os.environ.get(ENV_DISABLE, "") not in ("", "0")


def extension_for(backend: str) -> tuple[ModuleType | None, str | None]:
    """The extension a component with ``backend`` (``"auto"``, ``"cpp"``, ``"python"``)
    should use: ``(None, None)`` for ``"python"`` and for ``"auto"`` with
    :data:`ENV_DISABLE` set, else :func:`extension`."""
    if backend == "python" or (backend == "auto" and disabled()):
        return None, None
    return extension()


def available() -> bool:
    """Whether the compiled hot path can be used in this environment."""
    return extension()[0] is not None


def unsupported(ctrl) -> str | None:
    """Why the C++ step cannot run this controller (None: it can)."""
    from .condensed_qp import CondensedQP
    from .inertial_estimator import BodyBlock, InertialEstimator, PayloadBlock
    from .model_table import ModelTable
    from .mpc import RobustAdaptiveMPC

    s = ctrl.cfg
    if ctrl.nv > 64:
        return "the compiled step supports up to 64 joints"
    if s.estimator not in ("physical", "bias", "none"):
        return f"estimator={s.estimator!r} runs on the Python path"
    cls = type(ctrl)
    for name in STEP_METHODS:
        if getattr(cls, name) is not getattr(RobustAdaptiveMPC, name):
            return f"{cls.__name__} overrides {name}()"
    tab, inertial = ctrl.table, ctrl.inertial
    if type(tab) is not ModelTable or tab.model is not ctrl.model or tab.on_row != ctrl._check_row:
        return "the model table is not the controller's own ModelTable"
    if type(ctrl.qp) is not CondensedQP:
        return "the QP is not a CondensedQP"
    if inertial is not None and (type(inertial) is not InertialEstimator or type(
            inertial.block) not in (type(None), PayloadBlock, BodyBlock)):
        return "the estimator is not an InertialEstimator with a payload or body block"
    n = ctrl.nv
    V2 = ctrl.gain.V[::n, ::n]
    if not np.array_equal(np.kron(V2, np.eye(n)), ctrl.gain.V):
        return "the ancillary gain's V is not per joint"
    rm = ctrl._row_map
    nx = ctrl.nx
    if not (np.array_equal(rm[:nx], np.eye(nx)) and (
            rm.shape[0] == nx or np.array_equal(
                rm[nx:], np.hstack([np.diag(ctrl.brake_c), np.eye(n)])))):
        return "the state rows are not the identity and the braking rows"
    tube = ctrl.tube
    if tube is not None:
        T = tube.T
        al, be = T[:, 0, 0], T[:, n, 0]
        ideal = np.concatenate([al[:, None, None] * np.eye(n), be[:, None, None] * np.eye(n)],
                               axis=1)
        if not np.array_equal(ideal, T):
            return "the tube's terms are not per joint"
    return None


def row_kernel(backend: str, model, gain, Ts: float, a_bar: np.ndarray, cols) -> object | None:
    """The C++ row math for a :class:`~aprmpc.control.model_table.ModelTable` of a controller
    whose ``backend`` is ``"auto"`` or ``"cpp"`` (``_hotpath.TableRows``: the hot path's own
    row code), or None (Python rows) for ``"python"``, without the extension, with
    ``APRMPC_HOTPATH_DISABLE`` or a model the compiled step does not support."""
    ext, _ = extension_for("auto" if backend == "cpp" else backend)
    n = model.nv
    if ext is None or model.nq != n or n > 64:
        return None
    V2 = gain.V[::n, ::n]
    if not np.array_equal(np.kron(V2, np.eye(n)), gain.V):
        return None
    cols = [] if cols is None else [int(c) for c in cols]
    joints = sorted({c // 10 + 1 for c in cols})
    return ext.TableRows(model, n, float(Ts), _f(gain.Av_target), _f(gain.A_bar), _f(V2),
                         _f(gain.V_inv[::n, ::n]), _f(a_bar), cols, joints)


def attach(ctrl) -> None:
    """Choose the backend of ``ctrl`` (a :class:`RobustAdaptiveMPC` just reset) and, for C++,
    bind a fresh ``_hotpath.Hotpath`` to its buffers; sets ``ctrl.backend`` to ``"cpp"`` or
    ``"python"``.

    Raises
    ------
    ValueError
        With ``backend="cpp"`` when the compiled step cannot run this controller.
    """
    want = ctrl.cfg.backend
    detach(ctrl)
    if want == "python":
        return
    ext, reason = extension()
    if ext is not None:
        reason = unsupported(ctrl)
    if reason is None and want == "auto" and disabled():
        return  # asked for: no warning
    if reason is not None:
        if want == "cpp":
            raise ValueError(f"backend='cpp': {reason}")
        if reason not in _warned:
            _warned.add(reason)
            logger.warning("%s: backend 'auto' uses the Python step: %s", ctrl.name, reason)
        return
    hp = ext.Hotpath(spec(ctrl))
    ctrl._hotpath = hp
    ctrl._step = hp.core
    ctrl.prepare = hp.prepare
    bind_step(ctrl)
    ctrl.backend = "cpp"


def bind_step(ctrl) -> None:
    """Instance attributes shadow the methods: one C++ call per step, no Python frame —
    unless the controller compensates timing, whose predictor and lag inverse are outside
    the compiled step, or an observer filters the measurement, or the sensors' noise is
    being estimated: then ``Controller.step`` wraps the C++ core. No-op without a hot path."""
    hp = getattr(ctrl, "_hotpath", None)
    if hp is None:
        return
    est = getattr(ctrl, "noise_estimator", None)
    if (ctrl.timing is None and getattr(ctrl, "observer", None) is None
            and (est is None or not est.active)):
        ctrl.step = hp.step
    else:
        ctrl.__dict__.pop("step", None)


def detach(ctrl) -> None:
    """Back to the Python step."""
    for name in ("step", "_step", "prepare"):
        ctrl.__dict__.pop(name, None)
    ctrl._hotpath = None
    ctrl.backend = "python"


def _f(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=float)


def spec(ctrl) -> dict:
    """Everything the C++ step reads, from a controller just reset: sizes, the certified
    quantities of ``_build``, the QP's weights and settings, the estimator's constants and
    state, and the arrays it writes in place (model table, plan, diagnostics, estimate)."""
    from .controller import Controller

    s, n, nx, Np = ctrl.cfg, ctrl.nv, ctrl.nx, ctrl.Np
    tab, qp, g, term, tube, inertial = (ctrl.table, ctrl.qp, ctrl.gain, ctrl.terminal,
                                        ctrl.tube, ctrl.inertial)
    qs = qp.settings
    nr = ctrl._row_map.shape[0]
    cols = [] if tab.cols is None else [int(c) for c in tab.cols]
    d = {
        "n": n, "nq": ctrl.nq, "Np": Np, "nr": nr, "Ts": ctrl.Ts, "t0": ctrl.t0,
        "inertial": inertial is not None, "adapt": bool(ctrl._adapt_ids),
        "has_bias": bool(inertial is not None and inertial.has_bias),
        "tube": tube is not None, "terminal": term is not None,
        "soft_constraints": bool(s.soft_constraints), "screening": bool(qp.screening),
        "refresh_tol": float(s.refresh_tol), "row_tol": float(qp.row_tol),
        "soft_penalty": float(qs.soft_penalty), "bias_term": _f(ctrl.bias_term),
        "adapt_ids": list(ctrl._adapt_ids),
        "table_cols": cols, "table_joints": sorted({c // 10 + 1 for c in cols}),
        "table_block": int(tab.block),
        "tau_max": _f(ctrl.tau_max), "a_bar": _f(ctrl.a_bar), "a_eff_cert": _f(ctrl.a_eff_cert),
        "eps": _f(ctrl.eps), "delta_A_cert": _f(ctrl.delta_A_cert),
        "delta_B_cert": _f(ctrl.delta_B_cert), "hN": _f(ctrl.hx[Np]), "x_lo": _f(ctrl.x_lo),
        "x_hi": _f(ctrl.x_hi), "d_cap": _f(ctrl._d_cap), "brake_c": _f(ctrl.brake_c),
        "beta": _f(term.beta if term is not None else np.zeros(nx)),
        "extent": _f(term.extent if term is not None else np.zeros(nx)),
        "soft_scale": _f(ctrl._soft_scale),
        "plausible_lo": _f(ctrl._plausible_lo), "plausible_hi": _f(ctrl._plausible_hi),
        "Av_target": _f(g.Av_target), "A_bar": _f(g.A_bar),
        "V2": _f(g.V[::n, ::n]), "V2_inv": _f(g.V_inv[::n, ::n]),
        "rows_lo": _f(ctrl._rows_lo), "rows_hi": _f(ctrl._rows_hi),
        "braking_rows": nr > nx,
        "Qstack": _f(qp.Qstack.reshape(Np * nx, nx)), "Rs": _f(qp.Rbar[:n, :n]),
        "eps_abs": float(qs.eps_abs), "eps_rel": float(qs.eps_rel),
        "eps_infeasible": float(qs.eps_infeasible), "max_iter": int(qs.max_iter),
        "max_iter_in": int(qs.max_iter_in), "verbose": bool(qs.verbose),
        "max_iter_after_failure": int(qs.max_iter_after_failure),
        "failure_memory": int(qs.failure_memory), "max_iter_soft": int(qs.max_iter_soft),
        "unconstrained_first": bool(qs.unconstrained_first),
        # Python objects and the arrays written in place
        "controller": ctrl, "table": tab, "model": ctrl.model,
        "controller_step": Controller.step, "ndarray_type": np.ndarray,
        "tau_template": np.zeros(n), "last_tau": np.zeros(n), "last_q": np.zeros(ctrl.nq),
        "last_x": np.zeros(nx), "stale": np.zeros(n, dtype=bool),
        "demand": np.zeros(n), "last_dU": ctrl.last_dU, "plan_E": ctrl._plan_E,
        "plan_end": ctrl._plan_end, "accel_residual": ctrl.last_accel_residual,
        "timings": ctrl.timings,
    }
    dw = ctrl.detuned_weights
    d["detune"] = dw is not None and not ctrl.detuned  # built at reset(): not yet tripped
    if d["detune"]:
        d["detuned_Rs"], d["detuned_H"] = _f(dw[0] * qp._scale), _f(dw[1] * qp._scale)
    # the bias term of the terminal check in _check_row: bias_term if an estimator runs
    d["bias_term_check"] = d["bias_term"] * (inertial is not None)
    if tube is not None:
        lam_L = np.linalg.matrix_power(np.diag(g.poles), tube.L)
        d.update(tube_alpha=_f(tube.T[:, 0, 0]), tube_beta=_f(tube.T[:, n, 0]),
                 tube_tail=_f(np.abs(lam_L @ g.V_inv @ g.B_tilde) @ tube.a_bar),
                 tube_lam=float(tube.lam))
    else:
        d.update(tube_alpha=np.zeros(0), tube_beta=np.zeros(0), tube_tail=np.zeros(nx),
                 tube_lam=0.0)
    d["pi_scale"] = _f(ctrl._pi_scale) if ctrl._adapt_ids else np.zeros(0)
    d["pi0"] = _f(inertial.pi0) if ctrl._adapt_ids else np.zeros(0)
    if inertial is not None and inertial.has_bias:
        tau = (1.0 - np.exp(-inertial.bias_bandwidth * ctrl._bias_dt)) / inertial.bias_bandwidth
        d["bias_tau"], d["bias_tau2"] = _f(tau), _f(0.5 * tau * tau)
    else:
        d["bias_tau"] = d["bias_tau2"] = np.zeros(Np)
    if inertial is not None:
        d.update(_estimator_spec(inertial, ctrl.Ts))
    return d


def _estimator_spec(est, Ts: float) -> dict:
    """The constants and the state of an :class:`InertialEstimator` (the state arrays are
    written in place by the C++ step)."""
    from .inertial_estimator import FLOOR_RATIO, GUARD_REVERSALS, GUARD_SWING, PayloadBlock

    block = est.block
    if est.last_residual.base is not None or not est.last_residual.flags.writeable:
        est.last_residual = est.last_residual.copy()
    d = {
        "inertial_obj": est, "nominal_model": est.model,
        "est_p": int(est.p), "est_order": int(est.bias_order),
        "est_hold_steps": max(1, round(est.change_hold / est.Ts)),
        "est_block": 0 if block is None else (1 if isinstance(block, PayloadBlock) else 2),
        "est_forget_slow": float(est._forget_slow), "est_forget_fast": float(est._forget_fast),
        "est_change_ratio": float(est.change_ratio), "est_change_reset": bool(est.change_reset),
        "est_floor_ratio": FLOOR_RATIO, "est_a_fast": float(est._a_fast),
        "est_a_slow": float(est._a_slow),
        "est_cols": [int(c) for c in est.cols], "est_rest": [int(c) for c in est.rest],
        "est_pi_all0": _f(est.pi_all0), "est_R_diag": _f(np.diag(est.R)),
        "est_p0_diag": _f(est._p0_diag), "est_bias_bound": _f(est.bias_bound),
        "est_F": _f(est._F), "est_L": _f(est._L),
        "est_theta": est.theta, "est_P": est.P, "est_bstate": est._bstate, "est_pi": est._pi,
        "est_dpi": _f(est._dpi), "est_last_residual": est.last_residual,
        "est_e_fast": float(est._e_fast), "est_e_slow": float(est._e_slow),
        "est_updates": int(est.updates), "est_changes": int(est.changes),
        "est_hold": int(est._hold),
        "est_guard": bool(est.bias_guard), "est_guard_steps": int(est._guard_steps),
        "est_guard_a": float(est._guard_a), "est_guard_swing2": GUARD_SWING**2,
        "est_guard_unit": _f(est.guard_unit), "est_guard_gap": int(est._guard_gap),
        "est_guard_reversals": GUARD_REVERSALS,
        "est_guard_state": est._guard, "est_tripped_at": int(est.guard_tripped_at),
    }
    if isinstance(block, PayloadBlock):
        d["est_map"], d["est_pi_nominal"] = _f(block.map), _f(block.pi_nominal)
    elif block is not None:
        d["est_m_ref"] = _f([b.m_ref for b in block.bodies])
        d["est_length"] = _f([b.length for b in block.bodies])
        d["est_J_to_pi"] = _f(block.bodies[0]._J_to_pi)
        d["est_std"], d["est_lo"], d["est_hi"] = _f(block.std), _f(block._lo), _f(block._hi)
    return d
