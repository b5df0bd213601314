"""Score :func:`tests.labsynth.reference.reference_count` against the corpus's planted counts.

Run ``python -m tests.labsynth.reference_eval [--seeds N]``. Over every case of
:data:`tests.labsynth.corpus.CASES` with natural noise, for the probe pairs (0, p), it prints the true
and the reference cycles, the error and whether the reference is confident; then the number of
confident entries, of confident-but-wrong ones (|error| > 0.5 cycle) and the RMS pull of the
confident ones. With ``--seeds N`` the far cases are rerun with N further seeds each.

The forcing frequency is the truth's ``apparent_f0_hz`` when the case gives it, else the peak of the
upstream spectrum refined by a lock-in. Samples at the ADC limits (or, without the range, on a
plateau at a channel's maximum or minimum) are left out.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

from tests.labsynth import corpus
from tests.labsynth.reference import reference_count

LINES_HZ = (100.0, 200.0)


def _estimate_f0(y: np.ndarray, fs: float) -> float:
    """Forcing frequency: the largest spectral peak in 0.5-30 Hz, refined by maximising a lock-in."""
    n = y.size
    w = np.hanning(n)
    spec = np.abs(np.fft.rfft((y - y.mean()) * w))
    freq = np.fft.rfftfreq(n, 1.0 / fs)
    band = (freq > 0.5) & (freq < 30.0)
    f_pk = freq[band][np.argmax(spec[band])]
    t = np.arange(n) / fs
    fine = np.linspace(f_pk - 1.5 * fs / n, f_pk + 1.5 * fs / n, 301)
    yc = (y - y.mean()) * w
    power = [abs(np.sum(yc * np.exp(-2j * np.pi * f * t))) for f in fine]
    return float(fine[int(np.argmax(power))])


def _valid(rec: dict, case: corpus.Case) -> np.ndarray:
    """Usable samples: not at the ADC limits (or a clipping plateau) and above dark."""
    raw = np.asarray(rec["intensity"])
    valid = np.ones(raw.shape, bool)
    for p in range(raw.shape[0]):
        row = raw[p]
        if case.give_adc_range:
            valid[p] &= (row > rec["adc_min"]) & (row < rec["adc_max"])
        for level in (row.max(), row.min()):
            at = row == level
            if at.mean() > 1e-3:                   # a plateau: clipped
                valid[p] &= ~at
    return valid


def _thickness(rec: dict) -> tuple[np.ndarray, np.ndarray]:
    truth = rec["truth"]
    light = np.asarray(rec["intensity"], dtype=float) - np.asarray(truth["dark"], dtype=float)[:, None]
    ok = light > 0
    dh = -truth["la_m"] * np.log(np.where(ok, light, 1.0))
    return dh, ok


def evaluate_case(case: corpus.Case, *, verbose: bool = True) -> list[dict]:
    """Run the reference on the pairs (0, p) of one case; one row per (p, harmonic)."""
    rec = corpus.build(case)
    truth = rec["truth"]
    dh, ok = _thickness(rec)
    valid = _valid(rec, case) & ok
    fs = rec["fs_hz"]
    f0 = truth["apparent_f0_hz"] if case.give_forcing else _estimate_f0(dh[0], fs)
    n_h = len(truth["sigma_per_m"])
    harmonics = [f0 * (k + 1) for k in range(n_h)]
    x = rec["probe_x_m"]
    rows = []
    for p in range(1, len(x)):
        dx = float(x[p] - x[0])
        res = reference_count(dh[0], dh[p], fs, f0_hz=f0, harmonics_hz=harmonics, dx_m=dx, lines_hz=LINES_HZ,
                              valid0=valid[0], validp=valid[p])
        for k, r in enumerate(res):
            true_c = truth["wavenumber_per_m"][k] * dx / (2 * np.pi)
            ref_c = None if r.phase_delay_rad is None else r.phase_delay_rad / (2 * np.pi)
            err_c = None if ref_c is None else ref_c - true_c
            pull = None if err_c is None else err_c * 2 * np.pi / r.err_rad
            snap_err = None if r.cycles is None else r.cycles - true_c
            row = {"case": case.name, "p": p, "k": k + 1, "true": true_c, "ref": ref_c, "err": err_c,
                   "sig": None if r.err_rad is None else r.err_rad / (2 * np.pi), "pull": pull,
                   "snap_err": snap_err, "confident": r.confident}
            rows.append(row)
            if verbose:
                print(_fmt(row))
    return rows


def _fmt(row: dict) -> str:
    def num(v, w=8, d=3):
        return f"{'-':>{w}}" if v is None else f"{v:{w}.{d}f}"
    return (f"{row['case']:<36} {row['p']:>2} {row['k']:>2} {num(row['true'])} {num(row['ref'])} {num(row['err'])}"
            f" {num(row['sig'])} {num(row['pull'], 7, 2)} {num(row['snap_err'], 7, 2)}"
            f" {'yes' if row['confident'] else 'no':>4}")


def summarise(rows: list[dict], label: str) -> dict:
    """Counts of confident and confident-but-wrong entries and the RMS pull of the confident ones."""
    conf = [r for r in rows if r["confident"]]
    wrong = [r for r in conf if abs(r["err"]) > 0.5 or abs(r["snap_err"]) > 0.5]
    pulls = np.array([r["pull"] for r in conf])
    all_pulls = np.array([r["pull"] for r in rows if r["pull"] is not None and abs(r["err"]) < 0.5])
    rms = float(np.sqrt(np.mean(pulls**2))) if pulls.size else float("nan")
    rms_all = float(np.sqrt(np.mean(all_pulls**2))) if all_pulls.size else float("nan")
    print(f"[{label}] entries {len(rows)}, confident {len(conf)}, confident-but-wrong {len(wrong)}, "
          f"RMS pull (confident) {rms:.2f}, RMS pull (all with |err|<0.5) {rms_all:.2f}")
    for r in wrong:
        print("   WRONG:", _fmt(r))
    return {"n": len(rows), "confident": len(conf), "wrong": len(wrong), "rms_pull": rms}


def main(argv: list[str] | None = None) -> None:
    """Score the corpus (and, with ``--seeds``, extra seeds of the far cases)."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=0, help="extra seeds per far case")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    print(f"{'case':<36} {'p':>2} {'k':>2} {'true':>8} {'ref':>8} {'err':>8} {'sig':>8} {'pull':>7} {'snap':>7} conf")
    cases = [c for c in corpus.CASES if c.gen.get("natural_noise_m", 5e-6) > 0]
    rows = []
    for case in cases:
        rows += evaluate_case(case)
    summary = summarise(rows, "corpus")
    print("confident entries:", ", ".join(f"({r['case']}, {r['p']}, {r['k']})" for r in rows if r["confident"]))
    if args.seeds:
        extra = []
        far = [c for c in cases if c.name.startswith("far")]
        for case in far:
            for s in range(args.seeds):
                alt = dataclasses.replace(case, name=f"{case.name}@s{1000 + s}",
                                          gen={**case.gen, "seed": 1000 + 97 * case.gen["seed"] + s})
                extra += evaluate_case(alt, verbose=False)
        summarise(extra, f"far cases, {args.seeds} extra seeds each")
    print(f"elapsed {time.perf_counter() - t0:.1f} s; summary {summary}")


if __name__ == "__main__":
    main()
