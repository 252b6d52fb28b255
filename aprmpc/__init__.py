"""aprmpc: robust adaptive model predictive control of robot arms.

Pinocchio gives the rigid-body dynamics and their analytic derivatives, ProxQP solves
the MPC's quadratic programs. See ``docs/ARCHITECTURE.md`` for the data flow.
"""

from .discretize import ZOHDiscretizer, discretize, expm
from .exceptions import (
    AprmpcError,
    DimensionError,
    NonFiniteError,
    RecordError,
    RobotFileError,
    RobotNotFound,
    UnsupportedRobot,
)
from .metrics import iafv, max_abs_error, rmse, rmse_per_joint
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

__version__ = "0.1.0"

__all__ = [
    "KNOWN_ROBOTS",
    "AprmpcError",
    "Constant",
    "DimensionError",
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
    "RunRecord",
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
    "max_abs_error",
    "rmse",
    "rmse_per_joint",
    "save_record",
]
