"""What an adaptive controller's estimate should converge to, from the plant's truth.

The MPC's ``mass_estimate`` (its record's ``extras["mass_estimate"]``) is, with
``adapt="payload"``, the mass added to the end-effector's body beyond the nominal model,
and with adapted links each link's mass; :func:`estimate_truth` gives the plant's value
of the same quantity at every time, for plots and tests.
"""

from __future__ import annotations

import numpy as np

from ..control.inertial_estimator import PayloadBlock
from .plant import Plant

__all__ = ["estimate_truth"]


def estimate_truth(controller, plant: Plant, t: np.ndarray) -> np.ndarray:
    """The plant's value of ``controller``'s mass estimate at times ``t`` [s].

    Parameters
    ----------
    controller : RobustAdaptiveMPC
        A controller with a physical estimator (``estimator="physical"``).
    plant : Plant
        The plant it ran against (its payload schedule and mass errors).
    t : ndarray, shape (K,)
        Times [s].

    Returns
    -------
    ndarray, shape (K, m)
        The payload mass [kg] (one column), or the true mass of each adapted link [kg].
    """
    inertial = getattr(controller, "inertial", None)
    if inertial is None or inertial.block is None:
        raise ValueError("controller has no physical parameter estimate (estimator must be "
                         "'physical' with something to adapt)")
    t = np.atleast_1d(np.asarray(t, dtype=float))
    block = inertial.block
    if isinstance(block, PayloadBlock):
        j = block.joint
        m0 = float(block.pi_nominal[0])
        return np.array([[plant.true_parameters(tk, j)[0] - m0] for tk in t])
    return np.array([[plant.true_parameters(tk, j)[0] for j in block.joint_ids] for tk in t])
