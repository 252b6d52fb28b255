"""Peer-library controllers for ``benchmarks/peers.py``, one module per peer.

Every peer is an :class:`aprmpc.Controller` (``reset`` then ``step(t, x) -> tau``), so it
runs in the very same closed loop (:func:`aprmpc.run`, same :class:`aprmpc.Plant`, same
timing of ``step``) as aprmpc's own controllers. Each module imports its library lazily
in :func:`build`, so a peer that is not installed is reported with its import error
instead of stopping the benchmark. Each also has a ``check_dynamics`` that compares the
peer's model of the arm with ``pinocchio.aba`` (gravity included) before it is trusted.

The shared task (``docs/PAPER.md``): the paper's three-link arm, the paper's
reference, Ts = 0.01 s, horizon 10, torques within ±500 N·m, 10 s from rest at q_r(0),
and one cost for every MPC:
``1e4 ‖q − q_r‖² + 1e2 ‖v − v_r‖² + 1e-4 ‖u − u_ff‖²`` per stage, ``u_ff`` the nominal
inverse-dynamics torque along the reference; on the last predicted state the peers put
one more stage's state term (aprmpc uses its own default, the LQR terminal weight).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

W_Q = 1e4  # position error [1/rad²]
W_V = 1e2  # velocity error [s²/rad²]
W_U = 1e-4  # u - u_ff [1/(N·m)²]


@dataclass
class Task:
    """What every peer is asked to do."""

    Ts: float = 0.01
    Np: int = 10
    w_q: float = W_Q
    w_v: float = W_V
    w_u: float = W_U


class RefHorizon:
    """The reference ``x_r = [q_r; v_r]`` at ``t + j Ts``, ``j = 0..N``, and the feedforward
    ``u_ff = RNEA(q_r, v_r, a_r)`` at the same nodes (the peers' own copy, independent
    of aprmpc's internals). Successive steps share all nodes but the last, which alone is
    evaluated."""

    def __init__(self, robot, reference, Ts: float, N: int) -> None:
        self.robot, self.reference, self.Ts, self.N = robot, reference, Ts, N
        n = robot.nv
        self.X = np.zeros((N + 1, 2 * n))
        self.U = np.zeros((N + 1, n))
        self._offsets = Ts * np.arange(N + 1)
        self._data = robot.model.createData()
        self._t = None

    def reset(self) -> None:
        self._t = None

    def update(self, t: float) -> None:
        n, model, data = self.robot.nv, self.robot.model, self._data
        if self._t is not None and abs(t - self._t - self.Ts) < 1e-9:
            self.X[:-1] = self.X[1:]
            self.U[:-1] = self.U[1:]
            q, v, a = self.reference(t + self.N * self.Ts)
            self.X[-1, :n], self.X[-1, n:] = q, v
            self.U[-1] = pin.rnea(model, data, q, v, a)
        elif self._t is None or t != self._t:
            q, v, a = self.reference.sample(t + self._offsets)
            self.X[:, :n], self.X[:, n:] = q, v
            for j in range(self.N + 1):
                self.U[j] = pin.rnea(model, data, q[j], v[j], a[j])
        self._t = t


def random_states(robot, n: int, seed: int = 0):
    """``n`` random ``(q, v, tau)`` inside the joint, speed and torque limits."""
    rng = np.random.default_rng(seed)
    lo, hi = robot.q_min, robot.q_max
    for _ in range(n):
        yield (rng.uniform(lo, hi), rng.uniform(-robot.v_max, robot.v_max),
               rng.uniform(-robot.tau_max, robot.tau_max))


def aba(robot, q, v, tau) -> np.ndarray:
    """Pinocchio's forward dynamics on a private ``Data`` (gravity of ``robot.model``)."""
    return np.array(pin.aba(robot.model, robot.model.createData(), q, v, tau))


def rk4_aba(robot, x, u, Ts: float, substeps: int = 10) -> np.ndarray:
    """``x`` integrated over ``Ts`` under constant ``u`` by RK4 on ``pinocchio.aba``."""
    n = robot.nv
    h = Ts / substeps

    def f(z):
        return np.concatenate([z[n:], aba(robot, z[:n], z[n:], u)])

    for _ in range(substeps):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def check_linear_model(robot, linearize, discretize=None, Ts: float = 0.01, n: int = 20,
                       seed: int = 1, reference=None) -> dict:
    """Check a peer's continuous-time linearisation ``linearize(q, v, tau) -> (A_l, B_l)``
    against central finite differences of ``pinocchio.aba`` (gravity included) and, with
    ``discretize(A_l, B_l, c) -> (A, B, d)`` and a ``reference``, the discrete model's
    one-step prediction from points of the reference (with the inverse-dynamics torque)
    against RK4 on ``pinocchio.aba`` (its only error is the curvature of the dynamics over
    one sample)."""
    nv = robot.nv
    worst_rel, worst_step = 0.0, 0.0
    for q, v, tau in random_states(robot, n, seed):
        A_l, B_l = (np.array(m) for m in linearize(q, v, tau))
        h = 1e-6
        J = np.zeros((nv, 3 * nv))
        for i in range(3 * nv):
            dz = np.zeros(3 * nv)
            dz[i] = h
            for sgn in (1.0, -1.0):
                z = sgn * dz
                a = aba(robot, q + z[:nv], v + z[nv:2 * nv], tau + z[2 * nv:])
                J[:, i] += sgn * a / (2 * h)
        ours = np.hstack([A_l[nv:], B_l[nv:]])
        rel = np.max(np.abs(ours - J)) / max(np.max(np.abs(J)), 1e-12)
        worst_rel = max(worst_rel, float(rel))
    if discretize is not None and reference is not None:
        data = robot.model.createData()
        for t in np.random.default_rng(seed).uniform(0.0, 10.0, n):
            q, v, a = reference(t)
            tau = np.array(pin.rnea(robot.model, data, q, v, a))
            A_l, B_l = (np.array(m) for m in linearize(q, v, tau))
            x0 = np.concatenate([q, v])
            c = np.concatenate([v, aba(robot, q, v, tau)]) - A_l @ x0 - B_l @ tau
            A, B, d = discretize(A_l, B_l, c)
            x1 = A @ x0 + B @ tau + d
            worst_step = max(worst_step, float(np.max(np.abs(x1 - rk4_aba(robot, x0, tau, Ts)))))
    out = {"ok": worst_rel < 1e-5, "what": f"linearisation (pinocchio.computeABADerivatives) "
           f"vs central differences of pinocchio.aba at {n} random states (q, v, tau within "
           f"limits, gravity included)", "max_rel_error": worst_rel}
    if discretize is not None and reference is not None:
        out["max_one_step_error_vs_rk4_aba"] = worst_step
        out["what"] += ("; ZOH one-step prediction vs RK4 of pinocchio.aba over Ts from "
                        f"{n} points of the reference (reported, not a pass criterion)")
    return out
