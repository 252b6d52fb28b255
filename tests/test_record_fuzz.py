"""Fuzzed damage to run records on disk: loading either gives the record's samples (a
prefix of them) or RecordError naming the record, never an error of zipfile or numpy."""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from test_record import make_record

from aprmpc import RecordError, load_record
from aprmpc.records.format import META_FILE, chunk_name
from aprmpc.records.writer import RecordWriter, save_record

N, CHUNK = 60, 16  # 4 chunk files: 16, 16, 16, 12 samples
FILES = [META_FILE, *(chunk_name(i) for i in range(4))]
FUZZ = settings(max_examples=120, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    """The original record and its folder (copied before each damage)."""
    rec = make_record(n=N)
    return rec, save_record(rec, tmp_path_factory.mktemp("pristine") / "run",
                            chunk_samples=CHUNK)


def assert_prefix(back, rec) -> None:
    """``back`` holds the first ``len(back)`` samples of ``rec``, bit for bit."""
    n = len(back)
    cols, ref = back.columns(), rec.columns()
    assert cols.keys() == ref.keys()
    for name, arr in cols.items():
        assert arr.dtype == ref[name].dtype and arr.tobytes() == ref[name][:n].tobytes(), name


def load_or_record_error(path: Path, rec, salvage: bool = False) -> None:
    """The property: a prefix of the samples, or RecordError naming the record."""
    try:
        back = load_record(path, salvage=salvage)
    except RecordError as exc:
        assert str(path) in str(exc), str(exc)
        event("RecordError")
        return
    assert_prefix(back, rec)
    event(f"loaded {len(back)} of {len(rec)} samples")


damage = st.one_of(
    st.tuples(st.just("truncate"), st.sampled_from(FILES), st.floats(0.0, 0.999)),
    st.tuples(st.just("overwrite"), st.sampled_from(FILES), st.floats(0.0, 1.0),
              st.binary(min_size=1, max_size=64)),
    st.tuples(st.just("append"), st.sampled_from(FILES), st.binary(min_size=1, max_size=64)),
    st.tuples(st.just("delete"), st.sampled_from(FILES)),
    st.tuples(st.just("swap"), st.sampled_from(FILES[1:]), st.sampled_from(FILES[1:])),
    st.tuples(st.just("garbage chunk"), st.integers(0, 9), st.binary(max_size=512)),
    st.tuples(st.just("meta field"),
              st.sampled_from(["format", "format_version", "run_id", "finalized", "samples",
                               "chunks"]),
              st.one_of(st.none(), st.booleans(), st.integers(-3, 10**12), st.text(max_size=8),
                        st.floats(allow_nan=True), st.lists(st.integers(), max_size=2))),
)


def apply(folder: Path, op: tuple) -> None:
    kind = op[0]
    if kind in ("truncate", "overwrite", "append", "delete"):
        path = folder / op[1]
        if not path.exists():
            return
        data = path.read_bytes()
        if kind == "truncate":
            path.write_bytes(data[: int(op[2] * len(data))])
        elif kind == "overwrite":
            at = int(op[2] * len(data))
            path.write_bytes(data[:at] + op[3] + data[at + len(op[3]):])
        elif kind == "append":
            path.write_bytes(data + op[2])
        else:
            path.unlink()
    elif kind == "swap":
        a, b = folder / op[1], folder / op[2]
        if a.exists() and b.exists() and a != b:
            tmp = folder / "swap.tmp"
            a.rename(tmp)
            b.rename(a)
            tmp.rename(b)
    elif kind == "garbage chunk":
        (folder / chunk_name(op[1])).write_bytes(op[2])
    elif kind == "meta field":
        path = folder / META_FILE
        try:
            meta = json.loads(path.read_text())
        except (OSError, ValueError):
            return
        if isinstance(meta, dict):
            meta[op[1]] = op[2]
            path.write_text(json.dumps(meta))


@FUZZ
@given(ops=st.lists(damage, min_size=1, max_size=3), salvage=st.booleans())
def test_damaged_record_loads_a_prefix_or_raises_record_error(pristine, ops, salvage):
    """Truncations, overwritten bytes, deleted, swapped, foreign or garbage chunks and
    wrong metadata values: load_record gives a prefix of the samples or RecordError."""
    rec, original = pristine
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "run"
        shutil.copytree(original, folder)
        for op in ops:
            apply(folder, op)
        load_or_record_error(folder, rec, salvage=salvage)


@FUZZ
@given(chunk=st.integers(1, 25), written=st.integers(0, 6), kill_partial=st.booleans())
def test_unfinalised_record_reads_up_to_its_last_complete_chunk(pristine, chunk, written,
                                                                 kill_partial):
    """A record whose writer died after ``written`` chunks (maybe mid-way through the next
    one, leaving its temporary file) loads exactly those chunks' samples."""
    rec, _ = pristine
    cols = rec.columns()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "run"
        writer = RecordWriter(folder, {"controller": "fuzz"})
        done = 0
        for _ in range(written):
            if done >= N:
                break
            writer.write_chunk({k: v[done:done + chunk] for k, v in cols.items()})
            done = min(N, done + chunk)
        if kill_partial:
            (folder / f".{chunk_name(writer.chunks)}.abcd.tmp").write_bytes(b"PK\x03\x04")
        if writer.chunks == 0:
            with pytest.raises(RecordError, match="no complete chunk"):
                load_record(folder)
            return
        back = load_record(folder)
        assert len(back) == done
        assert back.meta["status"].startswith("incomplete")
        assert_prefix(back, rec)


def test_fuzz_reference_record_is_intact(pristine):
    """The undamaged copy loads whole (the fuzz property is not vacuous)."""
    rec, original = pristine
    back = load_record(original)
    assert len(back) == N
    assert_prefix(back, rec)
    np.testing.assert_array_equal(back.extras["gain"], rec.extras["gain"])
