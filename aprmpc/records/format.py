"""The on-disk layout of a run record (format ``aprmpc-run``, version 2).

A record is a folder::

    three_link_aprmpc_disturbed_seed0/
        meta.json            metadata: format, run id, status, configuration, versions, metrics
        chunk-000000.npz     samples [0, n0): one array per field, plus a "_chunk" header
        chunk-000001.npz     samples [n0, n0 + n1) ...

Chunks are numbered from 0 without gaps and each holds consecutive samples; each file is
written atomically (:mod:`aprmpc.records.atomic`), so a run killed mid-way leaves every
chunk it finished, readable. ``meta.json`` is written when the run starts (``"finalized":
false``) and rewritten when it ends, with the sample and chunk counts the reader checks.

Inside a chunk, the fields of :class:`~aprmpc.records.record.RunRecord` are stored under
their names and a controller's logged fields under ``extra/<name>``; ``_chunk`` is the
JSON header ``{"format", "format_version", "run_id", "index", "start", "samples"}``.

Version 1 (aprmpc 0.1) was a single ``.npz`` file with the metadata embedded; it is still
read (:mod:`aprmpc.records.legacy`).
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np

FORMAT = "aprmpc-run"
FORMAT_VERSION = 2
META_FILE = "meta.json"
CHUNK_PATTERN = re.compile(r"^chunk-(\d{6})\.npz$")
HEADER_KEY = "_chunk"
EXTRA_PREFIX = "extra/"


def chunk_name(index: int) -> str:
    """File name of chunk ``index``."""
    return f"chunk-{index:06d}.npz"


def encode_json(obj) -> np.ndarray:
    """``obj`` as UTF-8 JSON bytes in a uint8 array (how metadata sits inside an npz)."""
    return np.frombuffer(dumps(obj, indent=None).encode("utf-8"), dtype=np.uint8)


def json_default(obj):
    """JSON form of the values a record's metadata may hold (numpy, paths, dataclasses)."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    return repr(obj)


def dumps(obj, indent: int | None = 2) -> str:
    """JSON text of a record's metadata (numpy values converted, keys sorted)."""
    return json.dumps(obj, default=json_default, indent=indent, sort_keys=True)


def is_chunk_file(path: Path) -> int | None:
    """The chunk index of ``path``'s name, or None when it is not a chunk file."""
    m = CHUNK_PATTERN.match(path.name)
    return int(m.group(1)) if m else None


def plain(obj):
    """Strictly JSON-compatible copy of ``obj`` (non-finite floats become strings)."""
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return plain(obj.tolist())
    if isinstance(obj, np.generic):
        return plain(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    return obj
