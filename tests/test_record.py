"""Run records on disk: exact round trip, damaged/foreign/missing files, atomic saves."""

from __future__ import annotations

import io
import json
import os

import numpy as np
import pytest

import aprmpc
from aprmpc import RecordError, RunRecord, load_record, save_record
from aprmpc.records.record import ARRAY_FIELDS, FORMAT, FORMAT_VERSION


def make_record(n: int = 200, nq: int = 3, seed: int = 0) -> RunRecord:
    """A record built from arrays (no controller): every dtype a record holds, NaNs,
    negative zeros and values that do not survive a float32 or text round trip."""
    rng = np.random.default_rng(seed)
    Ts = 0.01
    t = np.arange(n) * Ts
    x = rng.standard_normal((n, 2 * nq))
    x[0, 0] = -0.0
    x[1, 1] = 1e-310  # subnormal
    u = 100 * rng.standard_normal((n, nq))
    pred = rng.random(n)
    pred[:5] = np.nan
    return RunRecord(
        t=t, x=x, x_true=x + 1e-3 * rng.standard_normal(x.shape), u=u,
        u_applied=np.clip(u, -150, 150), q_ref=np.sin(t)[:, None] * np.ones(nq),
        v_ref=np.cos(t)[:, None] * np.ones(nq), a_ref=-np.sin(t)[:, None] * np.ones(nq),
        disturbance=rng.standard_normal((n, nq)), step_time=rng.random(n) * 1e-3,
        qp_status=rng.integers(0, 3, n), qp_iter=rng.integers(0, 40, n).astype(np.int32),
        fallback=rng.random(n) < 0.1, pred_error=pred, pred_error_nominal=pred * 2,
        meta={
            "robot": "three_link", "controller": "rampc", "scenario": "sine",
            "seed": seed, "Ts": Ts, "weights": {"Q": [1.0, 0.1, 1 / 3], "R": 1e-4},
            "notes": "ünïcode ✓", "ok": True, "none": None,
        },
    )


def _folder_listing(folder):
    return sorted(p.name for p in folder.iterdir())


def test_round_trip_is_bitwise_exact(tmp_path):
    rec = make_record()
    path = save_record(rec, tmp_path / "run.npz")
    assert path == tmp_path / "run.npz"
    back = load_record(path)
    for name in ARRAY_FIELDS:
        a, b = getattr(rec, name), getattr(back, name)
        assert b.dtype == a.dtype, name
        assert b.shape == a.shape, name
        assert b.tobytes() == a.tobytes(), name
    meta = {k: v for k, v in back.meta.items() if k not in ("format", "format_version")}
    assert meta == rec.meta
    assert back.meta["format"] == FORMAT and back.meta["format_version"] == FORMAT_VERSION
    # The human-readable copy of the metadata beside the arrays.
    side = json.loads((tmp_path / "run.json").read_text(encoding="utf-8"))
    assert side["robot"] == "three_link" and side["weights"] == rec.meta["weights"]


def test_suffix_is_added(tmp_path):
    path = save_record(make_record(n=10), tmp_path / "run")
    assert path.name == "run.npz" and path.is_file()
    assert load_record(path).meta["controller"] == "rampc"


def test_truncated_file_is_rejected_naming_the_file(tmp_path):
    path = save_record(make_record(), tmp_path / "run.npz")
    size = path.stat().st_size
    with open(path, "r+b") as fh:
        fh.truncate(size // 2)
    with pytest.raises(RecordError) as info:
        load_record(path)
    assert str(path) in str(info.value)
    assert isinstance(info.value, ValueError)  # catchable as a builtin


def test_garbage_file_is_rejected(tmp_path):
    path = tmp_path / "noise.npz"
    path.write_bytes(os.urandom(4096))
    with pytest.raises(RecordError, match=r"noise\.npz"):
        load_record(path)


def _write_npz(path, meta: dict | None, arrays: dict):
    if meta is not None:
        arrays = {**arrays,
                  "_meta": np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)}
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    path.write_bytes(buf.getvalue())


def test_other_format_version_is_rejected(tmp_path):
    rec = make_record(n=20)
    path = tmp_path / "future.npz"
    _write_npz(path, {"format": FORMAT, "format_version": FORMAT_VERSION + 1, **rec.meta},
               rec.arrays())
    with pytest.raises(RecordError, match="version") as info:
        load_record(path)
    assert str(path) in str(info.value)


def test_other_format_is_rejected(tmp_path):
    rec = make_record(n=20)
    path = tmp_path / "other.npz"
    _write_npz(path, {"format": "someone-else", "format_version": FORMAT_VERSION},
               rec.arrays())
    with pytest.raises(RecordError, match=r"other\.npz"):
        load_record(path)


def test_npz_without_metadata_is_rejected(tmp_path):
    path = tmp_path / "plain.npz"
    _write_npz(path, None, {"t": np.arange(3.0)})
    with pytest.raises(RecordError, match=r"plain\.npz"):
        load_record(path)


def test_record_missing_arrays_is_rejected(tmp_path):
    rec = make_record(n=20)
    arrays = rec.arrays()
    del arrays["u_applied"]
    path = tmp_path / "partial.npz"
    _write_npz(path, {"format": FORMAT, "format_version": FORMAT_VERSION}, arrays)
    with pytest.raises(RecordError, match="u_applied"):
        load_record(path)


def test_missing_file_is_rejected(tmp_path):
    path = tmp_path / "nowhere" / "run.npz"
    with pytest.raises(RecordError) as info:
        load_record(path)
    assert str(path) in str(info.value)
    with pytest.raises(aprmpc.AprmpcError):
        load_record(tmp_path / "also-missing.npz")


def test_save_leaves_no_temporary_files(tmp_path):
    for seed in range(3):  # overwriting too
        save_record(make_record(n=50, seed=seed), tmp_path / "run.npz")
        assert _folder_listing(tmp_path) == ["run.json", "run.npz"]
    assert load_record(tmp_path / "run.npz").meta["seed"] == 2


def test_failed_save_keeps_previous_record(tmp_path, monkeypatch):
    path = save_record(make_record(seed=1), tmp_path / "run.npz")
    before_npz = path.read_bytes()
    before_json = (tmp_path / "run.json").read_bytes()

    def boom(*args, **kwargs):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(np, "savez_compressed", boom)
    with pytest.raises(RuntimeError, match="disk on fire"):
        save_record(make_record(seed=2), path)
    monkeypatch.undo()

    assert path.read_bytes() == before_npz
    assert (tmp_path / "run.json").read_bytes() == before_json
    assert _folder_listing(tmp_path) == ["run.json", "run.npz"]
    assert load_record(path).meta["seed"] == 1


def test_failed_rename_keeps_previous_record(tmp_path, monkeypatch):
    """A crash between writing the temporary file and renaming it into place."""
    path = save_record(make_record(seed=1), tmp_path / "run.npz")
    before = path.read_bytes()

    def no_replace(src, dst):
        raise OSError("simulated crash before rename")

    monkeypatch.setattr(os, "replace", no_replace)
    with pytest.raises(OSError, match="simulated crash"):
        save_record(make_record(seed=2), path)
    monkeypatch.undo()

    assert path.read_bytes() == before
    assert _folder_listing(tmp_path) == ["run.json", "run.npz"]
