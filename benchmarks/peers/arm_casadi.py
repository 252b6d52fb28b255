"""The paper's three-link arm written by hand in CasADi (the PyPI ``pin`` wheels have no
``pinocchio.casadi``).

The geometry is the header of ``robots/three_link_arm.urdf``:

- joint 1 about world z at the origin; link 1: 5 kg, COM at z = 0.75 m,
  I = diag(0.95, 0.95, 0.025) kg·m² (body frame);
- joint 2 at (0, 0, 1.5) about y; link 2: 8 kg, COM at x = 0.875 m along the link,
  I = diag(0, 2.0416̅, 2.0416̅);
- joint 3 at 1.75 m along link 2, about y; link 3: 10 kg, COM at x = 0.5 m,
  I = diag(0, 0.83̅, 0.83̅);
- gravity 9.8 m/s² along −z.

Two independent derivations:

- :func:`forward_dynamics`: the Lagrangian ``L = T − V`` with CasADi's automatic
  differentiation, ``M = ∂²T/∂q̇²``, ``h = (∂/∂q ∂T/∂q̇) q̇ − ∂T/∂q + ∂V/∂q``,
  ``q̈ = M⁻¹ (τ − h)`` (an ODE; its expression graph is large);
- :func:`inverse_dynamics`: recursive Newton-Euler, ``τ = M q̈ + h`` (144 operations), which
  the do-mpc peer uses in implicit (DAE) form.

:func:`check` compares the first with ``pinocchio.aba`` and the second with
``pinocchio.rnea`` before either is used.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pinocchio as pin

from . import aba, random_states

G0 = 9.8
MASSES = (5.0, 8.0, 10.0)
INERTIAS = ((0.95, 0.95, 0.025), (0.0, 8.0 * 1.75**2 / 12, 8.0 * 1.75**2 / 12),
            (0.0, 10.0 * 1.0**2 / 12, 10.0 * 1.0**2 / 12))
L1, L2 = 1.5, 1.75  # joint-2 height, link-2 length [m]
COMS = (0.75, 0.875, 0.5)  # along z (link 1), x (links 2, 3) [m]


def _rz(a):
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))


def _ry(a):
    c, s = ca.cos(a), ca.sin(a)
    return ca.vertcat(ca.horzcat(c, 0, s), ca.horzcat(0, 1, 0), ca.horzcat(-s, 0, c))


def _lagrangian_terms(q, dq):
    """``M(q)`` and ``h(q, dq) = C(q, dq) dq + G(q)`` from the Lagrangian."""
    R1 = _rz(q[0])
    R2 = R1 @ _ry(q[1])
    R3 = R2 @ _ry(q[2])
    o2 = ca.vertcat(0, 0, L1)
    o3 = o2 + R2 @ ca.vertcat(L2, 0, 0)
    p = [R1 @ ca.vertcat(0, 0, COMS[0]), o2 + R2 @ ca.vertcat(COMS[1], 0, 0),
         o3 + R3 @ ca.vertcat(COMS[2], 0, 0)]
    # body-frame angular velocities
    w1 = ca.vertcat(0, 0, dq[0])
    w2 = _ry(q[1]).T @ w1 + ca.vertcat(0, dq[1], 0)
    w3 = _ry(q[2]).T @ w2 + ca.vertcat(0, dq[2], 0)
    T = 0
    V = 0
    for m, inertia, pc, w in zip(MASSES, INERTIAS, p, (w1, w2, w3), strict=True):
        vc = ca.jacobian(pc, q) @ dq
        T += 0.5 * m * ca.dot(vc, vc) + 0.5 * ca.dot(w, ca.diag(ca.DM(inertia)) @ w)
        V += m * G0 * pc[2]
    dT_ddq = ca.gradient(T, dq)
    M = ca.jacobian(dT_ddq, dq)
    h = ca.jacobian(dT_ddq, q) @ dq - ca.gradient(T, q) + ca.gradient(V, q)
    return M, h


def forward_dynamics(sym=ca.SX) -> ca.Function:
    """``qdd = M⁻¹ (tau − h)`` as a CasADi function of three 3-vectors."""
    q, dq, tau = sym.sym("q", 3), sym.sym("dq", 3), sym.sym("tau", 3)
    M, h = _lagrangian_terms(q, dq)
    qdd = ca.solve(M, tau - h)
    return ca.Function("arm_aba", [q, dq, tau], [qdd], ["q", "dq", "tau"], ["qdd"])


def _rnea(q, dq, ddq):
    """Recursive Newton-Euler in the body frames: ``tau = M(q) ddq + C(q, dq) dq + G(q)``.

    Frame i turns with joint i about its axis ``z_i``; ``p_i`` is joint i's origin in
    frame i-1, ``c_i`` the COM of link i in frame i. Gravity enters as an upward
    acceleration of the base."""
    axes = (ca.DM([0, 0, 1]), ca.DM([0, 1, 0]), ca.DM([0, 1, 0]))
    origins = (ca.DM([0, 0, 0]), ca.DM([0, 0, L1]), ca.DM([L2, 0, 0]))
    coms = (ca.DM([0, 0, COMS[0]]), ca.DM([COMS[1], 0, 0]), ca.DM([COMS[2], 0, 0]))
    rots = (_rz(q[0]), _ry(q[1]), _ry(q[2]))  # frame i in frame i-1
    w = ca.DM.zeros(3)
    dw = ca.DM.zeros(3)
    a = ca.DM([0, 0, G0])
    forces, torques = [], []
    for i in range(3):
        Rt = rots[i].T
        p = origins[i]
        a = Rt @ (a + ca.cross(dw, p) + ca.cross(w, ca.cross(w, p)))
        w_parent = Rt @ w
        w = w_parent + dq[i] * axes[i]
        dw = Rt @ dw + ddq[i] * axes[i] + ca.cross(w_parent, dq[i] * axes[i])
        c = coms[i]
        ac = a + ca.cross(dw, c) + ca.cross(w, ca.cross(w, c))
        inertia = ca.diag(ca.DM(INERTIAS[i]))
        F = MASSES[i] * ac
        forces.append(F)
        torques.append(inertia @ dw + ca.cross(w, inertia @ w) + ca.cross(c, F))
    tau = [None] * 3
    f_next = ca.DM.zeros(3)
    n_next = ca.DM.zeros(3)
    for i in reversed(range(3)):
        if i < 2:
            R, p = rots[i + 1], origins[i + 1]
            f_child, n_child = R @ f_next, R @ n_next
            f_next = forces[i] + f_child
            n_next = torques[i] + n_child + ca.cross(p, f_child)
        else:
            f_next, n_next = forces[i], torques[i]
        tau[i] = ca.dot(n_next, axes[i])
    return ca.vertcat(*tau)


def inverse_dynamics(sym=ca.SX) -> ca.Function:
    """``tau = M(q) qdd + h(q, dq)`` by recursive Newton-Euler (for the implicit, DAE form
    of the model)."""
    q, dq, qdd = sym.sym("q", 3), sym.sym("dq", 3), sym.sym("qdd", 3)
    return ca.Function("arm_rnea", [q, dq, qdd], [_rnea(q, dq, qdd)], ["q", "dq", "qdd"],
                       ["tau"])


def check(robot, n: int = 200, seed: int = 0) -> dict:
    """Max difference of :func:`forward_dynamics` from ``pinocchio.aba`` at ``n`` random
    states inside the limits (gravity included), absolute [rad/s²] and relative."""
    f = forward_dynamics()
    worst_abs, worst_rel = 0.0, 0.0
    for q, v, tau in random_states(robot, n, seed):
        ours = np.array(f(q, v, tau)).ravel()
        ref = aba(robot, q, v, tau)
        err = float(np.max(np.abs(ours - ref)))
        worst_abs = max(worst_abs, err)
        worst_rel = max(worst_rel, err / max(float(np.max(np.abs(ref))), 1e-9))
    fi = inverse_dynamics()
    worst_inv = 0.0
    data = robot.model.createData()
    for q, v, tau in random_states(robot, n, seed + 1):
        a = aba(robot, q, v, tau)
        ours = np.array(fi(q, v, a)).ravel()
        ref = np.array(pin.rnea(robot.model, data, q, v, a))
        worst_inv = max(worst_inv, float(np.max(np.abs(ours - ref)))
                        / max(float(np.max(np.abs(ref))), 1e-9))
    # gravity alone: the arm at rest with zero torque must fall like pinocchio's
    q0 = np.zeros(3)
    g_ours = np.array(f(q0, q0, q0)).ravel()
    g_ref = aba(robot, q0, q0, q0)
    return {"ok": worst_rel < 1e-9 and worst_inv < 1e-9,
            "what": f"CasADi models vs Pinocchio: Lagrangian forward dynamics vs pinocchio.aba, "
            f"Newton-Euler inverse dynamics vs pinocchio.rnea, at {n} random states each "
            "(q, v, tau within limits, gravity included)",
            "max_abs_error": worst_abs, "max_rel_error": worst_rel,
            "max_rel_error_inverse": worst_inv,
            "free_fall_at_q0": {"casadi": g_ours.tolist(), "pinocchio": g_ref.tolist()}}
