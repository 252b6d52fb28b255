"""Campaign files: arms, controllers and a distribution for every scenario dimension.

A campaign file is TOML::

    [campaign]
    name = "default"
    seed = 20250101          # every run's seeds derive from it
    runs_per_arm = 250       # sampled scenarios per arm; each is run by every controller
    duration = 8.0           # [s]
    Ts = 0.01                # [s]
    arms = ["three_link", "ur5", "panda", "ur10"]
    controllers = "all"      # every name of aprmpc.CONTROLLERS, or a list of names
    exclude_controllers = ["pid"]
    max_wall_s = 60.0        # wall-time budget of one run [s]; beyond it: status "timeout"
    lost_error = 1.0         # [rad] a run whose tracking error stays above it ...
    lost_after = 1.0         # ... for this long [s] is stopped: status "lost" (0: never)
    declare_w = false        # true: APRMPC's W (w_bound) is each run's own disturbance bound
    known_timing = false     # true: every controller is told the run's delay and lag
    known_noise = false      # true: every controller is told the run's sensor noise

    [controllers.aprmpc]     # keyword options of make_controller, per controller
    Np = 10

    [scenario]               # one entry per dimension of DIMENSIONS
    mass_factor = {dist = "uniform", low = 0.8, high = 1.3}
    actuator_lag = {dist = "uniform", low = 0.005, high = 0.03, p = 0.3}

    [faults.torque_loss]     # one table per fault kind of FAULTS
    p = 0.1
    duration = {dist = "uniform", low = 0.5, high = 2.0}

A distribution is a number (a constant) or a table ``{dist = ..., p = ...}`` with ``dist``
one of ``const`` (``value``), ``uniform`` / ``loguniform`` (``low``, ``high``),
``normal`` (``mean``, ``std``, optional ``low``/``high`` clipping) and ``choice``
(``values``, optional ``weights``); ``p`` (default 1) is the probability that the
dimension is active in a run, otherwise it takes its "off" value (no payload, no lag, ...).
Dimensions a file leaves out are off; fault kinds it leaves out never occur.

``declare_w`` (default false: APRMPC's ``W`` is what its options give, the library's
default unless ``[controllers.aprmpc]`` sets ``w_bound`` or ``w_torque``): with true, each
run gives APRMPC the acceleration box that covers that run's additive disturbance and model
mismatch along the reference (:mod:`aprmpc.campaign.inside_w`) — the researcher declares
the disturbance they design for — so every run without a structural part lies inside
APRMPC's ``W``.

``known_timing`` (default false): with true, every controller is told the run's measurement
delay (exactly, in samples) and its actuator time constant times the run's
``lag_model_factor`` (the researcher's estimate of their drive), which it compensates
(:mod:`aprmpc.control.timing`); with false the controllers run without knowing them.

``known_noise`` (default false): with true, every controller is told the run's measurement
noise (``noise_q``, ``noise_v``: its sensors' data sheet) and filters its measurements by
the state observer on its model (:mod:`aprmpc.control.observer`).
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

#: scenario dimensions: name -> (off value, unit and meaning)
DIMENSIONS: dict[str, tuple[object, str]] = {
    "mass_factor": (1.0, "factor on each link's mass and inertia, drawn per link"),
    "payload_fraction": (0.0, "payload mass as a share of the arm's moving mass"),
    "payload_pickup": (None, "time the payload is picked up [s] (off: carried from the start)"),
    "payload_hold": (None, "time the payload is held before it is released [s] (off: kept)"),
    "viscous_share": (0.0, "viscous friction, share of the torque scale per rad/s"),
    "coulomb_share": (0.0, "Coulomb friction, share of the torque scale"),
    "coulomb_eps": (0.01, "velocity scale of the Coulomb smoothing [rad/s]"),
    "disturbance_share": (0.0, "multi-sine torque disturbance peak, share of the torque scale"),
    "disturbance_frequency": (1.0, "frequencies of its 3 components per joint [rad/s]"),
    "torque_noise_share": (0.0, "uniform random torque per sample, share of the torque scale"),
    "noise_q": (0.0, "measurement noise std on q [rad]"),
    "noise_v": (0.0, "measurement noise std on v [rad/s]"),
    "measurement_delay": (0, "measurement delay [samples]"),
    "actuator_lag": (0.0, "first-order actuator time constant [s]"),
    "lag_model_factor": (1.0, "factor on the lag time constant the controllers are told "
                              "(with known_timing)"),
    "elastic_frequency": (0.0, "joint spring: locked-motor natural frequency sqrt(K/J) [rad/s]"),
    "elastic_damping": (0.1, "joint damper: damping ratio of that mode"),
    "motor_inertia_ratio": (0.5, "motor inertia as a share of the joint's effective inertia"),
    "reference_amplitude": (1.0, "factor on the default reference's amplitudes"),
    "reference_frequency": (1.0, "factor on the default reference's frequencies"),
}

#: fault kinds and the parameters of each (besides p and start)
FAULTS: dict[str, tuple[str, ...]] = {
    "sensor_dropout": ("duration",),
    "measurement_burst": ("duration", "value"),
    "torque_loss": ("duration", "factor"),
    "torque_spike": ("duration", "torque_share"),
    "reference_jump": ("offset",),
}
_FAULT_DEFAULTS = {"start": {"dist": "uniform", "low": 1.0, "high": 6.0},
                   "duration": 0.1, "value": float("nan"), "factor": 0.5,
                   "torque_share": 0.5, "offset": 0.05}


@dataclass(frozen=True)
class Dist:
    """A distribution of one scenario dimension (see the module docstring)."""

    kind: str = "const"
    value: object = None
    low: float | None = None
    high: float | None = None
    mean: float | None = None
    std: float | None = None
    values: tuple | None = None
    weights: tuple | None = None
    p: float = 1.0

    @classmethod
    def parse(cls, raw: object, where: str) -> Dist:
        """A number, list or table of a campaign file as a :class:`Dist`."""
        if not isinstance(raw, dict):
            if isinstance(raw, str) and raw.lower() in ("nan", "inf", "-inf"):
                raw = float(raw)
            if not isinstance(raw, (int, float)) or isinstance(raw, bool):
                raise ValueError(f"{where}: a distribution is a number or a table with 'dist', "
                                 f"got {raw!r}")
            return cls("const", value=raw)
        raw = dict(raw)
        kind = raw.pop("dist", "const")
        p = float(raw.pop("p", 1.0))
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"{where}: p must be in [0, 1], got {p}")
        need = {"const": ("value",), "uniform": ("low", "high"), "loguniform": ("low", "high"),
                "normal": ("mean", "std"), "choice": ("values",)}
        if kind not in need:
            raise ValueError(f"{where}: unknown dist {kind!r}: known are {', '.join(need)}")
        allowed = set(need[kind]) | ({"low", "high"} if kind == "normal" else set()) | (
            {"weights"} if kind == "choice" else set())
        bad = set(raw) - allowed
        missing = set(need[kind]) - set(raw)
        if bad or missing:
            raise ValueError(f"{where}: dist {kind!r} takes {sorted(allowed)}; "
                             f"unknown {sorted(bad)}, missing {sorted(missing)}")
        if kind == "choice":
            raw["values"] = tuple(float(v) if isinstance(v, str) else v for v in raw["values"])
            if not raw["values"]:
                raise ValueError(f"{where}: choice needs at least one value")
            if "weights" in raw:
                raw["weights"] = tuple(float(w) for w in raw["weights"])
                if len(raw["weights"]) != len(raw["values"]) or min(raw["weights"]) < 0:
                    raise ValueError(f"{where}: weights must be >= 0, one per value")
        if kind in ("uniform", "loguniform") and not raw["low"] <= raw["high"]:
            raise ValueError(f"{where}: low must be <= high, got {raw['low']} > {raw['high']}")
        if kind == "loguniform" and not raw["low"] > 0:
            raise ValueError(f"{where}: loguniform needs low > 0, got {raw['low']}")
        return cls(kind, p=p, **raw)

    def sample(self, rng: np.random.Generator, size: int | None = None, off: object = None):
        """One draw (or ``size`` draws) from ``rng``; ``off`` when inactive (prob. 1 − p)."""
        active = self.p >= 1.0 or rng.random() < self.p
        if not active:
            return off if size is None else [off] * size
        n = 1 if size is None else size
        if self.kind == "const":
            out = [self.value] * n
        elif self.kind == "uniform":
            out = rng.uniform(self.low, self.high, n).tolist()
        elif self.kind == "loguniform":
            out = np.exp(rng.uniform(math.log(self.low), math.log(self.high), n)).tolist()
        elif self.kind == "normal":
            x = rng.normal(self.mean, self.std, n)
            out = np.clip(x, -np.inf if self.low is None else self.low,
                          np.inf if self.high is None else self.high).tolist()
        else:
            w = None
            if self.weights is not None:
                w = np.asarray(self.weights, float) / np.sum(self.weights)
            out = [self.values[i] for i in rng.choice(len(self.values), size=n, p=w)]
        return out[0] if size is None else out


@dataclass
class CampaignSpec:
    """A parsed campaign file.

    Attributes
    ----------
    name : str
    seed : int
        Campaign seed; every run's seed derives from it, the arm and the run index.
    runs_per_arm : int
        Sampled scenarios per arm; each is run by every controller.
    duration, Ts : float
        Run length and sampling time [s].
    arms : list of str
        Names of :data:`aprmpc.KNOWN_ROBOTS` or URDF paths.
    controllers : list of str
        Names of :data:`aprmpc.CONTROLLERS` (resolved from ``"all"`` minus
        ``exclude_controllers`` when the file is read).
    options : dict
        Keyword options per controller name.
    scenario : dict[str, Dist]
    faults : dict[str, dict[str, Dist]]
        Per fault kind: ``p`` (as a Dist of probability), ``start`` and its parameters.
    max_wall_s : float
        Wall-time budget of one run [s].
    declare_w : bool
        Give APRMPC each run's own disturbance bound as its ``W`` (module docstring).
    known_timing : bool
        Tell every controller the run's measurement delay and actuator lag (module
        docstring).
    known_noise : bool
        Tell every controller the run's measurement noise (module docstring).
    lost_error, lost_after : float
        A run whose measured tracking error ``max_i |q_i − q_r,i|`` stays above
        ``lost_error`` [rad] for ``lost_after`` [s] is stopped and recorded as ``lost``
        (a wall-time budget, like ``max_wall_s``: the runs an MPC loses otherwise spend
        10–60 s solving failing QPs); ``lost_error = 0`` never stops a run.
    """

    name: str
    seed: int
    runs_per_arm: int
    duration: float
    Ts: float
    arms: list[str]
    controllers: list[str]
    options: dict = field(default_factory=dict)
    scenario: dict = field(default_factory=dict)
    faults: dict = field(default_factory=dict)
    max_wall_s: float = 60.0
    declare_w: bool = False
    known_timing: bool = False
    known_noise: bool = False
    lost_error: float = 0.0
    lost_after: float = 1.0
    source: str = ""

    def spec_hash(self) -> str:
        """Hash of everything that defines the runs, **except** ``runs_per_arm`` (so a
        campaign can be extended by asking for more runs) and the lost-run rule (a budget)
        [16 hex digits]."""
        d = asdict(self)
        d.pop("runs_per_arm")
        d.pop("source")
        d.pop("lost_error")  # a budget, like the run ids leave it out
        d.pop("lost_after")
        for key in ("declare_w", "known_timing", "known_noise"):
            if not d[key]:  # hashes of campaigns made before the options are kept
                d.pop(key)
        text = json.dumps(d, sort_keys=True, default=repr)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def _resolve_controllers(raw, exclude) -> list[str]:
    from ..control.factory import CONTROLLERS

    names = list(CONTROLLERS) if raw in (None, "all") else list(raw)
    unknown = [n for n in names + list(exclude) if n not in CONTROLLERS]
    if unknown:
        raise ValueError(f"unknown controller(s) {unknown}: registered controllers are "
                         f"{', '.join(CONTROLLERS)}")
    out = [n for n in names if n not in exclude]
    if not out:
        raise ValueError("the campaign names no controller")
    return out


def parse_campaign(data: dict, source: str = "") -> CampaignSpec:
    """Build a :class:`CampaignSpec` from the parsed TOML ``data``.

    Raises
    ------
    ValueError
        Unknown table, key, dimension, fault kind, distribution or controller; the message
        names it and lists the known ones.
    """
    unknown = set(data) - {"campaign", "controllers", "scenario", "faults"}
    if unknown:
        raise ValueError(f"unknown table(s) {sorted(unknown)}: tables are campaign, "
                         "controllers, scenario, faults")
    c = dict(data.get("campaign", {}))
    keys = {"name", "seed", "runs_per_arm", "duration", "Ts", "arms", "controllers",
            "exclude_controllers", "max_wall_s", "declare_w", "known_timing", "known_noise",
            "lost_error", "lost_after"}
    if set(c) - keys:
        raise ValueError(f"[campaign]: unknown key(s) {sorted(set(c) - keys)}; keys are "
                         f"{sorted(keys)}")
    spec = CampaignSpec(
        name=str(c.get("name", "campaign")), seed=int(c.get("seed", 0)),
        runs_per_arm=int(c.get("runs_per_arm", 10)), duration=float(c.get("duration", 8.0)),
        Ts=float(c.get("Ts", 0.01)), arms=[str(a) for a in c.get("arms", ["three_link"])],
        controllers=_resolve_controllers(c.get("controllers", "all"),
                                         c.get("exclude_controllers", [])),
        max_wall_s=float(c.get("max_wall_s", 60.0)), source=source)
    for key in ("declare_w", "known_timing", "known_noise"):
        flag = c.get(key, False)
        if not isinstance(flag, bool):
            raise ValueError(f"[campaign]: {key} must be true or false, got {flag!r}")
        setattr(spec, key, flag)
    for key in ("lost_error", "lost_after"):
        val = c.get(key, getattr(spec, key))
        if isinstance(val, bool) or not isinstance(val, (int, float)) or not (
                math.isfinite(val) and val >= 0):
            raise ValueError(f"[campaign]: {key} must be a number >= 0, got {val!r}")
        setattr(spec, key, float(val))
    if spec.runs_per_arm < 0 or not (spec.duration > 0 and spec.Ts > 0):
        raise ValueError("[campaign]: runs_per_arm must be >= 0, duration and Ts > 0")
    if not spec.arms:
        raise ValueError("[campaign]: arms is empty")
    opts = data.get("controllers", {})
    bad = [k for k in opts if k not in spec.controllers]
    if bad:
        raise ValueError(f"[controllers]: options for {bad}, which the campaign does not run "
                         f"({', '.join(spec.controllers)})")
    spec.options = {k: dict(v) for k, v in opts.items()}
    for key, raw in data.get("scenario", {}).items():
        if key not in DIMENSIONS:
            raise ValueError(f"[scenario]: unknown dimension {key!r}; dimensions are "
                             f"{', '.join(DIMENSIONS)}")
        spec.scenario[key] = Dist.parse(raw, f"scenario.{key}")
    for kind, table in data.get("faults", {}).items():
        if kind not in FAULTS:
            raise ValueError(f"[faults]: unknown fault {kind!r}; faults are {', '.join(FAULTS)}")
        table = dict(table)
        allowed = {"p", "start", *FAULTS[kind]}
        if set(table) - allowed:
            raise ValueError(f"[faults.{kind}]: unknown key(s) {sorted(set(table) - allowed)}; "
                             f"keys are {sorted(allowed)}")
        p = float(table.pop("p", 0.0))
        if not 0 <= p <= 1:
            raise ValueError(f"[faults.{kind}]: p must be in [0, 1], got {p}")
        parsed = {"p": p}
        for key in ("start", *FAULTS[kind]):
            parsed[key] = Dist.parse(table.get(key, _FAULT_DEFAULTS[key]), f"faults.{kind}.{key}")
        spec.faults[kind] = parsed
    return spec


def load_campaign(path: str | Path) -> CampaignSpec:
    """Read and validate a campaign file (TOML).

    Raises
    ------
    FileNotFoundError
        The file does not exist.
    ValueError
        The file is not valid TOML or not a valid campaign (the message says where).
    """
    path = Path(path)
    text = path.read_text()
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML: {exc}") from None
    return parse_campaign(data, source=str(path))
