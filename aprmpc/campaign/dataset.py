"""The campaign's Parquet dataset: one row per run, appended one batch file at a time.

A dataset is a folder of ``part-<time ns>-<random>.parquet`` files. A batch is written to a
hidden temporary file in the same folder, flushed to disk and renamed into place, so a
reader never sees half a batch and a crash leaves at most a stale ``.tmp`` file (removed by
the next writer). Reading concatenates the parts and keeps the first row of each
``run_id``, so a run is never counted twice.
"""

from __future__ import annotations

import os
import time
import uuid
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

#: columns of a campaign row, in order (a run's sampled parameters are in ``spec_json``;
#: the scalar summaries of the scenario have their own columns)
RUN_SCHEMA = pa.schema([
    ("run_id", pa.string()), ("spec_hash", pa.string()), ("campaign", pa.string()),
    ("arm", pa.string()), ("controller", pa.string()), ("index", pa.int64()),
    ("seed", pa.int64()), ("duration", pa.float64()), ("Ts", pa.float64()),
    ("status", pa.string()), ("exception", pa.string()), ("failed_at", pa.float64()),
    ("faults", pa.string()), ("structural", pa.string()), ("in_w", pa.bool_()),
    ("w_ratio", pa.float64()), ("substeps", pa.int64()),
    ("samples", pa.int64()), ("rmse", pa.float64()), ("rmse_tail", pa.float64()),
    ("max_abs_error", pa.float64()), ("iafv", pa.float64()), ("effort", pa.float64()),
    ("qp_failures", pa.int64()), ("terminal_relaxations", pa.int64()),
    ("input_limit_hits", pa.int64()), ("constraint_violations", pa.int64()),
    ("violations_position", pa.int64()), ("violations_velocity", pa.int64()),
    ("violations_input", pa.int64()), ("nonfinite_torques", pa.int64()),
    ("fallbacks", pa.int64()), ("rejected_measurements", pa.int64()),
    ("bias_off_at", pa.float64()),
    ("step_time_median_us", pa.float64()), ("step_time_p99_us", pa.float64()),
    ("wall_s", pa.float64()), ("finished_at", pa.float64()), ("worker", pa.string()),
    ("versions", pa.string()), ("spec_json", pa.string()),
])


def write_batch(folder: str | Path, rows: list[dict], schema: pa.Schema | None = RUN_SCHEMA
                ) -> Path | None:
    """Append ``rows`` as one new part file, atomically; returns its path (None if empty).

    With a ``schema`` the rows are cast to it (missing keys become nulls, unknown keys are
    an error); without one it is inferred from the rows.
    """
    if not rows:
        return None
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if schema is not None:
        extra = {k for r in rows for k in r} - set(schema.names)
        if extra:
            raise ValueError(f"rows have columns the schema lacks: {sorted(extra)}")
        table = pa.Table.from_pylist([{k: r.get(k) for k in schema.names} for r in rows],
                                     schema=schema)
    else:
        table = pa.Table.from_pylist(rows)
    name = f"part-{time.time_ns():020d}-{uuid.uuid4().hex[:8]}.parquet"
    tmp = folder / f".{name}.tmp"
    with open(tmp, "wb") as fh:
        pq.write_table(table, fh)
        fh.flush()
        os.fsync(fh.fileno())
    final = folder / name
    os.replace(tmp, final)
    _fsync_dir(folder)
    return final


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory fds
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def clean_stale(folder: str | Path) -> int:
    """Remove the temporary files of interrupted writes; returns how many."""
    folder = Path(folder)
    stale = list(folder.glob(".part-*.tmp")) if folder.is_dir() else []
    for p in stale:
        p.unlink(missing_ok=True)
    return len(stale)


def parts(folder: str | Path) -> list[Path]:
    """The dataset's part files, oldest first."""
    folder = Path(folder)
    return sorted(folder.glob("part-*.parquet")) if folder.is_dir() else []


def read_table(folder: str | Path, columns: list[str] | None = None) -> pa.Table:
    """All rows of the dataset (first row of each ``run_id``), as one table."""
    files = parts(folder)
    if not files:
        return RUN_SCHEMA.empty_table() if columns is None else pa.schema(
            [RUN_SCHEMA.field(c) for c in columns]).empty_table()
    tables = [pq.read_table(f, columns=columns) for f in files]
    table = pa.concat_tables(tables, promote_options="permissive")
    ids = table.column("run_id").to_pylist()
    seen: set[str] = set()
    keep = []
    for i, rid in enumerate(ids):
        if rid not in seen:
            seen.add(rid)
            keep.append(i)
    return table if len(keep) == len(ids) else table.take(keep)


def finished_ids(folder: str | Path) -> set[str]:
    """Ids of the runs the dataset holds (whatever their status)."""
    files = parts(folder)
    out: set[str] = set()
    for f in files:
        out.update(pq.read_table(f, columns=["run_id"]).column("run_id").to_pylist())
    return out
