"""Write run records: chunk by chunk while a run goes (:class:`RecordWriter`), or a whole
in-memory record at once (:func:`save_record`). Layout: :mod:`aprmpc.records.format`."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import uuid
from pathlib import Path

import numpy as np

from ..exceptions import RecordError
from .atomic import atomic_write, write_text
from .format import (
    FORMAT,
    FORMAT_VERSION,
    HEADER_KEY,
    META_FILE,
    chunk_name,
    dumps,
    encode_json,
    is_chunk_file,
)
from .record import RunRecord

__all__ = ["DEFAULT_CHUNK_SAMPLES", "RESERVED_META", "RecordWriter", "check_replaceable",
           "record_path", "save_record"]

#: samples per chunk by default: 5 s at Ts = 10 ms, about 0.2 MB on the paper's arm
DEFAULT_CHUNK_SAMPLES = 500
#: metadata keys the record format owns (written by the writer, checked by the reader)
RESERVED_META = ("format", "format_version", "run_id", "finalized", "samples", "chunks")


def record_path(path: str | Path) -> Path:
    """The folder of a record: ``path``, without the ``.npz`` suffix of format version 1."""
    path = Path(path)
    return path.with_suffix("") if path.suffix == ".npz" else path


def _is_record_meta(path: Path) -> bool:
    try:
        meta = json.loads(path.read_bytes())
    except (OSError, ValueError):
        return False
    return isinstance(meta, dict) and meta.get("format") == FORMAT


def check_replaceable(folder: Path) -> None:
    """Raise RecordError unless ``folder`` is absent, empty or a run record's folder."""
    if not folder.exists():
        return
    if not folder.is_dir():
        raise RecordError(f"cannot write a run record to {folder}: it exists and is not a folder")
    names = [p for p in folder.iterdir()]
    if not names:
        return
    ours = {p for p in names if p.name == META_FILE or is_chunk_file(p) is not None
            or (p.name.startswith(".") and p.name.endswith(".tmp"))}
    foreign = sorted(p.name for p in names if p not in ours)
    if foreign or not _is_record_meta(folder / META_FILE):
        raise RecordError(
            f"refusing to replace {folder}: it is not a run record folder"
            + (f" (it holds {', '.join(foreign[:5])})" if foreign else ""))


def _clear(folder: Path) -> None:
    """Remove an old record's files from ``folder`` (metadata first)."""
    meta = folder / META_FILE
    if meta.exists():
        meta.unlink()
    for p in folder.iterdir():
        if is_chunk_file(p) is not None or (p.name.startswith(".") and p.name.endswith(".tmp")):
            p.unlink()


class RecordWriter:
    """Streams one run record into a folder, one atomically written chunk at a time.

    Parameters
    ----------
    path : str or Path
        The record's folder (created; an old record there is replaced, any other
        non-empty folder is refused with :class:`~aprmpc.RecordError`).
    meta : dict, optional
        Metadata known at the start (configuration, versions, ...), written to
        ``meta.json`` at once, so a run killed before its end is still described.

    Use :meth:`write_chunk` for each block of consecutive samples, then :meth:`finalize`.
    """

    def __init__(self, path: str | Path, meta: dict | None = None) -> None:
        self.path = record_path(path)
        check_replaceable(self.path)
        self.path.mkdir(parents=True, exist_ok=True)
        _clear(self.path)
        self.run_id = uuid.uuid4().hex
        self.chunks = 0
        self.samples = 0
        self.meta = dict(meta or {})
        self._schema: dict[str, tuple[str, tuple[int, ...]]] | None = None
        self._write_meta(finalized=False, status=self.meta.get("status", "running"))

    def _write_meta(self, finalized: bool, status: str | None) -> None:
        meta = {**self.meta, "format": FORMAT, "format_version": FORMAT_VERSION,
                "run_id": self.run_id, "finalized": finalized}
        if status is not None:
            meta["status"] = status
        if finalized:
            meta["samples"], meta["chunks"] = self.samples, self.chunks
        write_text(self.path / META_FILE, dumps(meta) + "\n")

    def write_chunk(self, columns: dict[str, np.ndarray]) -> Path:
        """Write the next ``n`` samples: every array of ``columns`` has ``n`` rows, the same
        names, dtypes and row shapes as in the first chunk. Returns the chunk's path."""
        arrays = {k: np.asarray(v) for k, v in columns.items()}
        lengths = {len(v) for v in arrays.values()}
        if len(lengths) != 1:
            raise ValueError(f"chunk arrays have different lengths: "
                             f"{ {k: len(v) for k, v in arrays.items()} }")
        n = lengths.pop()
        schema = {k: (v.dtype.str, v.shape[1:]) for k, v in arrays.items()}
        if self._schema is None:
            self._schema = schema
        elif schema != self._schema:
            changed = sorted(k for k in set(schema) | set(self._schema)
                             if schema.get(k) != self._schema.get(k))
            raise ValueError(f"chunk {self.chunks} of {self.path} changes the fields "
                             f"{changed} (name, dtype or row shape) of the first chunk")
        header = {"format": FORMAT, "format_version": FORMAT_VERSION, "run_id": self.run_id,
                  "index": self.chunks, "start": self.samples, "samples": n}
        arrays[HEADER_KEY] = encode_json(header)
        path = atomic_write(self.path / chunk_name(self.chunks),
                            lambda fh: np.savez_compressed(fh, **arrays))
        self.chunks += 1
        self.samples += n
        return path

    def finalize(self, meta: dict | None = None, empty: dict[str, np.ndarray] | None = None
                 ) -> Path:
        """Rewrite ``meta.json`` with the final metadata (``meta`` merged into the start's)
        and the sample and chunk counts. A record without any chunk gets an empty one
        built from ``empty`` (arrays of 0 rows giving each field's dtype and row shape)."""
        if meta is not None:
            self.meta.update(meta)
        if self.chunks == 0:
            if empty is None:
                raise ValueError("a record without samples needs `empty` arrays for its fields")
            self.write_chunk({k: np.asarray(v)[:0] for k, v in empty.items()})
        self._write_meta(finalized=True, status=self.meta.get("status"))
        return self.path


def save_record(record: RunRecord, path: str | Path, *,
                chunk_samples: int = DEFAULT_CHUNK_SAMPLES) -> Path:
    """Write the in-memory ``record`` to the folder ``path`` whole or not at all.

    The record is written to a temporary folder beside ``path`` and swapped into place,
    so a failure leaves a previous record at ``path`` untouched. A ``.npz`` suffix
    (format version 1's single file) is dropped. Returns the folder.

    Raises
    ------
    RecordError
        ``path`` exists and is not a run record folder (it is never overwritten).
    """
    if not (isinstance(chunk_samples, int) and chunk_samples >= 1):
        raise ValueError(f"chunk_samples must be an integer >= 1, got {chunk_samples!r}")
    path = record_path(path)
    check_replaceable(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp"))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)
    try:
        writer = RecordWriter(tmp, {k: v for k, v in record.meta.items()
                                    if k not in RESERVED_META})
        columns = record.columns()
        for start in range(0, len(record), chunk_samples):
            writer.write_chunk({k: v[start:start + chunk_samples] for k, v in columns.items()})
        writer.finalize(empty=columns)
        _swap_into_place(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def _swap_into_place(new: Path, path: Path) -> None:
    """Rename folder ``new`` to ``path``, replacing an old record there."""
    if not path.exists():
        os.rename(new, path)
        return
    old = path.with_name(f".{path.name}.old-{uuid.uuid4().hex[:8]}")
    os.rename(path, old)
    try:
        os.rename(new, path)
    except BaseException:
        os.rename(old, path)
        raise
    shutil.rmtree(old, ignore_errors=True)
