"""Read run records: :func:`open_record` (metadata now, arrays chunk by chunk, bounded
memory) and :func:`load_record` (the whole record in memory).

Whatever is wrong with a record on disk — a chunk cut mid-file, garbage bytes, a missing
chunk, another format version, metadata that does not match the chunks — is reported as
:class:`~aprmpc.RecordError` naming the file, never as an error of zipfile or numpy. A
record whose run was killed before it ended (``meta.json`` not finalised) is read up to
its last complete chunk.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from ..exceptions import RecordError
from . import legacy
from .format import FORMAT, FORMAT_VERSION, HEADER_KEY, META_FILE, chunk_name, is_chunk_file
from .record import ARRAY_FIELDS, RunRecord

__all__ = ["StoredRecord", "load_record", "open_record"]


def _read_meta(path: Path) -> dict:
    try:
        meta = json.loads(path.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        raise RecordError(f"run record {path.parent} has no {META_FILE}") from None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise RecordError(f"run record metadata {path} is damaged: {exc}") from exc
    if not isinstance(meta, dict):
        raise RecordError(f"run record metadata {path} is not a JSON object")
    if meta.get("format") != FORMAT:
        raise RecordError(f"{path} is not an aprmpc run record (format {meta.get('format')!r})")
    if meta.get("format_version") != FORMAT_VERSION:
        raise RecordError(
            f"{path} has format version {meta.get('format_version')!r}; this aprmpc reads "
            f"{FORMAT!r} versions 1 (single .npz file) and {FORMAT_VERSION} (folder)")
    if not isinstance(meta.get("run_id"), str):
        raise RecordError(f"run record metadata {path} has no run_id")
    return meta


class StoredRecord:
    """A run record on disk: the metadata in memory, the arrays read on demand.

    Parameters
    ----------
    path : str or Path
        The record's folder (or its ``meta.json``).

    Attributes
    ----------
    path : Path
        The folder.
    meta : dict
        ``meta.json``: configuration, versions, status, metrics (once finalised).
    finalized : bool
        The run ended and wrote its final metadata (False for a run that was killed).
    chunk_files : list of Path
        The chunk files, in order.
    """

    def __init__(self, path: str | Path) -> None:
        path = Path(path)
        if path.name == META_FILE and path.is_file():
            path = path.parent
        self.path = path
        self.meta = _read_meta(path / META_FILE)
        self.finalized = self.meta.get("finalized") is True
        found = {}
        for p in path.iterdir():
            i = is_chunk_file(p)
            if i is not None:
                found[i] = p
        count = self.meta.get("chunks") if self.finalized else (max(found) + 1 if found else 0)
        if self.finalized and not (isinstance(count, int) and count >= 1):
            raise RecordError(f"run record metadata {path / META_FILE} has a bad chunk count "
                              f"{count!r}")
        missing = [chunk_name(i) for i in range(count) if i not in found]
        if missing:
            more = f" and {len(missing) - 5} more" if len(missing) > 5 else ""
            raise RecordError(f"run record {path} is missing chunk files "
                              f"{', '.join(missing[:5])}{more}")
        extra = sorted(i for i in found if i >= count)
        if extra:
            raise RecordError(f"run record {path} has chunk {found[extra[0]]} beyond the "
                              f"{count} chunks its metadata lists")
        if count == 0:
            raise RecordError(f"run record {path} holds no complete chunk yet: its run "
                              "stopped before writing its first chunk")
        self.chunk_files = [found[i] for i in range(count)]
        self._schema: dict[str, tuple[str, tuple[int, ...]]] | None = None

    def __repr__(self) -> str:
        state = "finalized" if self.finalized else "not finalized"
        return f"<StoredRecord {self.path} ({len(self.chunk_files)} chunks, {state})>"

    # ------------------------------------------------------------------ chunks
    def _read_chunk(self, index: int, start: int, fields: Sequence[str] | None
                    ) -> tuple[dict[str, np.ndarray], int]:
        path = self.chunk_files[index]
        try:
            with np.load(path, allow_pickle=False) as z:
                header = json.loads(z[HEADER_KEY].tobytes().decode("utf-8"))
                names = [k for k in z.files if k != HEADER_KEY]
                wanted = names if fields is None else [k for k in fields if k in names]
                arrays = {k: z[k] for k in wanted}
        except Exception as exc:  # zipfile, zlib, numpy and json errors alike
            raise RecordError(f"run record chunk {path} is damaged or truncated: "
                              f"{type(exc).__name__}: {exc}") from exc
        expect = {"format": FORMAT, "format_version": FORMAT_VERSION,
                  "run_id": self.meta["run_id"], "index": index, "start": start}
        if not isinstance(header, dict) or any(header.get(k) != v for k, v in expect.items()):
            got = {k: header.get(k) for k in expect} if isinstance(header, dict) else header
            raise RecordError(f"run record chunk {path} does not belong here: header {got}, "
                              f"expected {expect} (a chunk of another run, or one missing "
                              "before it)")
        n = header.get("samples")
        if not (isinstance(n, int) and n >= 0):
            raise RecordError(f"run record chunk {path} has a bad sample count {n!r}")
        missing = [k for k in ARRAY_FIELDS if k not in names]
        if missing:
            raise RecordError(f"run record chunk {path} lacks arrays {missing}")
        if fields is not None:
            absent = [k for k in fields if k not in names]
            if absent:
                raise RecordError(f"run record {self.path} has no field {absent[0]!r}")
        schema = {k: (v.dtype.str, v.shape[1:]) for k, v in arrays.items()}
        if self._schema is None and fields is None:
            self._schema = schema
        ref = self._schema or {}
        for k, v in arrays.items():
            if v.ndim == 0 or len(v) != n:
                raise RecordError(f"run record chunk {path}: array {k!r} has shape {v.shape}, "
                                  f"not {n} rows")
            if k in ref and ref[k] != schema[k]:
                raise RecordError(f"run record chunk {path}: array {k!r} has dtype/row shape "
                                  f"{schema[k]}, the first chunk {ref[k]}")
        if fields is None and set(schema) != set(ref):
            raise RecordError(f"run record chunk {path} has fields "
                              f"{sorted(set(schema) ^ set(ref))} that the first chunk has not")
        return arrays, n

    def iter_chunks(self, fields: Sequence[str] | None = None
                    ) -> Iterator[dict[str, np.ndarray]]:
        """Yield each chunk's arrays (only ``fields`` when given; extras as
        ``extra/<name>``), checked against the metadata and the first chunk. Memory:
        one chunk."""
        start = 0
        for i in range(len(self.chunk_files)):
            arrays, n = self._read_chunk(i, start, fields)
            start += n
            yield arrays

    def field_names(self) -> list[str]:
        """The arrays a chunk holds (core, optional, ``extra/<name>``), from the first chunk."""
        path = self.chunk_files[0]
        try:
            with np.load(path, allow_pickle=False) as z:
                return [k for k in z.files if k != HEADER_KEY]
        except Exception as exc:  # zipfile, zlib and numpy errors alike
            raise RecordError(f"run record chunk {path} is damaged or truncated: "
                              f"{type(exc).__name__}: {exc}") from exc

    def read(self, field: str) -> np.ndarray:
        """One field over the whole run (e.g. ``"u"``, ``"extra/estimate_bias"``)."""
        return np.concatenate([c[field] for c in self.iter_chunks([field])])

    @property
    def samples(self) -> int:
        """Number of samples on disk."""
        if self.finalized and isinstance(self.meta.get("samples"), int):
            return self.meta["samples"]
        return len(self.read("t"))

    # ------------------------------------------------------------------ whole record
    def load(self, *, salvage: bool = False) -> RunRecord:
        """The whole record in memory.

        Parameters
        ----------
        salvage : bool
            On a damaged chunk, return the samples before it (``meta["status"]`` says
            what was lost) instead of raising :class:`~aprmpc.RecordError`.
        """
        parts, problem = [], None
        try:
            parts.extend(self.iter_chunks())
        except RecordError as exc:
            if not salvage or not parts:
                raise
            problem = str(exc)
        meta = dict(self.meta)
        record = RunRecord.concatenate(parts, meta)
        if self.finalized and problem is None and len(record) != self.meta.get("samples"):
            raise RecordError(f"run record {self.path} holds {len(record)} samples, its "
                              f"metadata says {self.meta.get('samples')!r}")
        if problem is not None:
            meta["status"] = (f"salvaged: {len(record)} samples read before a damaged chunk "
                              f"({problem}); was: {self.meta.get('status')}")
        elif not self.finalized:
            meta["status"] = (f"incomplete: the run stopped before finalising its record "
                              f"(killed?); {len(record)} samples in {len(parts)} chunks, "
                              f"status when last written: {self.meta.get('status')}")
        return record


def open_record(path: str | Path) -> StoredRecord:
    """Open the run record folder ``path`` without reading its arrays.

    Raises
    ------
    RecordError
        Missing, not a record, other format version, chunks missing.
    """
    path = Path(path)
    if path.is_dir() or (path.name == META_FILE and path.is_file()):
        return StoredRecord(path)
    if path.suffix == ".npz" and path.with_suffix("").is_dir():
        return StoredRecord(path.with_suffix(""))
    if path.is_file():
        raise RecordError(f"{path} is a file: a run record of format version "
                          f"{FORMAT_VERSION} is a folder (load_record also reads version-1 "
                          ".npz files)")
    raise RecordError(f"run record not found: {path}")


def load_record(path: str | Path, *, salvage: bool = False) -> RunRecord:
    """Read a run record: a folder (format version 2) or a version-1 ``.npz`` file.

    Parameters
    ----------
    path : str or Path
    salvage : bool
        See :meth:`StoredRecord.load`.

    Raises
    ------
    RecordError
        The record is missing, truncated or damaged, or of another format version; the
        message names the file.
    """
    path = Path(path)
    if path.is_file() and path.name != META_FILE:
        return legacy.load_v1(path)
    return open_record(path).load(salvage=salvage)
