"""Robot models: load an arm and evaluate its rigid-body dynamics with Pinocchio.

The dynamics are ``M(q) a + C(q, v) v + G(q) = tau`` and the state is ``x = [q; v]``.
Every quantity comes from Pinocchio: CRBA for ``M``, RNEA for ``G`` and inverse
dynamics, ``computeCoriolisMatrix`` for ``C``, ABA for the forward dynamics and
``computeABADerivatives`` for the analytic linearisation.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from .._validation import as_vector
from ..exceptions import RobotFileError, RobotNotFound, UnsupportedRobot

logger = logging.getLogger(__name__)

ROBOTS_DIR = Path(__file__).resolve().parents[2] / "robots"
THREE_LINK_URDF = ROBOTS_DIR / "three_link_arm.urdf"


@dataclass(frozen=True)
class _Known:
    """A robot ``load_robot`` knows by name."""

    source: str  # "file" or "erd"
    target: str  # URDF path or example-robot-data name
    gravity: float
    home: tuple[float, ...] | None = None  # None: zeros / erd's q0
    lock: tuple[str, ...] = ()  # joints locked at their home value


KNOWN_ROBOTS: dict[str, _Known] = {
    "three_link": _Known("file", str(THREE_LINK_URDF), 9.8),
    "ur5": _Known("erd", "ur5", 9.81, home=(0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0)),
    "panda": _Known(
        "erd", "panda", 9.81, lock=("panda_finger_joint1", "panda_finger_joint2")
    ),
}


class RobotModel:
    """A fixed-base arm with ``nq == nv`` and its dynamics.

    Build one with :func:`load_robot`. The object owns its own ``pinocchio.Data``
    workspace; use :meth:`copy` to get an independent one (e.g. for a plant).

    Attributes
    ----------
    name : str
        Robot name (``"three_link"``, ``"ur5"``, ... or the URDF file stem).
    model : pinocchio.Model
        The kinematic and inertial model.
    visual_model : pinocchio.GeometryModel or None
        Visual geometry for the replay, when the loader provides it.
    urdf_path : pathlib.Path or None
        The URDF the model came from.
    package_dirs : list of str
        Folders that resolve ``package://`` mesh paths.
    nq, nv, nx : int
        Configuration, velocity and state sizes (``nx = nq + nv``).
    q_min, q_max : ndarray, shape (nq,)
        Joint position limits [rad].
    v_max : ndarray, shape (nv,)
        Joint speed limits [rad/s].
    tau_max : ndarray, shape (nv,)
        Joint torque limits [N·m] (the URDF effort limits).
    q_home : ndarray, shape (nq,)
        A neutral configuration references are centred on.
    ee_frame : str
        Name of the frame used as end effector (the last frame of the tree).
    """

    def __init__(
        self,
        model: pin.Model,
        *,
        name: str,
        visual_model: pin.GeometryModel | None = None,
        urdf_path: Path | None = None,
        package_dirs: list[str] | None = None,
        q_home: np.ndarray | None = None,
    ) -> None:
        if model.nq != model.nv:
            raise UnsupportedRobot(
                f"robot {name!r} has nq={model.nq} != nv={model.nv} (continuous or "
                "free-flyer joints); aprmpc controls arms with revolute/prismatic joints only"
            )
        if model.nq == 0:
            raise UnsupportedRobot(f"robot {name!r} has no actuated joint")
        self.name = name
        self.model = model
        self.data = model.createData()
        self.visual_model = visual_model
        self.urdf_path = urdf_path
        self.package_dirs = list(package_dirs or [])
        self.nq = model.nq
        self.nv = model.nv
        self.nx = model.nq + model.nv
        self.q_min = np.array(model.lowerPositionLimit, dtype=float)
        self.q_max = np.array(model.upperPositionLimit, dtype=float)
        self.v_max = np.array(model.velocityLimit, dtype=float)
        self.tau_max = np.array(model.effortLimit, dtype=float)
        if np.any(self.tau_max <= 0):
            raise UnsupportedRobot(
                f"robot {name!r} has a non-positive effort limit {self.tau_max}; "
                "set <limit effort=...> for every joint in the URDF"
            )
        self.q_home = (
            np.zeros(self.nq) if q_home is None else as_vector(q_home, self.nq, "q_home")
        )
        self.ee_frame = model.frames[model.nframes - 1].name
        self._ee_id = model.getFrameId(self.ee_frame)
        self._zeros = np.zeros(self.nv)
        # Constant block structure of the state Jacobians, filled in place by linearize.
        n = self.nv
        self._A_l = np.zeros((2 * n, 2 * n))
        self._A_l[:n, n:] = np.eye(n)
        self._B_l = np.zeros((2 * n, n))

    # ------------------------------------------------------------------ utilities
    @property
    def gravity_vector(self) -> np.ndarray:
        """Gravity acceleration in the world frame [m/s²], shape (3,)."""
        return np.array(self.model.gravity.linear)

    def copy(self) -> RobotModel:
        """Return an independent copy (own ``pinocchio.Model`` and ``Data``)."""
        return RobotModel(
            self.model.copy(),
            name=self.name,
            visual_model=self.visual_model,
            urdf_path=self.urdf_path,
            package_dirs=self.package_dirs,
            q_home=self.q_home,
        )

    def _check(self, q: np.ndarray, v: np.ndarray | None = None) -> None:
        as_vector(q, self.nq, "q")
        if v is not None:
            as_vector(v, self.nv, "v")

    # ------------------------------------------------------------------ dynamics
    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Joint-space inertia matrix ``M(q)`` [kg·m²], shape (nv, nv), symmetric."""
        self._check(q)
        M = pin.crba(self.model, self.data, q)
        return np.triu(M) + np.triu(M, 1).T

    def coriolis_matrix(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Coriolis matrix ``C(q, v)``, shape (nv, nv), with ``C v`` the Coriolis and
        centrifugal torques and ``Ṁ - 2C`` skew-symmetric."""
        self._check(q, v)
        return pin.computeCoriolisMatrix(self.model, self.data, q, v).copy()

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """Generalised gravity torque ``G(q)`` [N·m], shape (nv,)."""
        self._check(q)
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    def nonlinear_effects(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``C(q, v) v + G(q)`` [N·m], shape (nv,)."""
        self._check(q, v)
        return pin.nonLinearEffects(self.model, self.data, q, v).copy()

    def forward_dynamics(self, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Joint accelerations ``a = M⁻¹ (tau - C v - G)`` [rad/s²], shape (nv,)."""
        self._check(q, v)
        as_vector(tau, self.nv, "tau")
        return pin.aba(self.model, self.data, q, v, tau).copy()

    def inverse_dynamics(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """Torques ``tau = M a + C v + G`` [N·m] that produce accelerations ``a``."""
        self._check(q, v)
        as_vector(a, self.nv, "a")
        return pin.rnea(self.model, self.data, q, v, a).copy()

    def potential_energy(self, q: np.ndarray) -> float:
        """Gravitational potential energy [J]."""
        self._check(q)
        return float(pin.computePotentialEnergy(self.model, self.data, q))

    def kinetic_energy(self, q: np.ndarray, v: np.ndarray) -> float:
        """Kinetic energy ``½ vᵀ M v`` [J]."""
        self._check(q, v)
        return float(pin.computeKineticEnergy(self.model, self.data, q, v))

    def ee_position(self, q: np.ndarray) -> np.ndarray:
        """World position of the end-effector frame [m], shape (3,)."""
        self._check(q)
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self._ee_id].translation.copy()

    def linearize(
        self, q: np.ndarray, v: np.ndarray, tau: np.ndarray, *, check: bool = True
    ) -> tuple[np.ndarray, np.ndarray]:
        r"""Continuous-time Jacobians of ``f(x, u) = [v; M⁻¹(u - C v - G)]``.

        .. math::

            A_l = \begin{bmatrix} 0 & I \\ \partial a/\partial q & \partial a/\partial v
            \end{bmatrix}, \qquad
            B_l = \begin{bmatrix} 0 \\ M^{-1} \end{bmatrix}

        from Pinocchio's analytic ABA derivatives (no finite differences).

        Parameters
        ----------
        q, v : ndarray, shape (nv,)
            Linearisation point [rad], [rad/s].
        tau : ndarray, shape (nv,)
            Torque at the linearisation point [N·m].
        check : bool
            Validate shapes and finiteness (the controllers' hot path skips it).

        Returns
        -------
        A_l : ndarray, shape (2 nv, 2 nv)
        B_l : ndarray, shape (2 nv, nv)
            Views of internal buffers, overwritten by the next call: copy to keep.
        """
        if check:
            self._check(q, v)
            as_vector(tau, self.nv, "tau")
        ddq_dq, ddq_dv, Minv = pin.computeABADerivatives(self.model, self.data, q, v, tau)
        n = self.nv
        self._A_l[n:, :n] = ddq_dq
        self._A_l[n:, n:] = ddq_dv
        self._B_l[n:, :] = Minv  # full and symmetric (checked against inv(M) in the tests)
        return self._A_l, self._B_l


def _load_urdf(path: Path, name: str, gravity: float | None) -> RobotModel:
    if not path.is_file():
        raise RobotFileError(f"URDF file not found: {path}")
    try:
        model = pin.buildModelFromUrdf(str(path))
    except Exception as exc:  # pinocchio raises ValueError/RuntimeError on bad XML
        raise RobotFileError(f"cannot parse URDF file {path}: {exc}") from exc
    visual = None
    package_dirs = [str(path.parent), str(path.parent.parent)]
    try:
        visual = pin.buildGeomFromUrdf(
            model, str(path), pin.GeometryType.VISUAL, package_dirs=package_dirs
        )
    except Exception as exc:  # meshes that cannot be found do not stop the dynamics
        logger.warning("visual geometry of %s not loaded: %s", path, exc)
    if gravity is not None:
        model.gravity.linear = np.array([0.0, 0.0, -gravity])
    return RobotModel(model, name=name, visual_model=visual, urdf_path=path,
                      package_dirs=package_dirs)


def _load_erd(spec: _Known, name: str) -> RobotModel:
    from example_robot_data.robots_loader import ROBOTS

    loader = ROBOTS[spec.target]()
    robot = loader.robot
    model, visual = robot.model, robot.visual_model
    q0 = np.array(robot.q0, dtype=float)
    if spec.lock:
        ids = [model.getJointId(j) for j in spec.lock]
        model, visual = pin.buildReducedModel(model, visual, ids, q0)
        keep = [i for i in range(robot.model.nq)
                if robot.model.names[_joint_of_q(robot.model, i)] not in spec.lock]
        q0 = q0[keep]
    model.gravity.linear = np.array([0.0, 0.0, -spec.gravity])
    home = np.array(spec.home) if spec.home is not None else q0
    return RobotModel(
        model,
        name=name,
        visual_model=visual,
        urdf_path=Path(loader.df_path),
        package_dirs=[str(Path(loader.model_path).resolve()),
                      str(Path(loader.model_path).resolve().parent)],
        q_home=home,
    )


def _joint_of_q(model: pin.Model, iq: int) -> int:
    for j in range(1, model.njoints):
        if model.idx_qs[j] <= iq < model.idx_qs[j] + model.nqs[j]:
            return j
    raise IndexError(iq)


def load_robot(name_or_path: str | Path, *, gravity: float | None = None) -> RobotModel:
    """Load a robot by name or from a URDF file.

    Parameters
    ----------
    name_or_path : str or Path
        ``"three_link"`` (the paper's arm, ``robots/three_link_arm.urdf``),
        ``"ur5"``, ``"panda"`` (from example-robot-data; Panda with its fingers locked,
        so ``nq = nv = 7``), or the path of any URDF file of a fixed-base arm.
    gravity : float, optional
        Magnitude of gravity along −z [m/s²]. Default: 9.8 for the paper's arm,
        9.81 otherwise.

    Raises
    ------
    RobotNotFound
        Unknown name that is not a path either; the message lists the known names.
    RobotFileError
        The URDF file is missing or malformed; the message names the file.
    UnsupportedRobot
        The model has continuous/free joints (``nq != nv``) or no effort limits.
    """
    key = str(name_or_path)
    if key in KNOWN_ROBOTS:
        spec = KNOWN_ROBOTS[key]
        if spec.source == "file":
            robot = _load_urdf(Path(spec.target), key, spec.gravity if gravity is None else gravity)
        else:
            robot = _load_erd(spec, key)
            if gravity is not None:
                robot.model.gravity.linear = np.array([0.0, 0.0, -gravity])
        return robot
    path = Path(key)
    if path.suffix.lower() == ".urdf" or path.exists() or "/" in key:
        return _load_urdf(path, path.stem, 9.81 if gravity is None else gravity)
    raise RobotNotFound(key, list(KNOWN_ROBOTS))
