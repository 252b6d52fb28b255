"""Run records on disk: exact round trip through chunks, damaged/foreign/missing files named
in the error, records of killed runs, format version 1, atomic saves."""

from __future__ import annotations

import io
import json
import os

import numpy as np
import pytest

import aprmpc
from aprmpc import RecordError, RunRecord, load_record, open_record, save_record
from aprmpc.records.format import FORMAT, FORMAT_VERSION, META_FILE, chunk_name
from aprmpc.records.record import ARRAY_FIELDS
from aprmpc.records.writer import RESERVED_META, RecordWriter


def make_record(n: int = 200, nq: int = 3, seed: int = 0) -> RunRecord:
    """A record built from arrays (no controller): every dtype a record holds, NaNs,
    negative zeros, subnormals, an extra field, and values that do not survive a float32
    or text round trip."""
    rng = np.random.default_rng(seed)
    Ts = 0.01
    t = np.arange(n) * Ts
    x = rng.standard_normal((n, 2 * nq))
    if n > 1:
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
        qp_status=rng.integers(0, 3, n).astype(np.int8),
        qp_iter=rng.integers(0, 40, n).astype(np.int32),
        fallback=rng.random(n) < 0.1, pred_error=pred, pred_error_nominal=pred * 2,
        u_demand=u * 1.5, extras={"gain": rng.random((n, 2, 2)), "flag": rng.random(n) < 0.5},
        meta={
            "robot": "three_link", "controller": "rampc", "scenario": "sine",
            "seed": seed, "Ts": Ts, "weights": {"Q": [1.0, 0.1, 1 / 3], "R": 1e-4},
            "notes": "ünïcode ✓", "ok": True, "none": None,
        },
    )


def assert_same_arrays(a: RunRecord, b: RunRecord) -> None:
    """Every array of ``a`` equals ``b``'s bit for bit, dtype and shape included."""
    cols_a, cols_b = a.columns(), b.columns()
    assert cols_a.keys() == cols_b.keys()
    for name, arr in cols_a.items():
        assert cols_b[name].dtype == arr.dtype, name
        assert cols_b[name].shape == arr.shape, name
        assert cols_b[name].tobytes() == arr.tobytes(), name


def _listing(folder):
    return sorted(p.name for p in folder.iterdir())


@pytest.fixture
def saved(tmp_path):
    """A 200-sample record saved in chunks of 64 (4 chunk files)."""
    rec = make_record()
    return rec, save_record(rec, tmp_path / "run", chunk_samples=64)


def test_round_trip_is_bitwise_exact(saved):
    """Arrays (core, optional, extras) and metadata come back exactly, across 4 chunks."""
    rec, path = saved
    assert _listing(path) == [*(chunk_name(i) for i in range(4)), META_FILE]
    back = load_record(path)
    assert_same_arrays(rec, back)
    assert {k: v for k, v in back.meta.items() if k not in RESERVED_META} == rec.meta
    assert back.meta["format"] == FORMAT and back.meta["format_version"] == FORMAT_VERSION
    assert back.meta["samples"] == 200 and back.meta["chunks"] == 4
    # the metadata is readable as plain JSON beside the chunks
    side = json.loads((path / META_FILE).read_text(encoding="utf-8"))
    assert side["robot"] == "three_link" and side["weights"] == rec.meta["weights"]


def test_stored_record_reads_one_field_and_chunks(saved):
    """open_record reads a field over the run, or chunk by chunk, without the rest."""
    rec, path = saved
    stored = open_record(path)
    assert stored.finalized and stored.samples == 200 and len(stored.chunk_files) == 4
    np.testing.assert_array_equal(stored.read("u"), rec.u)
    np.testing.assert_array_equal(stored.read("extra/gain"), rec.extras["gain"])
    sizes = [len(c["t"]) for c in stored.iter_chunks(["t", "u"])]
    assert sizes == [64, 64, 64, 8]
    with pytest.raises(RecordError, match="no field 'nope'"):
        stored.read("nope")


def test_npz_suffix_is_dropped(tmp_path):
    """A path with the version-1 suffix .npz names the record folder without it."""
    path = save_record(make_record(n=10), tmp_path / "run.npz")
    assert path == tmp_path / "run" and path.is_dir()
    assert load_record(tmp_path / "run.npz").meta["controller"] == "rampc"


def test_empty_record_keeps_its_shapes(tmp_path):
    """A record of 0 samples saves one empty chunk and loads with its arrays' row shapes."""
    back = load_record(save_record(make_record(n=0), tmp_path / "empty"))
    assert len(back) == 0 and back.x.shape == (0, 6) and back.extras["gain"].shape == (0, 2, 2)


def test_truncated_chunk_is_rejected_naming_the_file(saved):
    """A chunk cut mid-file gives RecordError naming that chunk (a ValueError too)."""
    _, path = saved
    chunk = path / chunk_name(2)
    chunk.write_bytes(chunk.read_bytes()[: chunk.stat().st_size // 2])
    with pytest.raises(RecordError) as info:
        load_record(path)
    assert str(chunk) in str(info.value)
    assert isinstance(info.value, ValueError)  # catchable as a builtin


def test_salvage_reads_up_to_the_damaged_chunk(saved):
    """load_record(salvage=True) returns the samples before a damaged chunk and says so."""
    rec, path = saved
    (path / chunk_name(2)).write_bytes(os.urandom(300))
    back = load_record(path, salvage=True)
    assert len(back) == 128
    np.testing.assert_array_equal(back.u, rec.u[:128])
    assert back.meta["status"].startswith("salvaged") and chunk_name(2) in back.meta["status"]


def test_garbage_chunk_and_garbage_metadata_are_rejected(saved):
    """Random bytes in a chunk or in meta.json give RecordError naming the file."""
    _, path = saved
    chunk = path / chunk_name(0)
    good = chunk.read_bytes()
    chunk.write_bytes(os.urandom(4096))
    with pytest.raises(RecordError, match=chunk_name(0)):
        load_record(path)
    chunk.write_bytes(good)
    (path / META_FILE).write_bytes(b"\x00\xff{ not json")
    with pytest.raises(RecordError, match=META_FILE):
        load_record(path)


def test_missing_chunk_is_rejected(saved):
    """A chunk missing in the middle, or at the end of a finalised record, is named."""
    _, path = saved
    (path / chunk_name(3)).unlink()
    with pytest.raises(RecordError, match=chunk_name(3)):
        load_record(path)
    (path / chunk_name(1)).unlink()
    with pytest.raises(RecordError, match=chunk_name(1)):
        open_record(path)


def test_other_format_version_is_rejected(saved):
    """meta.json of another format version or format gives RecordError naming it."""
    _, path = saved
    meta = json.loads((path / META_FILE).read_text())
    for key, value, needle in (("format_version", FORMAT_VERSION + 1, "version"),
                               ("format", "someone-else", "not an aprmpc run record")):
        (path / META_FILE).write_text(json.dumps({**meta, key: value}))
        with pytest.raises(RecordError, match=needle) as info:
            load_record(path)
        assert str(path / META_FILE) in str(info.value)


def test_chunk_of_another_run_is_rejected(tmp_path):
    """A chunk copied from another record (other run id) is refused, naming it."""
    a = save_record(make_record(seed=1), tmp_path / "a", chunk_samples=64)
    b = save_record(make_record(seed=2), tmp_path / "b", chunk_samples=64)
    (a / chunk_name(1)).write_bytes((b / chunk_name(1)).read_bytes())
    with pytest.raises(RecordError, match="another run") as info:
        load_record(a)
    assert str(a / chunk_name(1)) in str(info.value)


def test_record_of_a_killed_run_reads_up_to_its_last_chunk(tmp_path):
    """A writer that never finalised (the process died) leaves a record that loads with
    its complete chunks and a status saying it is incomplete; a half-written chunk's
    temporary file is ignored."""
    rec = make_record(n=150)
    writer = RecordWriter(tmp_path / "killed", {"controller": "rampc"})
    cols = rec.columns()
    for start in (0, 50):
        writer.write_chunk({k: v[start:start + 50] for k, v in cols.items()})
    (tmp_path / "killed" / f".{chunk_name(2)}.x1y2.tmp").write_bytes(b"PK\x03\x04 partial")
    back = load_record(tmp_path / "killed")
    assert len(back) == 100 and back.meta["finalized"] is False
    assert back.meta["status"].startswith("incomplete")
    np.testing.assert_array_equal(back.u, rec.u[:100])
    np.testing.assert_array_equal(back.extras["gain"], rec.extras["gain"][:100])


def test_killed_before_the_first_chunk_is_a_clear_error(tmp_path):
    """A record folder with metadata but no chunk yet says so."""
    RecordWriter(tmp_path / "early", {"controller": "rampc"})
    with pytest.raises(RecordError, match="no complete chunk"):
        load_record(tmp_path / "early")


def test_writer_refuses_a_changing_field(tmp_path):
    """A chunk whose fields differ from the first chunk's is refused before writing."""
    rec = make_record(n=20)
    writer = RecordWriter(tmp_path / "w")
    cols = rec.columns()
    writer.write_chunk({k: v[:10] for k, v in cols.items()})
    bad = {k: v[10:] for k, v in cols.items()}
    bad["u"] = bad["u"].astype(np.float32)
    with pytest.raises(ValueError, match="'u'"):
        writer.write_chunk(bad)
    assert _listing(tmp_path / "w") == [chunk_name(0), META_FILE]


def test_missing_record_is_rejected(tmp_path):
    path = tmp_path / "nowhere" / "run"
    with pytest.raises(RecordError) as info:
        load_record(path)
    assert str(path) in str(info.value)
    with pytest.raises(aprmpc.AprmpcError):
        load_record(tmp_path / "also-missing.npz")


def test_save_replaces_a_record_and_leaves_no_temporary_files(tmp_path):
    for seed in range(3):  # overwriting too
        save_record(make_record(n=50, seed=seed), tmp_path / "run")
        assert _listing(tmp_path) == ["run"]
        assert _listing(tmp_path / "run") == [chunk_name(0), META_FILE]
    assert load_record(tmp_path / "run").meta["seed"] == 2


def test_save_refuses_to_replace_a_folder_that_is_not_a_record(tmp_path):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "thesis.tex").write_text("precious")
    with pytest.raises(RecordError, match=r"thesis\.tex"):
        save_record(make_record(n=5), tmp_path / "mine")
    assert (tmp_path / "mine" / "thesis.tex").read_text() == "precious"
    with pytest.raises(RecordError, match="mine"):
        RecordWriter(tmp_path / "mine")


def test_failed_save_keeps_previous_record(tmp_path, monkeypatch):
    path = save_record(make_record(seed=1), tmp_path / "run")
    before = {p.name: p.read_bytes() for p in path.iterdir()}

    def boom(*args, **kwargs):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(np, "savez_compressed", boom)
    with pytest.raises(RuntimeError, match="disk on fire"):
        save_record(make_record(seed=2), path)
    monkeypatch.undo()

    assert {p.name: p.read_bytes() for p in path.iterdir()} == before
    assert _listing(tmp_path) == ["run"]
    assert load_record(path).meta["seed"] == 1


def test_failed_rename_keeps_previous_record(tmp_path, monkeypatch):
    """A crash between writing a chunk's temporary file and renaming it into place."""
    path = save_record(make_record(seed=1), tmp_path / "run")
    before = {p.name: p.read_bytes() for p in path.iterdir()}

    def no_replace(src, dst):
        raise OSError("simulated crash before rename")

    monkeypatch.setattr(os, "replace", no_replace)
    with pytest.raises(OSError, match="simulated crash"):
        save_record(make_record(seed=2), path)
    monkeypatch.undo()

    assert {p.name: p.read_bytes() for p in path.iterdir()} == before
    assert _listing(tmp_path) == ["run"]


# --------------------------------------------------------------------------- version 1
def _write_v1(path, meta: dict | None, arrays: dict) -> None:
    """A single-file record as aprmpc 0.1 wrote it."""
    if meta is not None:
        arrays = {**arrays,
                  "_meta": np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)}
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    path.write_bytes(buf.getvalue())


def _v1_arrays(rec: RunRecord) -> dict:
    arrays = rec.arrays()
    arrays["estimate_bias"] = rec.extras["gain"].reshape(len(rec), 4)
    arrays["estimate_theta_norm"] = rec.step_time * 3
    return arrays


def test_version_1_file_is_read_with_estimator_fields_as_extras(tmp_path):
    """A version-1 .npz loads; its estimate_* fields are extras (and the old attribute
    names still read them)."""
    rec = make_record(n=30)
    path = tmp_path / "old.npz"
    _write_v1(path, {"format": FORMAT, "format_version": 1, **rec.meta}, _v1_arrays(rec))
    back = load_record(path)
    for name in ARRAY_FIELDS:
        np.testing.assert_array_equal(getattr(back, name), getattr(rec, name), err_msg=name)
    assert set(back.extras) == {"estimate_bias", "estimate_theta_norm"}
    np.testing.assert_array_equal(back.estimate_theta_norm, rec.step_time * 3)
    assert back.estimate_bias.shape == (30, 4)
    assert back.meta["format_version"] == 1


@pytest.mark.parametrize("case", ["truncated", "no metadata", "other version", "lacks u_applied"])
def test_damaged_version_1_file_is_rejected_naming_it(tmp_path, case):
    rec = make_record(n=30)
    path = tmp_path / "old.npz"
    meta = {"format": FORMAT, "format_version": 1}
    arrays = _v1_arrays(rec)
    if case == "no metadata":
        meta = None
    elif case == "other version":
        meta["format_version"] = 7
    elif case == "lacks u_applied":
        del arrays["u_applied"]
    _write_v1(path, meta, arrays)
    if case == "truncated":
        path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(RecordError) as info:
        load_record(path)
    assert str(path) in str(info.value)


def test_ctrl_c_inside_a_zip_write_is_an_interrupt_and_leaves_no_file(tmp_path):
    """Ctrl-C while np.savez has a zip member open makes the archive's close raise
    ValueError during the interrupt's handling (a chunk write hit that way was reported as a
    failed run, not an interrupted one): atomic_write re-raises the interrupt, and neither
    the file nor its temporary exists. Without the interrupt the ValueError stays."""
    from aprmpc.records.atomic import atomic_write

    def write(fh, interrupt):
        fh.write(b"PK partial")
        try:
            if interrupt:
                raise KeyboardInterrupt
        finally:  # zipfile.ZipFile.close with an open member (numpy's savez)
            raise ValueError("Can't close the ZIP file while there is an open writing handle")

    target = tmp_path / "chunk-000000.npz"
    for interrupt, expected in ((True, KeyboardInterrupt), (False, ValueError)):
        try:
            atomic_write(target, lambda fh, i=interrupt: write(fh, i))
        except BaseException as exc:  # KeyboardInterrupt is the point
            caught = exc
        else:
            caught = None
        assert type(caught) is expected, repr(caught)
        assert list(tmp_path.iterdir()) == []
