"""The accuracy–smoothness frontier: tail RMSE against IAFV for every controller.

Each controller's one smoothness knob is its closed-loop bandwidth ``ω`` [rad/s], swept
over the same values for all of them:

========= ==============================================================================
aprmpc    ``kf_bandwidth = ω`` (the ancillary loop, whose cost-to-go is the terminal
          weight), ``r_weight = q_weight / ω⁴`` (the LQ bandwidth of a double integrator
          with the MPC's position weight) and ``bias_bandwidth = ω``
ofmpc     the same (offset-free MPC: the bias estimate alone)
mpc       ``kf_bandwidth = ω``, ``r_weight = q_weight / ω⁴``
ctc       ``Kp = ω²``, ``Kd = 2ω`` (critically damped)
pid-fair  ``bandwidth = ω`` (triple pole at −ω)
========= ==============================================================================

(the paper's PID has fixed gains and is unstable on this arm). Further paths sweep the same
``ω`` with settings held elsewhere, for the controllers that have them (:data:`MPC_PATHS`,
APRMPC and offset-free MPC alike): the bias filter at its default bandwidth,
``bias_bandwidth = 20``, at 40, 10 or 5 rad/s (on the first path a slow feedback loop also
gets a slow bias, which then leaves friction and the link's mass error uncorrected); the
input weight alone, ``r_weight = q_weight / ω⁴`` with the ancillary loop (and so the
terminal weight and set) at its default, and the bias at 20 or at 40 rad/s (the MPCs: "R");
APRMPC with its parameters alone, ``bias = False``, on the first path's ancillary loop and
input weight ("no bias") or on the input weight alone ("R, no bias"; offset-free MPC
without its bias is MPC); computed torque underdamped, ``Kd = 1.4 ω`` (ζ = 0.7).
A controller's frontier is the lower envelope of its points on all its paths; dominance is
checked against every APRMPC point. Below
``1/((Np − 1) T_s)`` APRMPC's terminal set does not exist for its ``W`` and it runs with the
terminal weight alone (the table says so). Every run is 10 s on the
paper's arm from rest; the tail is the second half, and both metrics are taken over it —
RMSE of the true joint positions [rad] and IAFV = Σ|Δu| [N·m] — so the start-up transient
(the same for every controller: at rest behind a moving reference) does not dominate the
smoothness. The whole-run IAFV is in the table too. For every point of every other
controller the script looks for an APRMPC point no worse in both (dominance) and prints
the verdict.

    python benchmarks/frontier.py                 # disturbed, payload_pickup (also with
                                                  # every controller told the sensor noise)
    python benchmarks/frontier.py --quick         # 4 bandwidths, 4 s runs

Writes ``docs/FRONTIER.md``, ``docs/figures/frontier_<scenario>.png`` and
``benchmarks/results/frontier.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CONTROLLERS = ("aprmpc", "ofmpc", "mpc", "ctc", "pid-fair")
BANDWIDTHS = (1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.5, 8.0, 10.0, 12.0, 15.0, 20.0, 30.0, 50.0)
#: sections of the document: (scenario, every controller told the sensors' noise)
SECTIONS = {"disturbed": ("disturbed", False), "payload_pickup": ("payload_pickup", False),
            "payload_pickup_told": ("payload_pickup", True)}
Q_WEIGHT = 1e4


#: the MPCs' knob paths: path -> (the bias filter's bandwidth: "ω" the loop's, a number
#: [rad/s], or None for no bias; whether the ancillary loop (and so the terminal weight and
#: set) follows ω, or stays at its default with the input weight alone swept: "R")
MPC_PATHS = {"ω_b = ω": ("ω", True), "ω_b = 20": (20.0, True), "R, ω_b = 20": (20.0, False),
             "R, ω_b = 40": (40.0, False), "ω_b = 40": (40.0, True), "ω_b = 5": (5.0, True),
             "ω_b = 10": (10.0, True), "no bias": (None, True), "R, no bias": (None, False)}
#: each controller's knob paths (the first is the docstring's table; offset-free MPC without
#: its bias is MPC)
PATHS = {"aprmpc": tuple(MPC_PATHS),
         "ofmpc": tuple(k for k, (b, _) in MPC_PATHS.items() if b is not None),
         "mpc": ("", "R"),
         "ctc": ("ζ = 1", "ζ = 0.7"), "pid-fair": ("",)}


def knob(controller: str, w: float, path: str | None = None) -> dict:
    """The controller's options at bandwidth ``w`` [rad/s] on knob path ``path`` (one of
    ``PATHS[controller]``; None: the first)."""
    paths = PATHS.get(controller, ())
    if path is not None and path not in paths:
        raise ValueError(f"{controller}: no knob path {path!r}; paths are {paths}")
    path = paths[0] if path is None and paths else path
    r = {"r_weight": Q_WEIGHT / w**4}
    if controller in ("aprmpc", "ofmpc"):
        bias, loop = MPC_PATHS[path]
        out = {**r, "bias": False} if bias is None else {
            **r, "bias_bandwidth": w if bias == "ω" else bias}
        return {**out, "kf_bandwidth": w} if loop else out
    if controller == "mpc":
        return r if path == "R" else {**r, "kf_bandwidth": w}
    if controller == "ctc":
        return {"kp": w * w, "kd": 2.0 * (0.7 if path == "ζ = 0.7" else 1.0) * w}
    if controller == "pid-fair":
        return {"bandwidth": w}
    raise ValueError(f"no smoothness knob for controller {controller!r}")


def run_one(spec: dict) -> dict:
    """One run of the sweep (importable for the engine)."""
    import logging

    import aprmpc

    logging.getLogger("aprmpc").setLevel(logging.ERROR)
    robot = aprmpc.load_robot("three_link")
    ref = aprmpc.default_reference(robot)
    row = dict(spec)
    config = aprmpc.make_scenario(spec["scenario"], robot, seed=0).config
    told = (dict(sensor_noise_q=config.noise_q, sensor_noise_v=config.noise_v)
            if spec.get("told") else {})
    try:
        ctrl = aprmpc.make_controller(spec["controller"], robot, ref, 0.01,
                                      **knob(spec["controller"], spec["w"], spec["path"]),
                                      **told)
    except aprmpc.AprmpcError as exc:
        row.update(status="refused", error=str(exc))
        return row
    plant = aprmpc.Plant(robot, config)
    rec = aprmpc.run(ctrl, plant, spec["duration"])
    m = rec.meta["metrics"]
    term = ctrl.settings().get("terminal_status") if hasattr(ctrl, "terminal") else None
    row.update(status=rec.meta["status"], rmse_tail=m["rmse_tail"], iafv_tail=m["iafv_tail"],
               iafv=m["iafv"], rmse=m["rmse"],
               terminal="–" if term is None else str(term).split(":")[0])
    return row


def reference_floor(scenario: str, duration: float, Ts: float = 0.01) -> float:
    """Tail IAFV [N·m] of the torque a perfect tracker applies: the plant's own inverse
    dynamics along the reference, sampled every ``Ts`` (what no controller that tracks can
    go below, measurement noise apart)."""
    import numpy as np

    import aprmpc

    robot = aprmpc.load_robot("three_link")
    ref = aprmpc.default_reference(robot)
    plant = aprmpc.Plant(robot, aprmpc.make_scenario(scenario, robot, seed=0).config)
    t = Ts * np.arange(round(duration / Ts))
    q, v, a = ref.sample(t)
    tau = np.array([plant.inverse_dynamics(tk, qk, vk, ak)
                    for tk, qk, vk, ak in zip(t, q, v, a, strict=True)])
    tail = tau[len(t) // 2:]
    return float(np.abs(np.diff(tail, axis=0)).sum())


def hold_still_error(duration: float, Ts: float = 0.01) -> float:
    """Tail RMSE [rad] of an arm that does not move: the reference's distance from its
    start ``q_r(0)`` over the tail (a point worse than this tracks worse than no motion)."""
    import numpy as np

    import aprmpc

    ref = aprmpc.default_reference(aprmpc.load_robot("three_link"))
    t = Ts * np.arange(round(duration / Ts))
    q, _, _ = ref.sample(t)
    tail = q[len(t) // 2:] - q[0]
    return float(np.sqrt(np.mean(tail**2)))


def _random_torque(scenario: str) -> str:
    """The scenario's per-sample random torque, in words."""
    import numpy as np

    import aprmpc

    robot = aprmpc.load_robot("three_link")
    tn = np.atleast_1d(np.asarray(aprmpc.make_scenario(scenario, robot, seed=0).config
                                  .torque_noise, dtype=float))
    if not np.any(tn):
        return "none in this scenario"
    return "uniform ±" + "/".join(f"{x:g}" for x in tn) + " N·m held over each sample"


def dominance(rows: list[dict]) -> list[dict]:
    """Points of other controllers with no APRMPC point at least as good in both."""
    apr = [(r["rmse_tail"], r["iafv_tail"]) for r in rows
           if r["controller"] == "aprmpc" and r["status"] == "complete"]
    out = []
    for r in rows:
        if r["controller"] == "aprmpc" or r["status"] != "complete":
            continue
        if not any(a <= r["rmse_tail"] and b <= r["iafv_tail"] for a, b in apr):
            out.append(r)
    return out


def envelope(points: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """The lower-left envelope (Pareto front) of ``(iafv, rmse)`` points: those no other
    point is at least as good as in both, by increasing IAFV."""
    out: list[tuple[float, float]] = []
    for x, y in sorted(points):
        if not out or y < out[-1][1]:
            out.append((x, y))
    return out


def _plot(rows: list[dict], scenario: str, path: Path) -> None:
    """Every point of a controller (all its paths) faint, its frontier (the envelope) as a
    line: one curve per controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    for i, c in enumerate(CONTROLLERS):
        pts = [(r["iafv_tail"], r["rmse_tail"]) for r in rows
               if r["controller"] == c and r["status"] == "complete"]
        if not pts:
            continue
        x, y = zip(*pts, strict=True)
        ax.plot(x, y, ".", color=f"C{i}", ms=3, alpha=0.35)
        ex, ey = zip(*envelope(pts), strict=True)
        ax.plot(ex, ey, "o-", color=f"C{i}", ms=3.5, lw=2.2 if c == "aprmpc" else 1.3,
                label=f"{c} ({len(PATHS[c])} path{'s' if len(PATHS[c]) > 1 else ''})")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("IAFV over the tail [N·m]")
    ax.set_ylabel("tail RMSE [rad]")
    ax.set_title(f"accuracy–smoothness frontier · three_link · {scenario}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(title="frontier (line); every point (dots)", fontsize=8, title_fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="4 bandwidths, 4 s runs")
    p.add_argument("--workers", type=int, default=None)
    args = p.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    from aprmpc.campaign.engine import map_runs
    from aprmpc.system_info import machine

    ws, duration = BANDWIDTHS, 10.0
    doc = ROOT / "docs" / "FRONTIER.md"
    fig_dir = ROOT / "docs" / "figures"
    js = ROOT / "benchmarks" / "results" / "frontier.json"
    if args.quick:
        ws, duration = (2.0, 5.0, 12.0, 30.0), 4.0
        doc = ROOT / "benchmarks" / "results" / "tmp_frontier_quick.md"
        fig_dir = ROOT / "benchmarks" / "results"
        js = ROOT / "benchmarks" / "results" / "tmp_frontier_quick.json"
    specs = {f"{sec}-{c}-{path}-{w:g}": {"section": sec, "scenario": sc, "told": told,
                                         "controller": c, "path": path, "w": w,
                                         "duration": duration}
             for sec, (sc, told) in SECTIONS.items() for c in CONTROLLERS
             for path in PATHS[c] for w in ws}
    rows = list(map_runs(run_one, specs, workers=args.workers, schema=None,
                         desc="frontier").values())
    info = machine()
    parts = [f"# Accuracy–smoothness frontier\n\nGenerated by `python benchmarks/frontier.py` "
             f"on {info.get('date', '')} ({info.get('cpu', '')}). The paper's arm, {duration:g} s "
             "from rest; each controller swept over its closed-loop bandwidth ω (the knob of "
             "`benchmarks/frontier.py`'s docstring); tail = second half; both metrics over the "
             "tail.\n"]
    verdict = 0
    for sec, (sc, told) in SECTIONS.items():
        sub = sorted((r for r in rows if r["section"] == sec),
                     key=lambda r: (CONTROLLERS.index(r["controller"]),
                                    PATHS[r["controller"]].index(r["path"]), r["w"]))
        name = f"frontier_{sec}.png"
        title = sc + (", told the sensor noise" if told else "")
        _plot(sub, title, fig_dir / name)
        bad = dominance(sub)
        verdict += len(bad)
        rel = Path("figures") / name if not args.quick else Path(name)
        parts.append(f"\n## {title}\n\n![frontier {sec}]({rel.as_posix()})\n")
        if told:
            parts.append("Every controller is told its sensors' noise (the scenario's 1e-5 "
                         "rad, 1e-4 rad/s) and filters its measurements by the state observer "
                         "on its own model (aprmpc/control/observer.py).\n")
        floor = reference_floor(sc, duration)
        parts.append(f"A perfect tracker's torque (the plant's inverse dynamics along the "
                     f"reference, sampled every 10 ms) has a tail IAFV of **{floor:.0f} N·m**; "
                     "what a controller adds is its reaction to what it cannot predict — "
                     "measurement noise, the plant's per-sample random torque "
                     f"({_random_torque(sc)}) — and its own transients.\n")
        parts.append("| controller | path | ω [rad/s] | tail RMSE [rad] | tail IAFV [N·m] | "
                     "whole-run IAFV [N·m] | terminal set |\n|---|---|---|---|---|---|---|")
        for r in sub:
            if r["status"] != "complete":
                parts.append(f"| {r['controller']} | {r['path']} | {r['w']:g} | {r['status']} "
                             "| | | |")
                continue
            parts.append(f"| {r['controller']} | {r['path']} | {r['w']:g} | "
                         f"{r['rmse_tail']:.3e} | {r['iafv_tail']:.0f} | {r['iafv']:.0f} | "
                         f"{r.get('terminal', '–')} |")
        if bad:
            hold = hold_still_error(duration)
            worse = sum(r["rmse_tail"] > hold for r in bad)
            parts.append(f"\n**Not dominated by APRMPC: {len(bad)} points**, {worse} of them "
                         "tracking worse than an arm that does not move (no APRMPC point at "
                         "most as large in both); for each, the smoothest APRMPC point at "
                         "least as accurate, and whether it tracks worse than an arm that does "
                         f"not move ({hold:.3f} rad over the tail):\n")
            for r in bad:
                better = [a["iafv_tail"] for a in sub if a["controller"] == "aprmpc"
                          and a["status"] == "complete" and a["rmse_tail"] <= r["rmse_tail"]]
                need = "no APRMPC point is as accurate"
                if better:
                    excess = min(better) / r["iafv_tail"] - 1
                    need = f"APRMPC needs {min(better):.0f} N·m (+{excess:.0%})"
                still = "; worse than not moving" if r["rmse_tail"] > hold else ""
                parts.append(f"- {r['controller']}{' (' + r['path'] + ')' if r['path'] else ''}"
                             f" at ω = {r['w']:g}: {r['rmse_tail']:.3e} rad, "
                             f"{r['iafv_tail']:.0f} N·m — {need}{still}")
        else:
            parts.append("\nEvery point of every other controller is dominated by an APRMPC "
                         "point (no worse in both).")
    text = "\n".join(parts) + "\n"
    from aprmpc.records.atomic import atomic_write

    doc.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(doc, lambda f: f.write(text.encode()))
    js.parent.mkdir(parents=True, exist_ok=True)
    blob = json.dumps({"machine": info, "rows": rows}, indent=1, default=str)
    atomic_write(js, lambda f: f.write(blob.encode()))
    print(text)
    return 0 if verdict == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
