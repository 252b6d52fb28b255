"""The run's own settings (the top level of a run configuration) and their checks."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..exceptions import ConfigError

__all__ = ["COMPONENTS", "MAX_SAMPLES", "MAX_SUBSTEPS", "RunSettings", "check_run_settings"]

#: the tables of a run configuration
COMPONENTS = ("robot", "controller", "scenario", "plant", "reference")
#: most samples a run may have: beyond 2**53 the sample times t0 + k Ts are not exact
MAX_SAMPLES = 2**53
#: most RK4 substeps of the plant per control sample
MAX_SUBSTEPS = 10**6


@dataclass
class RunSettings:
    """The run's own settings: the top level of a run configuration.

    Attributes
    ----------
    duration : float
        Run length [s]; ``round(duration / Ts)`` samples, at least 2.
    Ts : float
        Sampling time of the controller [s].
    seed : int
        Seed of the scenario's random torque and noise (>= 0).
    start : str
        ``"rest"``: start at ``[q_r(t0); 0]``; ``"reference"``: on ``[q_r(t0); v_r(t0)]``.
    x0 : list of float, optional
        Start state ``[q; v]`` (2 nv values); overrides ``start``.
    t0 : float
        Start time [s].
    record_predictions : bool
        Record the MPC's predicted trajectory at every step.
    """

    duration: float = 10.0
    Ts: float = 0.01
    seed: int = 0
    start: str = "rest"
    x0: list[float] | None = None
    t0: float = 0.0
    record_predictions: bool = False


_STARTS = ("rest", "reference")


def check_run_settings(config) -> RunSettings:
    """The checked top-level values of ``config`` (a :class:`~aprmpc.config.layers.RunConfig`).

    Raises
    ------
    ConfigError
        A value of the wrong type or out of range (the key names it).
    """
    from .options import dataclass_options

    top = {k: v for k, v in config.doc.items() if k not in COMPONENTS}
    s = RunSettings(**dataclass_options(RunSettings, "a run configuration").check(top, ""))
    for name in ("duration", "Ts"):
        v = getattr(s, name)
        if not (math.isfinite(v) and v > 0):
            raise ConfigError(name, f"must be a finite number of seconds > 0, got {v!r}")
    if not math.isfinite(s.t0):
        raise ConfigError("t0", f"must be a finite time [s], got {s.t0!r}")
    if s.seed < 0:
        raise ConfigError("seed", f"must be >= 0, got {s.seed}")
    if s.start not in _STARTS:
        raise ConfigError("start", f"must be one of {', '.join(_STARTS)}, got {s.start!r}")
    # the key to blame for a bad sample count: Ts when only Ts was set, else duration
    key = "Ts" if "Ts" in config.provenance and "duration" not in config.provenance \
        else "duration"
    ratio = s.duration / s.Ts
    if not math.isfinite(ratio) or ratio > MAX_SAMPLES:
        raise ConfigError(key, f"duration = {s.duration:g} s at Ts = {s.Ts:g} s is {ratio:.3g} "
                               "samples, more than 2**53 (sample times would not be exact)")
    n = round(ratio)
    if n < 2:
        raise ConfigError(key, f"Ts = {s.Ts:g} s and duration = {s.duration:g} s give "
                               f"{n} samples; a run needs at least 2 (Ts <= duration / 2)")
    return s
