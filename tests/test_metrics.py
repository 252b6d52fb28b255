"""Tests of aprmpc.sim.metrics against hand-computed values on small arrays."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aprmpc import DimensionError, iafv, max_abs_error, rmse, rmse_per_joint
from aprmpc.sim.metrics import effort, summary, window_mask

# three samples, two joints; errors e = q - q_ref = [[1, 2], [3, -4], [0, 0]]
Q = np.array([[1.0, 2.0], [3.0, -4.0], [0.5, 0.5]])
Q_REF = np.array([[0.0, 0.0], [0.0, 0.0], [0.5, 0.5]])
U = np.array([[0.0, 1.0], [2.0, -1.0], [2.0, 3.0]])
T = np.array([0.0, 0.5, 1.0])


def test_rmse_hand_value():
    """rmse = sqrt(Σ e² / (n T)) = sqrt(30 / 6)."""
    assert rmse(Q, Q_REF) == pytest.approx(math.sqrt(30.0 / 6.0), rel=1e-15)


def test_rmse_per_joint_hand_value():
    """rmse_per_joint = [sqrt((1 + 9 + 0) / 3), sqrt((4 + 16 + 0) / 3)]."""
    np.testing.assert_allclose(
        rmse_per_joint(Q, Q_REF), [math.sqrt(10.0 / 3.0), math.sqrt(20.0 / 3.0)], rtol=1e-15
    )


def test_max_abs_error_hand_value():
    """max_abs_error = max |e| = 4 (a negative error counts by magnitude)."""
    assert max_abs_error(Q, Q_REF) == 4.0


def test_iafv_hand_value():
    """iafv = Σ |Δu| = |2| + |−2| + |0| + |4| = 8."""
    assert iafv(U) == 8.0


def test_effort_hand_value():
    """effort = sqrt(mean u²) = sqrt((0 + 1 + 4 + 1 + 4 + 9) / 6)."""
    assert effort(U) == pytest.approx(math.sqrt(19.0 / 6.0), rel=1e-15)


def test_perfect_tracking_is_zero():
    """Identical q and q_ref give zero error metrics; a constant u gives zero iafv."""
    assert rmse(Q, Q) == 0.0
    np.testing.assert_array_equal(rmse_per_joint(Q, Q), [0.0, 0.0])
    assert max_abs_error(Q, Q) == 0.0
    assert iafv(np.ones((5, 3))) == 0.0


def test_window_mask_is_half_open():
    """window_mask selects start <= t < end; None selects everything."""
    t = np.array([0.0, 0.5, 1.0, 1.5, 2.0])
    np.testing.assert_array_equal(window_mask(t, (0.5, 1.5)), [False, True, True, False, False])
    np.testing.assert_array_equal(window_mask(t, None), [True] * 5)


def test_windows_select_the_right_samples():
    """A window (0.5, 2.0) keeps samples 2 and 3 only, for every metric."""
    sel = slice(1, 3)
    w = (0.5, 2.0)
    assert rmse(Q, Q_REF, T, w) == pytest.approx(math.sqrt((9 + 16 + 0 + 0) / 4.0), rel=1e-15)
    np.testing.assert_allclose(
        rmse_per_joint(Q, Q_REF, T, w), [math.sqrt(9 / 2), math.sqrt(16 / 2)], rtol=1e-15
    )
    assert max_abs_error(Q, Q_REF, T, (0.9, 2.0)) == 0.0
    assert max_abs_error(Q, Q_REF, T, w) == 4.0
    assert iafv(U, T, w) == float(np.abs(np.diff(U[sel], axis=0)).sum()) == 4.0
    assert effort(U, T, w) == pytest.approx(math.sqrt((4 + 1 + 4 + 9) / 4.0), rel=1e-15)
    assert iafv(U, T, (0.0, 0.5)) == 0.0  # a single sample has no fluctuation


def test_window_none_with_times_uses_everything():
    """Passing t without a window gives the whole-run value."""
    assert rmse(Q, Q_REF, T) == rmse(Q, Q_REF)
    assert iafv(U, T) == iafv(U)
    assert effort(U, T) == effort(U)


@pytest.mark.parametrize("window", [(5.0, 6.0), (-2.0, -1.0), (0.1, 0.2)])
def test_empty_window_raises(window):
    """A window that holds no sample raises ValueError for every metric."""
    with pytest.raises(ValueError, match="no sample"):
        rmse(Q, Q_REF, T, window)
    with pytest.raises(ValueError, match="no sample"):
        rmse_per_joint(Q, Q_REF, T, window)
    with pytest.raises(ValueError, match="no sample"):
        max_abs_error(Q, Q_REF, T, window)
    with pytest.raises(ValueError, match="no sample"):
        iafv(U, T, window)
    with pytest.raises(ValueError, match="no sample"):
        effort(U, T, window)


@pytest.mark.parametrize("window", [(1.0, 1.0), (1.0, 0.5)])
def test_reversed_window_raises(window):
    """A window with start >= end raises ValueError."""
    with pytest.raises(ValueError, match="start < end"):
        rmse(Q, Q_REF, T, window)


def test_window_without_times_raises_for_errors():
    """A window without sample times raises ValueError (tracking-error metrics)."""
    with pytest.raises(ValueError, match="needs the sample times"):
        rmse(Q, Q_REF, window=(0.0, 1.0))


@pytest.mark.parametrize("fn", [iafv, effort])
def test_window_without_times_raises_for_torque_metrics(fn):
    """iafv and effort with a window but no sample times raise ValueError like rmse."""
    with pytest.raises(ValueError):
        fn(U, window=(0.0, 0.6))


@pytest.mark.parametrize(
    "fn", [rmse, rmse_per_joint, max_abs_error], ids=["rmse", "rmse_per_joint", "max_abs_error"]
)
@pytest.mark.parametrize(
    ("q_shape", "r_shape"), [((3, 2), (3, 3)), ((3, 2), (4, 2)), ((6,), (6,)), ((3, 2), (6,))]
)
def test_shape_mismatch_raises_dimension_error(fn, q_shape, r_shape):
    """q and q_ref of different shapes (or not 2-D) raise DimensionError."""
    with pytest.raises(DimensionError, match="q_ref"):
        fn(np.zeros(q_shape), np.zeros(r_shape))


def test_iafv_requires_two_dimensional_input():
    """iafv of a 1-D array raises DimensionError."""
    with pytest.raises(DimensionError, match="u must be"):
        iafv(np.zeros(5))


@pytest.mark.parametrize("fn_name", ["rmse", "iafv", "effort"])
def test_times_of_wrong_length_raise_dimension_error(fn_name):
    """Sample times t whose length differs from the number of samples raise DimensionError."""
    t_bad = np.array([0.0, 0.5])
    with pytest.raises(DimensionError):
        if fn_name == "rmse":
            rmse(Q, Q_REF, t_bad)
        elif fn_name == "iafv":
            iafv(U, t_bad)
        else:
            effort(U, t_bad)


def test_summary_collects_all_metrics():
    """summary returns every metric with the same values as the individual functions."""
    s = summary(T, Q, Q_REF, U, window=(0.5, 2.0))
    assert set(s) == {"rmse", "rmse_per_joint", "max_abs_error", "iafv", "effort"}
    assert s["rmse"] == rmse(Q, Q_REF, T, (0.5, 2.0))
    assert s["rmse_per_joint"] == rmse_per_joint(Q, Q_REF, T, (0.5, 2.0)).tolist()
    assert s["iafv"] == 4.0
    assert isinstance(s["rmse"], float) and isinstance(s["rmse_per_joint"], list)
