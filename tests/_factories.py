"""Shared problem factories for the controller, estimator, tube and runner tests.

Closed-loop runs are the expensive part of these tests, so :func:`closed_loop` caches
them for the whole session: several modules ask for the same nominal runs and pay for
them once. A cached run is shared, so tests must only read it.
"""

from __future__ import annotations

from functools import cache

import numpy as np

import aprmpc
from aprmpc.sim.runner import run

TS = 0.01
MPC_NAMES = ("aprmpc", "mpc")
#: length of the cached runs [s]: long enough for a transient-free tail (1.5-3 s)
DURATION = 3.0


@cache
def closed_loop(robot: aprmpc.RobotModel, controller: str, scenario: str = "nominal",
                duration: float = DURATION, seed: int = 0, options: tuple = ()):
    """``(controller, record)`` of ``controller`` (a factory name) tracking the default
    reference of ``robot`` on scenario ``scenario``'s plant, started at rest on ``q_r(0)``.

    ``options`` are the controller's keyword options as a tuple of ``(name, value)``
    pairs (hashable, for the cache). MPC runs record their predicted trajectories.
    """
    ref = aprmpc.default_reference(robot)
    ctrl = aprmpc.make_controller(controller, robot, ref, TS, **dict(options))
    plant = aprmpc.Plant(robot, aprmpc.make_scenario(scenario, robot, seed=seed).config)
    rec = run(ctrl, plant, duration, record_predictions=controller in MPC_NAMES)
    return ctrl, rec


def run_plant(controller: aprmpc.Controller, config: aprmpc.PlantConfig | None = None,
              duration: float = DURATION, **kwargs) -> aprmpc.RunRecord:
    """One uncached closed-loop run of ``controller`` on a plant built from ``config``."""
    return run(controller, aprmpc.Plant(controller.robot, config), duration, **kwargs)


def elastic_config(robot: aprmpc.RobotModel, w_e: float, zeta: float, ratio: float
                   ) -> aprmpc.PlantConfig:
    """A plant whose every joint has a spring–damper between motor and link, as the
    campaign samples it: locked-motor natural frequency ``w_e`` [rad/s] and damping ratio
    ``zeta`` about the arm's effective joint inertia ``J``, motor inertia ``ratio · J``."""
    from aprmpc.campaign.sampler import effective_inertia

    J = effective_inertia(robot)
    return aprmpc.PlantConfig(joint_stiffness=w_e**2 * J, joint_damping=2 * zeta * w_e * J,
                              motor_inertia=ratio * J)


def elastic_tail_rmse(robot: aprmpc.RobotModel, controller: str,
                      elastic: tuple = (30.5, 0.4, 0.72), duration: float = 4.0, **options):
    """``(tail RMSE [rad], controller)``: the factory controller ``controller`` (with
    ``options``) tracking ``robot``'s default reference from rest for ``duration`` s on
    the plant of :func:`elastic_config` ``(robot, *elastic)``."""
    ctrl = aprmpc.make_controller(controller, robot, aprmpc.default_reference(robot), TS,
                                  **options)
    rec = run_plant(ctrl, elastic_config(robot, *elastic), duration=duration)
    e = (rec.q - rec.q_ref)[tail(rec)]
    return float(np.sqrt(np.mean(e**2))), ctrl


def tail(record: aprmpc.RunRecord) -> np.ndarray:
    """Mask of the second half of a run (after the start-at-rest transient)."""
    return record.t >= 0.5 * (record.t[-1] + (record.t[1] - record.t[0]))


def reference_start_model(robot: aprmpc.RobotModel, Ts: float = TS, t0: float = 0.0):
    """``(A, B)``: ZOH model of the arm linearised on the default reference at ``t0`` with
    the inverse-dynamics torque, computed independently of the MPC."""
    q, v, a = aprmpc.default_reference(robot)(t0)
    tau = robot.inverse_dynamics(q, v, a)
    A_l, B_l = robot.linearize(q, v, tau)
    return aprmpc.discretize(A_l.copy(), B_l.copy(), Ts)


def mpc_weights(robot: aprmpc.RobotModel, settings: aprmpc.MPCSettings | None = None):
    """``(Q, R)`` of the MPC's cost built from the (default) settings' fields."""
    s = settings or aprmpc.MPCSettings()
    n = robot.nv
    Q = np.diag(np.concatenate([np.full(n, float(s.q_weight)), np.full(n, float(s.v_weight))]))
    R = np.diag(np.full(n, float(s.r_weight)))
    return Q, R


def velocity_gain(robot: aprmpc.RobotModel, bandwidth: float, t0: float = 0.0) -> np.ndarray:
    """The paper's velocity-only ancillary gain ``[0 | -diag(J_i ω_f)]`` at ``q_r(t0)``, with
    the effective inertias ``J_i = 1/(M⁻¹)_ii``."""
    q = aprmpc.default_reference(robot)(t0)[0]
    J = 1.0 / np.diag(np.linalg.inv(robot.mass_matrix(q)))
    n = robot.nv
    return np.hstack([np.zeros((n, n)), -np.diag(J * bandwidth)])


class AccelerationDisturbance:
    """A plant disturbance that adds the acceleration ``a[k]`` (held over sample ``k``)
    to the arm: the torque ``M(q) a[k]`` of the plant's own inertia, evaluated at every
    integrator stage, so the plant's acceleration is exactly the model's plus ``a[k]``.

    Parameters
    ----------
    robot : RobotModel
        The plant's arm (its inertia must be the plant's: use it with a nominal plant).
    a : ndarray, shape (K, nv)
        Accelerations [rad/s²] of samples ``k0, k0 + 1, ...``.
    Ts, t0 : float
        Sampling time and time of ``a[0]`` [s].
    """

    def __init__(self, robot, a, Ts: float = TS, t0: float = 0.0) -> None:
        import pinocchio as pin

        self._pin = pin
        self.model = robot.model.copy()
        self.data = self.model.createData()
        self.a, self.Ts, self.t0 = np.asarray(a, dtype=float), Ts, t0

    def __call__(self, t, q, v):
        k = int(np.floor((t - self.t0) / self.Ts + 1e-9))
        if k < 0 or k >= len(self.a):
            return np.zeros(self.model.nv)
        M = self._pin.crba(self.model, self.data, q)
        M = np.triu(M) + np.triu(M, 1).T
        return M @ self.a[k]


def random_stages(rng: np.random.Generator, n: int, Np: int):
    """Random stage models of the arm's structure for the condensed QP, ``nx = 2 n``:
    ``A`` (Np, nx, nx) near the identity, ``B`` (Np, nx, n), ``D`` (Np, nx), ``e0`` (nx,),
    diagonal stage weights ``Q`` (nx, nx) and ``R`` (n, n)."""
    nx = 2 * n
    A = np.eye(nx) + 0.05 * rng.standard_normal((Np, nx, nx))
    B = 0.01 * rng.standard_normal((Np, nx, n))
    D = 1e-3 * rng.standard_normal((Np, nx))
    e0 = 1e-2 * rng.standard_normal(nx)
    Q = np.diag(rng.uniform(1.0, 1e4, nx))
    R = np.diag(rng.uniform(1e-4, 1e-2, n))
    return A, B, D, e0, Q, R
