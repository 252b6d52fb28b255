"""aprmpc: robust adaptive model predictive control of robot arms.

Pinocchio gives the rigid-body dynamics and their analytic derivatives, ProxQP solves
the MPC's quadratic programs. The sub-packages follow the data flow: ``model`` (the arm,
its linearisation, references) → ``control`` (the controllers) → ``sim`` (plant,
scenarios, closed loop, metrics) → ``records`` and ``viz`` (run records, plots, replay);
``config`` describes a run as data, ``paper`` reproduces the paper, ``cli`` is the
``aprmpc`` command. See ``docs/ARCHITECTURE.md``.
"""

from .control.computed_torque import ComputedTorque
from .control.controller import Controller, StepInfo
from .control.estimator import GradientEstimator
from .control.factory import CONTROLLERS, make_controller
from .control.mpc import APRMPC, LinearMPC, MPCSettings, OffsetFreeMPC, RobustAdaptiveMPC
from .control.pid import PID, FairPID
from .control.tube import identify_w_bound
from .exceptions import (
    AprmpcError,
    ConfigError,
    DimensionError,
    InfeasibleSettings,
    NonFiniteError,
    RecordError,
    RobotFileError,
    RobotNotFound,
    UnsupportedRobot,
)
from .model.discretize import ZOHDiscretizer, discretize, expm
from .model.reference import (
    Constant,
    MinimumJerk,
    MultiSine,
    PaperReference,
    Reference,
    ReferenceGrid,
    as_reference,
    default_reference,
)
from .model.robot import KNOWN_ROBOTS, RobotModel, load_robot
from .records.reader import StoredRecord, load_record, open_record
from .records.record import RunRecord
from .records.writer import RecordWriter, save_record
from .sim.metrics import iafv, max_abs_error, rmse, rmse_per_joint
from .sim.plant import Plant, PlantConfig
from .sim.runner import run, run_streamed
from .sim.scenarios import SCENARIOS, Scenario, make_scenario
from .sim.truth import estimate_truth

__version__ = "0.3.0"

__all__ = [
    "APRMPC",
    "CONTROLLERS",
    "KNOWN_ROBOTS",
    "PID",
    "SCENARIOS",
    "AprmpcError",
    "ComputedTorque",
    "ConfigError",
    "Constant",
    "Controller",
    "DimensionError",
    "FairPID",
    "GradientEstimator",
    "InfeasibleSettings",
    "LinearMPC",
    "MPCSettings",
    "MinimumJerk",
    "MultiSine",
    "NonFiniteError",
    "OffsetFreeMPC",
    "PaperReference",
    "Plant",
    "PlantConfig",
    "RecordError",
    "RecordWriter",
    "Reference",
    "ReferenceGrid",
    "RobotFileError",
    "RobotModel",
    "RobotNotFound",
    "RobustAdaptiveMPC",
    "RunRecord",
    "Scenario",
    "StepInfo",
    "StoredRecord",
    "UnsupportedRobot",
    "ZOHDiscretizer",
    "__version__",
    "as_reference",
    "default_reference",
    "discretize",
    "estimate_truth",
    "expm",
    "iafv",
    "identify_w_bound",
    "load_record",
    "load_robot",
    "make_controller",
    "make_scenario",
    "max_abs_error",
    "open_record",
    "rmse",
    "rmse_per_joint",
    "run",
    "run_streamed",
    "save_record",
]
