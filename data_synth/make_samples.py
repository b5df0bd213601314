"""Write the README's sample recordings: glass beads at 29° and sand at 35°, with a planted answer.

Usage::

    python data_synth/make_samples.py OUTDIR [--duration-s 10] [--format npz|csv|tdms|mat|h5]

Writes ``OUTDIR/glass-beads-29deg.<fmt>`` (F = 1.02, forcing 3 Hz) and ``OUTDIR/sand-35deg.<fmt>``
(F = 1.0, forcing 4 Hz): three probes at x = 0.06, 0.16, 0.66 m, 100 kHz int16 counts through the
detector model, three harmonics of the forcing and broadband natural noise, planted with
granchute's viscous theory curve (``truth_json`` holds it). The files are generated, not
committed: 10 s is 6 MB per file as .npz. About a second per file.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from data_synth.planted import planted_from_theory
from granchute.recording import write_recording

SAMPLES = {
    "glass-beads-29deg": {"material": "glass-beads", "theta_deg": 29.0, "froude": 1.02, "f0_hz": 3.0, "seed": 29},
    "sand-35deg": {"material": "sand", "theta_deg": 35.0, "froude": 1.0, "f0_hz": 4.0, "seed": 35},
}


def make_samples(outdir: str | Path, *, duration_s: float = 10.0, fmt: str = "npz") -> list[Path]:
    """Write the sample recordings into ``outdir``; returns their paths."""
    out = Path(outdir)
    paths = []
    for name, p in SAMPLES.items():
        rec = planted_from_theory(material=p["material"], theta_deg=p["theta_deg"], froude=p["froude"],
                                  f0_hz=p["f0_hz"], amplitude_mm=0.05, n_harmonics=3, noise_mm=0.01,
                                  probe_x_m=(0.06, 0.16, 0.66), duration_s=duration_s, seed=p["seed"])
        paths.append(write_recording(rec, out / f"{name}.{fmt.lstrip('.')}"))
    return paths


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("outdir")
    ap.add_argument("--duration-s", type=float, default=10.0)
    ap.add_argument("--format", default="npz", choices=["npz", "csv", "tdms", "mat", "h5"])
    args = ap.parse_args(argv)
    for path in make_samples(args.outdir, duration_s=args.duration_s, fmt=args.format):
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
