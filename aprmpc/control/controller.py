"""The interface every controller shares: ``reset()`` then ``step(t, x) -> tau``.

A controller is built from a robot model, a reference ``t -> (q_r, v_r, a_r)`` (so an MPC
can look ahead) and a sampling time. ``step`` is the single call of a closed loop; after
it, :attr:`Controller.info` holds the diagnostics of that step.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from .._validation import as_vector
from ..model.reference import Reference, ReferenceFn, as_reference
from ..model.robot import RobotModel


@dataclass
class StepInfo:
    """Diagnostics of the last control step (overwritten in place every step).

    Attributes
    ----------
    compute_time : float
        Wall time of ``step`` [s].
    qp_status : int
        0: solved or no QP; 1: solved without the terminal set (not yet reached, or
        relaxed); 2: QP failed and the fallback plan was applied; 3: solved with soft
        state constraints.
    qp_iter : int
        Solver iterations (0 without a QP).
    fallback : bool
        The torque came from the fallback (shifted previous plan).
    pred_error : float
        ‖one-step prediction error‖ of the model in use (NaN without a model).
    pred_error_nominal : float
        The same for the nominal model without adaptation (NaN without a model).
    predicted : ndarray or None
        Predicted states ``[x(k|k), …, x(k+Np|k)]``, shape (Np+1, nx), or None.
    demand : ndarray or None
        The torque the control law asked for before clipping to the limits [N·m],
        shape (nv,) (a view, overwritten by the next step).
    w_exit : bool
        The one-step residual of the model fell outside the tube's disturbance set ``W``
        (the tube's assumption did not hold over the last sample).
    terminal : bool
        The terminal set was enforced in this step's QP.
    slack : float
        Slack of the soft-constrained QP (0 unless ``qp_status == 3``).
    """

    compute_time: float = 0.0
    qp_status: int = 0
    qp_iter: int = 0
    fallback: bool = False
    pred_error: float = float("nan")
    pred_error_nominal: float = float("nan")
    predicted: np.ndarray | None = None
    demand: np.ndarray | None = None
    w_exit: bool = False
    terminal: bool = False
    slack: float = 0.0


class Controller(ABC):
    """Base class of the controllers.

    Parameters
    ----------
    robot : RobotModel
        The controller's model of the arm (it owns its own Pinocchio data).
    reference : Reference or callable ``t -> (q_r, v_r, a_r)``
        Joint reference [rad, rad/s, rad/s²].
    Ts : float
        Sampling time [s].

    Notes
    -----
    Every controller clips its command to the robot's torque limits ``robot.tau_max``,
    so a returned torque is always admissible and finite.
    """

    name = "controller"

    def __init__(self, robot: RobotModel, reference: Reference | ReferenceFn, Ts: float = 0.01):
        if not (isinstance(Ts, (int, float)) and np.isfinite(Ts) and Ts > 0):
            raise ValueError(f"Ts must be a positive number of seconds, got {Ts!r}")
        self.robot = robot
        self.reference = as_reference(reference, robot.nq)
        self.Ts = float(Ts)
        self.nq, self.nv, self.nx = robot.nq, robot.nv, robot.nx
        self.tau_max = robot.tau_max.copy()
        self._tau_min = -self.tau_max
        self.info = StepInfo()

    def reset(self, t0: float = 0.0) -> None:
        """Forget the past (integrators, estimates, warm starts) before a new run."""
        self.info = StepInfo()

    def step(self, t: float, x: np.ndarray) -> np.ndarray:
        """Torque [N·m], shape (nv,), to hold over ``[t, t + Ts)`` given the measured
        state ``x = [q; v]``, shape (2 nv,).

        Raises
        ------
        DimensionError, NonFiniteError
            If ``x`` has the wrong shape or holds NaN/inf.
        """
        start = time.perf_counter()
        x = as_vector(x, self.nx, "x")
        tau = self._step(float(t), x)
        self.info.compute_time = time.perf_counter() - start
        return tau

    @abstractmethod
    def _step(self, t: float, x: np.ndarray) -> np.ndarray:
        """Compute the torque; ``x`` is already validated."""

    def settings(self) -> dict:
        """The controller's settings, for the run record."""
        return {"name": self.name, "Ts": self.Ts}

    def _clip(self, tau: np.ndarray) -> np.ndarray:
        """Clip to ``±tau_max`` (two ufunc calls: cheaper than ``np.clip`` on small arrays);
        the unclipped demand is kept in :attr:`info` ``.demand``."""
        self.info.demand = tau
        out = np.minimum(tau, self.tau_max)
        return np.maximum(out, self._tau_min, out=out)
