"""aprmpc: robust adaptive model predictive control of robot arms.

Pinocchio gives the rigid-body dynamics and their analytic derivatives, ProxQP solves
the MPC's quadratic programs. See ``docs/ARCHITECTURE.md`` for the data flow.
"""

from .computed_torque import ComputedTorque
from .controller import Controller, StepInfo
from .discretize import ZOHDiscretizer, discretize, expm
from .estimator import GradientEstimator
from .exceptions import (
    AprmpcError,
    DimensionError,
    NonFiniteError,
    RecordError,
    RobotFileError,
    RobotNotFound,
    UnsupportedRobot,
)
from .factory import CONTROLLERS, make_controller
from .metrics import iafv, max_abs_error, rmse, rmse_per_joint
from .mpc import APRMPC, LinearMPC, MPCSettings, RobustAdaptiveMPC
from .pid import PID, FairPID
from .plant import Plant, PlantConfig
from .record import RunRecord, load_record, save_record
from .reference import (
    Constant,
    MinimumJerk,
    MultiSine,
    PaperReference,
    Reference,
    as_reference,
    default_reference,
)
from .robot import KNOWN_ROBOTS, RobotModel, load_robot
from .runner import run
from .scenarios import SCENARIOS, Scenario, make_scenario

__version__ = "0.1.0"

__all__ = [
    "APRMPC",
    "CONTROLLERS",
    "KNOWN_ROBOTS",
    "PID",
    "SCENARIOS",
    "AprmpcError",
    "ComputedTorque",
    "Constant",
    "Controller",
    "DimensionError",
    "FairPID",
    "GradientEstimator",
    "LinearMPC",
    "MPCSettings",
    "MinimumJerk",
    "MultiSine",
    "NonFiniteError",
    "PaperReference",
    "Plant",
    "PlantConfig",
    "RecordError",
    "Reference",
    "RobotFileError",
    "RobotModel",
    "RobotNotFound",
    "RobustAdaptiveMPC",
    "RunRecord",
    "Scenario",
    "StepInfo",
    "UnsupportedRobot",
    "ZOHDiscretizer",
    "__version__",
    "as_reference",
    "default_reference",
    "discretize",
    "expm",
    "iafv",
    "load_record",
    "load_robot",
    "make_controller",
    "make_scenario",
    "max_abs_error",
    "rmse",
    "rmse_per_joint",
    "run",
    "save_record",
]
