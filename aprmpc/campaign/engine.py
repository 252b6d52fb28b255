"""One engine for every sweep: map a function over run specs on dask.distributed.

:func:`map_runs` runs ``fn(spec) -> dict`` for every ``(run_id, spec)`` on

- an embedded ``distributed.LocalCluster`` (one single-threaded worker process per core,
  or ``workers``) by default,
- an existing cluster, unchanged, with ``scheduler="tcp://host:8786"``,
- this process (``workers=0``; for debugging and profiling).

With ``out`` each result is a row appended to the Parquet dataset in ``out``
(:mod:`aprmpc.campaign.dataset`) in atomic batches of ``batch_size`` rows or every
``flush_seconds``; with ``resume`` the runs whose id is already there are skipped. A spec
whose ``fn`` raises gives a row with ``status = "exception"`` and the traceback; a task
whose worker died repeatedly (dask retries it elsewhere first) gives ``"worker_died"``. On
Ctrl-C or SIGTERM the finished results are written before the call returns with
:class:`CampaignInterrupted`; only the runs in flight are lost.

The campaigns (:func:`aprmpc.campaign.run_campaign`) and the paper's reproduction
(:func:`aprmpc.paper.execution.run_all`, ``map_runs(simulate_row, {spec.key: spec},
out=OUT/runs/<settings hash>)``) both run on it; with ``out=None`` the results come back
in memory, nothing is written.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Mapping
from pathlib import Path

from . import dataset

logger = logging.getLogger(__name__)


class CampaignInterrupted(KeyboardInterrupt):
    """The sweep was interrupted; ``results`` holds what finished (and was written)."""

    def __init__(self, results: dict) -> None:
        super().__init__(f"interrupted after {len(results)} runs")
        self.results = results


def _guarded(fn: Callable[[object], dict], rid: str, spec: object) -> dict:
    """``fn(spec)`` as a row; an exception becomes a row with its status and traceback."""
    try:
        row = fn(spec)
        if not isinstance(row, dict):
            row = {"result": row}
    except Exception as exc:
        row = {"status": "exception",
               "exception": f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=8)}"}
    row.setdefault("run_id", rid)
    return row


class _Progress:
    """tqdm bar with an ETA on stderr (a line every 10 s when stderr is not a terminal)."""

    def __init__(self, total: int, enabled: bool, desc: str) -> None:
        self.bar = None
        if enabled and total:
            from tqdm import tqdm

            tty = sys.stderr.isatty()
            self.bar = tqdm(total=total, unit="run", desc=desc, file=sys.stderr, smoothing=0.05,
                            mininterval=0.5 if tty else 10.0, dynamic_ncols=tty)

    def update(self, status: str | None) -> None:
        if self.bar is not None:
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _client(scheduler: str | None, workers: int | None):
    from distributed import Client, LocalCluster

    if scheduler:
        return Client(scheduler, timeout="30s"), None
    n = workers or os.cpu_count() or 1
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                           dashboard_address=None, silence_logs=logging.ERROR)
    return Client(cluster), cluster


class _Sink:
    """Collects rows, writes them in batches, remembers what it wrote."""

    def __init__(self, out, schema, batch_size: int, flush_seconds: float) -> None:
        self.out, self.schema = out, schema
        self.batch_size, self.flush_seconds = batch_size, flush_seconds
        self.pending: list[dict] = []
        self.last = time.monotonic()

    def add(self, row: dict) -> None:
        self.pending.append(row)
        if (len(self.pending) >= self.batch_size
                or time.monotonic() - self.last >= self.flush_seconds):
            self.flush()

    def flush(self) -> None:
        if self.out is not None and self.pending:
            dataset.write_batch(self.out, self.pending, self.schema)
        self.pending = []
        self.last = time.monotonic()


def map_runs(fn: Callable[[object], dict], specs: Mapping[str, object], *,
             scheduler: str | None = None, workers: int | None = None,
             out: str | Path | None = None, resume: bool = True, batch_size: int = 16,
             flush_seconds: float = 15.0, progress: bool = True, schema=dataset.RUN_SCHEMA,
             desc: str = "runs", on_row: Callable[[dict], None] | None = None) -> dict[str, dict]:
    """Run ``fn`` on every spec, on a dask cluster; returns ``{run_id: row}`` of the runs
    done by this call (skipped ones excluded).

    Parameters
    ----------
    fn : callable ``spec -> dict``
        Importable (pickled by reference to the workers); a raised exception becomes a
        row with ``status = "exception"``.
    specs : mapping ``run_id -> spec``
        Specs must be picklable; ids must be unique strings (they are the dask keys).
    scheduler : str, optional
        Address of an existing dask scheduler (``tcp://host:8786``), used unchanged.
    workers : int, optional
        Worker processes of the embedded LocalCluster (default: one per core); 0 runs in
        this process. Ignored with ``scheduler``.
    out : path, optional
        Folder of the Parquet dataset to append to; None keeps results in memory only.
    resume : bool
        Skip the ids already in ``out``.
    batch_size, flush_seconds
        A batch is written when it has this many rows or is this old [s].
    schema : pyarrow.Schema or None
        Schema of the rows written (None: inferred).
    on_row : callable, optional
        Called with every row as it arrives (e.g. to print progress lines).

    Raises
    ------
    CampaignInterrupted
        On Ctrl-C / SIGTERM, after writing the finished rows.
    """
    todo = dict(specs)
    if out is not None:
        out = Path(out)
        dataset.clean_stale(out)
        if resume:
            done = dataset.finished_ids(out)
            skipped = [rid for rid in todo if rid in done]
            for rid in skipped:
                del todo[rid]
            if skipped:
                logger.info("resume: %d of %d runs already in %s", len(skipped), len(specs), out)
    sink = _Sink(out, schema, batch_size, flush_seconds)
    results: dict[str, dict] = {}
    bar = _Progress(len(todo), progress, desc)

    def take(row: dict) -> None:
        results[row["run_id"]] = row
        sink.add(row)
        bar.update(row.get("status"))
        if on_row is not None:
            on_row(row)

    restore = _sigterm_as_interrupt()
    try:
        if not todo:
            return results
        if workers == 0 and not scheduler:
            for rid, spec in todo.items():
                take(_guarded(fn, rid, spec))
        else:
            _map_on_cluster(fn, todo, scheduler, workers, take)
    except KeyboardInterrupt:
        sink.flush()
        bar.close()
        raise CampaignInterrupted(results) from None
    finally:
        restore()
    sink.flush()
    bar.close()
    return results


def _map_on_cluster(fn, todo: dict, scheduler, workers, take) -> None:
    from distributed import as_completed

    client, cluster = _client(scheduler, workers)
    futures = []
    rid_of: dict[str, str] = {}
    try:
        for rid, spec in todo.items():
            fut = client.submit(_guarded, fn, rid, spec, key=f"aprmpc-run-{rid}", pure=False)
            futures.append(fut)
            rid_of[fut.key] = rid
        for fut in as_completed(futures):
            rid = rid_of[fut.key]
            try:
                row = fut.result()
            except Exception as exc:  # KilledWorker after dask's retries, CancelledError
                row = {"run_id": rid, "status": "worker_died",
                       "exception": f"{type(exc).__name__}: {exc}", "finished_at": time.time()}
                spec = todo[rid]
                if isinstance(spec, dict):
                    row.update({k: spec.get(k) for k in ("arm", "controller", "index")})
            take(row)
    finally:
        try:
            client.cancel(futures)
        except Exception:  # pragma: no cover - best effort on the way out
            pass
        client.close()
        if cluster is not None:
            cluster.close()


def _sigterm_as_interrupt() -> Callable[[], None]:
    """Turn SIGTERM into KeyboardInterrupt while a sweep runs (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def handler(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, handler)
    return lambda: signal.signal(signal.SIGTERM, previous)
