"""Hypothesis fuzzing of the CSV and npz readers: exact round trips of random recordings, and corrupt input
that must give a RecordingError (or a valid Recording), never another exception."""

import io
import tempfile
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("hypothesis", reason="the fuzz tests need hypothesis: install granchute[test]")

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from granchute.errors import GranchuteWarning, RecordingError
from granchute.recording import Recording, iter_chunks, read_recording, write_recording

FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])

finite64 = st.floats(allow_nan=False, allow_infinity=False)
finite32 = st.floats(allow_nan=False, allow_infinity=False, width=32)


@st.composite
def recordings(draw):
    n_probes = draw(st.integers(1, 4))
    n = draw(st.integers(1, 40))
    kind = draw(st.sampled_from(["int16", "float32", "float64"]))
    elements = {"int16": st.integers(-32768, 32767), "float32": finite32, "float64": finite64}[kind]
    inten = draw(hnp.arrays(np.dtype(kind), (n_probes, n), elements=elements))
    x = draw(hnp.arrays(np.float64, (n_probes,), elements=st.floats(-10, 10, allow_nan=False)))
    meta = {}
    if draw(st.booleans()):
        meta["la_m"] = draw(st.floats(1e-5, 1e-1))
    if draw(st.booleans()):
        meta["material"] = draw(st.text(min_size=1, max_size=20).filter(lambda s: "\x00" not in s))
    if draw(st.booleans()):
        meta["theta_deg"] = draw(st.floats(-90, 90, allow_nan=False))
    if draw(st.booleans()):
        meta["extra"] = {"note": draw(st.text(max_size=30).filter(lambda s: "\x00" not in s)),
                         "count": draw(st.integers(-10**9, 10**9))}
    fs = draw(st.floats(1e-3, 1e7))
    return Recording(intensity=inten, fs_hz=fs, probe_x_m=x, t0_s=draw(st.floats(-1e3, 1e3)), **meta)


def _same(a, b):
    assert b.intensity.dtype == a.intensity.dtype
    np.testing.assert_array_equal(b.intensity, a.intensity)
    assert b.fs_hz == a.fs_hz and b.t0_s == a.t0_s
    np.testing.assert_array_equal(b.probe_x_m, a.probe_x_m)
    assert b.metadata() == a.metadata()


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
@FUZZ
@given(rec=recordings())
def test_random_recordings_round_trip_exactly(suffix, rec):
    with tempfile.TemporaryDirectory() as d, warnings.catch_warnings():
        warnings.simplefilter("ignore", GranchuteWarning)  # constant random channels warn
        path = write_recording(rec, Path(d) / f"r{suffix}")
        _same(rec, read_recording(path))
        blocks = [b for _, b in iter_chunks(path, chunk_samples=7)]
        np.testing.assert_array_equal(np.concatenate(blocks, axis=1), rec.intensity)


def _must_fail_cleanly(path, **overrides):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", GranchuteWarning)
        try:
            rec = read_recording(path, **overrides)
        except RecordingError as exc:
            assert str(path) in str(exc) or "override" in str(exc)
            return None
        try:
            for _ in iter_chunks(path, chunk_samples=5, **overrides):
                pass
        except RecordingError:
            pass
    assert isinstance(rec, Recording)
    return rec


GOOD_CSV = ("# fs_hz = 1000\n# probe_x_m = 0.1, 0.5\n# material = beads\nt_s,p0,p1\n"
            + "".join(f"{k / 1000},{k},{2 * k}\n" for k in range(12)))


@FUZZ
@given(pos=st.integers(0, len(GOOD_CSV)), junk=st.text(max_size=12), cut=st.integers(0, 3))
def test_mutated_csv_gives_a_recording_or_a_recording_error(pos, junk, cut):
    text = GOOD_CSV[:pos] + junk + GOOD_CSV[pos + cut:]
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "m.csv"
        path.write_text(text, encoding="utf-8", errors="surrogateescape" if False else "strict")
        _must_fail_cleanly(path)


@FUZZ
@given(raw=st.binary(max_size=300))
def test_arbitrary_bytes_as_csv_or_npz(raw):
    with tempfile.TemporaryDirectory() as d:
        for name in ("x.csv", "x.npz"):
            path = Path(d) / name
            path.write_bytes(raw)
            _must_fail_cleanly(path, fs_hz=1.0)


def _npz_bytes(compress):
    buf = io.BytesIO()
    saver = np.savez_compressed if compress else np.savez
    saver(buf, intensity=np.arange(60, dtype=np.int16).reshape(3, 20), fs_hz=np.float64(100.0),
          probe_x_m=np.array([0.1, 0.2, 0.3]), material=np.str_("sand"))
    return buf.getvalue()


NPZ = {False: _npz_bytes(False), True: _npz_bytes(True)}


@FUZZ
@given(compress=st.booleans(), data=st.data())
def test_corrupted_npz_gives_a_recording_or_a_recording_error(compress, data):
    raw = bytearray(NPZ[compress])
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(raw) - 1))
        raw[i] = data.draw(st.integers(0, 255))
    if data.draw(st.booleans()):
        raw = raw[: data.draw(st.integers(0, len(raw)))]
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "c.npz"
        path.write_bytes(bytes(raw))
        rec = _must_fail_cleanly(path)
        if rec is not None and zipfile.is_zipfile(path):
            assert rec.intensity.shape[0] == rec.probe_x_m.size


def test_a_csv_header_with_fs_hz_0_is_a_recording_error(tmp_path):
    """Found by the fuzz test above (a cut turned ``fs_hz = 1000`` into ``fs_hz =000``): a division by zero."""
    path = tmp_path / "m.csv"
    path.write_text(GOOD_CSV.replace("# fs_hz = 1000", "# fs_hz =000"), encoding="utf-8")
    with pytest.raises(RecordingError, match="fs_hz=0.0; expected a sampling rate above 0 Hz"):
        read_recording(path)
