"""Hostile and odd lab files through the command line: one line, the right exit status, inputs intact.

Each case was a traceback or a lost input before; the test runs the command as a user types it and
checks the exit status, that stderr's last line is the one error line (no "Traceback"), that no
output was left, and that every input file is byte for byte what it was.
"""

from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

FS = 1000.0
T = np.arange(5000) / FS
A = 1 + 0.1 * np.sin(2 * np.pi * 3 * T)
B = 0.8 + 0.1 * np.sin(2 * np.pi * 3 * T - 1)
X = ["--probe-x-m", "0.06,0.16"]


def _granchute(*args: str | Path, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "granchute", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, timeout=120)


def _digest(paths: list[Path]) -> dict[Path, str]:
    return {p: hashlib.sha256(p.read_bytes()).hexdigest() for p in paths if p.is_file()}


def _empty_mat(d: Path) -> list[str]:
    (d / "e.mat").write_bytes(b"")
    return ["analyze", "e.mat", *X]


def _h5_with(link: str):
    def make(d: Path) -> list[str]:
        h5py = pytest.importorskip("h5py", reason="HDF5 files need h5py: pip install 'granchute[io]'")
        with h5py.File(d / "x.h5", "w") as f:
            f["ch0"] = A
            f["ch1"] = h5py.ExternalLink("other.h5", "/ch1") if link == "external" else h5py.SoftLink("/nowhere")
            f.attrs["sample_rate"] = FS
        return ["analyze", "x.h5", "--channels", "/ch0,/ch1", *X]
    return make


def _huge_field_csv(d: Path) -> list[str]:
    (d / "big.csv").write_text("time,p0,p1," + "x" * 300_000 + "\n")
    return ["analyze", "big.csv", *X]


def _profile(text: bytes):
    def make(d: Path) -> list[str]:
        np.savez(d / "run.npz", intensity=np.vstack([A, B]), fs_hz=FS, probe_x_m=[0.06, 0.16], dark_counts=0.0)
        (d / "p.toml").write_bytes(text)
        return ["analyze", "run.npz", "--lab", "p.toml"]
    return make


def _analyze_onto_input(d: Path) -> list[str]:
    np.savez(d / "run.npz", intensity=np.vstack([A, B]), fs_hz=FS, probe_x_m=[0.06, 0.16], dark_counts=0.0)
    return ["analyze", "run.npz", "-o", "run.npz"]


def _calibrate_onto_input(d: Path) -> list[str]:
    (d / "tab.csv").write_text("h_mm,p0,p1\n2,1.22,1.2\n4,0.71,0.70\n6,0.4,0.41\n8,0.24,0.235\n")
    return ["calibrate", "tab.csv", "-o", "tab.csv", "--force"]


def _convert_empty_mat(d: Path) -> list[str]:
    (d / "e.mat").write_bytes(b"")
    return ["convert", "e.mat", "out.npz", *X]


def _tdms(kind: str):
    def make(d: Path) -> list[str]:
        nptdms = pytest.importorskip("nptdms", reason="TDMS files need npTDMS: pip install 'granchute[io]'")
        p1 = np.array(["a"] * A.size) if kind == "text" else (2000 * B).astype(np.int16)
        chans = [nptdms.ChannelObject("g", name, data, properties={"wf_increment": 1 / FS, "x_m": x})
                 for name, data, x in (("p0", (2000 * A).astype(np.int16), 0.06), ("p1", p1, 0.16))]
        with nptdms.TdmsWriter(d / "run.tdms") as w:
            w.write_segment([nptdms.RootObject(), nptdms.GroupObject("g"), *chans])
        if kind == "truncated":  # a copy that stopped two thirds of the way
            data = (d / "run.tdms").read_bytes()
            (d / "run.tdms").write_bytes(data[: 2 * len(data) // 3])
        return ["analyze", "run.tdms", "--dark-counts", "0"]
    return make


CASES = {
    "tdms-truncated": (_tdms("truncated"), 1, "the file ends early and may be truncated"),  # npTDMS's own messages: not printed twice
    "tdms-text-channel": (_tdms("text"), 1, "channel 'p1' holds text"),
    "empty-mat": (_empty_mat, 1, "not a readable MAT file"),
    "convert-empty-mat": (_convert_empty_mat, 1, "not a readable MAT file"),
    "h5-external-link": (_h5_with("external"), 1, "external link"),
    "h5-dangling-soft-link": (_h5_with("soft"), 1, "does not hold"),
    "csv-huge-field": (_huge_field_csv, 1, "cannot be split into CSV fields"),
    "profile-wrong-types": (_profile(b'channels = 5\nprobe_x_m = "abc"\n'), 1, "channels = 5"),
    "profile-not-utf8": (_profile(b"\xff\xfebin"), 1, "not valid TOML"),
    "analyze-o-onto-its-input": (_analyze_onto_input, 2, "never overwrites an input"),
    "calibrate-o-onto-its-input": (_calibrate_onto_input, 2, "never overwrites an input"),
}


def _bad_flag(*flag: str):
    def make(d: Path) -> list[str]:
        np.savez(d / "run.npz", intensity=np.vstack([A, B]), fs_hz=FS, probe_x_m=[0.06, 0.16], dark_counts=0.0)
        return ["analyze", "run.npz", *flag]
    return make


CASES.update({
    "dark-counts-nan": (_bad_flag("--dark-counts", "nan"), 2, "--dark-counts"),
    "dark-counts-empty": (_bad_flag("--dark-counts", ","), 2, "--dark-counts"),
    "fs-hz-zero": (_bad_flag("--fs-hz", "0"), 2, "--fs-hz"),
    "la-mm-negative": (_bad_flag("--la-mm", "-1"), 2, "--la-mm"),
    "probe-x-nan": (_bad_flag("--probe-x-m", "0.06,nan"), 2, "--probe-x-m"),
})


@pytest.mark.parametrize("name", sorted(CASES))
def test_a_hostile_input_is_one_line_and_loses_nothing(name, tmp_path):
    make, status, words = CASES[name]
    args = make(tmp_path)
    before = _digest(sorted(tmp_path.iterdir()))
    out = _granchute(*args, cwd=tmp_path)
    assert out.returncode == status, out.stderr
    assert "Traceback" not in out.stderr
    last = out.stderr.strip().splitlines()[-1]
    assert words in last and "internal error" not in last, out.stderr
    assert status == 2 or len(out.stderr.strip().splitlines()) == 1, out.stderr  # usage errors add the usage
    assert _digest(sorted(p for p in tmp_path.iterdir() if p in before)) == before  # inputs intact
    assert not (tmp_path / "out.npz").exists()


def test_an_unplanned_exception_is_one_line_with_the_way_to_the_traceback(monkeypatch, capsys):
    """Whatever escapes the planned errors is still one line, exit 1, and says how to see the traceback."""
    from granchute import cli
    from granchute.cli import Command

    def add(p):
        return None

    def boom(args):
        raise TypeError("an unplanned failure")

    monkeypatch.setattr(cli, "COMMANDS", [*cli.COMMANDS, Command("boom", "fails", add, boom)])
    assert cli.main(["boom"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "internal error (TypeError: an unplanned failure)" in err[0] and "--debug" in err[0]
    with pytest.raises(TypeError):
        cli.main(["boom", "--debug"])


def test_an_nptdms_message_on_a_readable_file_is_one_warning_naming_the_file(tmp_path):
    """npTDMS logs through its own console handler and propagates too: granchute shows each message once."""
    nptdms = pytest.importorskip("nptdms", reason="TDMS files need npTDMS: pip install 'granchute[io]'")
    props = {"wf_increment": 1 / FS, "NI_Number_Of_Scales": 1, "NI_Scale[0]_Scale_Type": "Bogus"}
    chans = [nptdms.ChannelObject("g", name, (2000 * y).astype(np.int16), properties={**props, "x_m": x})
             for name, y, x in (("p0", A, 0.06), ("p1", B, 0.16))]
    with nptdms.TdmsWriter(tmp_path / "run.tdms") as w:
        w.write_segment([nptdms.RootObject(), nptdms.GroupObject("g"), *chans])
    out = _granchute("analyze", "run.tdms", "--dark-counts", "0", "--forcing-hz", "3", "--json", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    lines = [ln for ln in out.stderr.splitlines() if "Bogus" in ln]
    assert lines == ["warning: run.tdms: npTDMS: Unsupported scale type: Bogus"], out.stderr


def test_nptdms_logs_as_usual_outside_granchute_reads(tmp_path, caplog):
    pytest.importorskip("nptdms", reason="TDMS files need npTDMS: pip install 'granchute[io]'")
    import logging

    from granchute.recording._tdms import _read_notes

    with pytest.warns(Warning, match="x.tdms: npTDMS: inside"), _read_notes("x.tdms"):
        logging.getLogger("nptdms.reader").warning("inside")
    with caplog.at_level(logging.WARNING, logger="nptdms.reader"):
        logging.getLogger("nptdms.reader").warning("outside")
    assert "outside" in caplog.text and "inside" not in caplog.text
