"""Issue 10's targets with default settings: adaptation on a payload, a mass error and the
peer task, against offset-free MPC, MPC and computed torque.

On the paper's arm, 10 s from rest, seed 0, every controller at its defaults; tail = second
half. The scenarios with measurement noise (the payload pick-up and release) run twice
more: with every controller told its sensors' noise (``sensor_noise_q``,
``sensor_noise_v``: the state observer of :mod:`aprmpc.control.observer`), and with every
controller estimating it (``"auto"``: :mod:`aprmpc.control.noise_estimator`). The payload
pick-up's comparison of APRMPC with offset-free MPC is repeated over seeds 0–9 (the
sensor noise's draws) in the three ways of sensing, and for APRMPC without its bias
(``bias=False``: the parameters alone; its rows are labelled *(no bias)* in every
scenario). Prints and writes
``docs/ADAPTATION.md`` (the tables, the targets' verdicts) and
``docs/figures/payload_estimate.png`` (APRMPC's payload estimate against the truth).

    python benchmarks/adaptation.py          # ~2 min on 2 cores
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
CONTROLLERS = ("aprmpc", "ofmpc", "mpc", "ctc")
SCENARIOS = ("payload_pickup", "payload_release", "mass_error", "peer_task", "disturbed")
NOISY = ("payload_pickup", "payload_release")  # the scenarios with measurement noise
#: how a controller gets its state: the measurement, the observer told the noise, or the
#: observer with the noise estimated (the label of its rows)
SENSING = {"raw": "", "told": " (told noise)", "auto": " (estimated noise)"}
SEEDS = range(10)
#: when the payload scenarios change the plant [s] (aprmpc.sim.scenarios.make_scenario)
CHANGE_AT = {"payload_pickup": 3.0, "payload_release": 5.0}
#: the every-arm section: offset-free MPC and APRMPC at its defaults and in its variants
ARM_RUNS = (("ofmpc", None), ("aprmpc", None), ("aprmpc", "no bias"),
            ("aprmpc", "covariance reset"))
#: APRMPC variants beside its defaults (a setting, not the default; the label of their rows)
VARIANTS = {"no bias": {"bias": False}, "covariance reset": {"change_reset": True}}
#: the MPCs on ``peer_task`` with the input weight in torque units, ``R = r_weight``: the
#: weighting of the version issue 10 measured (``r_per_inertia`` came in 52630f7; that version
#: had ``r_weight = 1e-4`` and another ancillary law, so neither setting reproduces its MPC)
FLAT_R = "r_per_inertia off"
OPTIONS = {**VARIANTS, FLAT_R: {"r_per_inertia": False}}


def _label(r: dict) -> str:
    """A row's controller label: the controller, its sensing and its variant."""
    v = r.get("variant")
    return r["controller"] + SENSING[r.get("sensing", "raw")] + (f" ({v})" if v else "")


def run_one(spec: dict) -> dict:
    """One run (importable for the engine)."""
    import logging

    import aprmpc

    logging.getLogger("aprmpc").setLevel(logging.ERROR)
    robot = aprmpc.load_robot(spec.get("arm", "three_link"))
    ref = aprmpc.default_reference(robot)
    config = aprmpc.make_scenario(spec["scenario"], robot, seed=spec.get("seed", 0)).config
    sensing = spec.get("sensing", "raw")
    noise = {"raw": {}, "told": dict(sensor_noise_q=config.noise_q,
                                     sensor_noise_v=config.noise_v),
             "auto": dict(sensor_noise_q="auto", sensor_noise_v="auto")}[sensing]
    ctrl = aprmpc.make_controller(spec["controller"], robot, ref, 0.01, **noise,
                                  **OPTIONS.get(spec.get("variant"), {}))
    plant = aprmpc.Plant(robot, config)
    rec = aprmpc.run(ctrl, plant, spec["duration"])
    m = rec.meta["metrics"]
    if spec["scenario"] in CHANGE_AT:  # the error over the 2 s after the change
        w = (rec.t >= CHANGE_AT[spec["scenario"]]) & (rec.t < CHANGE_AT[spec["scenario"]] + 2)
        err = np.abs(rec.q_true[w] - rec.q_ref[w]).max(axis=1)
        m = {**m, "rmse_change": float(np.sqrt(np.mean(err**2)))}
    row = dict(spec, status=rec.meta["status"], rmse_tail=m["rmse_tail"], iafv=m["iafv"],
               rmse_change=m.get("rmse_change"),
               iafv_tail=m["iafv_tail"])
    if "terminal" in rec.extras:  # the steps that enforced the terminal set, over the tail
        row["terminal_tail"] = float(np.mean(rec.extras["terminal"][len(rec.t) // 2:]))
    if ctrl.noise_estimator is not None and ctrl.noise_estimator.noise_q is not None:
        est = ctrl.noise_estimator
        row["noise_ratio"] = [float(np.min(est.noise_q) / config.noise_q),
                              float(np.max(est.noise_q) / config.noise_q),
                              float(np.min(est.noise_v) / config.noise_v),
                              float(np.max(est.noise_v) / config.noise_v)]
    if "mass_estimate" in rec.extras:
        truth = aprmpc.estimate_truth(ctrl, plant, rec.t)
        est = rec.extras["mass_estimate"]
        row["mass_final"] = float(est[-1, 0])
        row["mass_true"] = float(truth[-1, 0])
        if spec.get("figure"):
            from aprmpc.viz.plotting import plot_estimate

            plot_estimate(rec, truth, spec["figure"],
                          title=f"APRMPC payload estimate · {spec['scenario']}")
        if spec["scenario"] == "payload_pickup":
            late = rec.t >= 5.0  # 2 s after the pickup
            row["mass_err_2s"] = float(np.max(np.abs(est[late, 0] - truth[late, 0]))
                                       / 3.0)
    return row


def _options(v: str) -> str:
    """Variant ``v``'s settings, as code."""
    return ", ".join(f"`{k}={val!r}`" for k, val in OPTIONS[v].items())


def _variant_checks(by: dict, ratios: dict, v: str) -> list[tuple[str, bool, str]]:
    """The payload pick-up's targets for APRMPC variant ``v`` against offset-free MPC at its
    defaults, both on the measurement."""
    a, o = by[("payload_pickup", f"aprmpc ({v})")], by[("payload_pickup", "ofmpc")]
    out = [("tail RMSE ≤ 1e-4 rad", a["rmse_tail"] <= 1e-4, f"{a['rmse_tail']:.2e}")]
    for key, part in (("iafv", "whole run"), ("iafv_tail", "tail")):
        r = ratios[v][key]
        out.append((f"IAFV ≤ offset-free MPC's ({part})", a[key] <= o[key],
                    f"{a[key]:.0f} vs {o[key]:.0f}; {int((r <= 1).sum())} of {len(r)} seeds"))
    return out


def _arm_section(arm_rows: dict) -> list[str]:
    """The payload scenarios on every named arm: APRMPC without its bias against
    offset-free MPC (IAFV), and with covariance resetting against its defaults (the error
    over the 2 s after the change)."""
    out = ["\n## The payload scenarios on every named arm\n",
           "Seed 0, 10 s, each arm's default reference and scenario (the payload the same "
           "share of the arm's mass). *IAFV, no bias / offset-free MPC*: APRMPC with "
           "`bias=False` over offset-free MPC at its defaults, whole run. *After the change*: "
           "the rms of the largest joint error over the 2 s after the pick-up or release, "
           "APRMPC with `change_reset=True` over APRMPC at its defaults, and its IAFV over "
           "the default's.\n",
           "| arm | scenario | APRMPC tail RMSE [rad] | IAFV, no bias / offset-free MPC | "
           "after the change: default [rad] | covariance reset / default | IAFV, covariance "
           "reset / default |",
           "|---|---|---|---|---|---|---|"]
    for (arm, sc, c, v), r in arm_rows.items():
        if (c, v) != ("aprmpc", None):
            continue
        o, nb = arm_rows[(arm, sc, "ofmpc", None)], arm_rows[(arm, sc, "aprmpc", "no bias")]
        cr = arm_rows[(arm, sc, "aprmpc", "covariance reset")]
        if any(x["status"] != "complete" for x in (r, o, nb, cr)):
            out.append(f"| {arm} | {sc} | not complete | | | | |")
            continue
        out.append(f"| {arm} | {sc} | {r['rmse_tail']:.2e} | {nb['iafv'] / o['iafv']:.2f} | "
                   f"{r['rmse_change']:.2e} | {cr['rmse_change'] / r['rmse_change']:.2f} | "
                   f"{cr['iafv'] / r['iafv']:.2f} |")
    return out


def _atomic_text(path: Path, text: str) -> None:
    from aprmpc.records.atomic import atomic_write

    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda f: f.write(text.encode()))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--workers", type=int, default=None)
    args = p.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    from aprmpc.campaign.engine import map_runs
    from aprmpc.system_info import machine

    fig = ROOT / "docs" / "figures" / "payload_estimate.png"
    specs = {f"{sc}-{c}": {"scenario": sc, "controller": c, "duration": 10.0,
                           "figure": str(fig) if (sc, c) == ("payload_pickup", "aprmpc")
                           else None}
             for sc in SCENARIOS for c in CONTROLLERS}
    specs.update({f"{sc}-{c}-{how}": {"scenario": sc, "controller": c, "duration": 10.0,
                                      "sensing": how}
                  for sc in NOISY for c in CONTROLLERS for how in ("told", "auto")})
    specs.update({f"{sc}-aprmpc-{v}": {"scenario": sc, "controller": "aprmpc",
                                       "duration": 10.0, "variant": v}
                  for sc in SCENARIOS for v in VARIANTS})
    specs.update({f"peer_task-{c}-{FLAT_R}": {"scenario": "peer_task", "controller": c,
                                             "duration": 10.0, "variant": FLAT_R}
                  for c in ("aprmpc", "ofmpc", "mpc")})
    seeded = {f"seed{k}-{c}-{how}": {"scenario": "payload_pickup", "controller": c,
                                      "duration": 10.0, "sensing": how, "seed": k}
              for k in SEEDS for c in ("aprmpc", "ofmpc") for how in SENSING}
    seeded.update({f"seed{k}-aprmpc-{v}": {"scenario": "payload_pickup", "controller": "aprmpc",
                                           "duration": 10.0, "sensing": "raw", "seed": k,
                                           "variant": v}
                   for k in SEEDS for v in VARIANTS})
    peer = {f"peer{k}-{c}": {"scenario": "peer_task", "controller": c, "duration": 10.0,
                             "seed": k}
            for k in SEEDS for c in ("aprmpc", "ofmpc", "mpc")}
    import aprmpc

    arms = {f"arm-{a}-{sc}-{c}-{v}": {"arm": a, "scenario": sc, "controller": c,
                                      "variant": v, "duration": 10.0}
            for a in aprmpc.KNOWN_ROBOTS for sc in NOISY for c, v in ARM_RUNS}
    specs.update(seeded)
    specs.update(peer)
    specs.update(arms)
    done = map_runs(run_one, specs, workers=args.workers, schema=None, desc="adaptation")
    rows = [done[k] for k in specs if k not in seeded and k not in peer and k not in arms]
    arm_rows = {(r["arm"], r["scenario"], r["controller"], r["variant"]): r
                for r in (done[k] for k in arms)}
    seed_rows = [done[k] for k in seeded]
    peer_rows = {(r["seed"], r["controller"]): r for r in (done[k] for k in peer)}
    by = {(r["scenario"], _label(r)): r for r in rows}
    info = machine()
    out = [f"# Adaptation with default settings\n\nGenerated by `python benchmarks/"
           f"adaptation.py` on {info.get('date', '')} ({info.get('cpu', '')}). The paper's arm, "
           "10 s from rest, seed 0, every controller at its defaults; tail = second half; IAFV "
           "= Σ|Δu| of the applied torque [N·m] over the whole run and over the tail. Rows "
           "*(told noise)*: the same controller told its sensors' noise (1e-5 rad, 1e-4 "
           "rad/s), which its state observer filters (aprmpc/control/observer.py); rows "
           "*(estimated noise)*: the controller estimates that noise from its measurements "
           "(`sensor_noise_q = sensor_noise_v = \"auto\"`, aprmpc/control/noise_estimator.py;"
           " the estimate over the truth, least and largest joint, in the last column) and "
           "filters with it.\n",
           "Rows *(no bias)*: APRMPC with its parameters alone (`bias=False`, a setting "
           "and not the default): what the bias adds where the parameters explain the arm, "
           "and what it is needed for where they do not. Rows *(covariance reset)*: APRMPC "
           "resetting its parameters' covariance to the prior at a detected change "
           "(`change_reset=True`, not the default). Rows *(r_per_inertia off)* "
           "(`peer_task`): the MPCs with their input weight in torque units, `R = r_weight`, "
           "the weighting of the version issue 10 measured; the default `R = r_weight / "
           "M_ii²` came later and makes the paper's heavy shoulder and elbow faster loops. "
           "The scenario is unchanged since; that version's MPC (3.83e-3 rad at 3779 N·m) "
           "had `r_weight = 1e-4` and another ancillary law, and neither setting reproduces "
           "it.\n",
           "Column *terminal set*: the share of the tail's steps whose QP enforced the terminal "
           "set (claims 4 and 5 of docs/ARCHITECTURE.md hold only there).\n",
           "| scenario | controller | tail RMSE [rad] | IAFV | tail IAFV | terminal set | mass "
           "estimate / truth at the end [kg] |", "|---|---|---|---|---|---|---|"]
    for sc in SCENARIOS:
        names = [c + SENSING[how] for how in (SENSING if sc in NOISY else ("raw",))
                 for c in CONTROLLERS]
        names[len(CONTROLLERS):len(CONTROLLERS)] = [f"aprmpc ({v})" for v in VARIANTS]
        if sc == "peer_task":
            names += [f"{c} ({FLAT_R})" for c in ("aprmpc", "ofmpc", "mpc")]
        for c in names:
            r = by[(sc, c)]
            if r["status"] != "complete":
                out.append(f"| {sc} | {c} | {r['status']} | | | | |")
                continue
            mass = (f"{r['mass_final']:.3f} / {r['mass_true']:.3f}" if "mass_final" in r
                    else "")
            if "noise_ratio" in r:
                a, b, c_, d = r["noise_ratio"]
                mass += (" · " if mass else "") + (f"noise estimate: q {a:.2f}–{b:.2f}×, "
                                                   f"v {c_:.2f}–{d:.2f}×")
            term = f"{100 * r['terminal_tail']:.0f} %" if "terminal_tail" in r else "–"
            out.append(f"| {sc} | {c} | {r['rmse_tail']:.2e} | {r['iafv']:.0f} | "
                       f"{r['iafv_tail']:.0f} | {term} | {mass} |")
    ratios = {}  # sensing -> metric -> APRMPC / offset-free MPC per seed
    for how in (*SENSING, *VARIANTS):
        # APRMPC sensing ``how`` (or variant ``how`` on the measurement) against offset-free
        # MPC at its defaults sensing the same way
        sensing, variant = (how, None) if how in SENSING else ("raw", how)
        pairs: dict = {}
        for r in seed_rows:
            if r["sensing"] == sensing and r.get("variant") == (
                    variant if r["controller"] == "aprmpc" else None):
                pairs.setdefault(r["seed"], {})[r["controller"]] = r
        ratios[how] = {key: np.array([p["aprmpc"][key] / p["ofmpc"][key]
                                      for p in pairs.values()])
                       for key in ("iafv", "iafv_tail", "rmse_tail")}
        ratios[how]["worst_rmse"] = max(p["aprmpc"]["rmse_tail"] for p in pairs.values())

    def seeds(how: str, key: str) -> str:
        r = ratios[how][key]
        return f"; {int((r <= 1).sum())} of {len(r)} seeds"

    def payload(how: str) -> list[tuple[str, bool, str]]:
        """The payload pick-up's targets with every controller sensing ``how``."""
        a = by[("payload_pickup", "aprmpc" + SENSING[how])]
        o = by[("payload_pickup", "ofmpc" + SENSING[how])]
        name = "payload pick-up" + {"raw": "", "told": ", every controller told the sensor "
                                    "noise", "auto": ", every controller estimating the "
                                    "sensor noise"}[how] + ": APRMPC "
        return [(name + "tail RMSE ≤ 1e-4 rad", a["rmse_tail"] <= 1e-4, f"{a['rmse_tail']:.2e}"),
                *[(name + f"IAFV ≤ offset-free MPC's ({part})", a[key] <= o[key],
                   f"{a[key]:.0f} vs {o[key]:.0f}" + seeds(how, key))
                  for key, part in (("iafv", "whole run"), ("iafv_tail", "tail"))]]

    pa = by[("payload_pickup", "aprmpc")]
    ta, tm = by[("peer_task", "aprmpc")], by[("peer_task", "mpc")]
    fa, fm = by[("peer_task", f"aprmpc ({FLAT_R})")], by[("peer_task", f"mpc ({FLAT_R})")]
    checks = [
        *payload("raw"),
        ("payload pick-up: mass within 10 % from 2 s after the pickup",
         pa.get("mass_err_2s", 1.0) <= 0.10, f"worst {100 * pa.get('mass_err_2s', 1.0):.1f} %"),
        *payload("told"), *payload("auto"),
        *[(f"payload pick-up, APRMPC {v} ({_options(v)}, not the default): {part}", ok, val)
          for v in VARIANTS for part, ok, val in _variant_checks(by, ratios, v)],
        ("peer_task: APRMPC tail RMSE ≤ 2e-4 rad", ta["rmse_tail"] <= 2e-4,
         f"{ta['rmse_tail']:.2e}"),
        ("peer_task: APRMPC IAFV ≤ 3.8e3 (issue 10's figure for MPC)", ta["iafv"] <= 3.8e3,
         f"{ta['iafv']:.0f} (MPC at its defaults: {tm['iafv']:.0f})"),
        ("peer_task, every MPC with `r_per_inertia` off (the weighting issue 10 measured): "
         "APRMPC tail RMSE ≤ 2e-4 rad", fa["rmse_tail"] <= 2e-4, f"{fa['rmse_tail']:.2e}"),
        ("peer_task, every MPC with `r_per_inertia` off: APRMPC IAFV ≤ 3.8e3",
         fa["iafv"] <= 3.8e3, f"{fa['iafv']:.0f} (MPC: {fm['iafv']:.0f}, "
         f"{fm['rmse_tail']:.2e} rad; ratio {fa['iafv'] / fm['iafv']:.2f})"),
    ]
    out += ["\n## Issue 10's targets\n", "| target | verdict | measured |", "|---|---|---|"]
    out += [f"| {name} | {'PASS' if ok else 'MISS'} | {val} |" for name, ok, val in checks]
    out += ["\n## The payload pick-up over seeds\n",
            f"The same comparison over seeds {SEEDS.start}–{SEEDS.stop - 1} (the draws of the "
            "sensor noise): APRMPC's IAFV over offset-free MPC's, the median and range of the "
            "ratio, and the seeds where APRMPC's is no higher. The verdicts above are seed 0's; "
            "the seeds say how far each holds.\n",
            "| sensing | whole run: median ratio (range) | APRMPC ≤ offset-free MPC | tail: "
            "median ratio (range) | APRMPC ≤ offset-free MPC | APRMPC tail RMSE, worst |",
            "|---|---|---|---|---|---|"]
    for how, label in (*SENSING.items(), *((v, f"measurement, APRMPC {v}")
                                           for v in VARIANTS)):
        cols = [f"{np.median(r):.3f} ({r.min():.3f}–{r.max():.3f}) | "
                f"{int((r <= 1).sum())} of {len(r)}"
                for r in (ratios[how]["iafv"], ratios[how]["iafv_tail"])]
        out.append(f"| {label.strip(' ()') or 'measurement'} | {cols[0]} | {cols[1]} | "
                   f"{ratios[how]['worst_rmse']:.2e} |")
    raw = [r for r in seed_rows if r["sensing"] == "raw" and r["controller"] == "aprmpc"
           and not r.get("variant")]
    pa_err = np.array([r.get("mass_err_2s", 1.0) for r in raw])
    pa_rmse = np.array([r["rmse_tail"] for r in raw])
    pt = {c: np.array([peer_rows[(k, c)]["rmse_tail"] for k in SEEDS])
          for c in ("aprmpc", "ofmpc", "mpc")}
    pt_iafv = np.array([peer_rows[(k, "aprmpc")]["iafv"] / peer_rows[(k, "mpc")]["iafv"]
                        for k in SEEDS])
    nseed = len(SEEDS)
    out += ["\n## The other targets over seeds\n",
            f"Seeds {SEEDS.start}–{SEEDS.stop - 1}, at the defaults on the raw measurement "
            "(the payload pick-up: the sensor noise's draws; `peer_task`: the random torque's).\n",
            "| target | seeds that pass | measured: median (range) |", "|---|---|---|",
            f"| payload pick-up: APRMPC tail RMSE ≤ 1e-4 rad | {int((pa_rmse <= 1e-4).sum())} of "
            f"{nseed} | {np.median(pa_rmse):.2e} ({pa_rmse.min():.2e}–{pa_rmse.max():.2e}) |",
            f"| payload pick-up: mass within 10 % from 2 s after the pickup | "
            f"{int((pa_err <= 0.10).sum())} of {nseed} | worst error "
            f"{100 * np.median(pa_err):.2f} % ({100 * pa_err.min():.2f}–"
            f"{100 * pa_err.max():.2f} %) |",
            f"| peer_task: APRMPC tail RMSE ≤ 2e-4 rad | {int((pt['aprmpc'] <= 2e-4).sum())} of "
            f"{nseed} | {np.median(pt['aprmpc']):.2e} ({pt['aprmpc'].min():.2e}–"
            f"{pt['aprmpc'].max():.2e}) |",
            f"| peer_task: APRMPC tail RMSE below offset-free MPC's | "
            f"{int((pt['aprmpc'] < pt['ofmpc']).sum())} of {nseed} | ratio "
            f"{np.median(pt['aprmpc'] / pt['ofmpc']):.3f} |",
            f"| peer_task: APRMPC IAFV ≤ MPC's (the intent of the 3.8e3 target) | "
            f"{int((pt_iafv <= 1).sum())} of {nseed} | ratio {np.median(pt_iafv):.3f} "
            f"({pt_iafv.min():.3f}–{pt_iafv.max():.3f}) |"]
    out += _arm_section(arm_rows)
    out.append("\n![payload estimate](figures/payload_estimate.png)\n")
    text = "\n".join(out) + "\n"
    _atomic_text(ROOT / "docs" / "ADAPTATION.md", text)
    _atomic_text(ROOT / "benchmarks" / "results" / "adaptation.json",
                 json.dumps({"machine": info, "rows": rows, "seed_rows": seed_rows,
                             "peer_rows": list(peer_rows.values())}, indent=1, default=str))
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
