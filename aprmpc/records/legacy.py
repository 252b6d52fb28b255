"""Format version 1 (aprmpc 0.1): one ``.npz`` file, the metadata embedded as ``_meta``.

Read-only. The estimator arrays ``estimate_bias`` and ``estimate_theta_norm`` that
version 1 stored as record fields become :attr:`RunRecord.extras` entries (as a
controller's ``log_fields()`` now records them); everything else maps one to one.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..exceptions import RecordError
from .format import FORMAT
from .record import ARRAY_FIELDS, OPTIONAL_FIELDS, RunRecord

VERSION = 1
#: version-1 fields that are extras in version 2
MIGRATED_TO_EXTRAS = ("estimate_bias", "estimate_theta_norm")


def load_v1(path: Path) -> RunRecord:
    """Read a version-1 record file.

    Raises
    ------
    RecordError
        Damaged, truncated, not a record, or of another version; the message names the file.
    """
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except Exception as exc:  # zipfile, zlib and numpy errors alike
        raise RecordError(f"run record {path} is damaged or truncated: "
                          f"{type(exc).__name__}: {exc}") from exc
    if "_meta" not in data:
        raise RecordError(f"{path} is not an aprmpc run record (no metadata)")
    try:
        meta = json.loads(data.pop("_meta").tobytes().decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise RecordError(f"run record {path} has damaged metadata: {exc}") from exc
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        got = meta.get("format") if isinstance(meta, dict) else None
        raise RecordError(f"{path} is not an aprmpc run record (format {got!r})")
    if meta.get("format_version") != VERSION:
        raise RecordError(
            f"{path} is a single-file record of format version {meta.get('format_version')!r}; "
            f"single files are version {VERSION} (later versions are folders)")
    missing = [k for k in ARRAY_FIELDS if k not in data]
    if missing:
        raise RecordError(f"run record {path} lacks arrays {missing}")
    n = len(data["t"])
    bad = [k for k, v in data.items() if v.ndim == 0 or len(v) != n]
    if bad:
        raise RecordError(f"run record {path}: arrays {bad} do not have {n} rows like t")
    optional = {k: data[k] for k in OPTIONAL_FIELDS if k in data}
    extras = {k: data[k] for k in MIGRATED_TO_EXTRAS if k in data}
    return RunRecord(**{k: data[k] for k in ARRAY_FIELDS}, meta=meta, extras=extras, **optional)
