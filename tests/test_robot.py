"""Tests of aprmpc.model.robot: loading, the rigid-body dynamics and their linearisation.

The dynamic identities are checked on all three arms at random states within the joint
limits; the three-link arm is also checked against an independent Lagrangian derivation
(sympy, from the geometry in the URDF header, no Pinocchio).
"""

from __future__ import annotations

import numpy as np
import pytest

import aprmpc
from aprmpc import DimensionError, NonFiniteError, RobotFileError, RobotNotFound

N_STATES = 8  # random states per robot and property


def _scale(*arrays: np.ndarray) -> float:
    """Magnitude used to make absolute tolerances relative."""
    return max(1.0, *(float(np.max(np.abs(a))) for a in arrays))


# --------------------------------------------------------------------------- loading
def test_three_link_loads_with_paper_gravity(three_link):
    """The three-link arm has nq = nv = 3, gravity 9.8 m/s² along −z and the tool frame."""
    assert (three_link.nq, three_link.nv, three_link.nx) == (3, 3, 6)
    np.testing.assert_array_equal(three_link.gravity_vector, [0.0, 0.0, -9.8])
    assert three_link.ee_frame == "tool"
    np.testing.assert_allclose(three_link.q_max, [2.8, 2.0, 2.4])
    np.testing.assert_allclose(three_link.q_min, [-2.8, -2.0, -2.4])
    np.testing.assert_allclose(three_link.tau_max, [500.0] * 3)
    np.testing.assert_allclose(three_link.v_max, [3.0] * 3)


def test_three_link_tool_position_at_zero(three_link):
    """At q = 0 the arm is stretched along +x: the tool is at (1.75 + 1.0, 0, 1.5)."""
    np.testing.assert_allclose(three_link.ee_position(np.zeros(3)), [2.75, 0.0, 1.5], atol=1e-14)


def test_three_link_gravity_hand_value_at_zero(three_link):
    """At q = 0, G = (0, −g(8·0.875 + 10·2.25), −g·10·0.5) (positive angles lower the tips)."""
    g = 9.8
    expected = [0.0, -g * (8 * 0.875 + 10 * 2.25), -g * 10 * 0.5]
    np.testing.assert_allclose(three_link.gravity(np.zeros(3)), expected, atol=1e-12)


@pytest.mark.parametrize(("name", "n"), [("ur5", 6), ("panda", 7)])
def test_erd_robots_load_with_expected_sizes(robots, name, n):
    """UR5 and Panda load with nq = nv = 6 and 7, and their limits are positive arrays."""
    r = robots[name]
    assert (r.nq, r.nv, r.nx) == (n, n, 2 * n)
    for arr in (r.q_min, r.q_max, r.v_max, r.tau_max, r.q_home):
        assert isinstance(arr, np.ndarray)
        assert arr.shape == (n,)
        assert np.all(np.isfinite(arr))
    assert np.all(r.v_max > 0)
    assert np.all(r.tau_max > 0)
    assert np.all(r.q_max > r.q_min)
    assert np.all((r.q_home >= r.q_min) & (r.q_home <= r.q_max))
    np.testing.assert_allclose(r.gravity_vector, [0.0, 0.0, -9.81])


def test_panda_fingers_are_locked(panda):
    """The Panda's two finger joints are removed from the model (locked at home)."""
    names = list(panda.model.names)
    assert "panda_finger_joint1" not in names
    assert "panda_finger_joint2" not in names
    assert panda.model.njoints == 8  # universe + 7 arm joints


def test_load_robot_gravity_override():
    """load_robot(..., gravity=0) gives a model without gravity torque."""
    r = aprmpc.load_robot("three_link", gravity=0.0)
    np.testing.assert_array_equal(r.gravity(np.array([0.3, -0.4, 0.5])), np.zeros(3))


def test_copy_is_independent(three_link):
    """copy() gives equal dynamics on an independent Pinocchio model."""
    c = three_link.copy()
    q = np.array([0.1, 0.2, -0.3])
    np.testing.assert_allclose(c.mass_matrix(q), three_link.mass_matrix(q), rtol=0, atol=0)
    c.model.gravity.linear = np.zeros(3)
    assert np.any(three_link.gravity(q) != 0)


# --------------------------------------------------------------------------- dynamics
def test_mass_matrix_symmetric_positive_definite(robot, sample_state):
    """M(q) is symmetric positive definite at random states within the joint limits."""
    for _ in range(N_STATES):
        q, _, _ = sample_state(robot)
        M = robot.mass_matrix(q)
        assert M.shape == (robot.nv, robot.nv)
        np.testing.assert_array_equal(M, M.T)
        assert np.linalg.eigvalsh(M).min() > 0


def test_kinetic_energy_is_quadratic_form(robot, sample_state):
    """kinetic_energy(q, v) equals ½ vᵀ M(q) v."""
    for _ in range(N_STATES):
        q, v, _ = sample_state(robot)
        T = 0.5 * v @ robot.mass_matrix(q) @ v
        assert robot.kinetic_energy(q, v) == pytest.approx(T, rel=1e-12, abs=1e-12)


def test_mdot_minus_2c_is_skew_symmetric(robot, sample_state):
    """Ṁ − 2C is skew-symmetric, with Ṁ = (M(q+εv) − M(q−εv)) / 2ε."""
    eps = 1e-6
    for _ in range(N_STATES):
        q, v, _ = sample_state(robot)
        Mdot = (robot.mass_matrix(q + eps * v) - robot.mass_matrix(q - eps * v)) / (2 * eps)
        N = Mdot - 2.0 * robot.coriolis_matrix(q, v)
        np.testing.assert_allclose(N + N.T, 0.0, atol=1e-6 * _scale(Mdot))
        # and the check is not vacuous: C is not itself zero here
        assert np.max(np.abs(robot.coriolis_matrix(q, v))) > 1e-6


def test_gravity_is_gradient_of_potential_energy(robot, sample_state):
    """G(q) equals ∂V/∂q by central finite differences of potential_energy."""
    eps = 1e-6
    for _ in range(N_STATES):
        q, _, _ = sample_state(robot)
        grad = np.empty(robot.nv)
        for i in range(robot.nv):
            dq = np.zeros(robot.nv)
            dq[i] = eps
            grad[i] = (robot.potential_energy(q + dq) - robot.potential_energy(q - dq)) / (2 * eps)
        G = robot.gravity(q)
        np.testing.assert_allclose(G, grad, rtol=1e-6, atol=1e-6 * _scale(G))


def test_coriolis_plus_gravity_is_nonlinear_effects(robot, sample_state):
    """C(q, v) v + G(q) equals nonlinear_effects(q, v) and inverse_dynamics(q, v, 0)."""
    for _ in range(N_STATES):
        q, v, _ = sample_state(robot)
        h = robot.coriolis_matrix(q, v) @ v + robot.gravity(q)
        tol = 1e-10 * _scale(h)
        np.testing.assert_allclose(robot.nonlinear_effects(q, v), h, rtol=0, atol=tol)
        np.testing.assert_allclose(
            robot.inverse_dynamics(q, v, np.zeros(robot.nv)), h, rtol=0, atol=tol
        )


def test_inverse_dynamics_is_m_a_plus_h(robot, sample_state):
    """inverse_dynamics(q, v, a) equals M(q) a + C(q, v) v + G(q)."""
    for _ in range(N_STATES):
        q, v, tau = sample_state(robot)
        a = robot.forward_dynamics(q, v, tau)
        expected = robot.mass_matrix(q) @ a + robot.nonlinear_effects(q, v)
        np.testing.assert_allclose(
            robot.inverse_dynamics(q, v, a), expected, rtol=0, atol=1e-9 * _scale(expected)
        )


def test_forward_dynamics_inverts_inverse_dynamics(robot, sample_state):
    """forward_dynamics(q, v, inverse_dynamics(q, v, a)) = a, and the converse for tau."""
    for _ in range(N_STATES):
        q, v, tau = sample_state(robot)
        a = robot.forward_dynamics(q, v, tau)
        np.testing.assert_allclose(
            robot.inverse_dynamics(q, v, a), tau, rtol=0, atol=1e-9 * _scale(tau)
        )
        a_target = np.linspace(-1.0, 1.0, robot.nv)
        tau2 = robot.inverse_dynamics(q, v, a_target)
        np.testing.assert_allclose(
            robot.forward_dynamics(q, v, tau2), a_target, rtol=0, atol=1e-9
        )


def _f(robot, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    n = robot.nv
    return np.concatenate((x[n:], robot.forward_dynamics(x[:n], x[n:], u)))


def test_linearize_matches_finite_differences(robot, sample_state):
    """linearize(q, v, tau) equals central finite differences of f(x, u) = [v; a(q, v, u)]."""
    n, eps = robot.nv, 1e-6
    for _ in range(N_STATES):
        q, v, tau = sample_state(robot)
        A_l, B_l = robot.linearize(q, v, tau)
        A_l, B_l = A_l.copy(), B_l.copy()
        x = np.concatenate((q, v))
        A_fd = np.empty((2 * n, 2 * n))
        for j in range(2 * n):
            dx = np.zeros(2 * n)
            dx[j] = eps
            A_fd[:, j] = (_f(robot, x + dx, tau) - _f(robot, x - dx, tau)) / (2 * eps)
        B_fd = np.empty((2 * n, n))
        for j in range(n):
            du = np.zeros(n)
            du[j] = eps * max(1.0, abs(tau[j]))
            B_fd[:, j] = (_f(robot, x, tau + du) - _f(robot, x, tau - du)) / (2 * du[j])
        np.testing.assert_allclose(A_l, A_fd, rtol=1e-5, atol=1e-5 * _scale(A_l))
        np.testing.assert_allclose(B_l, B_fd, rtol=1e-5, atol=1e-5 * _scale(B_l))


def test_linearize_input_matrix_is_inverse_mass(robot, sample_state):
    """The lower block of B_l is inv(M(q)) (full, symmetric) and the upper block is zero."""
    n = robot.nv
    for _ in range(N_STATES):
        q, v, tau = sample_state(robot)
        _, B_l = robot.linearize(q, v, tau)
        Minv = np.linalg.inv(robot.mass_matrix(q))
        np.testing.assert_array_equal(B_l[:n], 0.0)
        np.testing.assert_allclose(B_l[n:], Minv, rtol=1e-9, atol=1e-9 * _scale(Minv))


def test_linearize_block_structure(robot, sample_state):
    """A_l = [[0, I], [∂a/∂q, ∂a/∂v]]: the top block row is exactly [0, I]."""
    n = robot.nv
    q, v, tau = sample_state(robot)
    A_l, B_l = robot.linearize(q, v, tau)
    assert A_l.shape == (2 * n, 2 * n)
    assert B_l.shape == (2 * n, n)
    np.testing.assert_array_equal(A_l[:n, :n], 0.0)
    np.testing.assert_array_equal(A_l[:n, n:], np.eye(n))
    assert np.any(A_l[n:] != 0.0)


def test_linearize_unchecked_equals_checked(three_link, sample_state):
    """linearize(..., check=False) returns the same Jacobians as the checked call."""
    q, v, tau = sample_state(three_link)
    A1, B1 = (m.copy() for m in three_link.linearize(q, v, tau))
    A2, B2 = three_link.linearize(q, v, tau, check=False)
    np.testing.assert_array_equal(A1, A2)
    np.testing.assert_array_equal(B1, B2)


# ------------------------------------------------- independent Lagrangian derivation
@pytest.fixture(scope="session")
def lagrange_three_link():
    """M(q), G(q), C(q, v) v, T and V of the three-link arm from sympy, as numpy functions.

    Built from the geometry stated in robots/three_link_arm.urdf's header only.
    """
    sp = pytest.importorskip("sympy")
    R = sp.Rational
    q = sp.Matrix(sp.symbols("q1:4", real=True))
    qd = sp.Matrix(sp.symbols("qd1:4", real=True))
    g = R(98, 10)

    def rot_z(a):
        c, s = sp.cos(a), sp.sin(a)
        return sp.Matrix([[c, -s, 0], [s, c, 0], [0, 0, 1]])

    def rot_y(a):  # right-hand rotation about +y
        c, s = sp.cos(a), sp.sin(a)
        return sp.Matrix([[c, 0, s], [0, 1, 0], [-s, 0, c]])

    def rod(m, length):  # slender rod along local x, about its COM
        i = m * length**2 / 12
        return sp.diag(0, i, i)

    R1 = rot_z(q[0])
    p2 = R1 * sp.Matrix([0, 0, R(3, 2)])  # joint 2 origin
    R2 = R1 * rot_y(q[1])
    p3 = p2 + R2 * sp.Matrix([R(7, 4), 0, 0])  # joint 3 origin
    R3 = R2 * rot_y(q[2])
    links = [  # (mass, COM in world, rotation, body inertia about the COM)
        (5, R1 * sp.Matrix([0, 0, R(3, 4)]), R1, sp.diag(R(95, 100), R(95, 100), R(25, 1000))),
        (8, p2 + R2 * sp.Matrix([R(7, 8), 0, 0]), R2, rod(8, R(7, 4))),
        (10, p3 + R3 * sp.Matrix([R(1, 2), 0, 0]), R3, rod(10, 1)),
    ]

    def time_derivative(expr):
        return sum((sp.diff(expr, q[i]) * qd[i] for i in range(3)), sp.zeros(*expr.shape))

    T = 0
    V = 0
    for m, com, rot, inertia in links:
        vel = time_derivative(com)
        omega_hat = rot.T * time_derivative(rot)  # skew(ω) in the body frame
        omega = sp.Matrix([omega_hat[2, 1], omega_hat[0, 2], omega_hat[1, 0]])
        T += R(1, 2) * m * (vel.T * vel)[0] + R(1, 2) * (omega.T * inertia * omega)[0]
        V += m * g * com[2]
    M = sp.hessian(T, qd)
    G = sp.Matrix([sp.diff(V, qi) for qi in q])
    # d/dt ∂T/∂q̇ − ∂T/∂q = M q̈ + [∂(M q̇)/∂q] q̇ − ∂T/∂q
    p = M * qd
    Cv = p.jacobian(q) * qd - sp.Matrix([sp.diff(T, qi) for qi in q])
    args = (list(q), list(qd))
    return {
        "M": sp.lambdify(args, M, "numpy"),
        "G": sp.lambdify(args, G, "numpy"),
        "Cv": sp.lambdify(args, Cv, "numpy"),
        "T": sp.lambdify(args, T, "numpy"),
        "V": sp.lambdify(args, V, "numpy"),
    }


def _lagrange_states(robot, rng, n=10):
    for _ in range(n):
        q = rng.uniform(robot.q_min, robot.q_max)
        v = rng.uniform(-robot.v_max, robot.v_max)
        yield q, v


def test_three_link_mass_matrix_matches_lagrange(three_link, lagrange_three_link, rng):
    """M(q) of the three-link arm equals the sympy Lagrangian M(q) to 1e-8."""
    for q, v in _lagrange_states(three_link, rng):
        M_ref = np.array(lagrange_three_link["M"](q, v), dtype=float)
        np.testing.assert_allclose(three_link.mass_matrix(q), M_ref, rtol=1e-8, atol=1e-8)


def test_three_link_gravity_matches_lagrange(three_link, lagrange_three_link, rng):
    """G(q) of the three-link arm equals ∂V/∂q of the sympy model to 1e-8."""
    for q, v in _lagrange_states(three_link, rng):
        G_ref = np.array(lagrange_three_link["G"](q, v), dtype=float).ravel()
        np.testing.assert_allclose(three_link.gravity(q), G_ref, rtol=1e-8, atol=1e-8)


def test_three_link_coriolis_matches_lagrange(three_link, lagrange_three_link, rng):
    """C(q, v) v and nonlinear_effects − G equal the sympy Coriolis/centrifugal torques."""
    for q, v in _lagrange_states(three_link, rng):
        Cv_ref = np.array(lagrange_three_link["Cv"](q, v), dtype=float).ravel()
        np.testing.assert_allclose(
            three_link.coriolis_matrix(q, v) @ v, Cv_ref, rtol=1e-8, atol=1e-8
        )
        np.testing.assert_allclose(
            three_link.nonlinear_effects(q, v) - three_link.gravity(q), Cv_ref,
            rtol=1e-8, atol=1e-8,
        )


def test_three_link_energies_match_lagrange(three_link, lagrange_three_link, rng):
    """kinetic_energy and potential_energy equal the sympy T and V (V = Σ m g z_com)."""
    for q, v in _lagrange_states(three_link, rng):
        T_ref = float(lagrange_three_link["T"](q, v))
        V_ref = float(lagrange_three_link["V"](q, v))
        assert three_link.kinetic_energy(q, v) == pytest.approx(T_ref, rel=1e-10, abs=1e-8)
        assert three_link.potential_energy(q) == pytest.approx(V_ref, rel=1e-10, abs=1e-8)


def test_lagrange_derivation_is_not_degenerate(lagrange_three_link):
    """The sympy model has a configuration-dependent M and nonzero Coriolis terms."""
    f = lagrange_three_link
    q0, q1, v = np.zeros(3), np.array([0.0, 0.7, -0.5]), np.array([0.5, -1.0, 2.0])
    M0 = np.array(f["M"](q0, v), dtype=float)
    M1 = np.array(f["M"](q1, v), dtype=float)
    assert np.max(np.abs(M0 - M1)) > 1e-2
    assert np.max(np.abs(np.array(f["Cv"](q1, v), dtype=float))) > 1e-2


# --------------------------------------------------------------------------- bad input
_SIGNATURES = {
    "mass_matrix": ("q",),
    "coriolis_matrix": ("q", "v"),
    "gravity": ("q",),
    "nonlinear_effects": ("q", "v"),
    "forward_dynamics": ("q", "v", "tau"),
    "inverse_dynamics": ("q", "v", "a"),
    "potential_energy": ("q",),
    "kinetic_energy": ("q", "v"),
    "ee_position": ("q",),
    "linearize": ("q", "v", "tau"),
}
_CASES = [(meth, arg) for meth, args in _SIGNATURES.items() for arg in args]


@pytest.mark.parametrize(("method", "arg"), _CASES)
@pytest.mark.parametrize("bad_shape", [(4,), (2,), (3, 1), ()])
def test_wrong_shape_raises_dimension_error(three_link, method, arg, bad_shape):
    """A wrongly shaped q/v/tau/a raises DimensionError whose message names the argument."""
    args = {a: np.zeros(3) for a in _SIGNATURES[method]}
    args[arg] = np.zeros(bad_shape)
    with pytest.raises(DimensionError, match=rf"^{arg} must have shape \(3,\)"):
        getattr(three_link, method)(*args.values())


@pytest.mark.parametrize(("method", "arg"), _CASES)
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_raises_non_finite_error(three_link, method, arg, bad):
    """A NaN/inf entry in q/v/tau/a raises NonFiniteError whose message names the argument."""
    args = {a: np.zeros(3) for a in _SIGNATURES[method]}
    args[arg] = np.array([0.1, bad, 0.2])
    with pytest.raises(NonFiniteError, match=rf"^{arg} contains NaN"):
        getattr(three_link, method)(*args.values())


def test_unknown_robot_lists_known_names():
    """load_robot("nonexistent") raises RobotNotFound (a KeyError) listing the known robots."""
    with pytest.raises(RobotNotFound) as info:
        aprmpc.load_robot("nonexistent")
    msg = str(info.value)
    assert "nonexistent" in msg
    for name in ("three_link", "ur5", "panda"):
        assert name in msg
    assert isinstance(info.value, KeyError)
    assert info.value.name == "nonexistent"


def test_missing_urdf_raises_robot_file_error(tmp_path):
    """A URDF path that does not exist raises RobotFileError naming the file."""
    path = tmp_path / "no_such_arm.urdf"
    with pytest.raises(RobotFileError) as info:
        aprmpc.load_robot(path)
    assert str(path) in str(info.value)
    with pytest.raises(RobotFileError, match="no_such_arm"):
        aprmpc.load_robot(str(path))


@pytest.mark.parametrize(
    "text",
    [
        "this is not xml",
        "<robot name='broken'><link name='a'></robot>",
        "<?xml version='1.0'?><robot name='r'><joint name='j' type='revolute'>"
        "<parent link='missing'/><child link='also_missing'/></joint></robot>",
    ],
)
def test_malformed_urdf_raises_robot_file_error(tmp_path, text):
    """A malformed URDF file raises RobotFileError whose message contains the file path."""
    path = tmp_path / "broken.urdf"
    path.write_text(text)
    with pytest.raises(RobotFileError) as info:
        aprmpc.load_robot(path)
    assert str(path) in str(info.value)


def test_urdf_path_loads_like_named_robot(three_link):
    """Loading the three-link URDF by path gives the same dynamics (with g = 9.81 default)."""
    r = aprmpc.load_robot(three_link.urdf_path, gravity=9.8)
    q = np.array([0.2, -0.3, 0.4])
    np.testing.assert_allclose(r.mass_matrix(q), three_link.mass_matrix(q), rtol=1e-14)
    np.testing.assert_allclose(r.gravity(q), three_link.gravity(q), rtol=1e-14)
    assert r.name == "three_link_arm"


ARM_SIZES = {"ur3": 6, "ur10": 6, "xarm7": 7, "z1": 7, "so100": 6, "so101": 6,
             "talos_arm": 7, "finger_edu": 3}


@pytest.mark.parametrize(("name", "n"), sorted(ARM_SIZES.items()))
def test_named_erd_arms_load_fixed_base_with_meshes(name, n):
    """Every named example-robot-data arm loads with a fixed base (nq = nv = n), positive
    limits, a home inside its limits and its visual meshes found."""
    r = aprmpc.load_robot(name)
    assert (r.nq, r.nv) == (n, n)
    assert np.all(r.tau_max > 0) and np.all(r.v_max > 0)
    assert np.all((r.q_home >= r.q_min) & (r.q_home <= r.q_max))
    assert r.visual_model is not None and r.visual_model.ngeoms > 0


def test_erd_urdf_by_path_finds_meshes_and_home():
    """An example-robot-data URDF given by path resolves its package://example-robot-data
    meshes and gets the same home as the named arm."""
    ur10 = aprmpc.load_robot("ur10")
    path = ur10.urdf_path.parent / "ur10_joint_limited_robot.urdf"
    r = aprmpc.load_robot(path)
    assert r.visual_model is not None and r.visual_model.ngeoms == ur10.visual_model.ngeoms
    np.testing.assert_array_equal(r.q_home, ur10.q_home)


def _two_link_urdf(effort: str) -> str:
    link = ("<link name='{n}'><inertial><origin xyz='0.25 0 0'/><mass value='1'/>"
            "<inertia ixx='0.01' iyy='0.02' izz='0.02' ixy='0' ixz='0' iyz='0'/>"
            "</inertial></link>")
    joint = ("<joint name='j{i}' type='revolute'><parent link='{p}'/><child link='{c}'/>"
             "<origin xyz='{x} 0 0'/><axis xyz='0 1 0'/>"
             "<limit lower='-2' upper='2' velocity='3' {effort}/></joint>")
    return ("<?xml version='1.0'?><robot name='two'><link name='base'/>"
            + link.format(n="l1") + link.format(n="l2")
            + joint.format(i=1, p="base", c="l1", x=0, effort=effort)
            + joint.format(i=2, p="l1", c="l2", x=0.5, effort=effort) + "</robot>")


def test_missing_effort_limits_are_refused_with_the_override_named(tmp_path):
    """A URDF with zero effort limits is refused with a message naming effort_limit, and
    loads with the override."""
    path = tmp_path / "two.urdf"
    path.write_text(_two_link_urdf("effort='0'"))
    with pytest.raises(aprmpc.UnsupportedRobot, match="effort_limit"):
        aprmpc.load_robot(path)
    r = aprmpc.load_robot(path, effort_limit=[20.0, 10.0], velocity_limit=2.0)
    np.testing.assert_array_equal(r.tau_max, [20.0, 10.0])
    np.testing.assert_array_equal(r.v_max, [2.0, 2.0])


@pytest.mark.parametrize("bad", [0.0, -1.0, np.inf, [1.0, 2.0, 3.0]])
def test_bad_limit_override_names_the_argument(tmp_path, bad):
    """A non-positive, infinite or wrongly sized override raises ValueError naming it."""
    path = tmp_path / "two.urdf"
    path.write_text(_two_link_urdf("effort='5'"))
    with pytest.raises(ValueError, match="effort_limit"):
        aprmpc.load_robot(path, effort_limit=bad)
