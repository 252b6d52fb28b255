"""Controllers by name, as the command-line tools and benchmarks pick them."""

from __future__ import annotations

from .computed_torque import ComputedTorque
from .controller import Controller
from .mpc import APRMPC, LinearMPC, OffsetFreeMPC
from .pid import PID, FairPID

CONTROLLERS: dict[str, type[Controller]] = {
    "aprmpc": APRMPC,
    "mpc": LinearMPC,
    "ofmpc": OffsetFreeMPC,
    "pid": PID,
    "pid-fair": FairPID,
    "ctc": ComputedTorque,
}


def make_controller(name: str, robot, reference, Ts: float = 0.01, **options) -> Controller:
    """Build controller ``name`` (one of :data:`CONTROLLERS`) with keyword ``options``.

    Raises
    ------
    ValueError
        Unknown name; the message lists the known ones.
    """
    try:
        cls = CONTROLLERS[name]
    except KeyError:
        raise ValueError(
            f"unknown controller {name!r}: known controllers are {', '.join(CONTROLLERS)}"
        ) from None
    return cls(robot, reference, Ts, **options)
