"""A campaign from file to scoreboard: plan the runs, map them, summarise, rerun one.

Output folder layout::

    DIR/campaign.json     the campaign (as parsed) and its spec hash
    DIR/runs/             the Parquet dataset, one row per run
    DIR/log.jsonl         one line per invocation: runs done, wall time, runs/s, workers
    DIR/scoreboard.md     the scoreboard, DIR/figures/*.png its figures
"""

from __future__ import annotations

import json
import logging
import os
import time
from dataclasses import asdict
from pathlib import Path

from ..records.atomic import atomic_write as _atomic_write
from ..records.writer import save_record
from ..system_info import machine
from . import dataset, sampler
from .engine import CampaignInterrupted, map_runs
from .spec import CampaignSpec
from .worker import _robot, canonical, execute, run_id, run_one

logger = logging.getLogger(__name__)


def plan_runs(spec: CampaignSpec, runs_per_arm: int | None = None) -> dict[str, dict]:
    """Every run of the campaign, ``{run_id: run spec}``, interleaved (index, arm,
    controller) so that a partial campaign covers every arm and controller evenly."""
    n = spec.runs_per_arm if runs_per_arm is None else int(runs_per_arm)
    h = spec.spec_hash()
    robots, errors = {}, {}
    for arm in spec.arms:
        try:
            robots[arm] = _robot(arm)
        except Exception as exc:  # a run that cannot start is still a row
            errors[arm] = f"{type(exc).__name__}: {exc}"
    out: dict[str, dict] = {}
    for i in range(n):
        for arm in spec.arms:
            if arm in robots:
                params = sampler.sample_params(spec, arm, robots[arm], i)
            else:
                params = {"seed": sampler.scenario_seed(spec.seed, arm, i), "faults": [],
                          "load_error": errors[arm]}
            for name in spec.controllers:
                s = {"campaign": spec.name, "spec_hash": h, "arm": arm, "controller": name,
                     "options": spec.options.get(name, {}), "index": i,
                     "duration": spec.duration, "Ts": spec.Ts, "params": params,
                     "aprmpc_options": spec.options.get("aprmpc", {}),
                     "max_wall_s": spec.max_wall_s}
                if spec.declare_w:
                    s["declare_w"] = True
                if spec.known_timing:
                    s["known_timing"] = True
                if spec.known_noise:
                    s["known_noise"] = True
                if spec.lost_error > 0:  # a budget like max_wall_s: not part of the run id
                    s["lost_error"], s["lost_after"] = spec.lost_error, spec.lost_after
                out[run_id(s)] = s
    return out


def _append_log(out: Path, entry: dict) -> None:
    with open(out / "log.jsonl", "a") as fh:
        fh.write(json.dumps(entry) + "\n")


def run_campaign(spec: CampaignSpec, out: str | Path, *, runs_per_arm: int | None = None,
                 scheduler: str | None = None, workers: int | None = None, resume: bool = True,
                 progress: bool = True, batch_size: int = 16, scoreboard: bool = True,
                 print_fn=print) -> dict:
    """Run (or resume) a campaign into ``out``; returns a summary (runs planned, skipped,
    done, wall time, runs/s, statuses).

    Raises
    ------
    CampaignInterrupted
        On Ctrl-C / SIGTERM, after writing every finished run (and the log line).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    text = json.dumps({"spec_hash": spec.spec_hash(), "spec": asdict(spec)}, indent=2,
                      default=repr)
    _atomic_write(out / "campaign.json", lambda fh: fh.write(text.encode()))
    specs = plan_runs(spec, runs_per_arm)
    done_before = dataset.finished_ids(out / "runs") if resume else set()
    skipped = sum(1 for rid in specs if rid in done_before)
    n_workers = None if scheduler else (workers if workers is not None else os.cpu_count())
    where = scheduler or (f"{n_workers} local worker process(es)" if n_workers
                          else "this process")
    print_fn(f"campaign {spec.name!r} ({spec.spec_hash()}): {len(specs)} runs "
             f"({len(spec.arms)} arms x {len(spec.controllers)} controllers x "
             f"{len(specs) // max(1, len(spec.arms) * len(spec.controllers))} scenarios), "
             f"{skipped} already done, on {where}")
    start = time.perf_counter()
    interrupted = False
    try:
        rows = map_runs(run_one, specs, scheduler=scheduler, workers=n_workers,
                        out=out / "runs", resume=resume, progress=progress,
                        batch_size=batch_size, desc=spec.name)
    except CampaignInterrupted as exc:
        rows, interrupted = exc.results, True
    wall = time.perf_counter() - start
    statuses: dict[str, int] = {}
    for r in rows.values():
        statuses[r.get("status", "?")] = statuses.get(r.get("status", "?"), 0) + 1
    summary = {"started": time.time() - wall, "planned": len(specs), "skipped": skipped,
               "done": len(rows), "wall_s": wall,
               "runs_per_s": len(rows) / wall if wall > 0 and rows else None,
               "workers": n_workers, "scheduler": scheduler, "interrupted": interrupted,
               "statuses": statuses, "runs_per_arm": len(specs) // max(
                   1, len(spec.arms) * len(spec.controllers)),
               "cpu": machine().get("cpu")}
    _append_log(out, summary)
    rate = f"{summary['runs_per_s']:.2f} runs/s" if summary["runs_per_s"] else "-"
    print_fn(f"{len(rows)} runs in {wall:.1f} s ({rate}), {skipped} skipped; statuses "
             + ", ".join(f"{k} {v}" for k, v in sorted(statuses.items())))
    if interrupted:
        print_fn(f"interrupted: {len(rows)} finished runs written to {out / 'runs'}; "
                 "run the same command again to resume")
        raise CampaignInterrupted(rows)
    if scoreboard:
        from .scoreboard import write_scoreboard

        path = write_scoreboard(out)
        print_fn(f"scoreboard: {path}")
    return summary


def rerun(out: str | Path, rid: str, record_dir: str | Path | None = None,
          record_predictions: bool = True) -> tuple[dict, dict, Path | None]:
    """Run campaign run ``rid`` of ``out`` again, alone, in this process.

    Returns
    -------
    stored, fresh : dict
        The dataset's row and the new one (their metrics agree for a deterministic run).
    record_path : Path or None
        The run record (a record folder, for ``scripts/replay.py``) when
        ``record_dir`` is given.

    Raises
    ------
    KeyError
        The dataset holds no run ``rid``.
    """
    table = dataset.read_table(Path(out) / "runs")
    ids = table.column("run_id").to_pylist()
    if rid not in ids:
        raise KeyError(f"no run {rid!r} in {Path(out) / 'runs'} ({len(ids)} runs)")
    stored = table.slice(ids.index(rid), 1).to_pylist()[0]
    spec = json.loads(stored["spec_json"])
    fresh, record = execute(spec, record_predictions=record_predictions)
    path = None
    if record_dir is not None and record is not None:
        path = save_record(record, Path(record_dir) / f"{spec['arm']}_{spec['controller']}_{rid}")
    return stored, fresh, path


def rerun_command(out: str | Path, rid: str) -> str:
    """The shell command that reruns run ``rid`` with a record for ``replay.py``."""
    return f"python scripts/campaign.py --rerun {out} {rid} --record runs/"


__all__ = ["canonical", "plan_runs", "rerun", "rerun_command", "run_campaign"]
