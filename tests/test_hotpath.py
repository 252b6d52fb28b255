"""The compiled hot path (``aprmpc._hotpath``) against the Python step it replaces.

Tolerance. The two paths compute the same numbers in the same order up to rounding: the
model-table rows, the condensed QP and the estimator agree to ~1e-15 relative (checked on
random problems below). The QP solutions do not agree that closely, and cannot: the Python
path calls the proxsuite wheel's module (built by GCC 14 with AVX-512 on this machine), the
C++ path ProxQP's headers compiled into the extension (GCC 12, baseline x86-64); on identical
QP data the two return solutions that differ by up to ~2.4e-10 (objective-scaled δu), since
ProxQP stops at ``eps_abs = 1e-6`` where its iterates still carry the rounding of each build.
Closed loop, the torques of the two paths then differ by at most 3e-11 of the step's torque
scale over every arm and scenario here (5e-9 N·m of a 500 N·m command at Np = 40), with the
same QP status and iteration count at every step (the steps the unconstrained minimiser
answers, most of them, are solved exactly on both and agree to round-off); the tests hold
them to ``|Δτ|∞ ≤ 1e-10 · max(1 N·m, |τ|∞)`` at every step.

The extension must be built: the first test fails without it unless ``APRMPC_ALLOW_NO_HOTPATH=1``
(for a platform that cannot build it), which skips the tests that need it.
"""

from __future__ import annotations

import gc
import logging
import os
import weakref

import numpy as np
import pytest
from _factories import elastic_config, random_stages

import aprmpc
from aprmpc.control import hotpath
from aprmpc.control.condensed_qp import CondensedQP, QPSettings
from aprmpc.control.mpc import QP_FALLBACK
from aprmpc.exceptions import DimensionError, NonFiniteError, TimeOrderError
from aprmpc.model.discretize import ZOHDiscretizer

TS = 0.01
RTOL = 1e-10  #: |Δτ|∞ / max(1 N·m, |τ|∞) allowed at every step (module docstring)
ALLOW_MISSING = os.environ.get("APRMPC_ALLOW_NO_HOTPATH", "") == "1"


def test_the_compiled_step_is_built_and_used():
    """The install built ``aprmpc._hotpath`` against this environment's pin and proxsuite,
    and a default APRMPC runs on it (``backend='auto'``)."""
    ext, reason = hotpath.extension()
    if ext is None and ALLOW_MISSING:
        pytest.skip(f"APRMPC_ALLOW_NO_HOTPATH=1: {reason}")
    assert ext is not None, reason
    import pinocchio
    import proxsuite

    assert (ext.PIN_VERSION, ext.PROXSUITE_VERSION) == (pinocchio.__version__,
                                                        proxsuite.__version__)
    robot = aprmpc.load_robot("three_link")
    ctrl = aprmpc.APRMPC(robot, aprmpc.default_reference(robot), TS)
    assert ctrl.backend == "cpp" and ctrl._hotpath is not None


@pytest.fixture(scope="module")
def ext():
    module, reason = hotpath.extension()
    if module is None:
        if ALLOW_MISSING:
            pytest.skip(reason)
        pytest.fail(reason)
    return module


@pytest.fixture(scope="module")
def arms():
    return {}


def _arm(arms, name):
    if name not in arms:
        arms[name] = aprmpc.load_robot(name)
    return arms[name]


# ------------------------------------------------------------------------------ closed loop
def _closed_loop(robot, backend, scenario, duration, reference=None, prepared=False,
                 **settings):
    """``scenario``: a scenario's name, or a PlantConfig."""
    ref = reference or aprmpc.default_reference(robot)
    ctrl = aprmpc.APRMPC(robot, ref, TS, backend=backend, **settings)
    assert ctrl.backend == backend
    config = (scenario if isinstance(scenario, aprmpc.PlantConfig)
              else aprmpc.make_scenario(scenario, robot, seed=0).config)
    plant = aprmpc.Plant(robot, config)
    x = plant.reset(np.concatenate([ref(0.0)[0], np.zeros(robot.nv)]), 0.0)
    taus, info, logs = [], [], []
    for k in range(round(duration / TS)):
        tau = ctrl.step(k * TS, x)
        i = ctrl.info
        taus.append(tau)
        info.append((i.qp_status, i.qp_iter, i.fallback, i.terminal, i.w_exit))
        logs.append(ctrl.log_fields())
        x = plant.step(tau, TS)
        if prepared:
            ctrl.prepare()
    return np.array(taus), info, logs, ctrl


def _assert_same_run(robot, scenario, duration, reference=None, **settings):
    """Both backends on the same closed loop: the same torques (RTOL), QP statuses,
    iterations, flags, counters, rows computed, logged fields and plan."""
    tp, ip, lp, cp = _closed_loop(robot, "python", scenario, duration, reference, **settings)
    tc, ic, lc, cc = _closed_loop(robot, "cpp", scenario, duration, reference, **settings)
    scale = np.maximum(1.0, np.abs(tp).max(axis=1))
    worst = float(np.max(np.abs(tp - tc).max(axis=1) / scale))
    assert worst <= RTOL, f"torques differ by {worst:.2e} of their scale"
    # statuses and flags exactly; iterations exactly, except on a step that fell back (a
    # solve stopped by max_iter: its count depends on round-off, and the certification's
    # rows come from C++ on one backend and from Python on the other)
    assert [(s, f, t, w) for s, _, f, t, w in ip] == [(s, f, t, w) for s, _, f, t, w in ic]
    for a, b in zip(ip, ic, strict=True):
        assert a[1] == b[1] or (a[2] and abs(a[1] - b[1]) <= 2), (a, b)
    for name in ("fallbacks", "relaxations", "soft_solves", "w_exits",
                 "certificate_violations"):
        assert getattr(cp, name) == getattr(cc, name), name
    assert cp.table.computed == cc.table.computed
    for a, b in zip(lp, lc, strict=True):
        assert a.keys() == b.keys()
        for key in a:
            np.testing.assert_allclose(b[key], a[key], rtol=1e-6, atol=1e-9, err_msg=key)
    if not cp.info.fallback:
        np.testing.assert_allclose(cc.predicted_states(), cp.predicted_states(), rtol=0,
                                   atol=1e-7)
    return cp, cc


@pytest.mark.parametrize("name", list(aprmpc.KNOWN_ROBOTS))
def test_every_arm_steps_the_same_on_both_backends(ext, arms, name):
    """Every named arm, nominal plant, its default reference."""
    _assert_same_run(_arm(arms, name), "nominal", 0.6)


@pytest.mark.parametrize("estimator", ["physical", "bias"])
def test_the_bias_guard_trips_at_the_same_step_on_both_backends(ext, arms, estimator):
    """An elastic UR5 whose bias rings: the guard trips (within 1 s) at the same update on
    both backends, both swap in the detuned weights (``guard_detune``), and the runs agree
    before and after it."""
    arm = "ur5"
    robot = _arm(arms, arm)
    cfg = elastic_config(robot, 30.5, 0.4, 0.72)
    # a ringing loop solves soft QPs whose iteration counts depend on round-off: torques,
    # statuses and flags are compared, not the counts (_assert_same_run compares them)
    tp, ip, lp, cp = _closed_loop(robot, "python", cfg, 2.0, estimator=estimator)
    tc, ic, lc, cc = _closed_loop(robot, "cpp", cfg, 2.0, estimator=estimator)
    scale = np.maximum(1.0, np.abs(tp).max(axis=1))
    assert float(np.max(np.abs(tp - tc).max(axis=1) / scale)) <= RTOL
    assert [(s, f, t, w) for s, _, f, t, w in ip] == [(s, f, t, w) for s, _, f, t, w in ic]
    assert [g["bias_on"] for g in lp] == [g["bias_on"] for g in lc]
    assert 0 < cp.inertial.guard_tripped_at < 200
    assert cc.inertial.guard_tripped_at == cp.inertial.guard_tripped_at
    assert cp.detuned and cc.detuned
    np.testing.assert_array_equal(cc.inertial.bias, 0.0)


@pytest.mark.parametrize(("name", "scenario", "duration", "settings"), [
    ("three_link", "peer_task", 1.0, {}),
    ("three_link", "disturbed", 1.0, {"Np": 5}),
    ("three_link", "payload_pickup", 3.5, {}),
    ("three_link", "payload_pickup", 3.5, {"Np": 40}),
    ("three_link", "payload_pickup", 3.5, {"adapt": "payload_com"}),
    ("three_link", "payload_pickup", 3.5, {"change_reset": True}),
    ("ur5", "payload_release", 6.0, {"change_reset": True, "adapt": "payload_com"}),
    ("three_link", "disturbed", 1.0, {"adapt": "all"}),
    ("three_link", "disturbed", 1.0, {"estimator": "bias"}),
    ("three_link", "disturbed", 1.0, {"estimator": "none"}),
    ("ur5", "peer_task", 1.0, {}),
    ("ur5", "nominal", 1.0, {"Np": 40}),
    ("ur5", "payload_pickup", 3.5, {"adapt": "last"}),
    ("panda", "disturbed", 1.0, {}),
    ("panda", "disturbed", 1.0, {"Np": 5, "estimator": "bias"}),
    ("panda", "payload_pickup", 3.5, {}),
    ("panda", "peer_task", 1.0, {"estimator": "none"}),
])
def test_scenarios_horizons_and_estimators_step_the_same(ext, arms, name, scenario, duration,
                                                         settings):
    """Scenarios (payload pick-up: the inertial estimate moves, model rows are refreshed),
    horizons 5 / 10 / 40, the estimators, payload / link blocks."""
    cp, _ = _assert_same_run(_arm(arms, name), scenario, duration, **settings)
    if scenario == "payload_pickup":
        # the estimate was written into the model and the horizon's rows recomputed
        assert cp.table.computed > round(duration / TS) + cp.Np
    if settings.get("change_reset"):
        assert cp.inertial.changes >= 1  # the reset was exercised


@pytest.mark.parametrize(("name", "scenario", "duration", "settings"), [
    ("three_link", "peer_task", 1.0, {}),
    ("three_link", "payload_pickup", 3.5, {}),
    ("ur5", "disturbed", 1.0, {"Np": 20}),
    ("panda", "payload_pickup", 3.5, {}),
    ("panda", "disturbed", 1.0, {"estimator": "bias"}),
])
@pytest.mark.parametrize("backend", ["python", "cpp"])
def test_prepare_between_steps_changes_no_torque(ext, arms, backend, name, scenario, duration,
                                                 settings):
    """``Controller.prepare()`` between steps (the next window's rows and, compiled, its
    condensed matrices, before its measurement) leaves every torque, status and iteration
    of the compiled step bit for bit as without it. The compiled step used the prepared
    matrices at most steps, and condensed in full where the inertial estimate's refresh
    recomputed rows of the window (payload pick-up): stale matrices there would change the
    torques. The Python step's only preparation is its rows; two of its runs in one process
    agree to ~1e-11 of the torque scale, not bit for bit (a second run without preparation
    differs as much), so it is held to the backends' RTOL."""
    robot = _arm(arms, name)
    t0, i0, _, c0 = _closed_loop(robot, backend, scenario, duration, **settings)
    t1, i1, _, c1 = _closed_loop(robot, backend, scenario, duration, prepared=True, **settings)
    if backend == "cpp":
        assert np.array_equal(t0, t1)
        assert i0 == i1
    else:
        scale = np.maximum(1.0, np.abs(t0).max(axis=1))
        assert float(np.max(np.abs(t0 - t1).max(axis=1) / scale)) <= RTOL
        assert [s for s, *_ in i0] == [s for s, *_ in i1]
    # the same rows, plus those the preparation after the last step computed
    assert c0.table.computed <= c1.table.computed <= c0.table.computed + c1.Np + 1
    if backend == "cpp":
        steps = round(duration / TS)
        used = c1._hotpath.prepared_steps
        assert c0._hotpath.prepared_steps == 0
        assert 0.8 * steps <= used <= steps - 1, used  # not the first step
        if scenario == "payload_pickup":
            assert c1.table.computed > steps + c1.Np  # refreshes happened ...
            assert used < steps - 1  # ... and those steps condensed in full


@pytest.mark.parametrize("name", list(aprmpc.KNOWN_ROBOTS))
def test_prepare_changes_no_torque_on_every_arm(ext, arms, name):
    """The compiled step with ``prepare()`` between steps, on every named arm (disturbed
    plant): the same torques and statuses bit for bit, prepared matrices used from the
    second step on (unless a refresh recomputed rows)."""
    robot = _arm(arms, name)
    t0, i0, _, _ = _closed_loop(robot, "cpp", "disturbed", 1.0)
    t1, i1, _, c1 = _closed_loop(robot, "cpp", "disturbed", 1.0, prepared=True)
    assert np.array_equal(t0, t1) and i0 == i1
    assert c1._hotpath.prepared_steps >= 0.9 * round(1.0 / TS)


def test_state_constraints_active_step_the_same(ext, arms):
    """Joint 3's reference runs past its limit (2.6 rad against 2.4), unprojected: the
    screened QP's solution leaves state rows and the full QP is solved at many steps."""
    robot = _arm(arms, "three_link")
    ref = aprmpc.MultiSine([0.5, 0.3, 2.6], [1.5, 1.2, 0.9])
    _assert_same_run(robot, "disturbed", 4.0, ref, reference_projection=False)
    full = 0
    ctrl = aprmpc.APRMPC(robot, ref, TS, backend="python", reference_projection=False)
    plant = aprmpc.Plant(robot)
    x = plant.reset(np.concatenate([ref(0.0)[0], np.zeros(3)]))
    for k in range(300):
        x = plant.step(ctrl.step(k * TS, x), TS)
        full += ctrl.qp.used_full
    assert full > 20


def test_forced_fallback_steps_the_same(ext, arms):
    """A QP that cannot converge (one iteration, eps 1e-15): every step falls back to the
    shifted plan / terminal law, on both backends alike."""
    cp, cc = _assert_same_run(_arm(arms, "three_link"), "disturbed", 1.0,
                              qp=QPSettings(max_iter=1, eps_abs=1e-15,
                                              unconstrained_first=False))
    assert cc.fallbacks == cp.fallbacks == 100 and cc.info.qp_status == QP_FALLBACK


# ------------------------------------------------------------------------------ sub-kernels
def _random_linearisation(rng, n, scale):
    Aq = scale * rng.standard_normal((n, n))
    Av = 0.1 * scale * rng.standard_normal((n, n))
    L = rng.standard_normal((n, n))
    Minv = L @ L.T + n * np.eye(n)
    c = np.concatenate([np.zeros(n), rng.standard_normal(n)])
    return Aq, Av, Minv, c


@pytest.mark.parametrize("n", [1, 3, 6, 7])
@pytest.mark.parametrize("scale", [1e-2, 1.0, 1e2, 1e4])
def test_zoh_matches_the_python_discretiser(ext, n, scale):
    """Random linearisations of the arm structure [[0, I], [A_q, A_v]] (‖A_l Ts‖ up to
    ~10: several doublings, e^{A_l Ts} up to 1e11), Ts = 0.01: A, B, d agree to 1e-11 of
    their largest entry (seen: 7e-13 at the largest scale, 1e-15 below)."""
    rng = np.random.default_rng(n * 1000 + int(np.log10(scale) + 10))
    zoh = ZOHDiscretizer(2 * n, n, TS)
    for _ in range(5):
        Aq, Av, Minv, c = _random_linearisation(rng, n, scale)
        A_l = np.block([[np.zeros((n, n)), np.eye(n)], [Aq, Av]])
        B_l = np.vstack([np.zeros((n, n)), Minv])
        A, B, d = (x.copy() for x in zoh(A_l, B_l, c))
        A2, B2, d2 = ext.zoh(Aq, Av, Minv, c, TS)
        for ref, got in ((A, A2), (B, B2), (d, d2)):
            np.testing.assert_allclose(got, ref, rtol=0, atol=1e-11 * np.abs(ref).max())


@pytest.mark.parametrize(("n", "Np"), [(1, 1), (3, 5), (3, 10), (6, 10), (7, 40)])
@pytest.mark.parametrize("braking", [False, True])
def test_condensing_matches_the_python_qp(ext, n, Np, braking):
    """Random stage models: the Hessian, gradient, G, free response, terminal rows and
    the state rows (with the braking rows v + c q) of CondensedQP.condense, to 1e-12."""
    rng = np.random.default_rng(10 * n + Np)
    nx = 2 * n
    A, B, D, e0, Q, R = random_stages(rng, n, Np)
    M = rng.standard_normal((nx, nx))
    H = M @ M.T + np.eye(nx)
    V2_inv = rng.standard_normal((2, 2))
    V_inv = np.kron(V2_inv, np.eye(n))
    c = rng.uniform(0.0, 50.0, n) * (rng.uniform(size=n) > 0.3) if braking else None
    row_map = (np.vstack([np.eye(nx), np.hstack([np.diag(c), np.eye(n)])]) if braking
               else None)
    qp = CondensedQP(nx, n, Np, Q, R, QPSettings(), row_map)
    qp.set_terminal_weight(H)
    qp.condense(A, B, D, e0, V_inv)
    out = ext.condense(A, B, D, e0, qp.Qstack.reshape(Np * nx, nx), qp.Rbar[:n, :n],
                       V2_inv, c)
    for key, ref in (("H", qp.H), ("g", qp.g), ("G", qp.G), ("E_free", qp.E_free),
                     ("C_term", qp.C_term), ("C_rows", qp.C_rows), ("E_rows", qp.E_rows)):
        got = out[key].reshape(np.shape(ref))
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * max(np.abs(ref).max(), 1e-300),
                                   err_msg=key)


@pytest.mark.parametrize("name", list(aprmpc.KNOWN_ROBOTS))
def test_model_table_rows_match_the_python_rows(ext, arms, name):
    """Rows of a random multi-sine reference inside the limits, with the payload block's
    regressor columns: every array of ModelTable._compute (RNEA, regressor, ABA
    derivatives, ZOH, D, K, v_term, D', certificate, tightening) and term_ok, to 1e-12 of
    each array's scale; the certificate counter moves alike."""
    robot = _arm(arms, name)
    rng = np.random.default_rng(len(name))
    n = robot.nv
    half = 0.3 * np.minimum(robot.q_home - robot.q_min, robot.q_max - robot.q_home)
    ref = aprmpc.MultiSine(rng.uniform(0.2, 1.0, (n, 2)) * half[:, None] / 2,
                           rng.uniform(0.5, 2.0, (n, 2)), offset=robot.q_home)
    ctrl = aprmpc.APRMPC(robot, ref, TS, backend="cpp")
    tab, hp = ctrl.table, ctrl._hotpath
    # the certification at reset filled the table by the C++ row kernel too
    assert tab.kernel is not None
    assert aprmpc.APRMPC(robot, ref, TS, backend="python").table.kernel is None
    keys = ("u", "tau_rest", "Y", "A", "B", "D", "K", "v_term", "D_res", "delta_A",
            "delta_B", "a_eff", "Minv", "u_tight")
    tab.ensure(0)
    for m in rng.integers(0, 60, 8):
        tab.ensure(int(m))
        r = int(m) - tab.base
        v0 = ctrl.certificate_violations
        hp.compute_row(int(m))
        got = {k: getattr(tab, k)[r].copy() for k in keys}
        ok_cpp, v1 = bool(tab.term_ok[r]), ctrl.certificate_violations
        kernel, tab.kernel = tab.kernel, None  # the Python row, not the C++ TableRows
        tab._compute(int(m))
        tab.kernel = kernel
        # D and D' are small differences of states: their rounding is that of |x_r|; the
        # terminal law's v_term is a small difference of torques: its rounding is that of |u|
        xr_scale = np.abs(tab.xr[r : r + 2]).max()
        # and delta_A, delta_B (sensitivities of A and B) are differences of A's and B's
        floor = {"D": xr_scale, "D_res": xr_scale, "v_term": np.abs(tab.u[r]).max(),
                 "delta_A": np.abs(tab.A[r]).max(), "delta_B": np.abs(tab.B[r]).max()}
        for k in keys:
            ref_k = getattr(tab, k)[r]
            scale = max(np.abs(ref_k).max(), floor.get(k, 1e-300))
            np.testing.assert_allclose(got[k], ref_k, rtol=0, atol=1e-12 * scale, err_msg=k)
        assert ok_cpp == bool(tab.term_ok[r])
        assert v1 - v0 == ctrl.certificate_violations - v1


@pytest.mark.parametrize(("name", "adapt"), [("three_link", "payload"), ("ur5", "last"),
                                            ("panda", "payload"), ("xarm7", "all")])
def test_table_row_kernel_matches_the_python_rows(ext, arms, name, adapt):
    """ModelTable._compute through the C++ row kernel (what certifies a controller whose
    backend is not "python") equals the Python row, regressor columns included."""
    robot = _arm(arms, name)
    ref = aprmpc.default_reference(robot)
    ctrl = aprmpc.APRMPC(robot, ref, TS, backend="python", adapt=adapt)
    tab = ctrl.table
    assert tab.kernel is None
    kernel = hotpath.row_kernel("auto", ctrl.model, ctrl.gain, TS, ctrl.a_bar, tab.cols)
    assert kernel is not None
    keys = ("u", "tau_rest", "Y", "A", "B", "D", "K", "v_term", "D_res", "delta_A",
            "delta_B", "a_eff", "Minv", "u_tight")
    tab.ensure(0)
    for m in range(0, 40, 7):
        tab.ensure(m)
        r = m - tab.base
        tab._compute(m)
        want = {k: getattr(tab, k)[r].copy() for k in keys}
        tab.kernel = kernel
        tab._compute(m)
        tab.kernel = None
        # the floors of test_model_table_rows_match_the_python_rows (small differences), and
        # tau_rest = u - Y pi is one when every body adapts
        xr_scale = np.abs(tab.xr[r : r + 2]).max()
        floor = {"D": xr_scale, "D_res": xr_scale, "v_term": np.abs(tab.u[r]).max(),
                 "tau_rest": np.abs(tab.u[r]).max(),
                 "delta_A": np.abs(tab.A[r]).max(), "delta_B": np.abs(tab.B[r]).max()}
        for k in keys:
            scale = max(np.abs(want[k]).max(), floor.get(k, 1e-300))
            np.testing.assert_allclose(getattr(tab, k)[r], want[k], rtol=0, atol=1e-12 * scale,
                                       err_msg=k)


@pytest.mark.parametrize(("name", "settings"), [
    ("three_link", {}), ("three_link", {"adapt": "payload_com"}),
    ("three_link", {"adapt": "all"}), ("ur5", {"adapt": "last"}),
    ("panda", {"estimator": "bias", "bias_order": 3}), ("panda", {"bias_order": 1}),
])
def test_estimator_updates_match_the_python_estimator(ext, arms, name, settings):
    """200 random samples, with a jump of the torque half way (change detection, short
    memory): θ, P, π, the bias state, the residual and the counters of the C++ estimator
    follow InertialEstimator.update to 1e-10 relative."""
    robot = _arm(arms, name)
    ref = aprmpc.default_reference(robot)
    cpp = aprmpc.APRMPC(robot, ref, TS, backend="cpp", **settings)
    py = aprmpc.APRMPC(robot, ref, TS, backend="python", **settings).inertial
    rng = np.random.default_rng(7)
    n = robot.nv
    x = np.concatenate([robot.q_home, np.zeros(n)])
    for k in range(200):
        x1 = x + np.concatenate([TS * x[n:], 0.05 * rng.standard_normal(n)])
        tau = robot.gravity(x1[:n]) + rng.standard_normal(n) + (300.0 if k > 100 else 0.0)
        py.update(x, x1, tau)
        cpp._hotpath.estimator_update(x, x1, tau)
        est = cpp.inertial
        for ref_v, got in ((py.theta, est.theta), (py.P, est.P), (py.pi, est.pi),
                           (py._bstate, est._bstate), (py.last_residual, est.last_residual)):
            np.testing.assert_allclose(got, ref_v, rtol=1e-10,
                                       atol=1e-10 * max(np.abs(ref_v).max(initial=0.0), 1e-12))
        assert (est.updates, est.changes) == (py.updates, py.changes)
        x = x1
    if settings.get("estimator") != "bias":  # the bias filter alone detects no change
        assert py.changes >= 1


@pytest.mark.parametrize("name", ["xarm7", "so100"])
def test_the_guard_rules_match_the_python_estimator(ext, arms, name):
    """A residual ringing at 8 Hz through ±3 of each joint's reversal ends ``±guard_unit``
    (the inertia's on these light arms, below the bias bound) plus noise: the C++
    estimator's guard state (swing average and excess, the last end, the samples since,
    the reversals) follows InertialEstimator's at every update, and both trip at the same
    update by the reversal rule. (An elastic xArm7 in closed loop is not compared: one of
    its hard QPs takes ~1100 ProxQP iterations, which the two builds stop at points up to
    2e-6 of the torque apart, varying from run to run.)"""
    from aprmpc.control.inertial_estimator import GUARD_REVERSALS

    robot = _arm(arms, name)
    ref = aprmpc.default_reference(robot)
    cpp = aprmpc.APRMPC(robot, ref, TS, backend="cpp")
    py = aprmpc.APRMPC(robot, ref, TS, backend="python").inertial
    assert np.any(py.guard_unit < py.bias_bound)
    rng = np.random.default_rng(3)
    n = robot.nv
    x = np.concatenate([robot.q_home, np.zeros(n)])
    g = robot.gravity(robot.q_home)
    for k in range(100):
        ring = 3.0 * py.guard_unit * np.sign(np.sin(2 * np.pi * 8.0 * k * TS + 0.3))
        tau = g + ring + 0.1 * py.guard_unit * rng.standard_normal(n)
        py.update(x, x, tau)
        cpp._hotpath.estimator_update(x, x, tau)
        est = cpp.inertial
        np.testing.assert_allclose(est._guard, py._guard, rtol=1e-10, atol=1e-10, err_msg=k)
        np.testing.assert_allclose(est._bstate, py._bstate, rtol=1e-10,
                                   atol=1e-10 * np.abs(py._bstate).max(initial=1e-12))
        assert est.guard_tripped_at == py.guard_tripped_at
    assert 0 < py.guard_tripped_at < 40
    assert py._guard[5].max() >= GUARD_REVERSALS


# ------------------------------------------------------------------------------ behaviour
def test_unusual_calls_behave_as_on_the_python_path(ext, arms):
    """What Controller.step does with odd calls (an int t, a list x, a repeated t, NaN
    and implausible measurements, wrong shapes, an earlier or off-grid t) is the same with
    the compiled step, which hands them to the Python method."""
    robot = _arm(arms, "three_link")
    ref = aprmpc.default_reference(robot)
    x0 = np.concatenate([ref(0.0)[0], np.zeros(3)])
    calls = [(0, list(x0)), (TS, x0), (TS, x0), (2 * TS, np.full(6, np.nan)),
             (3 * TS, x0 + 100.0), (4 * TS, x0.astype(np.float32)), (5 * TS, x0[::1].copy()),
             (6 * TS, np.concatenate([x0, x0])[::2])]
    results = {}
    for backend in ("python", "cpp"):
        ctrl = aprmpc.APRMPC(robot, ref, TS, backend=backend)
        out = []
        for t, x in calls:
            tau = ctrl.step(t, x)
            i = ctrl.info
            out.append((tau, i.repeated, i.measurement_rejected, i.output_rejected,
                        i.qp_status))
        for bad_t, bad_x, exc in ((TS, x0, TimeOrderError), (7.5 * TS, x0, ValueError),
                                  (np.nan, x0, NonFiniteError), (8 * TS, x0[:3], DimensionError),
                                  (8 * TS, np.zeros(6, complex), TypeError)):
            with pytest.raises(exc):
                ctrl.step(bad_t, bad_x)
        results[backend] = out
    for (ta, *fa), (tb, *fb) in zip(results["python"], results["cpp"], strict=True):
        assert fa == fb
        np.testing.assert_allclose(tb, ta, rtol=RTOL, atol=RTOL)


def test_reset_repeats_the_run_exactly(ext, arms):
    """reset() binds a fresh C++ step: a second run is bitwise the first."""
    robot = _arm(arms, "three_link")
    ref = aprmpc.default_reference(robot)
    ctrl = aprmpc.APRMPC(robot, ref, TS, backend="cpp")
    runs = []
    for _ in range(2):
        ctrl.reset()
        plant = aprmpc.Plant(robot, aprmpc.make_scenario("disturbed", robot).config)
        x = plant.reset(np.concatenate([ref(0.0)[0], np.zeros(3)]))
        taus = []
        for k in range(60):
            taus.append(ctrl.step(k * TS, x))
            x = plant.step(taus[-1], TS)
        runs.append(np.array(taus))
    assert runs[0].tobytes() == runs[1].tobytes()


def test_backend_setting_is_checked_and_honoured(ext, arms, caplog):
    """'python' and 'cpp' are honoured; the paper's estimator is not compiled: 'auto'
    takes the Python step with one warning, 'cpp' refuses; other values are refused."""
    robot = _arm(arms, "three_link")
    ref = aprmpc.default_reference(robot)
    assert aprmpc.APRMPC(robot, ref, TS, backend="python").backend == "python"
    assert aprmpc.APRMPC(robot, ref, TS, backend="cpp").backend == "cpp"
    with pytest.raises(ValueError, match="backend"):
        aprmpc.APRMPC(robot, ref, TS, backend="fortran")
    with pytest.raises(ValueError, match=r"backend='cpp'.*paper"):
        aprmpc.APRMPC(robot, ref, TS, backend="cpp", estimator="paper")
    hotpath._warned.clear()
    with caplog.at_level(logging.WARNING, logger="aprmpc.control.hotpath"):
        for _ in range(2):
            assert aprmpc.APRMPC(robot, ref, TS, estimator="paper").backend == "python"
    assert len([r for r in caplog.records if "paper" in r.getMessage()]) == 1


def test_a_subclass_that_overrides_the_step_keeps_python(ext, arms):
    """A subclass overriding one of the methods the C++ step replaces runs its override."""
    class Custom(aprmpc.APRMPC):
        def _feedforward(self, rows):
            return super()._feedforward(rows)

    robot = _arm(arms, "three_link")
    ref = aprmpc.default_reference(robot)
    assert Custom(robot, ref, TS).backend == "python"
    with pytest.raises(ValueError, match="overrides _feedforward"):
        Custom(robot, ref, TS, backend="cpp")


def test_another_pin_build_is_refused_at_import(ext, arms, monkeypatch, caplog):
    """An extension compiled against another pin is not used: 'auto' falls back to Python
    with a warning that says how to rebuild, 'cpp' raises."""
    monkeypatch.setattr(ext, "PIN_VERSION", "0.0.1")
    monkeypatch.setattr(hotpath, "_loaded", None)
    hotpath._warned.clear()
    robot = _arm(arms, "three_link")
    ref = aprmpc.default_reference(robot)
    with caplog.at_level(logging.WARNING, logger="aprmpc.control.hotpath"):
        assert aprmpc.APRMPC(robot, ref, TS).backend == "python"
    assert any("compiled against pin 0.0.1" in r.getMessage() for r in caplog.records)
    with pytest.raises(ValueError, match=r"pin 0\.0\.1"):
        aprmpc.APRMPC(robot, ref, TS, backend="cpp")
    monkeypatch.setattr(hotpath, "_loaded", None)


def test_a_compiled_controller_is_garbage_collected(ext, arms):
    """The controller holds its C++ step and the step holds the controller: the cycle is
    visible to Python's collector (tp_traverse), so controllers do not leak."""
    robot = _arm(arms, "three_link")
    ctrl = aprmpc.APRMPC(robot, aprmpc.default_reference(robot), TS)
    ctrl.step(0.0, np.concatenate([robot.q_home, np.zeros(3)]))
    ref = weakref.ref(ctrl)
    del ctrl
    gc.collect()
    assert ref() is None


@pytest.mark.parametrize("noise", [False, True])
def test_a_held_sensor_steps_the_same(ext, arms, noise):
    """A 0.3-s dropout of joint 1 at the payload pick-up (UR5): the stale joint is predicted
    and the estimator paused on both backends alike — through the one-call compiled step,
    and (with sensor noise, an observer) through Controller.step around the compiled core."""
    import dataclasses

    from aprmpc.sim.faults import SensorDropout

    robot = _arm(arms, "ur5")
    cfg = aprmpc.make_scenario("payload_pickup", robot, seed=0).config
    cfg = dataclasses.replace(cfg, faults=(SensorDropout(start=3.0, duration=0.3, joints=(1,)),))
    if not noise:
        cfg = dataclasses.replace(cfg, noise_q=0.0, noise_v=0.0)
    options = {"sensor_noise_q": cfg.noise_q, "sensor_noise_v": cfg.noise_v} if noise else {}
    cp, cc = _assert_same_run(robot, cfg, 3.5, **options)
    held = round(0.3 / TS)
    for c in (cp, cc):  # the estimator skipped the held samples and the one after them
        assert c.inertial.updates == round(3.5 / TS) - 1 - (held + 1)
