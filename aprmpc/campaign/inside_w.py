r"""Which campaign runs lie inside APRMPC's disturbance set ``W``.

APRMPC's ``W`` is a box of accelerations, ``|a_w,i| ≤ ā_i`` [rad/s²] (``ctrl.a_bar``,
:mod:`aprmpc.control.tube`): it must hold the one-step residual of the model the QP uses,
the model mismatch included. A run is **inside W** when

1. the acceleration error its plant can cause along the reference stays within ``ā`` on
   every joint (:func:`acceleration_bound`): with the plant driven by the model's
   inverse-dynamics torque on the reference, ``a − a_r = M_p(q)⁻¹ (RNEA_model − RNEA_plant
   + w)``, so the bound is

   .. math::

       \bar a_{run} = \max_k\, |M_p(q_{r,k})^{-1}|\,\bigl(\bar w + f_k + |RNEA_p(x_{r,k},
       a_{r,k}) − RNEA_m(x_{r,k}, a_{r,k})|\bigr)

   with ``w̄`` the multi-sine peak plus the per-sample random torque, ``f_k`` the Coulomb
   plus viscous friction at the reference's speed, ``M_p`` and ``RNEA_p`` the plant's (with
   and without its payload when it is picked up or released during the run), every 5th
   sample of the run — no credit is taken for what the estimator learns, so the bound is
   conservative; and
2. the run has no fault, measurement delay, actuator lag, joint elasticity or measurement
   noise (:func:`~aprmpc.campaign.sampler.structural`), which no box of accelerations
   describes.

``ā`` is APRMPC's as its options build it (:func:`aprmpc_a_bar`, the same rule as
``RobustAdaptiveMPC._w_bound``), or — with the campaign option ``declare_w`` — the run's own
``ā_run``: the researcher declares the disturbance the run is designed for, and APRMPC's
``w_bound`` is set to it (:func:`declared_options`).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from ..control.mpc import MPCSettings
from ..control.tube import default_w_bound, torque_to_acceleration_bound
from ..model.robot import RobotModel
from ..sim.plant import PlantConfig, perturbed_model

__all__ = ["acceleration_bound", "aprmpc_a_bar", "declared_options", "w_ratio"]

#: controllers whose settings carry APRMPC's ``W`` (``w_bound``) and use it (tube on)
W_CONTROLLERS = ("aprmpc",)


def _mass_matrix(model: pin.Model, data: pin.Data, q: np.ndarray) -> np.ndarray:
    M = pin.crba(model, data, q)
    return np.triu(M) + np.triu(M, 1).T


def acceleration_bound(robot: RobotModel, params: dict, config: PlantConfig, reference,
                       duration: float, Ts: float, stride: int = 5) -> np.ndarray:
    """``ā_run`` [rad/s²] per joint (module docstring), shape (nv,)."""
    t = np.arange(0.0, duration, Ts)[::stride]
    q, v, a = reference.sample(t)
    w = (np.abs(np.asarray(params["disturbance_amplitude"], float)).sum(axis=1)
         + np.asarray(params["torque_noise"], float))
    coulomb = np.asarray(params["coulomb"], float)
    viscous = np.asarray(params["viscous"], float)
    plants = [perturbed_model(robot, config)]
    if config.payload_mass and (config.payload_pickup is not None
                                or config.payload_release is not None):
        plants.append(perturbed_model(robot, config, payload=False))
    nominal = robot.model
    ndata = nominal.createData()
    out = np.zeros(robot.nv)
    for plant in plants:
        data = plant.createData()
        for k in range(len(t)):
            tau = (w + coulomb + viscous * np.abs(v[k])
                   + np.abs(pin.rnea(plant, data, q[k], v[k], a[k])
                            - pin.rnea(nominal, ndata, q[k], v[k], a[k])))
            Minv = np.linalg.inv(_mass_matrix(plant, data, q[k]))
            out = np.maximum(out, np.abs(Minv) @ tau)
    return out


def _settings(options: dict | None) -> MPCSettings:
    fields = MPCSettings.__dataclass_fields__
    return MPCSettings(**{k: v for k, v in (options or {}).items() if k in fields})


def aprmpc_a_bar(robot: RobotModel, reference, Ts: float, options: dict | None = None
                 ) -> np.ndarray:
    """APRMPC's ``ā`` [rad/s²] with ``options`` on ``reference``, without building it:
    zero without the tube; ``w_torque`` mapped over ``|M⁻¹|`` of the model along the
    reference at the middle of each sample (the controller's certification horizon and
    stride); ``w_bound``; or the
    library's default (:func:`~aprmpc.control.tube.default_w_bound`)."""
    s = _settings(options)
    n = robot.nv
    if not s.tube:
        return np.zeros(n)
    if s.w_torque is not None:
        m_check = max(round(s.certify_horizon / Ts), s.Np + 1)
        stride = max(1, m_check // 200)
        # at the middle of each sample, as the controller's model table has them
        Minv = np.array([np.linalg.inv(robot.mass_matrix(
            0.5 * (reference(m * Ts)[0] + reference((m + 1) * Ts)[0])))
            for m in range(0, m_check, stride)])
        return torque_to_acceleration_bound(np.broadcast_to(
            np.asarray(s.w_torque, float), (n,)), Minv)
    if s.w_bound is not None:
        return np.broadcast_to(np.asarray(s.w_bound, float), (n,)).copy()
    return default_w_bound(robot.tau_max, robot.mass_matrix(robot.q_home))


def w_ratio(bound: np.ndarray, a_bar: np.ndarray) -> float:
    """``max_i ā_run,i / ā_i`` (inf where ``ā_i = 0 < ā_run,i``; 0 for no disturbance)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(bound > 0, bound / np.where(a_bar > 0, a_bar, 0.0), 0.0)
    return float(np.max(np.nan_to_num(r, nan=0.0, posinf=np.inf)))


def declared_options(controller: str, options: dict, bound: np.ndarray) -> dict:
    """``options`` of ``controller`` with APRMPC's ``W`` declared as ``bound``
    (``w_bound = ā_run``, ``w_torque`` cleared); other controllers' options unchanged."""
    if controller not in W_CONTROLLERS:
        return options
    return {**options, "w_bound": [float(x) for x in bound], "w_torque": None}
