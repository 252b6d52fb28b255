"""The paper's experiments (Jiang, Wu, Sui, Processes 2025, §5) as data, and every choice
the paper leaves open, written down once.

``scripts/reproduce_paper.py`` runs what this module defines and ``tests/test_reproduce.py``
checks it; nothing else should hard-code a setting of the reproduction. Three kinds of value
live here:

* **Given by the paper** (:data:`GIVEN`): the arm of Table 1, the reference of §5.1,
  ``Ts = 0.01 s``, ``Np = 10``, the λ values of §5.2, ``λ = 0.01`` for §5.3-5.4 and the PID
  gains 107/50/10.
* **Chosen here** (:data:`CHOSEN`): everything else — every other field of the MPC's
  settings (:data:`MPC_OPTIONS`: the library's defaults, written out), the controllers built
  on them (:data:`VARIANTS`: APRMPC, APRMPC with the paper's estimator, MPC, offset-free
  MPC), the disturbance and model mismatch of §5.4, the start state, the run length, the
  tail window, the seed, the extra baselines' gains. :func:`settings` returns both,
  JSON-ready, with the reason for each choice.
* **The paper's reported numbers** (:data:`PAPER_RESULTS`), to print beside ours.

:class:`RunSpec` describes one closed-loop run and :func:`simulate` executes it (a
module-level function, so the sweep engine's workers import it by name).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "CHOSEN",
    "CONTROLLER_LABELS",
    "FIGURE_CONTROLLERS",
    "GIVEN",
    "GRID",
    "GRID_CONTROLLERS",
    "LAMBDAS",
    "PAPER_RESULTS",
    "QUICK",
    "TABLE3_CONTROLLERS",
    "TABLE3_EXTENDED_CONTROLLERS",
    "RunSpec",
    "controller_options",
    "fair_pid_bandwidth_bound",
    "grid_specs",
    "main_specs",
    "reference_peak_torque",
    "scenario_kwargs",
    "settings",
    "simulate",
]

# --------------------------------------------------------------------------- given
ROBOT = "three_link"        #: Table 1's arm (robots/three_link_arm.urdf)
TS = 0.01                   #: sampling time [s] (§5.1)
NP = 10                     #: prediction horizon (§5.3)
LAMBDAS = (0.5, 0.1, 0.01)  #: the λ sweep of §5.2 / Table 2
LAMBDA = 0.01               #: λ of §5.3-5.4
PID_GAINS = {"kp": 107.0, "ki": 50.0, "kd": 10.0}  #: the paper's PID (§5.3)

GIVEN = {
    "robot": ROBOT + " (Table 1: masses 5, 8, 10 kg; lengths 1.5, 1.75, 1.0 m; g = 9.8)",
    "reference": "q_r(t) = [0.5 sin 1.5t, 0.3 sin 1.2t, 0.4 sin 1.6t] rad "
                 "(aprmpc.PaperReference(), §5.1)",
    "Ts_s": TS,
    "Np": NP,
    "lambda_sweep": list(LAMBDAS),
    "lambda": LAMBDA,
    "pid_gains": dict(PID_GAINS),
    "mpc_baseline": "the same settings as APRMPC (§5.3), without adaptation and without tube",
    "estimator": "eq. 16: gradient law on [A B] with gain lambda (APRMPC with "
                 "estimator = 'paper' here)",
    "rmse": "sqrt(1/(nT) sum_i sum_t (q_i - q_r,i)^2) over joints and samples "
            "(the paper's text says y is the angular velocity; we use the joint angle, "
            "as its tables are in rad)",
    "iafv": "sum_i sum_{t>=2} |u_i(t) - u_i(t-1)| [N m], commanded torques",
}

# --------------------------------------------------------------------------- chosen
DURATION = 10.0       #: run length [s] of Tables 2-3 and Figures 4-10 (not given)
TAIL_FRACTION = 0.5   #: the "tail" metrics use t >= TAIL_FRACTION * duration
SEED = 0              #: seed of the disturbed scenario's random torque
START = "rest"        #: x0 = [q_r(0); 0]: at rest on the reference's start position

#: Half-widths of the tube's W [rad/s²], spelled out: the library's default for this arm
#: (aprmpc.control.tube.default_w_bound), 2 % of each joint's 500 N m limit over its inertia
#: M_ii at the home configuration q = 0 (Table 1's arm: 59.65, 59.625, 10/3 kg m^2), capped
#: at 2 rad/s^2.
W_BOUND = tuple(min(2.0, 0.02 * 500.0 / m) for m in (59.65, 59.625, 10.0 / 3.0))

#: Every field of :class:`aprmpc.control.mpc.MPCSettings` (but ``qp``) with the value the
#: reproduction uses for APRMPC, spelled out so a change of the library's defaults does not
#: silently change the reproduction. Given by the paper: ``Np`` and ``lam``; everything else
#: is the library's default at the time of writing (settings.json lists any field where the
#: installed library's default now differs, "derived.library_default_differences").
MPC_OPTIONS = {
    "Np": NP,
    "q_weight": 1e4,          # Q on position errors [1/rad^2]
    "v_weight": 1e2,          # Q on velocity errors [s^2/rad^2]
    "r_weight": 0.01,         # R on du_i / M_ii (the acceleration of the correction) [s^4/rad^2]
    "r_per_inertia": True,    # ... i.e. R = diag(r_weight / M_ii^2) with M at q_r(0)
    "estimator": "physical",  # payload (inertial parameters) + torque bias, RLS with forgetting
    "adapt": "payload",       # a point-mass payload at the end effector
    "param_memory": 3.0,      # [s] forgetting memory while nothing changes
    "change_memory": 0.2,     # [s] ... for half a second after a detected change
    "change_reset": False,    # no covariance resetting at a detected change
    "bias_bandwidth": 20.0,   # [rad/s] bias filter
    "bias_order": 2,          # the bias and its rate (a ramp)
    "bias": True,
    "bias_guard": True,       # the bias off when it rings at an unmodelled resonance
    "bias_guard_hold": 0.75,  # [s] of ringing (at 1.4x its threshold) before the guard trips
    "guard_detune": 10.0,     # R x 10 once the guard has tripped
    "bias_bound": 0.25,       # share of each torque limit
    "mass_prior": 0.5,        # prior std of the payload mass, share of the arm's mass
    "lam": LAMBDA,            # eq. 16's gain (only with estimator = "paper")
    "bias_gain": 0.5,         # the paper's law: gain of its bias entry
    "theta_radius": 0.5,      # the paper's law: projection radius (Assumption A1)
    "x_scale_q": 0.01,        # the paper's law: regressor scales [rad]
    "x_scale_v": 0.1,         # [rad/s]
    "u_scale": 0.1,           # [share of the torque limit]
    "tube": True,
    "w_bound": W_BOUND,       # W: acceleration box [rad/s^2]
    "w_torque": None,         # (a torque box instead: not used)
    "kf_bandwidth": 20.0,     # ancillary closed-loop poles [rad/s] ...
    "kf_ratio": 2.0,          # ... and 2 x 20 rad/s
    "terminal_constraint": True,
    "terminal_weight": "ancillary",
    "terminal_share": 0.9,
    "terminal_bias": 0.05,
    "certify_horizon": 10.0,  # [s] of reference certified at reset()
    "v_limit_share": 1.0,
    "q_limit_margin": 0.0,
    "reference_projection": True,
    "projection_blend": 0.05,
    "terminal_position": 0.01,
    "soft_constraints": True,
    "braking": True,
    "refresh_tol": 0.02,
    "measurement_delay": 0,   # the paper's plant measures without delay
    "actuator_lag": 0.0,      # and its model has no actuator lag
    "sensor_noise_q": 0.0,    # no sensor noise told (the paper's runs have none): no observer
    "sensor_noise_v": 0.0,
}
#: The controllers built on MPC_OPTIONS, and what each changes. "aprmpc-paper" is APRMPC
#: with the paper's eq.-16 law (the only estimator with a λ); "mpc" and "ofmpc" repeat what
#: aprmpc.LinearMPC / aprmpc.OffsetFreeMPC set, so the baselines do not follow a change of
#: those classes silently either.
VARIANTS = {
    "aprmpc": {},
    "aprmpc-paper": {"estimator": "paper"},
    "mpc": {"estimator": "none", "tube": False, "reference_projection": False,
            "braking": False},
    "ofmpc": {"estimator": "bias", "tube": False, "reference_projection": False,
              "braking": False},
}
#: Factory name (aprmpc.CONTROLLERS) of each controller of the reproduction.
FACTORY = {"aprmpc": "aprmpc", "aprmpc-paper": "aprmpc", "mpc": "mpc", "ofmpc": "ofmpc",
           "pid": "pid", "pid-fair": "pid-fair", "ctc": "ctc"}
PAPER_LAW = "aprmpc-paper"  #: the paper's algorithm: APRMPC with eq. 16 (λ sweep, Table 2)
#: ProxQP accuracy of the MPC's QP (aprmpc.control.condensed_qp.QPSettings fields); the other
#: fields (exact speed-ups such as screening) keep the library's defaults and are recorded
#: per run in settings.json ("controllers").
QP_OPTIONS = {"eps_abs": 1e-6, "eps_rel": 0.0, "max_iter": 500, "max_iter_after_failure": 15,
              "failure_memory": 100, "max_iter_soft": 50,
              "verbose": False}

FAIR_PID_BANDWIDTH = 15.0  #: [rad/s], aprmpc.FairPID's default; see fair_pid_bandwidth_bound()
CTC_GAINS = {"kp": 400.0, "kd": 40.0}  #: computed torque, critically damped at 20 rad/s

#: §5.4's "unknown disturbance" (not given): the "disturbed" scenario of aprmpc.sim.scenarios
#: (last link's mass and inertia x mass_factor in the plant only; w(t) = [5 sin 2t,
#: 10 sin(3t+1), 5 sin(4t+2)] N m plus uniform noise in ±2 N m per joint and sample, both
#: x disturbance_scale; viscous 2 N m s/rad and Coulomb 3 N m friction).
DISTURBED = {"name": "disturbed", "mass_factor": 1.2, "disturbance_scale": 1.0}
NOMINAL = {"name": "nominal"}

#: Sensitivity grid around Table 3: scenario "disturbed" with these factors.
GRID = {
    "disturbance_scale": (0.0, 0.5, 1.0, 2.0, 4.0),
    "mass_factor": (1.0, 1.2, 1.5, 1.7),
    "duration": DURATION,  # as the tables; --grid-duration shortens it
}
#: Mass factor the grid stops short of: with link 3 this heavy, tracking the reference
#: needs more torque at joint 2 than its limit (see reference_peak_torque()).
INFEASIBLE_MASS_FACTOR = 2.0
#: --quick: what the test runs (short runs, 2 x 2 grid).
QUICK = {
    "duration": 2.0,
    "grid": {"disturbance_scale": (0.0, 2.0), "mass_factor": (1.0, 1.5), "duration": 2.0},
}
#: Verdict threshold for "the controller tracks": max |error| over the tail below this [rad].
TRACKS_MAX_ERROR = 0.05

CHOSEN = {
    "duration_s": DURATION,
    "tail": f"t >= {TAIL_FRACTION:g} x duration (the second half of each run)",
    "start_state": "at rest at the reference's start: q(0) = q_r(0), v(0) = 0 "
                   "(q̇_r(0) = [0.75, 0.36, 0.64] rad/s, so every controller starts with a "
                   "velocity error and a transient)",
    "seed": SEED,
    "mpc": {k: list(v) if isinstance(v, tuple) else v for k, v in MPC_OPTIONS.items()},
    "controllers": {k: dict(v) for k, v in VARIANTS.items()},
    "qp": dict(QP_OPTIONS),
    "constraint_sets": "X: URDF joint limits and |v| <= v_max (3 rad/s); U: |tau| <= 500 N m "
                       "(URDF effort limits); tightened by the tube for APRMPC",
    "fair_pid_bandwidth_rad_s": FAIR_PID_BANDWIDTH,
    "ctc_gains": dict(CTC_GAINS),
    "nominal_scenario": dict(NOMINAL),
    "disturbed_scenario": dict(DISTURBED),
    "plant": "Pinocchio ABA, RK4 with 1 ms substeps, torque held over each sample (ZOH), "
             "saturated at the effort limits",
    "grid": {k: list(v) if isinstance(v, tuple) else v for k, v in GRID.items()},
    "quick": {"duration": QUICK["duration"],
              "grid": {k: list(v) if isinstance(v, tuple) else v
                       for k, v in QUICK["grid"].items()}},
    "tracks_max_error_rad": TRACKS_MAX_ERROR,
}

WHY = {
    "mpc": "every field not given by the paper (Np = 10 and lambda = 0.01 are) is aprmpc's "
           "default, written out; one cost for every MPC (APRMPC, its paper-law variant, MPC, "
           "offset-free MPC), as §5.3 says the settings are the same: 1e4 |q - q_r|^2 + "
           "1e2 |v - v_r|^2 on the state error and r_weight = 0.01 on du_i / M_ii",
    "mpc.r_weight": "r_weight now weighs the acceleration du_i / M_ii of the torque "
                    "correction (R = diag(0.01 / M_ii^2) with M at q_r(0)), so every joint "
                    "gets the same closed-loop bandwidth; the old 1e-4 weighed du in "
                    "1/(N m)^2: kept under the new meaning it would make the input about "
                    "3600 times cheaper on joints 1-2 (M_ii = 60 kg m^2) than the cost it "
                    "stood for, so the library's default is kept instead (on this arm it "
                    "equals R = 2.8e-6 on joints 1-2 and 9e-4 on joint 3)",
    "mpc.estimator": "'physical' (payload mass + torque bias) is APRMPC as aprmpc defines it "
                     "and is used wherever the text says APRMPC; lambda has no role in it. "
                     "Table 2's sweep uses 'paper' (eq. 16, the only law with a lambda) with "
                     "lam = lambda, and the default APRMPC as an extension row",
    "mpc.w_bound": "the library's default W for this arm: 2 % of the 500 N m limit over "
                   "M_ii(q = 0), capped at 2 rad/s^2, written out",
    "controllers": "MPC and offset-free MPC: the same QP without tube, reference projection "
                   "or braking rows; MPC without estimator (the paper's baseline), offset-free "
                   "MPC with APRMPC's torque-bias estimate alone (the fair baseline for the "
                   "adaptive part, Pannocchia & Rawlings 2003)",
    "duration_s": "the paper does not state it; 10 s covers about 2.5 periods of the "
                  "slowest reference component (1.2 rad/s)",
    "tail": "the transient from the start at rest dominates a whole-run RMSE; the tail "
            "shows the steady tracking the paper's numbers seem to describe",
    "disturbed_scenario": "the paper gives neither the disturbance nor the uncertainty of "
                          "§5.4; this is the task of docs/PAPER.md plus friction",
    "fair_pid_bandwidth_rad_s": "aprmpc.FairPID's default: gains scaled by the effective "
                                "inertia J_eff = 1/(M^-1)_ii give Kd Ts / J_eff = 3 w Ts = "
                                "0.45, well inside the sampled derivative loop's stability "
                                "(fair_pid_bandwidth_bound)",
    "ctc_gains": "aprmpc.ComputedTorque's defaults",
    "grid": "5 controllers (APRMPC, MPC, offset-free MPC, CTC, fair PID) x 20 cells, runs "
            "as long as the tables' (tail = second half); "
            "mass factors stop below 2.0, where the reference's inverse dynamics exceed the "
            "500 N m limit of joint 2 even without disturbance "
            "(derived.reference_peak_torque_N_m)",
}

# --------------------------------------------------------------------------- paper's numbers
PAPER_RESULTS = {
    # Table 2: RMSE per joint [rad], no disturbance, by λ
    "table2": {
        0.5: (8.74e-4, 7.89e-4, 9.12e-4),
        0.1: (5.82e-4, 4.93e-4, 6.01e-4),
        0.01: (3.15e-4, 2.87e-4, 3.42e-4),
    },
    # Table 3: with disturbance
    "table3": {
        "aprmpc": {"rmse": 5.62e-7, "iafv": 6.08e3},
        "mpc": {"rmse": 3.04e-4, "iafv": 2.58e6},
        "pid": {"rmse": 2.51e-2, "iafv": 1.26e8},
    },
    # §5.3 text: joint-3 tracking error range without disturbance [rad]; the extracted text
    # lost the signs, so the two magnitudes are kept and compared as max |e_3|
    "sec53_joint3": {
        "aprmpc": (6.09e-5, 4.08e-6),
        "mpc": (1.14e-6, 1.04e-3),
        "pid": (1.27e-2, 1.27e-2),
    },
}

CONTROLLER_LABELS = {"aprmpc": "APRMPC", "aprmpc-paper": "APRMPC (paper's law)",
                     "mpc": "MPC", "ofmpc": "Offset-free MPC", "pid": "PID (paper)",
                     "pid-fair": "PID (fair)", "ctc": "CTC"}
#: which of the paper's numbers a row of ours is compared with
PAPER_NAME = {"aprmpc-paper": "aprmpc"}
FIGURE_CONTROLLERS = ("aprmpc", "mpc", "pid")            #: the paper's Figures 5-10
TABLE3_CONTROLLERS = ("aprmpc", "mpc", "pid")            #: the paper's Table 3
TABLE3_EXTENDED_CONTROLLERS = ("aprmpc", "aprmpc-paper", "mpc", "ofmpc", "pid", "pid-fair",
                               "ctc")
GRID_CONTROLLERS = ("aprmpc", "mpc", "ofmpc", "ctc", "pid-fair")


def controller_options(name: str, lam: float | None = None) -> dict:
    """Keyword options of :func:`aprmpc.make_controller` (factory name ``FACTORY[name]``)
    for controller ``name`` of the reproduction; ``lam`` only for :data:`PAPER_LAW`."""
    if name in VARIANTS:
        from ..control.condensed_qp import QPSettings

        if lam is not None and name != PAPER_LAW:
            raise ValueError(f"lam applies to {PAPER_LAW} (the paper's estimator), not {name}")
        opts = {k: np.array(v) if isinstance(v, tuple) else v for k, v in MPC_OPTIONS.items()}
        opts.update(VARIANTS[name])
        if lam is not None:
            opts["lam"] = float(lam)
        opts["qp"] = QPSettings(**QP_OPTIONS)
        return opts
    if lam is not None:
        raise ValueError(f"lam applies to {PAPER_LAW} (the paper's estimator), not {name}")
    if name == "pid":
        return dict(PID_GAINS)
    if name == "pid-fair":
        return {"bandwidth": FAIR_PID_BANDWIDTH}
    if name == "ctc":
        return dict(CTC_GAINS)
    raise ValueError(f"unknown controller {name!r}")


def scenario_kwargs(scenario: dict) -> tuple[str, dict]:
    """``(name, keyword options)`` of :func:`aprmpc.make_scenario` for a scenario dict."""
    kw = {k: v for k, v in scenario.items() if k != "name"}
    return scenario["name"], kw


@dataclass(frozen=True)
class RunSpec:
    """One closed-loop run.

    Attributes
    ----------
    controller : str
        Factory name.
    scenario : tuple
        ``(name, ((key, value), ...))`` for :func:`aprmpc.make_scenario` (hashable).
    duration : float
        [s].
    lam : float or None
        λ of :data:`PAPER_LAW` (None: :data:`LAMBDA`).
    seed : int
    keep : bool
        Return the time series (for figures) or only the metrics (grid).
    """

    controller: str
    scenario: tuple
    duration: float
    lam: float | None = None
    seed: int = SEED
    keep: bool = True
    tags: tuple = field(default=(), compare=False, hash=False)

    @property
    def key(self) -> str:
        """A unique, readable name of the run."""
        name, kw = self.scenario
        parts = [self.controller, name]
        parts += [f"{k}{v:g}" for k, v in kw]
        if self.lam is not None:
            parts.append(f"lam{self.lam:g}")
        parts.append(f"T{self.duration:g}")
        if self.seed != SEED:
            parts.append(f"seed{self.seed}")
        return "_".join(parts)

    def scenario_dict(self) -> dict:
        name, kw = self.scenario
        return {"name": name, **dict(kw)}


def _scen(d: dict) -> tuple:
    name, kw = scenario_kwargs(d)
    return (name, tuple(sorted((k, float(v)) for k, v in kw.items())))


def _lam(controller: str) -> float | None:
    """λ of a run of ``controller`` in Tables 3 and §5.3: the paper's for its law."""
    return LAMBDA if controller == PAPER_LAW else None


def main_specs(duration: float = DURATION, seed: int = SEED) -> dict[str, list[RunSpec]]:
    """The runs of Tables 2-3 and Figures 4-10, by experiment (runs may repeat across
    experiments; run each distinct :attr:`RunSpec.key` once). Table 2 sweeps λ with the
    paper's estimator and adds the default APRMPC (no λ) for reference."""
    nom, dist = _scen(NOMINAL), _scen(DISTURBED)
    return {
        "table2": [RunSpec(PAPER_LAW, nom, duration, lam, seed) for lam in LAMBDAS]
        + [RunSpec("aprmpc", nom, duration, None, seed)],
        "table2_disturbed": [RunSpec(PAPER_LAW, dist, duration, lam, seed) for lam in LAMBDAS]
        + [RunSpec("aprmpc", dist, duration, None, seed)],
        "nominal": [RunSpec(c, nom, duration, _lam(c), seed)
                    for c in TABLE3_EXTENDED_CONTROLLERS],
        "disturbed": [RunSpec(c, dist, duration, _lam(c), seed)
                      for c in TABLE3_EXTENDED_CONTROLLERS],
    }


def grid_specs(grid: dict | None = None, seed: int = SEED) -> list[RunSpec]:
    """The sensitivity grid's runs (metrics only)."""
    g = GRID if grid is None else grid
    out = []
    for mf in g["mass_factor"]:
        for ds in g["disturbance_scale"]:
            scen = _scen({"name": "disturbed", "mass_factor": mf, "disturbance_scale": ds})
            out += [RunSpec(c, scen, float(g["duration"]), None, seed, keep=False)
                    for c in GRID_CONTROLLERS]
    return out


def fair_pid_bandwidth_bound(robot, reference, Ts: float = TS) -> float:
    """Largest bandwidth ω [rad/s] of :class:`aprmpc.FairPID` with ``Kd Ts / J_eff,i <= 1``
    on every joint at ``q_r(0)``.

    FairPID sets ``Kd_i = 3 J_eff,i ω`` with the effective inertia ``J_eff,i = 1 / (M⁻¹)_ii``,
    so ``Kd Ts / J_eff = 3 ω Ts`` on every joint; a sampled derivative loop with that ratio
    near 2 oscillates at the Nyquist frequency. (``robot`` and ``reference`` are kept for
    the record: the bound no longer depends on the arm.)
    """
    del robot, reference
    return float(1.0 / (3.0 * Ts))


def settings(robot=None, reference=None) -> dict:
    """All settings, given and chosen, with reasons; JSON-ready."""
    out = {"given": GIVEN, "chosen": CHOSEN, "why": WHY, "paper_results": {
        "table2": {f"{k:g}": list(v) for k, v in PAPER_RESULTS["table2"].items()},
        "table3": PAPER_RESULTS["table3"],
        "sec53_joint3": {k: list(v) for k, v in PAPER_RESULTS["sec53_joint3"].items()},
    }}
    if robot is not None and reference is not None:
        q0 = reference(0.0)[0]
        factors = sorted({*GRID["mass_factor"], DISTURBED["mass_factor"], INFEASIBLE_MASS_FACTOR})
        out["derived"] = {
            "fair_pid_bandwidth_bound_rad_s": fair_pid_bandwidth_bound(robot, reference, TS),
            "reference_peak_torque_N_m": {
                f"mass_factor={f:g}": [round(float(v), 1) for v in
                                       reference_peak_torque(robot, reference, f)]
                for f in factors},
            "torque_limit_N_m": np.asarray(robot.tau_max).tolist(),
            "joint_inertia_M_ii_at_q_r0_kg_m2": [round(float(v), 2) for v in
                                                 np.diag(robot.mass_matrix(q0))],
            "gravity_torque_at_q_r0_N_m": [round(float(v), 1) for v in robot.gravity(q0)],
            "paper_pid_max_stable_inertia_kg_m2": round(
                PID_GAINS["kd"] * PID_GAINS["kp"] / PID_GAINS["ki"], 2),
            "library_default_differences": library_default_differences(robot),
        }
    return out


def library_default_differences(robot) -> dict:
    """The fields of :data:`MPC_OPTIONS` whose value differs from the installed library's
    default (``w_bound``: from :func:`aprmpc.control.tube.default_w_bound` for ``robot``),
    ``{field: {"reproduction": value, "library": value}}``; empty when the reproduction
    uses the library's defaults everywhere but where the paper gives a value."""
    from ..control.mpc import MPCSettings
    from ..control.tube import default_w_bound

    lib = {f.name: getattr(MPCSettings(), f.name) for f in dataclasses.fields(MPCSettings)}
    lib["w_bound"] = default_w_bound(robot.tau_max, robot.mass_matrix(robot.q_home))
    out = {}
    for key, ours in MPC_OPTIONS.items():
        theirs = lib.get(key, "(no such field)")
        if not _same(ours, theirs):
            out[key] = {"reproduction": _jsonable(ours), "library": _jsonable(theirs)}
    return out


def _same(a, b) -> bool:
    """Equal settings values: strings, None, bools exactly; numbers and arrays to 1e-9."""
    if a is None or b is None or isinstance(a, (str, bool)) or isinstance(b, (str, bool)):
        return a is b or (type(a) is type(b) and a == b)
    try:
        x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    except (TypeError, ValueError):
        return a == b
    return x.shape == y.shape and bool(np.allclose(x, y, rtol=1e-9, atol=0.0))


def reference_peak_torque(robot, reference, mass_factor: float = 1.0,
                          duration: float = DURATION) -> np.ndarray:
    """Largest |τ_i| [N·m] the plant needs to follow the reference exactly (inverse
    dynamics on the reference, last link's mass and inertia × ``mass_factor``, no friction
    or disturbance), per joint."""
    import pinocchio as pin

    from ..sim.plant import PlantConfig, perturbed_model

    last = robot.model.njoints - 1
    model = perturbed_model(robot, PlantConfig(mass_scale={last: mass_factor}))
    data = model.createData()
    Q, V, A = reference.sample(np.arange(0.0, duration, TS))
    tau = np.array([pin.rnea(model, data, q, v, a) for q, v, a in zip(Q, V, A, strict=True)])
    return np.abs(tau).max(axis=0)


# --------------------------------------------------------------------------- execution
_ROBOT = None


def _robot():
    global _ROBOT
    if _ROBOT is None:
        from ..model.robot import load_robot

        _ROBOT = load_robot(ROBOT)
    return _ROBOT


def simulate(spec: RunSpec) -> dict:
    """Run ``spec`` and return a picklable result.

    Returns
    -------
    dict
        ``key``, ``metrics`` (of :func:`aprmpc.sim.runner.record_metrics`, tail from
        :data:`TAIL_FRACTION`), ``status``, ``wall_s``, ``controller_settings``,
        ``scenario`` (its meta) and, with ``spec.keep``, ``record`` (the
        :class:`~aprmpc.records.record.RunRecord`).
    """
    import time

    from ..control.factory import make_controller
    from ..model.reference import PaperReference
    from ..sim.plant import Plant
    from ..sim.runner import record_metrics, run
    from ..sim.scenarios import make_scenario

    robot = _robot()
    reference = PaperReference()
    name, kw = spec.scenario
    scen = make_scenario(name, robot, seed=spec.seed, **dict(kw))
    ctrl = make_controller(FACTORY[spec.controller], robot, reference, TS,
                           **controller_options(spec.controller, spec.lam))
    plant = Plant(robot, scen.config)
    q0 = reference(0.0)[0]
    x0 = np.concatenate([q0, np.zeros(robot.nv)])
    wall = time.perf_counter()
    rec = run(ctrl, plant, spec.duration, x0=x0,
              meta={"scenario": scen.meta(), "seed": spec.seed, "start": START,
                    "experiment": spec.key})
    wall = time.perf_counter() - wall
    metrics = record_metrics(rec, robot, tail_start=TAIL_FRACTION * spec.duration)
    if len(rec.t):
        err = rec.q - rec.q_ref
        tail = rec.t >= metrics.get("tail_window", [TAIL_FRACTION * spec.duration])[0]
        tail = tail if tail.any() else np.ones(len(rec.t), dtype=bool)
        metrics["error_min_per_joint"] = err.min(axis=0).tolist()
        metrics["error_max_per_joint"] = err.max(axis=0).tolist()
        metrics["error_min_tail_per_joint"] = err[tail].min(axis=0).tolist()
        metrics["error_max_tail_per_joint"] = err[tail].max(axis=0).tolist()
    rec.meta["metrics"] = metrics
    out = {
        "key": spec.key, "metrics": metrics, "status": rec.meta["status"], "wall_s": wall,
        "controller_settings": _jsonable(rec.meta["controller_settings"]),
        "scenario": _jsonable(rec.meta["scenario"]),
    }
    if spec.keep:
        out["record"] = rec
    return out


def _jsonable(obj):
    """Nested dicts/lists with numpy values and non-finite floats made JSON-safe."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return _jsonable(dataclasses.asdict(obj))
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    return repr(obj)
