"""The Recording type and its canonical .npz format."""

import json
import zipfile

import numpy as np
import pytest

from granchute.errors import RecordingError
from granchute.recording import Recording, read_npz, read_recording, write_recording


def _rec(**kw):
    rng = np.random.default_rng(0)
    base = dict(intensity=rng.integers(1000, 30000, size=(3, 1000)).astype(np.int16), fs_hz=100_000.0,
                probe_x_m=np.array([0.06, 0.16, 0.66]), la_m=3.7e-3, forcing_hz=3.0, dark_counts=12.5,
                theta_deg=29.0, material="glass-beads", t0_s=0.25,
                truth_json=json.dumps({"harmonics": [{"harmonic": 1, "sigma_per_m": 2.1}]}))
    base.update(kw)
    return Recording(**base)


def test_npz_round_trip_is_identical(tmp_path):
    rec = _rec(dark_counts=np.array([10.0, 11.0, 12.0]))
    path = write_recording(rec, tmp_path / "run.npz")
    back = read_recording(path)
    assert back.intensity.dtype == np.int16
    np.testing.assert_array_equal(back.intensity, rec.intensity)
    np.testing.assert_array_equal(back.probe_x_m, rec.probe_x_m)
    np.testing.assert_array_equal(back.dark_counts, rec.dark_counts)
    for key in ("fs_hz", "la_m", "forcing_hz", "theta_deg", "material", "t0_s", "truth_json"):
        assert getattr(back, key) == getattr(rec, key), key
    assert back.truth()["harmonics"][0]["sigma_per_m"] == 2.1
    assert [p.name for p in tmp_path.iterdir()] == ["run.npz"]  # no temporary left behind


def test_overrides_take_precedence_over_file(tmp_path):
    path = write_recording(_rec(), tmp_path / "run.npz")
    back = read_recording(path, la_m=1.46e-3, probe_x_m=[0.1, 0.2, 0.3], forcing_hz=None)
    assert back.la_m == 1.46e-3 and back.forcing_hz == 3.0
    np.testing.assert_array_equal(back.probe_x_m, [0.1, 0.2, 0.3])


def test_object_array_npz_is_refused_and_never_unpickled(tmp_path):
    path = tmp_path / "evil.npz"
    np.savez(path, intensity=np.array([[1, 2], [3, 4]], dtype=object), fs_hz=1.0, probe_x_m=[0.0, 1.0])
    with pytest.raises(RecordingError, match=r"evil.npz.*'intensity' is an object array.*never unpickles"):
        read_npz(path)


def test_truncated_npz_gives_clear_error(tmp_path):
    path = write_recording(_rec(), tmp_path / "run.npz")
    data = path.read_bytes()
    cut = tmp_path / "cut.npz"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(RecordingError, match=r"cut.npz: not a readable .npz file"):
        read_recording(cut)
    assert zipfile.is_zipfile(path)  # the original is untouched


@pytest.mark.parametrize("kw,pattern", [
    ({"probe_x_m": [0.1, 0.2]}, r"probe_x_m has 2 positions but intensity has 3 probes"),
    ({"fs_hz": 0.0}, r"fs_hz=0.0 must be a positive sampling rate"),
    ({"intensity": np.zeros((3, 10), dtype=complex)}, r"dtype complex128"),
    ({"forcing_hz": 60_000.0}, r"forcing_hz=60000.0 must lie in \(0, fs/2"),
    ({"la_m": -1.0}, r"la_m=-1.0 must be positive"),
])
def test_inconsistent_recordings_are_refused(kw, pattern):
    with pytest.raises(RecordingError, match=pattern):
        _rec(**kw)


def test_missing_fs_needs_flag(tmp_path):
    path = tmp_path / "nofs.npz"
    inten = np.random.default_rng(1).integers(1000, 2000, size=(2, 10)).astype(np.int16)
    np.savez(path, intensity=inten, probe_x_m=[0.0, 0.1])
    with pytest.raises(RecordingError, match="no fs_hz in the file; give the sampling rate with --fs-hz"):
        read_recording(path)
    assert read_recording(path, fs_hz=1000.0).fs_hz == 1000.0


def test_unknown_format_and_missing_file(tmp_path):
    with pytest.raises(RecordingError, match="unknown recording format '.xyz'"):
        read_recording(tmp_path / "a.xyz")
    with pytest.raises(RecordingError, match="no such recording file"):
        read_recording(tmp_path / "missing.npz")
