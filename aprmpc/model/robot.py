"""Robot models: load an arm and evaluate its rigid-body dynamics with Pinocchio.

The dynamics are ``M(q) a + C(q, v) v + G(q) = tau`` and the state is ``x = [q; v]``.
Every quantity comes from Pinocchio: CRBA for ``M``, RNEA for ``G`` and inverse
dynamics, ``computeCoriolisMatrix`` for ``C``, ABA for the forward dynamics and
``computeABADerivatives`` for the analytic linearisation.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import pinocchio as pin

from .._validation import as_vector
from ..exceptions import RobotFileError, RobotNotFound, UnsupportedRobot

logger = logging.getLogger(__name__)

ROBOTS_DIR = Path(str(resources.files("aprmpc.robots")))  # robots/ installed as package data
THREE_LINK_URDF = ROBOTS_DIR / "three_link_arm.urdf"


#: largest URDF file load_robot reads [bytes] (example-robot-data's are below 1 MB)
MAX_URDF_BYTES = 64 * 2**20
#: smallest eigenvalue of M(q_home) accepted [kg·m²]; below it the arm is numerically
#: massless on some joint and any simulation of it blows up
MIN_INERTIA = 1e-12

_UR_HOME = (0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0)
_PANDA_HOME = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)


@dataclass(frozen=True)
class _Known:
    """A robot ``load_robot`` knows by name."""

    source: str  # "file" (a URDF of this repository) or "erd" (example-robot-data)
    target: str  # URDF path, or its sub-path inside example-robot-data's robots folder
    gravity: float
    home: tuple[float, ...] | None = None  # None: zeros clipped into the limits
    lock: tuple[str, ...] = ()  # joints locked at their home value


KNOWN_ROBOTS: dict[str, _Known] = {
    "three_link": _Known("file", str(THREE_LINK_URDF), 9.8),
    "ur3": _Known("erd", "ur_description/urdf/ur3_robot.urdf", 9.81, home=_UR_HOME),
    "ur5": _Known("erd", "ur_description/urdf/ur5_robot.urdf", 9.81, home=_UR_HOME),
    "ur10": _Known("erd", "ur_description/urdf/ur10_robot.urdf", 9.81, home=_UR_HOME),
    "panda": _Known("erd", "panda_description/urdf/panda.urdf", 9.81, home=_PANDA_HOME,
                    lock=("panda_finger_joint1", "panda_finger_joint2")),
    "xarm7": _Known("erd", "xarm_description/urdf/xarm7.urdf", 9.81),
    "z1": _Known("erd", "z1_description/urdf/z1.urdf", 9.81,
                 home=(0.0, 0.262, -0.262, 0.0, 0.0, 0.0, 0.0)),
    "so100": _Known("erd", "so_arm_description/urdf/so100.urdf", 9.81),
    "so101": _Known("erd", "so_arm_description/urdf/so101.urdf", 9.81),
    "talos_arm": _Known("erd", "talos_data/robots/talos_left_arm.urdf", 9.81,
                        home=(0.173, 0.0, -0.525, 0.0, 0.0, 0.1, 0.0)),
    "finger_edu": _Known("erd", "finger_edu_description/robots/finger_edu.urdf", 9.81),
}

#: home configurations of example-robot-data URDFs loaded by path, by file name
_HOME_BY_FILE: dict[str, tuple[float, ...]] = {
    Path(k.target).name: k.home for k in KNOWN_ROBOTS.values()
    if k.source == "erd" and k.home is not None and not k.lock
}
for _name in ("ur3_joint_limited_robot.urdf", "ur5_joint_limited_robot.urdf",
              "ur10_joint_limited_robot.urdf", "ur3_gripper.urdf", "ur5_gripper.urdf"):
    _HOME_BY_FILE[_name] = _UR_HOME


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
        if not np.all((self.tau_max > 0) & np.isfinite(self.tau_max)):
            raise UnsupportedRobot(
                f"robot {name!r} has a non-positive or infinite effort limit {self.tau_max}; "
                "set <limit effort=...> for every joint in the URDF, or load it with "
                "load_robot(path, effort_limit=...)"
            )
        if not np.all((self.v_max > 0) & np.isfinite(self.v_max)):
            raise UnsupportedRobot(
                f"robot {name!r} has a non-positive or infinite velocity limit {self.v_max}; "
                "set <limit velocity=...> for every joint in the URDF, or load it with "
                "load_robot(path, velocity_limit=...)"
            )
        if not np.all(self.q_min <= self.q_max) or np.isnan(self.q_min + self.q_max).any():
            raise UnsupportedRobot(f"robot {name!r} has joint limits with lower > upper: "
                                   f"{self.q_min} > {self.q_max}")
        _check_inertias(model, name)
        self.q_home = (
            np.zeros(self.nq) if q_home is None else as_vector(q_home, self.nq, "q_home")
        )
        _check_mass_matrix(model, self.q_home, name)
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


def _check_inertias(model: pin.Model, name: str) -> None:
    """Refuse a body whose mass is negative or not finite, or whose rotational inertia is
    not physically consistent (eigenvalues >= 0 and the triangle inequality
    ``λ1 + λ2 >= λ3``, both up to 1e-9 of the trace)."""
    for j in range(1, model.njoints):
        inertia = model.inertias[j]
        body = f"the body of joint {model.names[j]!r} of robot {name!r}"
        m = float(inertia.mass)
        rot = np.array(inertia.inertia, dtype=float)
        if not (np.isfinite(m) and m >= 0 and np.all(np.isfinite(rot))
                and np.all(np.isfinite(inertia.lever))):
            raise UnsupportedRobot(f"{body} has a negative or non-finite mass or inertia "
                                   f"(mass {m} kg)")
        ev = np.linalg.eigvalsh(0.5 * (rot + rot.T))
        tol = 1e-9 * max(float(np.abs(ev).sum()), 1e-300)
        if ev[0] < -tol or ev[0] + ev[1] < ev[2] - tol or np.abs(rot - rot.T).max() > tol:
            raise UnsupportedRobot(
                f"{body} has a physically inconsistent rotational inertia (principal moments "
                f"{ev.tolist()} kg·m²: each must be >= 0 and no larger than the sum of the "
                "other two); fix its <inertia> in the URDF")


def _check_mass_matrix(model: pin.Model, q: np.ndarray, name: str) -> None:
    """Refuse an arm whose joint-space inertia at ``q`` is not finite or not positive
    definite beyond :data:`MIN_INERTIA` (a joint that moves no mass)."""
    M = pin.crba(model, model.createData(), q)
    M = np.triu(M) + np.triu(M, 1).T
    if not np.all(np.isfinite(M)):
        raise UnsupportedRobot(f"robot {name!r}: the joint-space inertia M(q_home) is not finite "
                               "(absurd masses or lengths in the URDF?)")
    ev = np.linalg.eigvalsh(M)
    if not ev[0] > max(MIN_INERTIA, 1e-12 * ev[-1]):
        weakest = int(np.argmin(np.diag(M)))
        raise UnsupportedRobot(
            f"robot {name!r}: the joint-space inertia M(q_home) is singular or nearly so "
            f"(smallest eigenvalue {ev[0]:.3g} kg·m², largest {ev[-1]:.3g}); joint "
            f"{model.names[_joint_of_q(model, weakest)]!r} moves (almost) no mass: give the "
            "links after it a mass and inertia")


def _package_dirs(path: Path) -> list[str]:
    """Folders that resolve ``package://`` mesh paths of the URDF at ``path``: every
    ancestor folder, so ``package://example-robot-data/robots/...`` (found from the
    ``share`` folder) and ``package://<pkg>/...`` (from the package's parent) both work."""
    path = path.resolve()
    return [str(p) for p in path.parents][:8]


def _limit_override(value, size: int, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(size, float(arr))
    if arr.shape != (size,):
        raise ValueError(f"{name} must be a scalar or have shape ({size},), got {arr.shape}")
    if not np.all(np.isfinite(arr) & (arr > 0)):
        raise ValueError(f"{name} must be finite and > 0, got {arr}")
    return arr


def _default_home(model: pin.Model, home) -> np.ndarray:
    """The given home (or zeros), moved to at least 10 % of each finite range from the
    limits: a home on a limit (zeros for a gripper or a pitch joint that ends at 0) leaves
    a reference centred on it no room to move."""
    lo = np.array(model.lowerPositionLimit, dtype=float)
    hi = np.array(model.upperPositionLimit, dtype=float)
    q = np.zeros(model.nq) if home is None else np.array(home, dtype=float)
    finite = np.isfinite(lo) & np.isfinite(hi) & (hi > lo)
    pad = np.where(finite, 0.1 * (hi - lo), 0.0)
    return np.where(finite, np.clip(q, lo + pad, hi - pad), q)


def _load_urdf(path: Path, name: str, gravity: float | None, *, home=None,
               lock: tuple[str, ...] = (), effort_limit=None,
               velocity_limit=None) -> RobotModel:
    if not path.is_file():
        raise RobotFileError(f"URDF file not found: {path}")
    size = path.stat().st_size
    if size > MAX_URDF_BYTES:
        raise RobotFileError(f"URDF file {path} is {size} bytes, more than the "
                             f"{MAX_URDF_BYTES} load_robot reads")
    try:
        model = pin.buildModelFromUrdf(str(path))
    except Exception as exc:  # pinocchio raises ValueError/RuntimeError on bad XML
        raise RobotFileError(f"cannot parse URDF file {path}: {exc}") from exc
    visual = None
    package_dirs = _package_dirs(path)
    try:
        visual = pin.buildGeomFromUrdf(
            model, str(path), pin.GeometryType.VISUAL, package_dirs=package_dirs
        )
    except Exception as exc:  # meshes that cannot be found do not stop the dynamics
        logger.warning("visual geometry of %s not loaded: %s", path, exc)
    if home is None:
        home = _HOME_BY_FILE.get(path.name) if name == path.stem else None
        if home is not None and len(home) != model.nq:
            home = None
    if lock:
        full_home = _default_home(model, None)
        ids = [model.getJointId(j) for j in lock]
        keep = [i for i in range(model.nq) if model.names[_joint_of_q(model, i)] not in lock]
        if home is not None:
            full_home[keep] = home
        if visual is not None:
            model, visual = pin.buildReducedModel(model, visual, ids, full_home)
        else:
            model = pin.buildReducedModel(model, ids, full_home)
    if gravity is not None:
        model.gravity.linear = np.array([0.0, 0.0, -gravity])
    if effort_limit is not None:
        model.effortLimit = _limit_override(effort_limit, model.nv, "effort_limit")
    if velocity_limit is not None:
        model.velocityLimit = _limit_override(velocity_limit, model.nv, "velocity_limit")
    return RobotModel(model, name=name, visual_model=visual, urdf_path=path,
                      package_dirs=package_dirs, q_home=_default_home(model, home))


def _erd_urdf(subpath: str) -> Path:
    """Absolute path of a URDF shipped by example-robot-data."""
    try:
        from example_robot_data.utils import getModelPath
    except ImportError as exc:  # pragma: no cover - a declared dependency
        raise RobotFileError(
            "example-robot-data is not installed: pip install example-robot-data") from exc
    return Path(getModelPath(subpath)) / subpath


def _joint_of_q(model: pin.Model, iq: int) -> int:
    for j in range(1, model.njoints):
        if model.idx_qs[j] <= iq < model.idx_qs[j] + model.nqs[j]:
            return j
    raise IndexError(iq)


def load_robot(name_or_path: str | Path, *, gravity: float | None = None,
               effort_limit: float | np.ndarray | None = None,
               velocity_limit: float | np.ndarray | None = None) -> RobotModel:
    """Load a robot by name or from a URDF file.

    Parameters
    ----------
    name_or_path : str or Path
        A name of :data:`KNOWN_ROBOTS` — ``"three_link"`` (the paper's arm,
        ``robots/three_link_arm.urdf``) or an arm of example-robot-data: ``"ur3"``,
        ``"ur5"``, ``"ur10"``, ``"panda"`` (fingers locked, ``nq = nv = 7``), ``"xarm7"``,
        ``"z1"``, ``"so100"``, ``"so101"``, ``"talos_arm"``, ``"finger_edu"``, all with a
        fixed base — or the path of any URDF file of a fixed-base arm. Meshes referred to
        as ``package://...`` are searched in the URDF's ancestor folders.
    gravity : float, optional
        Magnitude of gravity along −z [m/s²]. Default: 9.8 for the paper's arm,
        9.81 otherwise.
    effort_limit, velocity_limit : float or array_like, shape (nv,), optional
        Replace the URDF's torque [N·m] / speed [rad/s] limits, e.g. for a URDF that has
        none.

    Raises
    ------
    RobotNotFound
        Unknown name that is not a path either; the message lists the known names.
    RobotFileError
        The URDF file is missing or malformed; the message names the file.
    UnsupportedRobot
        The model has continuous/free joints (``nq != nv``), no joint, non-positive
        effort or velocity limits, a body with a negative or non-finite mass or a
        physically inconsistent inertia, or a (nearly) singular ``M(q_home)`` (a joint
        that moves no mass); the message names the joint or body.
    """
    key = str(name_or_path)
    limits = {"effort_limit": effort_limit, "velocity_limit": velocity_limit}
    if key in KNOWN_ROBOTS:
        spec = KNOWN_ROBOTS[key]
        path = Path(spec.target) if spec.source == "file" else _erd_urdf(spec.target)
        return _load_urdf(path, key, spec.gravity if gravity is None else gravity,
                          home=spec.home, lock=spec.lock, **limits)
    path = Path(key)
    if path.suffix.lower() == ".urdf" or path.exists() or "/" in key:
        return _load_urdf(path, path.stem, 9.81 if gravity is None else gravity, **limits)
    raise RobotNotFound(key, list(KNOWN_ROBOTS))
