"""How the reproduction's runs are executed: each distinct run once, on the sweep engine.

:func:`run_all` maps :func:`simulate_row` over the distinct runs with
:func:`aprmpc.campaign.engine.map_runs` — an embedded dask ``LocalCluster`` by default,
``workers=0`` in this process, ``scheduler="tcp://host:8786"`` on an existing cluster —
the costliest runs first, a progress line per finished run. With ``out`` every run's row
(its metrics as JSON and, for the runs the figures need, its record as an ``.npz`` blob,
so nothing has to be shared with remote workers but the rows) is written to the Parquet
dataset ``out/runs/<settings hash>/`` as it arrives, with the run's
:attr:`~aprmpc.paper.experiments.RunSpec.key` as run id: an interrupted reproduction
resumes where it stopped. The hash (:func:`settings_hash`) covers everything that defines
a run besides its key — the reproduction's settings, the package versions, the git
commit — so rows made with other settings or code are never reused.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import socket
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa

from ..campaign import dataset
from ..campaign.engine import map_runs
from ..records.format import encode_json
from ..records.record import RunRecord
from . import experiments as paper

LABELS = paper.CONTROLLER_LABELS

__all__ = ["ROW_SCHEMA", "decode_record", "encode_record", "run_all", "runs_folder",
           "settings_hash", "simulate_row"]

#: columns of a reproduction row (``result_json``: :func:`~aprmpc.paper.experiments.simulate`'s
#: result without the record; ``record``: the record as written by :func:`encode_record`)
ROW_SCHEMA = pa.schema([
    ("run_id", pa.string()), ("status", pa.string()), ("exception", pa.string()),
    ("wall_s", pa.float64()), ("finished_at", pa.float64()), ("worker", pa.string()),
    ("result_json", pa.string()), ("record", pa.binary()),
])


def settings_hash() -> str:
    """16 hex digits of what defines a run besides its key: the controllers' settings
    (:data:`~aprmpc.paper.experiments.MPC_OPTIONS`, ``VARIANTS``, the QP's, the baselines'
    gains), the arm, ``Ts``, the start and tail rules, the package versions and the git
    commit of the code (uncommitted edits are not seen: use ``--fresh`` after them)."""
    from ..system_info import git_info, package_versions

    git = git_info()
    what = {"mpc": paper.MPC_OPTIONS, "variants": paper.VARIANTS, "qp": paper.QP_OPTIONS,
            "pid": paper.PID_GAINS, "fair_pid": paper.FAIR_PID_BANDWIDTH,
            "ctc": paper.CTC_GAINS, "robot": paper.ROBOT, "Ts": paper.TS,
            "start": paper.START, "tail": paper.TAIL_FRACTION,
            "versions": package_versions(), "commit": git["commit"] if git else None}
    text = json.dumps(what, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def runs_folder(out: str | Path, digest: str | None = None) -> Path:
    """The dataset folder of the reproduction in ``out`` for settings ``digest``."""
    return Path(out) / "runs" / (digest or settings_hash())


def encode_record(rec: RunRecord) -> bytes:
    """A record as one ``.npz`` blob: its columns and its metadata (JSON)."""
    buf = io.BytesIO()
    np.savez(buf, _meta=encode_json(rec.meta), **rec.columns())
    return buf.getvalue()


def decode_record(blob: bytes) -> RunRecord:
    """The record of :func:`encode_record`'s blob."""
    with np.load(io.BytesIO(blob), allow_pickle=False) as z:
        cols = {k: z[k] for k in z.files if k != "_meta"}
        meta = json.loads(z["_meta"].tobytes().decode("utf-8"))
    return RunRecord.concatenate([cols], meta)


def simulate_row(spec: paper.RunSpec) -> dict:
    """Run ``spec`` (:func:`~aprmpc.paper.experiments.simulate`) into a row of
    :data:`ROW_SCHEMA` (what the engine maps over the workers)."""
    res = paper.simulate(spec)
    rec = res.pop("record", None)
    return {"run_id": spec.key, "status": res["status"], "wall_s": res["wall_s"],
            "finished_at": time.time(), "worker": f"{socket.gethostname()}:{os.getpid()}",
            "result_json": json.dumps(res), "record": None if rec is None else encode_record(rec)}


def _result(row: dict) -> dict:
    """A row back as :func:`~aprmpc.paper.experiments.simulate`'s result; a run that raised
    (or lost its worker) has ``status`` ``exception`` / ``worker_died`` and no metrics."""
    if row.get("result_json") is None:
        return {"key": row["run_id"], "status": row.get("status") or "exception",
                "exception": row.get("exception") or "", "metrics": None}
    res = json.loads(row["result_json"])
    if row.get("record") is not None:
        res["record"] = decode_record(row["record"])
    return res


def _cost(spec: paper.RunSpec) -> float:
    mpc = 2.5 if spec.controller in paper.VARIANTS else 1.0
    dist = 1.5 if spec.scenario[0] != "nominal" else 1.0
    return spec.duration * mpc * dist


def _progress(i: int, n: int, spec: paper.RunSpec, res: dict, uses: list[str]) -> None:
    where = ", ".join(uses)
    lam = f" λ={spec.lam:g}" if spec.lam is not None else ""
    scen = spec.scenario[0] + "".join(f" {k}={v:g}" for k, v in spec.scenario[1])
    head = f"[{i:>3}/{n}] {where}: {LABELS[spec.controller]}{lam} · {scen} · {spec.duration:g} s"
    m = res.get("metrics")
    if m is None:
        first = (res.get("exception") or "").strip().splitlines()
        print(f"{head} → [{res['status']}] {first[0] if first else ''}", flush=True)
        return
    status = "" if res["status"] == "complete" else f"  [{res['status']}]"
    print(f"{head} → RMSE {m['rmse']:.2e} (tail {m['rmse_tail']:.2e}), "
          f"IAFV {m['iafv']:.2e} N·m  ({res['wall_s']:.1f} s){status}", flush=True)


def _distinct(specs: dict[str, list[paper.RunSpec]]
              ) -> tuple[dict[str, paper.RunSpec], dict[str, list[str]]]:
    """Each distinct key once (the version that keeps its record wins) and its uses."""
    unique: dict[str, paper.RunSpec] = {}
    uses: dict[str, list[str]] = {}
    for exp, lst in specs.items():
        for s in lst:
            unique.setdefault(s.key, s)
            if s.keep and not unique[s.key].keep:  # the figure run needs the series
                unique[s.key] = s
            uses.setdefault(s.key, [])
            if exp not in uses[s.key]:
                uses[s.key].append(exp)
    return unique, uses


def run_all(specs: dict[str, list[paper.RunSpec]], *, workers: int | None = None,
            scheduler: str | None = None, out: str | Path | None = None,
            digest: str | None = None, print_fn: Callable[[str], None] = print
            ) -> tuple[dict[str, dict], dict]:
    """Run every distinct spec once on the sweep engine.

    Parameters
    ----------
    specs : dict
        Run specs by experiment (:func:`~aprmpc.paper.experiments.main_specs`, ...).
    workers, scheduler
        As :func:`~aprmpc.campaign.engine.map_runs` (``workers=0``: this process).
    out : path, optional
        Output folder: rows go to :func:`runs_folder` ``(out, digest)`` and the runs
        already there are not run again. None: in memory only.
    digest : str, optional
        Settings hash of the dataset (default :func:`settings_hash`).

    Returns
    -------
    results : dict
        ``{key: result}`` of every distinct run (this call's and the resumed ones), each
        as :func:`~aprmpc.paper.experiments.simulate` returns it.
    info : dict
        ``{"runs", "resumed", "done", "folder"}``.

    Raises
    ------
    aprmpc.campaign.engine.CampaignInterrupted
        On Ctrl-C / SIGTERM, after the finished rows were written.
    """
    unique, uses = _distinct(specs)
    todo = sorted(unique.values(), key=_cost, reverse=True)
    n = len(todo)
    folder = None if out is None else runs_folder(out, digest)
    before: set[str] = set()
    if folder is not None:
        before = dataset.finished_ids(folder) & set(unique)
        if before:
            print_fn(f"resume: {len(before)} of {n} runs already in {folder}")
    count = [len(before)]

    def on_row(row: dict) -> None:
        count[0] += 1
        _progress(count[0], n, unique[row["run_id"]], _result(row), uses[row["run_id"]])

    rows = map_runs(simulate_row, {s.key: s for s in todo}, scheduler=scheduler,
                    workers=workers, out=folder, resume=True, batch_size=1, progress=False,
                    schema=ROW_SCHEMA, desc="reproduce", on_row=on_row)
    if folder is not None:
        table = dataset.read_table(folder)
        rows = {r["run_id"]: r for r in table.to_pylist() if r["run_id"] in unique}
    results = {k: _result(r) for k, r in rows.items()}
    missing = [s.key for s in todo if s.keep and results.get(s.key, {}).get("metrics")
               is not None and "record" not in results[s.key]]
    if missing:
        raise RuntimeError(f"the rows of {', '.join(missing)} in {folder} hold no record; "
                           "run again with --fresh")
    return results, {"runs": n, "resumed": len(before), "done": n - len(before),
                     "folder": None if folder is None else str(folder)}
