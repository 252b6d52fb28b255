"""Tests of aprmpc.model.reference: the paper's reference, multisines, minimum-jerk moves,
default references and wrapping of plain callables."""

from __future__ import annotations

import numpy as np
import pytest

import aprmpc
from aprmpc import (
    Constant,
    DimensionError,
    MinimumJerk,
    MultiSine,
    PaperReference,
    Reference,
    as_reference,
    default_reference,
)

T_GRID = np.linspace(0.0, 12.0, 241)


def _fd_derivatives(ref: Reference, t: np.ndarray, eps: float = 1e-5):
    """Central finite differences of q_r and v_r at times t."""
    qp, vp, _ = ref.sample(t + eps)
    qm, vm, _ = ref.sample(t - eps)
    return (qp - qm) / (2 * eps), (vp - vm) / (2 * eps)


def _assert_derivatives_match(ref: Reference, t: np.ndarray):
    _, v, a = ref.sample(t)
    v_fd, a_fd = _fd_derivatives(ref, t)
    np.testing.assert_allclose(v, v_fd, rtol=0, atol=1e-7 * max(1.0, np.abs(v).max()))
    np.testing.assert_allclose(a, a_fd, rtol=0, atol=1e-6 * max(1.0, np.abs(a).max()))
    assert np.abs(v).max() > 1e-3  # not vacuous


# --------------------------------------------------------------------------- paper reference
def test_paper_reference_formula():
    """PaperReference(3) is [0.5 sin 1.5t, 0.3 sin 1.2t, 0.4 sin 1.6t] with its derivatives."""
    ref = PaperReference(3)
    t = T_GRID[:, None]
    amp = np.array([0.5, 0.3, 0.4])
    w = np.array([1.5, 1.2, 1.6])
    q, v, a = ref.sample(T_GRID)
    assert q.shape == v.shape == a.shape == (T_GRID.size, 3)
    np.testing.assert_allclose(q, amp * np.sin(w * t), rtol=0, atol=1e-15)
    np.testing.assert_allclose(v, amp * w * np.cos(w * t), rtol=0, atol=1e-15)
    np.testing.assert_allclose(a, -amp * w**2 * np.sin(w * t), rtol=0, atol=1e-15)


def test_paper_reference_call_equals_sample():
    """ref(t) returns the row of ref.sample at t, as three (nq,) vectors."""
    ref = PaperReference(3)
    q, v, a = ref(2.3)
    qs, vs, as_ = ref.sample(np.array([2.3]))
    assert q.shape == v.shape == a.shape == (3,)
    np.testing.assert_array_equal(q, qs[0])
    np.testing.assert_array_equal(v, vs[0])
    np.testing.assert_array_equal(a, as_[0])
    np.testing.assert_allclose(q, [0.5 * np.sin(1.5 * 2.3), 0.3 * np.sin(3.0 * 0.92),
                                   0.4 * np.sin(1.6 * 2.3)], rtol=1e-15)


def test_paper_reference_repeats_pattern_with_offset_and_scale():
    """For nq ≠ 3 the (0.5, 0.3, 0.4) / (1.5, 1.2, 1.6) pattern repeats, scaled and offset."""
    offset = np.arange(7) * 0.1
    ref = PaperReference(7, offset=offset, scale=0.5)
    q, v, _ = ref.sample(T_GRID)
    amp = 0.5 * np.array([0.5, 0.3, 0.4, 0.5, 0.3, 0.4, 0.5])
    w = np.array([1.5, 1.2, 1.6, 1.5, 1.2, 1.6, 1.5])
    t = T_GRID[:, None]
    np.testing.assert_allclose(q, offset + amp * np.sin(w * t), rtol=0, atol=1e-15)
    np.testing.assert_allclose(v, amp * w * np.cos(w * t), rtol=0, atol=1e-15)


# --------------------------------------------------------------------------- derivatives
def test_paper_reference_derivatives_match_finite_differences():
    """PaperReference velocities and accelerations equal central finite differences."""
    _assert_derivatives_match(PaperReference(3), T_GRID)


def test_multisine_derivatives_match_finite_differences():
    """MultiSine (several sines per joint, phases, offset) derivatives match finite differences."""
    ref = MultiSine(
        amplitudes=[[0.2, 0.1, 0.05], [0.3, 0.0, 0.1]],
        frequencies=[[1.0, 2.5, 7.0], [0.5, 3.0, 4.0]],
        phases=[[0.0, 1.0, -0.3], [2.0, 0.0, 0.7]],
        offset=[0.1, -0.2],
    )
    assert ref.nq == 2
    _assert_derivatives_match(ref, T_GRID)


def test_multisine_hand_value():
    """MultiSine evaluates c + Σ a sin(ω t + φ) (two sines on one joint, one on another)."""
    ref = MultiSine([[1.0, 0.5], [2.0, 0.0]], [[1.0, 3.0], [2.0, 1.0]],
                    phases=[[0.0, 0.5], [0.25, 0.0]], offset=[1.0, -1.0])
    t = 0.7
    q, v, a = ref(t)
    np.testing.assert_allclose(
        q, [1.0 + np.sin(t) + 0.5 * np.sin(3 * t + 0.5), -1.0 + 2.0 * np.sin(2 * t + 0.25)]
    )
    np.testing.assert_allclose(
        v, [np.cos(t) + 1.5 * np.cos(3 * t + 0.5), 4.0 * np.cos(2 * t + 0.25)]
    )
    np.testing.assert_allclose(
        a, [-np.sin(t) - 4.5 * np.sin(3 * t + 0.5), -8.0 * np.sin(2 * t + 0.25)]
    )


def test_multisine_one_dimensional_arguments_mean_one_sine_per_joint():
    """1-D amplitudes/frequencies give one sine per joint (nq = len)."""
    ref = MultiSine([0.1, 0.2, 0.3], [1.0, 2.0, 3.0])
    assert ref.nq == 3
    q, _, _ = ref(0.5)
    np.testing.assert_allclose(q, [0.1 * np.sin(0.5), 0.2 * np.sin(1.0), 0.3 * np.sin(1.5)])


def test_multisine_rejects_non_finite():
    """Non-finite amplitudes raise ValueError."""
    with pytest.raises(ValueError, match="finite"):
        MultiSine([0.1, np.nan], [1.0, 1.0])


def test_minimum_jerk_derivatives_match_finite_differences():
    """MinimumJerk velocities and accelerations equal central finite differences in the move."""
    ref = MinimumJerk([0.0, 1.0, -0.5], [1.0, -1.0, 0.5], duration=2.0, t0=0.5)
    t = np.linspace(0.5 + 1e-3, 2.5 - 1e-3, 101)
    _assert_derivatives_match(ref, t)


def test_minimum_jerk_rest_at_both_ends():
    """MinimumJerk is at q0 at rest before/at t0 and at q1 at rest at/after t0 + T."""
    q0, q1 = np.array([0.0, 1.0, -0.5]), np.array([1.0, -1.0, 0.5])
    ref = MinimumJerk(q0, q1, duration=2.0, t0=0.5)
    for t in (-1.0, 0.0, 0.5):
        q, v, a = ref(t)
        np.testing.assert_array_equal(q, q0)
        np.testing.assert_allclose(v, 0.0, atol=1e-15)
        np.testing.assert_allclose(a, 0.0, atol=1e-15)
    for t in (2.5, 3.0, 100.0):
        q, v, a = ref(t)
        np.testing.assert_allclose(q, q1, rtol=0, atol=1e-15)
        np.testing.assert_allclose(v, 0.0, atol=1e-14)
        np.testing.assert_allclose(a, 0.0, atol=1e-13)
    # midpoint by symmetry, with the peak speed 15/8 Δq/T
    q, v, a = ref(1.5)
    np.testing.assert_allclose(q, 0.5 * (q0 + q1), rtol=1e-15)
    np.testing.assert_allclose(v, 15.0 / 8.0 * (q1 - q0) / 2.0, rtol=1e-14)
    np.testing.assert_allclose(a, 0.0, atol=1e-14)


def test_minimum_jerk_is_continuous_at_the_ends():
    """Velocity and acceleration go continuously to zero at t0 and t0 + T."""
    ref = MinimumJerk([0.0], [1.0], duration=1.0)
    _, v, a = ref.sample(np.array([1e-6, 1 - 1e-6]))
    assert np.all(np.abs(v) < 1e-9)
    assert np.all(np.abs(a) < 1e-4)


@pytest.mark.parametrize("duration", [0.0, -1.0])
def test_minimum_jerk_rejects_non_positive_duration(duration):
    """MinimumJerk with duration <= 0 raises ValueError."""
    with pytest.raises(ValueError, match="duration"):
        MinimumJerk([0.0], [1.0], duration=duration)


def test_minimum_jerk_rejects_mismatched_endpoints():
    """MinimumJerk with q0 and q1 of different sizes raises DimensionError."""
    with pytest.raises(DimensionError, match="q1"):
        MinimumJerk([0.0, 0.0], [1.0, 1.0, 1.0], duration=1.0)


def test_constant_reference():
    """Constant(q) is q at rest for every t."""
    ref = Constant([0.1, 0.2])
    q, v, a = ref.sample(T_GRID)
    np.testing.assert_array_equal(q, np.tile([0.1, 0.2], (T_GRID.size, 1)))
    np.testing.assert_array_equal(v, 0.0)
    np.testing.assert_array_equal(a, 0.0)


# --------------------------------------------------------------------------- defaults
def test_default_reference_three_link_is_paper_reference(three_link):
    """default_reference(three_link) is the paper's reference."""
    ref = default_reference(three_link)
    q, v, a = ref.sample(T_GRID)
    qp, vp, ap = PaperReference(3).sample(T_GRID)
    np.testing.assert_array_equal(q, qp)
    np.testing.assert_array_equal(v, vp)
    np.testing.assert_array_equal(a, ap)


@pytest.mark.parametrize("name", ["three_link", "ur5", "panda"])
@pytest.mark.parametrize("scale", [1.0, 3.0])
def test_default_reference_within_joint_limits(robots, name, scale):
    """default_reference(robot) stays within the joint limits over a minute."""
    robot = robots[name]
    ref = default_reference(robot, scale=scale)
    assert ref.nq == robot.nq
    t = np.linspace(0.0, 60.0, 6001)
    q, v, _ = ref.sample(t)
    assert np.all(q >= robot.q_min), f"below q_min: {q.min(axis=0)} < {robot.q_min}"
    assert np.all(q <= robot.q_max), f"above q_max: {q.max(axis=0)} > {robot.q_max}"
    assert np.all(np.abs(v).max(axis=0) > 0)  # every joint moves


def test_default_reference_centred_on_home(ur5):
    """For other arms the reference starts at q_home (sines vanish at t = 0)."""
    q, _, _ = default_reference(ur5)(0.0)
    np.testing.assert_allclose(q, ur5.q_home, atol=1e-15)


# --------------------------------------------------------------------------- as_reference
def test_as_reference_wraps_callable():
    """as_reference wraps a plain callable t -> (q, v, a) into a Reference."""

    def fn(t):
        return np.array([t, 2 * t]), np.array([1.0, 2.0]), np.zeros(2)

    ref = as_reference(fn, 2)
    assert isinstance(ref, Reference)
    q, v, _ = ref(1.5)
    np.testing.assert_array_equal(q, [1.5, 3.0])
    np.testing.assert_array_equal(v, [1.0, 2.0])
    qs, vs, as_ = ref.sample(np.array([0.0, 1.0, 2.0]))
    np.testing.assert_array_equal(qs, [[0.0, 0.0], [1.0, 2.0], [2.0, 4.0]])
    assert vs.shape == as_.shape == (3, 2)


def test_as_reference_passes_references_through():
    """as_reference returns a Reference of the right size unchanged."""
    ref = PaperReference(3)
    assert as_reference(ref, 3) is ref


def test_as_reference_rejects_reference_of_wrong_size():
    """as_reference raises DimensionError for a Reference whose nq differs."""
    with pytest.raises(DimensionError, match="nq"):
        as_reference(PaperReference(3), 6)


@pytest.mark.parametrize(
    ("out", "match"),
    [
        ((np.zeros(3), np.zeros(2), np.zeros(2)), "q_r"),
        ((np.zeros(2), np.zeros(2), np.zeros(4)), "a_r"),
        ((np.zeros(2), np.zeros(2)), "q_r, v_r, a_r"),
    ],
)
def test_as_reference_rejects_wrong_output_sizes(out, match):
    """A wrapped callable returning wrong sizes (or not three arrays) raises DimensionError."""
    ref = as_reference(lambda t: out, 2)
    with pytest.raises(DimensionError, match=match):
        ref(0.0)
    with pytest.raises(DimensionError):
        ref.sample(np.array([0.0, 1.0]))


def test_as_reference_rejects_non_callable():
    """as_reference of something that is not callable raises TypeError."""
    with pytest.raises(TypeError, match="callable"):
        as_reference(42, 2)


def test_package_exports():
    """The reference classes are exported at package level."""
    assert aprmpc.PaperReference is PaperReference
    assert aprmpc.MinimumJerk is MinimumJerk


def _references(robot):
    from aprmpc.model.reference import CallableReference, ProjectedReference
    from aprmpc.sim.faults import JumpedReference, ReferenceJump

    base = default_reference(robot)
    n = robot.nq
    span = 0.5 * (robot.q_max - robot.q_min)
    return {
        "paper": base,
        "minimum_jerk": MinimumJerk(robot.q_home, robot.q_home + 0.2, 3.0),
        "projected": ProjectedReference(base, robot.q_home - 0.2 * span,
                                        robot.q_home + 0.2 * span, np.full(n, 0.05)),
        "jumped": JumpedReference(base, [ReferenceJump(time=1.234, offset=np.full(n, 0.05))], n),
        "callable": CallableReference(lambda t: base(t), n),
    }


@pytest.mark.parametrize("name", ["paper", "minimum_jerk", "projected", "jumped", "callable"])
@pytest.mark.parametrize("arm", ["three_link", "panda"])
def test_reference_grid_equals_the_reference_at_every_sample(name, arm):
    """ReferenceGrid(ref, t0, Ts)(k) == ref(t0 + Ts k) bit for bit, across chunk edges and
    after jumping back and forth (the closed loop's log and the lost-run rule use it)."""
    from aprmpc.model.reference import ReferenceGrid

    robot = aprmpc.load_robot(arm)
    ref = _references(robot)[name]
    t0, Ts = 0.37, 0.01
    grid = ReferenceGrid(ref, t0, Ts, chunk=64)
    for k in [*range(0, 300), 5, 700, 63, 64, 65]:
        t = t0 + Ts * k
        assert grid.time(k) == t
        for got, want in zip(grid(k), ref(t), strict=True):
            assert np.array_equal(got, want), (name, k)
