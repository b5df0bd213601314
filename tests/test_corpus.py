"""The cycle counts and errors of granchute.dispersion on a corpus of lab-like recordings that
granchute has never seen (tests/labsynth/corpus.py, from the independent generator).

Asserted over the whole corpus:

- no wrong cycle count is reported as resolved (every pair entry with a phase velocity has the
  planted number of cycles between its probes);
- v_phi is resolved wherever the independent reference below resolves it from the same data;
- sigma and v_phi lie within 4 of their reported errors of the planted values;
- the reported errors are not more than 2x too large: the RMS pull over the corpus is >= 0.5.

The independent reference is :func:`tests.labsynth.reference.reference_count`, written from a
description of the problem without reading granchute's estimator: a piecewise-linear delay τ(f)
fitted to the cross-spectral phases with the lamp's zero-delay part subtracted, checked on the even
and odd bins, on both halves of the record and by a likelihood-ratio test against the neighbouring
counts. An entry counts as resolved by it when it says it is confident; it takes nothing from the
truth but the forcing frequency where the lab gives it.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest

from granchute import dispersion
from granchute.recording import Recording
from tests.labsynth import reference_eval
from tests.labsynth.corpus import CASES, Case, build


def _recording(case: Case, rec: dict) -> Recording:
    t = rec["truth"]
    kw = {}
    if case.give_adc_range:
        kw = {"adc_min_counts": rec["adc_min"], "adc_max_counts": rec["adc_max"]}
    return Recording(intensity=rec["intensity"], fs_hz=rec["fs_hz"], probe_x_m=rec["probe_x_m"], la_m=t["la_m"],
                     forcing_hz=t["f0_hz"] if case.give_forcing else None, dark_counts=t["dark"],
                     source=case.name, **kw)


def _reference(case: Case, rec: dict) -> dict[tuple[int, int], bool]:
    """{(probe p, harmonic k): whether the independent reference is confident} for the pairs (0, p)."""
    if case.gen.get("natural_noise_m", 5e-6) == 0:
        return {}
    return {(r["p"], r["k"] - 1): bool(r["confident"]) for r in reference_eval.evaluate_case(case, verbose=False)}


def _analyse(case: Case):
    rec = build(case)
    rec["natural_noise_m"] = case.gen.get("natural_noise_m", 5e-6)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tab = dispersion.analyze_recording(_recording(case, rec), speed_guess_m_s=case.speed_guess_m_s,
                                           speed_guess_rel_err=case.speed_guess_rel_err)
    return rec, tab


def corpus_rows(*, reference: bool = True) -> list[dict]:
    """One row per (case, entry): truth, reported, pulls, and whether the reference resolves it
    (``reference=False``: not asked)."""
    rows = []
    for case in CASES:
        rec, tab = _analyse(case)
        ref = _reference(case, rec) if reference else {}
        t = rec["truth"]
        x = rec["probe_x_m"]
        for e in tab.entries:
            k = e.harmonic - 1
            if k >= t["sigma_per_m"].size:
                continue
            i, j = e.probe_indices[0], e.probe_indices[-1]
            true_dphi = t["wavenumber_per_m"][k] * (x[j] - x[i])
            row = {"case": case.name, "k": e.harmonic, "probes": "-".join(map(str, e.probe_indices)),
                   "method": e.method, "sigma_true": t["sigma_per_m"][k], "sigma": e.sigma_per_m,
                   "sigma_err": e.sigma_err_per_m, "v_true": t["phase_velocity_m_s"][k], "v": e.phase_velocity_m_s,
                   "v_err": e.phase_velocity_err_m_s, "res": e.cycle_resolution, "margin": e.cycle_margin,
                   "true_cycles": true_dphi / (2 * np.pi), "wrong": False, "ref": False}
            if e.method == "pair" and e.delta_phase_rad is not None:
                row["wrong"] = abs(e.delta_phase_rad - true_dphi) > math.pi
            if e.method == "pair" and i == 0:
                row["ref"] = ref.get((j, k), False)
            row["sigma_pull"] = (e.sigma_per_m - row["sigma_true"]) / e.sigma_err_per_m if e.sigma_err_per_m else None
            row["v_pull"] = (e.phase_velocity_m_s - row["v_true"]) / e.phase_velocity_err_m_s if (
                e.phase_velocity_m_s is not None and e.phase_velocity_err_m_s) else None
            rows.append(row)
    return rows


def print_table(rows: list[dict]) -> None:
    def f(v, spec):
        return "-" if v is None else format(v, spec)

    print(f"{'case':34} {'k':>2} {'probes':>9} {'sig_true':>8} {'sigma':>8} {'pull':>6} {'v_true':>7} "
          f"{'v_phi':>8} {'pull':>6} {'cycles':>6} {'ref':>3}  cycle_resolution")
    for r in rows:
        print(f"{r['case']:34} {r['k']:>2} {r['probes']:>9} {r['sigma_true']:8.3f} {f(r['sigma'], '8.3f')} "
              f"{f(r['sigma_pull'], '6.2f')} {r['v_true']:7.4f} {f(r['v'], '8.4f')} {f(r['v_pull'], '6.2f')} "
              f"{r['true_cycles']:6.2f} {'yes' if r['ref'] else '':>3}  {r['res'] or 'unresolved'}"
              f"{' WRONG' if r['wrong'] else ''}")


def print_summary(rows: list[dict]) -> None:
    """One row per recording: its fundamental over the widest pair (truth, reported, pulls, resolution),
    and over all its entries the number resolved, wrong, and the largest |pull|."""
    def f(v, spec):
        return "-" if v is None else format(v, spec)

    print(f"{'case':34} {'sig_true':>8} {'sigma':>8} {'pull':>6} {'v_true':>6} {'v_phi':>8} {'pull':>6} "
          f"{'resolved':>8} {'wrong':>5} {'max|pull|':>9}  cycle_resolution (fundamental, widest pair)")
    for case in dict.fromkeys(r["case"] for r in rows):
        rs = [r for r in rows if r["case"] == case]
        pairs = [r for r in rs if r["method"] == "pair" and r["k"] == 1 and r["probes"].startswith("0-")]
        r = max(pairs, key=lambda q: q["true_cycles"])
        pulls = [abs(q[c]) for q in rs for c in ("sigma_pull", "v_pull") if q[c] is not None]
        n_res = sum(q["v"] is not None for q in rs)
        print(f"{case:34} {r['sigma_true']:8.3f} {f(r['sigma'], '8.3f')} {f(r['sigma_pull'], '6.2f')} "
              f"{r['v_true']:6.3f} {f(r['v'], '8.4f')} {f(r['v_pull'], '6.2f')} {n_res:>4}/{len(rs):<3} "
              f"{sum(q['wrong'] for q in rs):>5} {max(pulls):9.2f}  {r['res'] or 'unresolved'}")


@pytest.fixture(scope="module")
def rows():
    out = corpus_rows()
    print_table(out)
    print_summary(out)
    return out


def test_the_corpus_is_what_the_issue_asks_for():
    assert len(CASES) >= 30
    n_probes = {len(c.gen["probe_x_m"]) for c in CASES}
    assert {2, 3, 4, 5} <= n_probes
    assert min(c.gen["duration_s"] for c in CASES) <= 3 and max(c.gen["duration_s"] for c in CASES) >= 60


def test_no_wrong_cycle_count_is_reported_as_resolved(rows):
    wrong = [(r["case"], r["k"], r["probes"], r["res"]) for r in rows if r["wrong"]]
    assert wrong == []


def test_v_phi_is_resolved_wherever_the_reference_resolves_it(rows):
    ref = [r for r in rows if r["ref"]]
    assert len(ref) >= 60
    missed = {(r["case"], r["k"], r["probes"]) for r in ref if r["v"] is None}
    assert missed == set()


def test_sigma_and_v_phi_lie_within_4_errors(rows):
    far = [(r["case"], r["k"], r["probes"], "sigma", round(r["sigma_pull"], 2)) for r in rows
           if r["sigma_pull"] is not None and abs(r["sigma_pull"]) > 4]
    far += [(r["case"], r["k"], r["probes"], "v", round(r["v_pull"], 2)) for r in rows
            if r["v_pull"] is not None and abs(r["v_pull"]) > 4]
    assert far == []


def test_errors_are_not_more_than_twice_too_large(rows):
    pulls = [r["sigma_pull"] for r in rows if r["sigma_pull"] is not None]
    pulls += [r["v_pull"] for r in rows if r["v_pull"] is not None]
    assert len(pulls) > 100
    assert math.sqrt(np.mean(np.square(pulls))) >= 0.5


def test_a_long_record_resolves_the_third_harmonic_of_a_far_pair():
    """60 s over 60 cm resolves more of τ(f) than a straight delay follows: the third harmonic's fit
    takes the curved delay (seed set 1) or the spline through the harmonics (2 and 3); with the
    spline left out, or a curved model taken only when it halves the misfit, this fails."""
    base = next(c for c in CASES if c.name == "far60-60s")
    for s in (1, 2, 3):
        case = dataclasses.replace(base, gen={**base.gen, "seed": base.gen["seed"] + 1000 * s})
        rec, tab = _analyse(case)
        t, x = rec["truth"], rec["probe_x_m"]
        e = next(e for e in tab.entries if e.method == "pair" and e.harmonic == 3)
        assert e.phase_velocity_m_s is not None, (s, tab.warnings)
        assert abs(e.delta_phase_rad - t["wavenumber_per_m"][2] * (x[-1] - x[0])) < math.pi
        assert abs(e.phase_velocity_m_s - t["phase_velocity_m_s"][2]) < 4 * e.phase_velocity_err_m_s


@pytest.mark.parametrize(("name", "seed_set"), [("far60-dispersive", 40), ("far60-3s", 63), ("far60-3s", 64)])
def test_records_that_gave_wrong_counts_give_none(name, seed_set):
    """Reseeded records on which earlier code reported wrong counts as resolved (90 seed sets): a
    strongly dispersive flow over 6 s, whose straight fitted delay was 1.9 cycles off with a
    0.04-cycle error while a delay bending between the harmonics fits another count better; and 3 s
    records, whose refused fit fell back on the integrated phase of a wrong bulk delay."""
    base = next(c for c in CASES if c.name == name)
    case = dataclasses.replace(base, gen={**base.gen, "seed": base.gen["seed"] + 1000 * seed_set})
    rec, tab = _analyse(case)
    t, x = rec["truth"], rec["probe_x_m"]
    for e in tab.entries:
        if e.method == "pair" and e.delta_phase_rad is not None and e.harmonic <= t["sigma_per_m"].size:
            assert abs(e.delta_phase_rad - t["wavenumber_per_m"][e.harmonic - 1] * (x[-1] - x[0])) < math.pi, e


@pytest.mark.parametrize("seed_set", [35, 40])
def test_the_count_check_holds_on_the_other_end_of_the_overlap(seed_set, monkeypatch):
    """The delay fit keeps the first fast-length part of the overlap (1.6 % shorter on average);
    fitted on its last part instead (another draw of the same bins), a strongly dispersive record
    must still give no wrong count. The check before the line's counts were compared (one start, a
    least-squares refit) reported set 40's second harmonic 2 cycles off on the first part, though
    it gave no wrong count in 90 sets on the whole uncut overlap."""
    from granchute.dispersion import _cycles
    from granchute.fft import fast_length_below

    fit = _cycles.fit_phase_delay

    def last_part(a, b, fs, **kw):
        lag = max(0, round(kw["delay_s"] * fs))
        m = lag + fast_length_below(a.size - lag) if lag < a.size else a.size
        return fit(a[a.size - m:], b[b.size - m:], fs, **kw)

    monkeypatch.setattr(_cycles, "fit_phase_delay", last_part)
    base = next(c for c in CASES if c.name == "far60-dispersive")
    case = dataclasses.replace(base, gen={**base.gen, "seed": base.gen["seed"] + 1000 * seed_set})
    rec, tab = _analyse(case)
    t, x = rec["truth"], rec["probe_x_m"]
    for e in tab.entries:
        if e.method == "pair" and e.delta_phase_rad is not None:
            assert abs(e.delta_phase_rad - t["wavenumber_per_m"][e.harmonic - 1] * (x[-1] - x[0])) < math.pi, e
