"""The ancillary gain: a fixed, decoupled, Schur closed loop at every linearisation."""

from __future__ import annotations

import numpy as np
import pytest

import aprmpc
from aprmpc.control.ancillary import InertiaShapedGain

TS = 0.01
#: every fixed-base arm of example-robot-data with nq = nv and effort limits we name
ARMS = ("three_link", "ur3", "ur5", "ur10", "panda", "xarm7", "z1", "so100", "so101",
        "talos_arm", "finger_edu")


@pytest.fixture(scope="module")
def arms():
    return {name: aprmpc.load_robot(name) for name in ARMS}


def _reference_models(robot, times):
    """ZOH models ``(A, B)`` of the arm linearised along its default reference, computed
    without the controller's code (Pinocchio + aprmpc.discretize)."""
    ref = aprmpc.default_reference(robot)
    for t in times:
        q, v, a = ref(t)
        tau = robot.inverse_dynamics(q, v, a)
        A_l, B_l = robot.linearize(q, v, tau)
        yield aprmpc.discretize(A_l.copy(), B_l.copy(), TS)


def test_double_integrator_closed_loop_is_the_ideal_one():
    """On a unit-inertia double integrator A + B K is exactly Ā, with eigenvalues
    exp(-ω₁Ts), exp(-ω₂Ts) per joint, and V diagonalises it."""
    g = InertiaShapedGain(2, TS, 20.0, 2.0)
    n = 2
    A_l = np.zeros((4, 4))
    A_l[:n, n:] = np.eye(n)
    B_l = np.vstack([np.zeros((n, n)), np.eye(n)])
    A, B = aprmpc.discretize(A_l, B_l, TS)
    K = g.gain(A, B)
    np.testing.assert_allclose(A + B @ K, g.A_bar, atol=1e-12)
    eig = np.sort(np.linalg.eigvals(g.A_bar).real)
    np.testing.assert_allclose(eig, np.sort([np.exp(-0.2)] * 2 + [np.exp(-0.4)] * 2), atol=1e-12)
    Lam = g.V_inv @ g.A_bar @ g.V
    np.testing.assert_allclose(Lam, np.diag(g.poles), atol=1e-12)


@pytest.mark.parametrize("name", ARMS)
def test_velocity_rows_are_exactly_the_target_along_the_reference(arms, name):
    """At every linearisation along the reference the velocity rows of A + B K equal the
    designed ones, whatever the inertia, gravity stiffness and damping there."""
    robot = arms[name]
    g = InertiaShapedGain(robot.nv, TS)
    for A, B in _reference_models(robot, np.linspace(0.0, 6.0, 7)):
        AK = A + B @ g.gain(A, B)
        np.testing.assert_allclose(AK[robot.nv :], g.Av_target, atol=1e-9)


@pytest.mark.parametrize("name", ARMS)
def test_full_error_dynamics_are_schur_along_the_reference(arms, name):
    """The full closed loop A + B K (positions, gravity stiffness included) is Schur with
    spectral radius within 1 % of exp(-ω₁Ts) at 61 points along the reference of every
    arm; the velocity-only gain of the first version was not (ρ > 1 on Panda and the
    paper's arm)."""
    robot = arms[name]
    g = InertiaShapedGain(robot.nv, TS)
    rho = [g.spectral_radius(A, B, g.gain(A, B))
           for A, B in _reference_models(robot, np.linspace(0.0, 6.0, 61))]
    assert max(rho) < 1.0
    assert max(rho) == pytest.approx(np.exp(-20.0 * TS), rel=0.01)


def test_velocity_only_gain_is_not_schur_on_the_paper_arm(arms):
    """Control: the first version's velocity-only gain K = [0 | −diag(J ω)] leaves the
    position error integrating, so the full loop is not Schur (what the test above would
    catch)."""
    robot = arms["three_link"]
    A, B = next(_reference_models(robot, [0.0]))
    q = aprmpc.default_reference(robot)(0.0)[0]
    J = 1.0 / np.diag(np.linalg.inv(robot.mass_matrix(q)))
    n = robot.nv
    K = np.hstack([np.zeros((n, n)), -np.diag(J * 20.0)])
    assert max(abs(np.linalg.eigvals(A + B @ K))) >= 1.0


@pytest.mark.parametrize(("kwargs", "field"), [({"bandwidth": 0.0}, "kf_bandwidth"),
                                               ({"bandwidth": np.nan}, "kf_bandwidth"),
                                               ({"ratio": 1.0}, "kf_ratio")])
def test_bad_design_raises_naming_the_setting(kwargs, field):
    """A non-positive bandwidth or equal poles raise ValueError naming the setting."""
    with pytest.raises(ValueError, match=field):
        InertiaShapedGain(3, TS, **kwargs)
