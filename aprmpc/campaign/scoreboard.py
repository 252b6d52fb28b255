"""The scoreboard of a campaign: counts, tail-RMSE distributions, faults, worst runs.

Rules (the same for every controller): a run that did not complete (diverged, raised,
refused to start, stopped as lost, lost its worker) counts with an **infinite** tail RMSE
in the medians and percentiles, so failing cannot improve a figure; "inside W" means the
accelerations the run's additive torques (disturbance + random torque + friction) and
model mismatch can cause along the reference, ``max_k |M_p⁻¹| (w̄ + f_k + |ΔRNEA_k|)``,
lie inside APRMPC's acceleration box ``ā`` and the run has no fault, delay, lag,
elasticity or measurement noise (:mod:`aprmpc.campaign.inside_w`).
"""

from __future__ import annotations

import json
import math
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from ..records.atomic import atomic_write as _atomic_write
from . import dataset
from .campaign import rerun_command

FAILED = ("diverged", "exception", "setup_error", "timeout", "lost", "worker_died")


def load_rows(out: str | Path, spec_hash: str | None = None) -> list[dict]:
    """Rows of the campaign in ``out`` (of ``spec_hash``, by default the latest campaign)."""
    out = Path(out)
    if spec_hash is None and (out / "campaign.json").is_file():
        spec_hash = json.loads((out / "campaign.json").read_text())["spec_hash"]
    cols = [c for c in dataset.RUN_SCHEMA.names if c not in ("spec_json", "versions")]
    rows = dataset.read_table(out / "runs", columns=cols).to_pylist()
    return [r for r in rows if spec_hash is None or r["spec_hash"] == spec_hash]


def _tail(r: dict) -> float:
    v = r.get("rmse_tail")
    return float(v) if r.get("status") == "complete" and v is not None else math.inf


def _q(values: list[float], p: float) -> float:
    """Percentile by nearest rank (no interpolation: a failed run's ∞ stays ∞)."""
    return float(np.percentile(values, p, method="inverted_cdf")) if values else math.nan


def _fmt(x: float) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    return "∞" if math.isinf(x) else f"{x:.2e}"


def _count(rows, key) -> tuple[int, int]:
    vals = [r.get(key) or 0 for r in rows]
    return sum(1 for v in vals if v > 0), int(sum(vals))


def controller_table(rows: list[dict], controllers: list[str]) -> str:
    """Markdown: per controller, statuses and the counts of bad events (runs with ≥ 1 / total
    samples)."""
    head = ("| controller | runs | complete | diverged | exceptions | setup errors | "
            "timeout | lost | worker died | NaN torques | fallbacks | rejected meas. | "
            "input-limit hits | state violations | tail RMSE median | p95 |")
    lines = [head, "|" + "---|" * 16]
    for c in controllers:
        rs = [r for r in rows if r["controller"] == c]
        st = defaultdict(int)
        for r in rs:
            st[r["status"]] += 1
        tails = [_tail(r) for r in rs]
        cells = [c, len(rs), st["complete"], st["diverged"], st["exception"], st["setup_error"],
                 st["timeout"], st["lost"], st["worker_died"]]
        for key in ("nonfinite_torques", "fallbacks", "rejected_measurements",
                    "input_limit_hits", "constraint_violations"):
            n, tot = _count(rs, key)
            cells.append(f"{n} ({tot})")
        cells += [_fmt(_q(tails, 50)), _fmt(_q(tails, 95))]
        lines.append("| " + " | ".join(str(x) for x in cells) + " |")
    return "\n".join(lines)


def arm_table(rows: list[dict], controllers: list[str], arms: list[str]) -> str:
    """Markdown: tail RMSE median / p95 [rad] per arm (rows) and controller (columns), the
    best median of each arm in bold, and failures in parentheses."""
    lines = ["| arm | " + " | ".join(controllers) + " |", "|" + "---|" * (len(controllers) + 1)]
    for a in arms:
        cells, meds = [], {}
        for c in controllers:
            rs = [r for r in rows if r["arm"] == a and r["controller"] == c]
            tails = [_tail(r) for r in rs]
            meds[c] = _q(tails, 50)
            fails = sum(1 for r in rs if r["status"] != "complete")
            cells.append((c, f"{_fmt(meds[c])} / {_fmt(_q(tails, 95))} ({fails}/{len(rs)})"))
        finite = {c: m for c, m in meds.items() if not math.isnan(m)}
        best = min(finite, key=finite.get) if finite else None
        lines.append(f"| {a} | " + " | ".join(f"**{t}**" if c == best else t for c, t in cells)
                     + " |")
    return "\n".join(lines)


def paired(rows: list[dict], arm: str, name: str, other: str) -> tuple[float, float, int]:
    """The scenarios of ``arm`` run by both ``name`` and ``other`` (same ``index``: the same
    plant, reference, disturbance and faults): the share in which ``name``'s tail RMSE is
    lower (a failed run is ∞; equal tails, both failed included, count half), the median of
    the ratio ``name / other`` over the scenarios both completed, and the number of
    scenarios."""
    tails: dict[tuple[str, int], float] = {}
    for r in rows:
        if r["arm"] == arm and r["controller"] in (name, other):
            tails[(r["controller"], r["index"])] = _tail(r)
    both = sorted({i for c, i in tails if c == name} & {i for c, i in tails if c == other})
    if not both:
        return math.nan, math.nan, 0
    ours = np.array([tails[(name, i)] for i in both])
    theirs = np.array([tails[(other, i)] for i in both])
    wins = float(np.mean(np.where(ours == theirs, 0.5, ours < theirs)))
    fin = np.isfinite(ours) & np.isfinite(theirs) & (theirs > 0)
    ratio = float(np.median(ours[fin] / theirs[fin])) if fin.any() else math.nan
    return wins, ratio, len(both)


def paired_table(rows: list[dict], controllers: list[str], arms: list[str],
                 name: str = "aprmpc") -> str:
    """Markdown: per arm (rows) and other controller (columns), :func:`paired` of ``name``
    against it as "share of scenarios with a lower tail RMSE · median ratio"."""
    others = [c for c in controllers if c != name]
    if name not in controllers or not others:
        return f"{name} and at least one other controller are needed."
    lines = ["| arm | " + " | ".join(others) + " |", "|" + "---|" * (len(others) + 1)]
    for a in arms:
        cells = []
        for c in others:
            wins, ratio, n = paired(rows, a, name, c)
            cells.append("–" if n == 0 else
                         f"{100 * wins:.0f} % · {'–' if math.isnan(ratio) else f'{ratio:.3g}'}")
        lines.append(f"| {a} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def in_w_table(rows: list[dict], controllers: list[str], arms: list[str]) -> str:
    """Markdown: the runs inside APRMPC's W, per controller and arm."""
    lines = ["| controller | arm | runs inside W | not complete | NaN torques | exceptions "
             "| input-limit hits | state violations | tail RMSE median | p95 |",
             "|" + "---|" * 10]
    for c in controllers:
        for a in arms:
            rs = [r for r in rows if r["controller"] == c and r["arm"] == a and r.get("in_w")]
            if not rs:
                lines.append(f"| {c} | {a} | 0 | – | – | – | – | – | – | – |")
                continue
            tails = [_tail(r) for r in rs]
            exc = sum(1 for r in rs if r["status"] in ("exception", "worker_died"))
            bad = sum(1 for r in rs if r["status"] != "complete")
            lines.append(f"| {c} | {a} | {len(rs)} | {bad} | {_count(rs, 'nonfinite_torques')[0]} "
                         f"| {exc} "
                         f"| {_count(rs, 'input_limit_hits')[0]} "
                         f"| {_count(rs, 'constraint_violations')[0]} "
                         f"| {_fmt(_q(tails, 50))} | {_fmt(_q(tails, 95))} |")
    return "\n".join(lines)


def fault_table(rows: list[dict], controllers: list[str]) -> str:
    """Markdown: per controller and fault kind, how the runs with that fault ended, with
    the tail-RMSE median of the runs without any fault beside it."""
    kinds = sorted({k for r in rows for k in (r.get("faults") or "").split(",") if k})
    lines = ["| controller | fault | runs | not complete | NaN torques | state violations | "
             "tail RMSE median (with) | (no fault) |", "|" + "---|" * 8]
    for c in controllers:
        rs = [r for r in rows if r["controller"] == c]
        clean = [_tail(r) for r in rs if not r.get("faults")]
        for k in kinds:
            hit = [r for r in rs if k in (r.get("faults") or "").split(",")]
            if not hit:
                continue
            bad = sum(1 for r in hit if r["status"] != "complete")
            lines.append(f"| {c} | {k} | {len(hit)} | {bad} | {_count(hit, 'nonfinite_torques')[0]}"
                         f" | {_count(hit, 'constraint_violations')[0]} "
                         f"| {_fmt(_q([_tail(r) for r in hit], 50))} | {_fmt(_q(clean, 50))} |")
    return "\n".join(lines)


#: tail RMSE [rad] above which a completed run counts as lost in :func:`part_table`
LOST_RMSE = 0.1


def _has_part(row: dict, part: str) -> bool:
    """Whether the run's plant has ``part`` (a ``structural`` entry: delay, elastic, ...)."""
    return part in (row.get("structural") or "").split(",")


def part_table(rows: list[dict], controllers: list[str]) -> str:
    """Markdown: per controller, the runs lost (not complete, or a tail RMSE above
    ``LOST_RMSE``) with each plant part no box ``W`` describes (measurement delay, actuator
    lag, joint elasticity, measurement noise) and without any structural part or fault."""
    parts = ("delay", "lag", "elastic", "noise")
    lines = ["| controller | " + " | ".join(f"lost with {k}" for k in parts)
             + " | lost with none of them, no fault |", "|" + "---|" * (len(parts) + 2)]

    def lost(rs):
        n = sum(1 for r in rs if r["status"] != "complete" or not _tail(r) <= LOST_RMSE)
        return f"{n} / {len(rs)}"

    for c in controllers:
        rs = [r for r in rows if r["controller"] == c]
        cells = [lost([r for r in rs if _has_part(r, k)])
                 for k in parts]
        plain = [r for r in rs if not r.get("structural")]
        lines.append(f"| {c} | " + " | ".join(cells) + f" | {lost(plain)} |")
    return "\n".join(lines)


def guard_table(rows: list[dict], controllers: list[str]) -> str:
    """Markdown: per controller whose bias guard switched its bias off in some run
    (``bias_off_at``), those runs, how many have an elastic joint (of the controller's
    elastic runs), and the median time of the trip."""
    lines = ["| controller | guard tripped | of them elastic | elastic runs | "
             "trip time median [s] |", "|" + "---|" * 5]
    for c in controllers:
        rs = [r for r in rows if r["controller"] == c]
        tripped = [r for r in rs if r.get("bias_off_at") is not None]
        if not tripped:
            continue
        lines.append(f"| {c} | {len(tripped)} / {len(rs)} | "
                     f"{sum(1 for r in tripped if _has_part(r, 'elastic'))} | "
                     f"{sum(1 for r in rs if _has_part(r, 'elastic'))} | "
                     f"{_q([r['bias_off_at'] for r in tripped], 50):.2f} |")
    return "\n".join(lines) if len(lines) > 2 else "The guard tripped in no run."


def failure_table(rows: list[dict], limit: int = 12) -> str:
    """Markdown: the distinct failure messages (first line, 110 characters) and counts."""
    groups: dict[tuple, int] = defaultdict(int)
    for r in rows:
        if r["status"] in FAILED:
            msg = (r.get("exception") or "").strip().splitlines()
            groups[(r["controller"], r["arm"], r["status"], (msg[0] if msg else "")[:110])] += 1
    if not groups:
        return "No run failed."
    lines = ["| controller | arm | status | message | runs |", "|---|---|---|---|---|"]
    for (c, a, s, m), n in sorted(groups.items(), key=lambda kv: -kv[1])[:limit]:
        lines.append(f"| {c} | {a} | {s} | {m.replace('|', '/')} | {n} |")
    return "\n".join(lines)


def worst_runs(rows: list[dict], controllers: list[str], out: str | Path, k: int = 3) -> str:
    """Markdown: the ``k`` worst runs of each controller (failures first, then the largest
    tail RMSE) with the command that reruns each with a record."""
    lines = ["| controller | arm | run | status | tail RMSE | faults and parts | rerun |",
             "|---|---|---|---|---|---|---|"]
    for c in controllers:
        rs = sorted((r for r in rows if r["controller"] == c),
                    key=lambda r: (r["status"] == "complete", -_tail(r)
                                   if math.isfinite(_tail(r)) else 0))
        for r in rs[:k]:
            lines.append(f"| {c} | {r['arm']} | `{r['run_id']}` | {r['status']} | "
                         f"{_fmt(_tail(r))} | {r.get('structural') or '–'} | "
                         f"`{rerun_command(out, r['run_id'])}` |")
    return "\n".join(lines)


def targets(rows: list[dict], controllers: list[str], arms: list[str], name: str = "aprmpc"
            ) -> str:
    """Markdown list: the issue's targets for ``name``, each checked on the rows."""
    if name not in controllers:
        return f"{name} is not in this campaign."
    mine = [r for r in rows if r["controller"] == name]
    inw = [r for r in mine if r.get("in_w")]
    checks = [
        ("0 NaN torques", _count(mine, "nonfinite_torques")[0] == 0,
         f"{_count(mine, 'nonfinite_torques')[0]} runs"),
        ("0 unhandled exceptions",
         not any(r["status"] in ("exception", "worker_died") for r in mine),
         f"{sum(r['status'] in ('exception', 'worker_died') for r in mine)} runs"),
        ("0 input-limit hits inside W", _count(inw, "input_limit_hits")[0] == 0,
         f"{_count(inw, 'input_limit_hits')[0]} of {len(inw)} runs inside W"),
        ("0 state-constraint violations inside W", _count(inw, "constraint_violations")[0] == 0,
         f"{_count(inw, 'constraint_violations')[0]} of {len(inw)} runs inside W"),
        ("every run inside W completes", all(r["status"] == "complete" for r in inw),
         f"{sum(r['status'] != 'complete' for r in inw)} of {len(inw)} runs inside W did not "
         "(refused to start, diverged, timed out, were lost or raised)"),
    ]
    for a in arms:
        for stat, p in (("median", 50), ("95th percentile", 95)):
            ours = _q([_tail(r) for r in mine if r["arm"] == a], p)
            others = {c: _q([_tail(r) for r in rows if r["controller"] == c and r["arm"] == a], p)
                      for c in controllers if c != name}
            ok = bool(others) and all(ours < v for v in others.values())
            best = min(others, key=others.get) if others else "–"
            checks.append((f"tail RMSE {stat} below every other controller on {a}", ok,
                           f"{_fmt(ours)} vs best other {best} {_fmt(others.get(best))}"))
    setup = sum(r["status"] == "setup_error" for r in mine)
    lines = []
    for what, ok, detail in checks:
        mark = "✅" if ok else "❌"
        if "inside W" in what and not inw:
            mark = "⚠️ untested:"
        lines.append(f"- {mark} {what}: {detail}")
    if setup:
        lines.append(f"- ⚠️ {setup} {name} runs refused to start (setup errors, above); they "
                     "count as failures")
    return "\n".join(lines)


def figures(rows: list[dict], controllers: list[str], arms: list[str], folder: Path
            ) -> list[Path]:
    """ECDF and box plot of the tail RMSE per controller, one panel per arm."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    ncol = min(len(arms), 2)
    nrow = math.ceil(len(arms) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(6 * ncol, 3.6 * nrow), squeeze=False)
    for ax, a in zip(axes.ravel(), arms, strict=False):
        for c in controllers:
            tails = np.sort([_tail(r) for r in rows if r["arm"] == a and r["controller"] == c])
            if tails.size == 0:
                continue
            y = np.arange(1, tails.size + 1) / tails.size
            fin = np.isfinite(tails)
            ax.step(tails[fin], y[fin], where="post",
                    label=f"{c} ({int((~fin).sum())} failed)")
        ax.set_xscale("log")
        ax.set_title(a)
        ax.set_xlabel("tail RMSE [rad]")
        ax.set_ylabel("share of runs")
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    for ax in axes.ravel()[len(arms):]:
        ax.axis("off")
    fig.suptitle("Tail RMSE ECDF (a failed run never reaches the curve: it ends below 1)")
    fig.tight_layout()
    paths.append(folder / "tail_rmse_ecdf.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    fig, axes = plt.subplots(nrow, ncol, figsize=(6 * ncol, 3.6 * nrow), squeeze=False)
    for ax, a in zip(axes.ravel(), arms, strict=False):
        data = [[_tail(r) for r in rows if r["arm"] == a and r["controller"] == c
                 and math.isfinite(_tail(r))] or [math.nan] for c in controllers]
        ax.boxplot(data, showfliers=True)
        ax.set_xticks(range(1, len(controllers) + 1), controllers, fontsize=8)
        ax.set_yscale("log")
        ax.set_title(f"{a} (completed runs)")
        ax.set_ylabel("tail RMSE [rad]")
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[len(arms):]:
        ax.axis("off")
    fig.tight_layout()
    paths.append(folder / "tail_rmse_box.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def timings(out: Path) -> str:
    """Markdown: the campaign invocations of ``out/log.jsonl`` that ran something (wall
    time, runs/s); the ones that only found every run done are counted in one line."""
    log = out / "log.jsonl"
    if not log.is_file():
        return "No invocation logged."
    lines = ["| started | runs done | skipped | workers | wall [s] | runs/s | interrupted |",
             "|---|---|---|---|---|---|---|"]
    entries = [json.loads(line) for line in log.read_text().splitlines()]
    idle = sum(1 for e in entries if not e["done"] and not e["interrupted"])
    for e in entries:
        if not e["done"] and not e["interrupted"]:
            continue
        when = time.strftime("%Y-%m-%d %H:%M", time.localtime(e["started"]))
        rate = f"{e['runs_per_s']:.3f}" if e.get("runs_per_s") else "–"
        who = e.get("scheduler") or e.get("workers")
        lines.append(f"| {when} | {e['done']} | {e['skipped']} | {who} | {e['wall_s']:.1f} | "
                     f"{rate} | {e['interrupted']} |")
    if idle:
        lines.append(f"\n{idle} more invocation(s) found every planned run done (e.g. "
                     "`--docs` rewriting this page).")
    return "\n".join(lines)


def _w_rule(spec: dict) -> str:
    """How the campaign set APRMPC's W, in words."""
    if spec.get("declare_w"):
        return ("declare_w: each run gives APRMPC the acceleration box that covers its own "
                "additive disturbance and model mismatch along the reference")
    opts = spec.get("options", {}).get("aprmpc", {})
    given = {k: opts[k] for k in ("w_bound", "w_torque") if opts.get(k) is not None}
    return ("APRMPC's " + ", ".join(f"{k} = {v}" for k, v in given.items()) if given
            else "the library's default W of each arm")


def _timing_rule(spec: dict) -> str:
    """A sentence saying whether the controllers were told each run's delay and lag."""
    if spec.get("known_timing"):
        f = spec.get("scenario", {}).get("lag_model_factor")
        err = " (the lag's time constant times the run's `lag_model_factor`)" if f else ""
        return (" Every controller is told its run's measurement delay and actuator lag"
                f"{err} and compensates them (`known_timing`, aprmpc/control/timing.py).")
    return " The controllers are not told the runs' measurement delay or actuator lag."


def _noise_rule(spec: dict) -> str:
    """A sentence saying whether the controllers were told each run's sensor noise."""
    if spec.get("known_noise"):
        return (" Every controller is told its run's measurement noise and filters its "
                "measurements by the state observer on its model (`known_noise`, "
                "aprmpc/control/observer.py).")
    return " The controllers are not told the runs' measurement noise."


def _lost_rule(spec: dict) -> str:
    """A sentence on the lost-run rule, when the campaign has one."""
    if not spec.get("lost_error"):
        return ""
    return (f" A run whose measured tracking error stays above {spec['lost_error']:g} rad for "
            f"{spec['lost_after']:g} s is stopped as `lost` (`lost_error`, `lost_after`).")


def _partial(n_scenarios: int, n_arms: int, spec: dict) -> str:
    """A sentence when the dataset holds fewer scenarios than the campaign file plans."""
    planned = spec["runs_per_arm"] * max(n_arms, 1)
    if n_scenarios >= planned:
        return ""
    return (f" **A partial campaign**: {n_scenarios} of the {planned} scenarios the campaign "
            f"file plans ({spec['runs_per_arm']} per arm); the same command without `--runs` "
            "runs the rest and keeps these.")


def render(out: str | Path, figure_dir: str | Path | None = None,
           figure_prefix: str = "figures/") -> str:
    """The scoreboard of ``out`` as markdown (figures written to ``figure_dir``)."""
    out = Path(out)
    meta = json.loads((out / "campaign.json").read_text())
    spec = meta["spec"]
    rows = load_rows(out, meta["spec_hash"])
    controllers = [c for c in spec["controllers"] if any(r["controller"] == c for r in rows)]
    arms = [a for a in spec["arms"] if any(r["arm"] == a for r in rows)]
    figs = figures(rows, controllers, arms, Path(figure_dir or out / "figures")) if rows else []
    n_inw = len({(r["arm"], r["index"]) for r in rows if r.get("in_w")})
    n_sc = len({(r["arm"], r["index"]) for r in rows})
    parts = [
        f"# Robustness scoreboard: campaign `{spec['name']}`",
        f"Spec hash `{meta['spec_hash']}`, campaign seed {spec['seed']}, {len(rows)} runs: "
        f"{n_sc} scenarios on {len(arms)} arms × {len(controllers)} controllers, "
        f"{spec['duration']:g} s each at Ts = {spec['Ts']:g} s; {n_inw} scenarios lie inside "
        f"APRMPC's W ({_w_rule(spec)}). Generated by `python scripts/campaign.py` from the "
        f"Parquet dataset in `{out}/runs/`." + _partial(n_sc, len(arms), spec)
        + _timing_rule(spec) + _noise_rule(spec) + _lost_rule(spec),
        "## Runs per controller",
        "Counts are runs with at least one event (total samples in parentheses). Input-limit "
        "hits are demands beyond the torque limits before clipping; state violations are "
        "samples whose true position or speed left the limits.",
        controller_table(rows, controllers),
        "## Tail RMSE per arm [rad]: median / 95th percentile (failed/runs)",
        "A failed run counts as an infinite tail RMSE.", arm_table(rows, controllers, arms),
        *([f"![{p.stem.replace('_', ' ')}]({figure_prefix}{p.name})" for p in figs]),
        "## APRMPC against each controller, scenario by scenario",
        "Every scenario (plant, reference, disturbance, faults: one seed) is run by every "
        "controller. Per arm and controller: the share of the scenarios in which APRMPC's tail "
        "RMSE is lower (a failed run is ∞; equal tails, both failed included, count half) · the "
        "median of APRMPC's tail RMSE over the other's, over the scenarios both completed. The "
        "medians above compare two distributions; this compares the runs themselves.",
        paired_table(rows, controllers, arms),
        "## Runs inside APRMPC's W", in_w_table(rows, controllers, arms),
        "## Faults", fault_table(rows, controllers),
        "## Plant parts outside every W",
        f"Runs lost (not complete, or a tail RMSE above {LOST_RMSE:g} rad) among those whose "
        "plant has each part (a run may have several), and among those with none of them and "
        "no fault.", part_table(rows, controllers),
        "## The bias guard",
        "APRMPC's and offset-free MPC's bias is switched off for the rest of a run when it "
        "rings at a resonance the model lacks, and the MPC then runs with its input weight "
        "times `guard_detune` (`bias_guard`, aprmpc/control/inertial_estimator.py): the runs "
        "where that happened.",
        guard_table(rows, controllers),
        "## Failures", failure_table(rows),
        "## Worst runs",
        "Each command reruns the run alone from its stored spec and writes a record for "
        "`python scripts/replay.py RECORD`.", worst_runs(rows, controllers, out),
        "## APRMPC's targets", targets(rows, controllers, arms),
        "## Timings", timings(out),
    ]
    return "\n\n".join(parts) + "\n"


def write_scoreboard(out: str | Path) -> Path:
    """Write ``out/scoreboard.md`` and ``out/figures/``; returns the markdown's path."""
    out = Path(out)
    text = render(out)
    path = out / "scoreboard.md"
    _atomic_write(path, lambda fh: fh.write(text.encode()))
    return path
