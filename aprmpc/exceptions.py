"""Exceptions raised by aprmpc.

Every error subclasses a builtin users already catch (``ValueError``,
``FileNotFoundError``, ``RuntimeError``) and says what to do about it.
"""

from __future__ import annotations


class AprmpcError(Exception):
    """Base class of every aprmpc error."""


class RobotNotFound(AprmpcError, KeyError):
    """A robot name is neither a known robot nor an existing URDF path.

    Parameters
    ----------
    name : str
        The name that was asked for.
    known : list of str
        The names ``load_robot`` accepts.
    """

    def __init__(self, name: str, known: list[str]) -> None:
        self.name = name
        self.known = sorted(known)
        super().__init__(
            f"unknown robot {name!r}: known robots are {', '.join(self.known)}, "
            "or give the path of a URDF file"
        )

    def __str__(self) -> str:  # KeyError would quote the message otherwise
        return str(self.args[0])


class RobotFileError(AprmpcError, ValueError):
    """A URDF file is missing, unreadable or malformed; the message names the file."""


class UnsupportedRobot(AprmpcError, ValueError):
    """The model loads but aprmpc cannot control it (e.g. ``nq != nv``)."""


class DimensionError(AprmpcError, ValueError):
    """An array argument has the wrong shape; the message names the argument."""


class NonFiniteError(AprmpcError, ValueError):
    """An array argument holds NaN or infinity; the message names the argument."""


class RecordError(AprmpcError, ValueError):
    """A run record on disk is damaged, truncated or of another format version."""


class InfeasibleSettings(AprmpcError, ValueError):
    """The controller's settings leave no admissible tube, terminal set or reference on
    this arm; the message names the joint, the margin and the setting to change."""


class StiffPlantError(AprmpcError, ValueError):
    """The plant is too stiff for its RK4 integrator within the smallest allowed substep
    (e.g. a smoothed Coulomb friction on a very light link); the message says which
    term and what to change."""


class TimeOrderError(AprmpcError, ValueError):
    """A controller was stepped at a time before its previous step; call ``reset(t0)``
    to start a new run."""


class ConfigError(AprmpcError, ValueError):
    """A configuration value is unknown, of the wrong type or out of range.

    Parameters
    ----------
    key : str
        Dotted key of the value (``"controller.lam"``, ``"duration"``).
    message : str
        What is wrong and what is accepted.
    label : str, optional
        How the user wrote the key, when known (``"--set controller.lam"``).
    """

    def __init__(self, key: str, message: str, label: str | None = None) -> None:
        self.key = key
        self.message = message
        self.label = label
        super().__init__(f"{label or key}: {message}")
