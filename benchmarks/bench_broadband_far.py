"""Cycle counts of the far pairs from broadband natural noise, on records whose noise is not circular.

The corpus generator (tests/labsynth/generator.py) makes its natural noise on the record's own
FFT grid, so that the downstream probe sees the record's end wrapped around: the full-record
cross-spectrum is then exact, which no lab record offers. Here every far-pair case of the corpus is
generated 1.5x longer and its middle cropped to the nominal length (the noise entering and leaving
during the delay is then real), and analysed with granchute. Per case: the harmonics resolved,
the wrong counts (must be 0), and the pulls (v_phi - truth) / error of the resolved ones.

Usage::

    PYTHONPATH=$PWD python benchmarks/bench_broadband_far.py [--circular]
"""

from __future__ import annotations

import sys
import warnings

import numpy as np

from granchute import dispersion
from tests.labsynth.corpus import CASES
from tests.labsynth.generator import lab_recording
from tests.test_corpus import _recording


def _cropped(case):
    g = dict(case.gen)
    T = g["duration_s"]
    if "--circular" in sys.argv:
        return lab_recording(**g)
    g["duration_s"] = 1.5 * T
    rec = lab_recording(**g)
    n0 = int(0.25 * T * g["fs_hz"])
    rec["intensity"] = rec["intensity"][:, n0:n0 + round(T * g["fs_hz"])]
    return rec


def main() -> int:
    n_res = n_all = n_wrong = 0
    pulls = []
    for case in CASES:
        if not case.name.startswith("far"):
            continue
        rec = _cropped(case)
        t, x = rec["truth"], rec["probe_x_m"]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            tab = dispersion.analyze_recording(_recording(case, rec))
        cells = []
        for e in tab.entries:
            k = e.harmonic - 1
            if k >= t["sigma_per_m"].size or e.method != "pair":
                continue
            n_all += 1
            true_dphi = t["wavenumber_per_m"][k] * (x[e.probe_indices[-1]] - x[e.probe_indices[0]])
            if e.phase_velocity_m_s is None:
                cells.append(f"k{e.harmonic}: -")
                continue
            n_res += 1
            wrong = abs(e.delta_phase_rad - true_dphi) > np.pi
            n_wrong += wrong
            pull = (e.phase_velocity_m_s - t["phase_velocity_m_s"][k]) / e.phase_velocity_err_m_s
            pulls.append(pull)
            cells.append(f"k{e.harmonic}: {e.cycle_resolution} m={e.cycle_margin:.2f} pull={pull:+.2f}"
                         + (" WRONG" if wrong else ""))
        print(f"{case.name:26s} " + " | ".join(cells))
    print(f"resolved {n_res}/{n_all}, wrong {n_wrong}, max |pull| {max(map(abs, pulls), default=0):.2f}, "
          f"rms pull {np.sqrt(np.mean(np.square(pulls))) if pulls else 0:.2f}")
    return 1 if n_wrong else 0


if __name__ == "__main__":
    raise SystemExit(main())
