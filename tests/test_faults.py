"""Tests of aprmpc.sim.faults: serialisation, windows and the reference jump."""

from __future__ import annotations

import math

import numpy as np
import pytest

import aprmpc
from aprmpc.sim import faults as F

ALL = [
    F.SensorDropout(1.0, 0.5, joints=(0, 2)),
    F.MeasurementBurst(2.0, 0.05, value=float("nan")),
    F.MeasurementBurst(2.0, 0.05, value=float("-inf"), joints=(1,)),
    F.TorqueLoss(3.0, 1.0, joint=1, factor=0.5),
    F.TorqueSpike(4.0, 0.02, joint=2, torque=-120.0),
    F.ReferenceJump(5.0, offset=(0.1, 0.0, -0.2)),
]


@pytest.mark.parametrize("fault", ALL, ids=lambda f: f.kind)
def test_fault_round_trips_through_its_dict(fault):
    """fault_from_dict(fault_to_dict(f)) == f, NaN included, and the dict is JSON-safe."""
    import json

    d = json.loads(json.dumps(F.fault_to_dict(fault)))
    back = F.fault_from_dict(d)
    assert type(back) is type(fault)
    for key, val in vars(fault).items():
        other = getattr(back, key)
        if isinstance(val, float) and math.isnan(val):
            assert math.isnan(other)
        else:
            assert other == val


def test_unknown_fault_kind_lists_the_known_ones():
    """An unknown kind raises ValueError listing the kinds."""
    with pytest.raises(ValueError, match="sensor_dropout"):
        F.fault_from_dict({"kind": "meteor"})
    with pytest.raises(ValueError, match="unknown field"):
        F.fault_from_dict({"kind": "torque_loss", "start": 0, "duration": 1, "joints": 2})


def test_window_is_half_open():
    """A window holds its start and not its end."""
    f = F.SensorDropout(1.0, 0.5)
    assert f.active(1.0) and f.active(1.49) and not f.active(1.5) and not f.active(0.99)


def test_measurement_burst_must_be_non_finite():
    """A burst of finite readings is refused (it would be a bias, not a burst)."""
    with pytest.raises(ValueError, match="nan or"):
        F.MeasurementBurst(0.0, 1.0, value=3.0).validate(3)


def test_reference_jump_steps_position_only(three_link):
    """The jumped reference equals the base before the jump and base + offset from it on;
    velocity and acceleration are the base's."""
    base = aprmpc.default_reference(three_link)
    jump = F.ReferenceJump(1.0, offset=(0.1, -0.2, 0.0))
    ref = F.with_reference_faults(base, [ALL[0], jump], 3)
    t = np.array([0.0, 0.99, 1.0, 2.0])
    q, v, a = ref.sample(t)
    qb, vb, ab = base.sample(t)
    np.testing.assert_array_equal(q[:2], qb[:2])
    np.testing.assert_allclose(q[2:], qb[2:] + np.array([0.1, -0.2, 0.0]))
    np.testing.assert_array_equal(v, vb)
    np.testing.assert_array_equal(a, ab)
    assert ref(1.5)[0] == pytest.approx(base(1.5)[0] + [0.1, -0.2, 0.0])
    assert F.with_reference_faults(base, [ALL[0]], 3) is base


def test_reference_jump_checks_its_offset_length():
    """An offset of the wrong length raises DimensionError."""
    with pytest.raises(aprmpc.DimensionError, match="offset"):
        F.ReferenceJump(1.0, offset=(0.1,)).validate(3)
