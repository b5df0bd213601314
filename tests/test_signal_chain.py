"""granchute.signal: counts → δh, harmonic extraction at the Cramér–Rao bound, extremes, log bias.

Reference values: docs/signal.md (Cramér–Rao bounds var(Â) = 2s²/N, var(φ̂) = 2s²/(N A²); the
additive-noise log bias ≈ +r² on the fundamental's amplitude, +1.2 % at r = 0.1; block averaging
divides it by the block length).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import warnings
from dataclasses import replace

import numpy as np
import pytest

from granchute import dispersion, signal
from granchute.errors import DataQualityWarning, OptionError, RecordingError

RNG = np.random.default_rng(20030521)


def _harm(t, amps, phis, f0):
    return sum(a * np.cos(2 * np.pi * (k + 1) * f0 * t - p) for k, (a, p) in enumerate(zip(amps, phis, strict=True)))


# ------------------------------------------------------------------ Monte Carlo against the CRB
def test_monte_carlo_lsq_at_cramer_rao_bound_10_37_cycles():
    n_trials, N, fs = 2000, 2000, 1000.0
    f0 = 10.37 * fs / N  # 10.37 cycles: no FFT bin falls on the harmonics
    s, A, phi = 0.2, 1.0, 0.7
    t = np.arange(N) / fs
    clean = _harm(t, [A, 0.4, 0.2], [phi, -1.0, 2.0], f0)
    Y = clean + RNG.normal(0, s, size=(n_trials, N))
    H = signal.extract_harmonics(Y, fs, f0, harmonics=3)
    crb_a = 2 * s**2 / N
    crb_p = 2 * s**2 / (N * A**2)
    va = np.var(H.amplitude[:, 0])
    vp = np.var(H.phase_rad[:, 0] - phi)
    db_a, db_p = 10 * math.log10(va / crb_a), 10 * math.log10(vp / crb_p)
    assert abs(db_a) < 0.5, db_a
    assert abs(db_p) < 0.5, db_p
    # unbiased, and the reported 1σ errors match the spread (calibrated at the CRB)
    assert abs(np.mean(H.amplitude[:, 0]) - A) < 4 * math.sqrt(crb_a / n_trials) + 1e-4
    assert np.median(H.amplitude_err[:, 0]) == pytest.approx(math.sqrt(va), rel=0.06)
    cover = np.mean(np.abs(H.amplitude[:, 0] - A) < H.amplitude_err[:, 0])
    assert 0.65 <= cover <= 0.71


def test_monte_carlo_fft_nearest_bin_is_biased_at_10_37_cycles():
    """The plain nearest-bin estimate on a non-integer number of cycles is bias-dominated."""
    N, fs = 2000, 1000.0
    f0 = 10.37 * fs / N
    t = np.arange(N) / fs
    y = np.cos(2 * np.pi * f0 * t - 0.7)
    X = np.fft.rfft(y)
    a_nb = 2 * abs(X[round(f0 * N / fs)]) / N
    assert abs(a_nb - 1) > 0.05  # 10 % scalloping loss
    H = signal.extract_harmonics(y, fs, f0, harmonics=1)
    assert H.amplitude[0, 0] == pytest.approx(1.0, abs=1e-9)
    assert H.phase_rad[0, 0] == pytest.approx(0.7, abs=1e-9)
    Hf = signal.extract_harmonics(y, fs, f0, harmonics=1, method="fft")  # resampled onto whole cycles
    assert Hf.amplitude[0, 0] == pytest.approx(1.0, abs=2e-3)


def _pair_rows(H, i, j):
    return _rows(H, [i, j])


def _rows(H, sl):
    return replace(H, complex_amplitude=H.complex_amplitude[sl], amplitude=H.amplitude[sl],
                   phase_rad=H.phase_rad[sl], amplitude_err=H.amplitude_err[sl], phase_err_rad=H.phase_err_rad[sl],
                   cov=H.cov[sl], per_cycle=H.per_cycle[sl], noise_psd=H.noise_psd[sl],
                   scatter_ratio=H.scatter_ratio[sl], error_source=H.error_source[sl])


def test_monte_carlo_sigma_and_phase_velocity_errors_are_calibrated():
    n_trials, N, fs = 2000, 2000, 1000.0
    f0 = 10.37 * fs / N
    dx, sig, v = 0.1, 2.0, 0.45
    t = np.arange(N) / fs
    a1, a2 = 0.3, 0.3 * math.exp(sig * dx)
    dphi = 2 * np.pi * f0 * dx / v
    s = 0.05
    Y1 = a1 * np.cos(2 * np.pi * f0 * t - 0.3) + RNG.normal(0, s, (n_trials, N))
    Y2 = a2 * np.cos(2 * np.pi * f0 * t - 0.3 - dphi) + RNG.normal(0, s, (n_trials, N))
    H = signal.extract_harmonics(np.vstack([Y1, Y2]), fs, f0, harmonics=1)
    zs, zv = [], []
    for k in range(n_trials):
        tab = dispersion.dispersion_from_probes(_pair_rows(H, k, n_trials + k), [0.5, 0.5 + dx], speed_guess_m_s=v,
                                               speed_guess_rel_err=0.0)  # an exact guess: no widening
        e = tab.entries[0]
        zs.append((e.sigma_per_m - sig) / e.sigma_err_per_m)
        zv.append((e.phase_velocity_m_s - v) / e.phase_velocity_err_m_s)
    cs, cv = np.mean(np.abs(zs) < 1), np.mean(np.abs(zv) < 1)
    assert 0.65 <= cs <= 0.71, cs
    assert 0.65 <= cv <= 0.71, cv


@pytest.mark.parametrize("noise", ["independent", "propagating"])
def test_monte_carlo_pair_and_fit_errors_calibrated_with_correlated_probe_noise(noise):
    """2000 trials, 3 probes (0.06, 0.10, 0.66 m): 1σ intervals of σ and v_φ cover the truth in
    68 % ± 3 % of trials, for every pair and the fit, both with independent detector noise and with
    broadband natural noise propagating from probe to probe (which the independent formula
    over-estimates 3–10×: the common error cancels in the ratio c_j/c_i)."""
    from tests._chain_synth import propagating_trials, sigma, v_phi

    n_trials, fs, f0, x = 2000, 200.0, 3.37, (0.06, 0.10, 0.66)
    nat, det = (0.0, 3e-5) if noise == "independent" else (3e-5, 3e-6)
    Y = propagating_trials(n_trials, x, fs=fs, f0=f0, natural_rms=nat, detector_rms=det, seed=5)
    n = Y.shape[-1]
    H = signal.extract_harmonics(Y.reshape(-1, n), fs, f0, harmonics=1, drift_degree=1)
    z: dict[tuple[int, ...], list[tuple[float, float]]] = {}
    naive = []
    for k in range(n_trials):
        rows = _rows(H, [3 * k, 3 * k + 1, 3 * k + 2])
        tab = dispersion.dispersion_from_probes(rows, x, dh=Y[k], fs_hz=fs, speed_guess_m_s=float(v_phi(f0)),
                                               speed_guess_rel_err=0.0, broadband=False)
        for e in tab.entries:
            z.setdefault(e.probe_indices, []).append(((e.sigma_per_m - sigma(f0)) / e.sigma_err_per_m,
                                                      (e.phase_velocity_m_s - v_phi(f0)) / e.phase_velocity_err_m_s))
        e01 = tab.entries[0]
        naive.append((e01.sigma_per_m - sigma(f0)) / (math.hypot(*(rows.amplitude_err[:2, 0] / rows.amplitude[:2, 0]))
                                                      / 0.04))
    assert set(z) == {(0, 1), (0, 2), (1, 2), (0, 1, 2)}
    for key, v in z.items():
        cover = np.mean(np.abs(np.array(v)) < 1, axis=0)
        assert np.all((0.65 <= cover) & (cover <= 0.71)), (key, cover)
    naive_rms = float(np.sqrt(np.mean(np.square(naive))))
    if noise == "propagating":
        assert naive_rms < 0.3  # the independent formula is far too pessimistic for the close pair
    else:
        assert 0.9 < naive_rms < 1.1


# ------------------------------------------------------------------ counts → δh
def test_counts_to_dh_inverts_beer_lambert_with_dark_offset():
    fs, n, la = 10000.0, 100000, 3.7e-3
    t = np.arange(n) / fs
    dh = 2e-4 * np.cos(2 * np.pi * 7.0 * t)
    counts = np.round(300 + 15000 * np.exp(-dh / la)).astype(np.int16)[None, :]
    d = signal.counts_to_dh(counts, fs, la_m=la, dark_counts=300, block=1)
    assert d.dh.dtype == np.float32
    assert np.max(np.abs(d.dh[0] - (dh - dh.mean()))) < 1e-6  # quantisation: la * 0.5/15000 = 1.2e-7 m
    # without the dark offset the amplitude is wrong by the dark fraction
    wrong = signal.counts_to_dh(counts, fs, la_m=la, block=1)
    assert abs(np.ptp(wrong.dh) / np.ptp(d.dh) - 1) > 0.015


def test_block_mean_gain_and_delay_are_corrected():
    fs, n = 10000.0, 200000
    t = np.arange(n) / fs
    f0 = 23.3
    x = 0.05 * np.cos(2 * np.pi * f0 * t - 0.4) + 0.03 * np.cos(2 * np.pi * 8 * f0 * t - 1.1)
    counts = (20000 * np.exp(-x))[None, :]
    ref = signal.extract_harmonics(signal.counts_to_dh(counts, fs, block=1), f0_hz=f0, harmonics=8)
    d20 = signal.counts_to_dh(counts, fs, block=20)
    assert d20.fs_hz == 500.0 and d20.block == 20
    h50 = signal.extract_harmonics(d20, f0_hz=f0, harmonics=8)
    gain = signal.block_response(8 * f0, 20, fs)
    assert 1 - gain > 0.2  # the uncorrected amplitude would be 21 % low at 186 Hz
    np.testing.assert_allclose(h50.amplitude[0, [0, 7]], ref.amplitude[0, [0, 7]], rtol=2e-4)
    np.testing.assert_allclose(h50.phase_rad[0, [0, 7]], ref.phase_rad[0, [0, 7]], atol=2e-4)


def test_chunked_iterable_equals_array_and_memmap(tmp_path):
    fs = 5000.0
    c = (1000 + 500 * np.sin(np.arange(3 * 70001) * 0.01)).astype(np.int16).reshape(3, -1)
    a = signal.counts_to_dh(c, fs, block=7, chunk_samples=10000)
    b = signal.counts_to_dh((c[:, s:s + 3333] for s in range(0, c.shape[1], 3333)), fs, block=7)
    np.save(tmp_path / "c.npy", c)
    m = signal.counts_to_dh(np.load(tmp_path / "c.npy", mmap_mode="r"), fs, block=7, chunk_samples=4096)
    np.testing.assert_array_equal(a.dh, b.dh)
    np.testing.assert_array_equal(a.dh, m.dh)
    assert a.dh.shape == (3, 70001 // 7)



def test_cache_sized_pieces_and_integer_dark_test_match_the_float_path(monkeypatch):
    """Counts are converted in cache-sized pieces and tested against the dark level as integers:
    the same δh and masks as one float pass (a sample exactly at the dark level is non-positive)."""
    fs = 5000.0
    c = (1000 + 500 * np.sin(np.arange(2 * 50003) * 0.01)).astype(np.int16).reshape(2, -1)
    c[0, 777] = 200  # exactly at the dark level
    c[1, 4000:4013] = 150
    kw = dict(dark_counts=[200.0, 200.0], adc_max_counts=1499, block=7)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DataQualityWarning)
        ref = signal.counts_to_dh(c.astype(np.float64), fs, precision="float32", **kw)
        monkeypatch.setattr(signal._counts, "_SUB_SAMPLES", 7 * 64 * 3)
        small = signal.counts_to_dh(c, fs, chunk_samples=10000, **kw)
    np.testing.assert_array_equal(small.n_nonpositive, ref.n_nonpositive)
    np.testing.assert_array_equal(small.n_saturated, ref.n_saturated)
    assert small.n_nonpositive.tolist() == [1, 13]
    assert small.mask is not None and ref.mask is not None
    np.testing.assert_array_equal(small.mask, ref.mask)
    np.testing.assert_allclose(small.dh, ref.dh, rtol=0, atol=1e-6)


def test_blas_thread_count_is_restored():
    from granchute import _runtime

    def counts():
        return [lib["num_threads"] for lib in _runtime.blas_controller().info()]

    before = counts()
    with signal._single_thread_blas():
        assert all(n == 1 for n in counts())
        with signal._single_thread_blas():
            assert all(n == 1 for n in counts())
        assert all(n == 1 for n in counts())
    assert counts() == before


def test_dark_and_saturated_samples_are_masked_counted_and_harmless():
    fs, n, f0 = 5000.0, 100000, 4.1
    t = np.arange(n) / fs
    x = 0.1 * np.cos(2 * np.pi * f0 * t - 0.5)
    c = np.round(200 + 20000 * np.exp(-x)).astype(np.float64)
    c = np.vstack([c, c])
    c[0, 30000:30500] = 150  # a dark dropout below the dark level
    c[1, 60000:60400] = 32767  # saturated
    with pytest.warns(DataQualityWarning):
        d = signal.counts_to_dh(c.astype(np.int16), fs, dark_counts=200, adc_max_counts=32767, block=10)
    assert d.n_nonpositive.tolist() == [500, 0]
    assert d.n_saturated.tolist() == [0, 400]
    assert d.mask is not None and d.mask.sum() == 90
    H = signal.extract_harmonics(d, f0_hz=f0, harmonics=2)
    assert np.all(np.isfinite(H.amplitude)) and np.all(np.isfinite(H.amplitude_err))
    np.testing.assert_allclose(H.amplitude[:, 0], 0.1, rtol=2e-3)
    np.testing.assert_allclose(H.phase_rad[:, 0], 0.5, atol=2e-3)


def test_dead_channel_and_nonpositive_raise_with_the_way_out():
    c = np.full((2, 5000), 100, dtype=np.int16)
    c[0] += 1000
    with pytest.raises(RecordingError, match="probe 1 has no usable sample"):
        signal.counts_to_dh(c, 1000.0, dark_counts=100, block=1)
    with pytest.raises(RecordingError, match="dark"):
        signal.counts_to_dh(c, 1000.0, dark_counts=100, block=1, nonpositive="raise")


def test_nan_samples_refused_unless_masked():
    fs, f0 = 1000.0, 3.3
    t = np.arange(20000) / fs
    y = 0.2 * np.cos(2 * np.pi * f0 * t)
    y[500:520] = np.nan
    with pytest.raises(RecordingError, match="NaN"):
        signal.extract_harmonics(y, fs, f0, harmonics=2)
    H = signal.extract_harmonics(y, fs, f0, harmonics=2, mask=~np.isfinite(y))
    assert H.amplitude[0, 0] == pytest.approx(0.2, abs=1e-9)
    assert np.isnan(H.per_cycle[0]).any() and np.isfinite(H.per_cycle[0]).sum() > 0


def test_drift_does_not_leak_into_harmonics():
    fs, n, f0 = 2000.0, 41234, 3.71
    t = np.arange(n) / fs
    sig = _harm(t, [1e-4, 5e-5], [0.2, 1.0], f0)
    drift = 3e-4 * (t / t[-1]) + 2e-4 * (t / t[-1]) ** 2 - 1e-4 * (t / t[-1]) ** 3  # larger than the waves
    H0 = signal.extract_harmonics(sig, fs, f0, harmonics=2)
    H1 = signal.extract_harmonics(sig + drift, fs, f0, harmonics=2)
    np.testing.assert_allclose(H1.amplitude, H0.amplitude, rtol=1e-9)
    Hd = signal.extract_harmonics(sig + drift, fs, f0, harmonics=2, drift_degree=0)  # without the drift model
    assert np.max(np.abs(Hd.amplitude / H0.amplitude - 1)) > 1e-3


def test_scatter_inflates_errors_for_a_fluctuating_amplitude():
    fs, f0 = 1000.0, 5.0
    t = np.arange(40000) / fs
    amp = 1.0 + 0.2 * np.sin(2 * np.pi * 0.05 * t)  # slow: its sidebands lie within 0.05 Hz of f0
    y = amp * np.cos(2 * np.pi * f0 * t) + RNG.normal(0, 0.01, t.size)
    H = signal.extract_harmonics(y, fs, f0, harmonics=1)
    crb = 0.01 * math.sqrt(2 / t.size)
    per = np.abs(H.per_cycle[0, :, 0])
    assert H.amplitude_err[0, 0] > 10 * crb  # the reported error is not the white-noise bound
    assert H.amplitude_err[0, 0] > 0.5 * per.std() / math.sqrt(per.size)  # it covers the cycle-to-cycle scatter


def test_phase_referred_to_t0():
    fs, f0, t0 = 1000.0, 2.5, 12.345
    t = t0 + np.arange(10000) / fs
    y = np.cos(2 * np.pi * f0 * (t - t0) - 1.0)
    H = signal.extract_harmonics(y, fs, f0, harmonics=1, t0_s=t0)
    assert H.phase_rad[0, 0] == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize("method", ["lsq", "fft"])
def test_methods_agree_on_integer_cycles(method):
    fs, f0 = 1000.0, 4.0  # 250 samples per period: the FFT method trims, no resampling
    t = np.arange(10 * 250 + 77) / fs
    y = _harm(t, [1.0, 0.3, 0.1], [0.1, 0.2, 0.3], f0)
    H = signal.extract_harmonics(y, fs, f0, harmonics=3, method=method)
    np.testing.assert_allclose(H.amplitude[0], [1.0, 0.3, 0.1], atol=1e-3 if method == "fft" else 1e-9)


def test_estimate_forcing_when_a_harmonic_dominates():
    fs, f0 = 2000.0, 3.217
    t = np.arange(60000) / fs
    y = _harm(t, [0.3, 1.0, 0.6], [0, 1, 2], f0) + RNG.normal(0, 0.05, t.size)
    est = signal.estimate_forcing_hz(y, fs, harmonics=3)
    assert est.frequency_hz == pytest.approx(f0, abs=2e-4)
    assert abs(est.frequency_hz - f0) < 5 * est.frequency_err_hz + 1e-6


def test_power_spectrum_levels_and_lines():
    fs, f0, s = 1000.0, 5.0, 0.1
    t = np.arange(100000) / fs
    y = 0.5 * np.cos(2 * np.pi * f0 * t) + RNG.normal(0, s, t.size)
    sp = signal.power_spectrum(y, fs, f0, cycles_per_segment=8)
    away = (sp.frequency_hz > 50) & (sp.frequency_hz < 400)
    assert np.mean(sp.psd[0, away]) == pytest.approx(2 * s**2 / fs, rel=0.05)
    assert sp.frequency_hz[np.argmax(sp.psd[0])] == pytest.approx(f0)


def test_error_messages_name_the_value():
    with pytest.raises(RecordingError, match="f0_hz"):
        signal.extract_harmonics(np.zeros(100), 100.0, None)
    with pytest.raises(RecordingError, match="Nyquist"):
        signal.extract_harmonics(np.zeros(1000), 100.0, 10.0, harmonics=6)
    with pytest.raises(RecordingError, match="less than one cycle"):
        signal.extract_harmonics(np.zeros(50), 100.0, 1.0, harmonics=1)
    with pytest.raises(OptionError, match="method"):
        signal.extract_harmonics(np.zeros(1000), 100.0, 1.0, method="nearest")  # type: ignore[arg-type]


# ------------------------------------------------------------------ sand-like attenuation
@pytest.mark.parametrize("r", [0.05, 0.1])
def test_sand_like_log_bias_measured_and_removed_by_block_averaging(r):
    """I at 1.5 % of I0, additive noise r: bias ≈ +r² without averaging (docs/signal.md, "Log bias": +1.2 % at
    r = 0.1), and r²/B with B = 50 samples averaged before the log."""
    fs, n, f0 = 100000.0, 1_000_000, 5.0
    t = np.arange(n) / fs
    a_ln = 0.17  # 0.25 mm on L_a = 1.46 mm
    ln_mod = a_ln * np.cos(2 * np.pi * f0 * t)
    I_mean = 0.015 * 20000
    rng = np.random.default_rng(7)
    I = I_mean * np.exp(-ln_mod) + rng.normal(0, r * I_mean, n)
    counts = np.round(100 + I).astype(np.int16)[None, :]
    bias = {}
    for b in (1, 50):
        d = signal.counts_to_dh(counts, fs, dark_counts=100, block=b)
        H = signal.extract_harmonics(d, f0_hz=f0, harmonics=2)
        bias[b] = H.amplitude[0, 0] / a_ln - 1
        assert abs(bias[b]) > 0 and np.isfinite(bias[b])
    assert 0.3 * r**2 < bias[1] < 1.5 * r**2 + 1e-3  # measured; no larger than docs/signal.md says
    assert abs(bias[50]) < max(3 * r**2 / 50, 5e-4)  # averaging before the log removes it


# ------------------------------------------------------------------ FFT backend
def test_fft_backend_matches_numpy_and_writes_no_wisdom(tmp_path):
    from granchute import fft

    x = RNG.normal(size=(3, 4800))
    np.testing.assert_allclose(fft.rfft(x), np.fft.rfft(x), atol=1e-9)
    assert fft.fast_length_below(40001) == 40000
    env = dict(os.environ, GRANCHUTE_CACHE_DIR=str(tmp_path / "cache"))
    code = "import granchute.signal, granchute.dispersion, granchute.fft; import sys; " \
           "sys.exit('pyfftw' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], env=env).returncode == 0  # nothing at import
    assert not (tmp_path / "cache").exists()
    code = "import numpy as np; from granchute import fft; fft.rfft(np.ones(1024)); print(fft.backend())"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0
    assert not (tmp_path / "cache").exists()  # FFTW_ESTIMATE plans: no wisdom read or written


def test_data_quality_warning_collected_in_analysis():
    from granchute.recording import Recording

    fs, f0 = 2000.0, 5.0
    t = np.arange(40000) / fs
    c = np.round(100 + 10000 * np.exp(-0.05 * np.cos(2 * np.pi * f0 * t)))
    c = np.vstack([c, c]).astype(np.int16)
    c[1, :100] = 50
    rec = Recording(intensity=c, fs_hz=fs, probe_x_m=np.array([0.1, 0.2]), dark_counts=100.0, forcing_hz=f0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tab = dispersion.analyze_recording(rec, harmonics=1, speed_guess_m_s=0.3, emit_warnings=False)
    assert any("masked" in w for w in tab.warnings)
    assert any("L_a is unknown" in w for w in tab.warnings)
    from granchute.errors import GranchuteWarning

    with pytest.warns(GranchuteWarning) as issued:  # by default also issued, so that a notebook shows them
        dispersion.analyze_recording(rec, harmonics=1, speed_guess_m_s=0.3)
    assert {str(w.message) for w in issued} >= set(tab.warnings)


def test_the_analysis_chain_imports_neither_scipy_nor_dask_nor_pyfftw_interfaces():
    """pyfftw's package imports scipy.fftpack and dask.array (~0.5 s) through pyfftw.interfaces, which
    granchute never uses; the chain must not pay for them, and the real subpackage stays importable."""
    code = """
import sys
import numpy as np
from granchute import dispersion, fft, signal
assert fft.backend() == "pyfftw"
rng = np.random.default_rng(0)
fs, f0, n = 2000.0, 3.1, 40000
t = np.arange(n) / fs
y = np.stack([np.cos(2 * np.pi * f0 * t), 0.9 * np.cos(2 * np.pi * f0 * t - 1.0)]) + rng.normal(0, 0.01, (2, n))
H = signal.extract_harmonics(y, fs, f0, harmonics=3)
ns = signal.noise_spectra(y, H, fs)
dispersion.pair_error_factor(ns, 0, 1, 0)
signal.cross_spectral_phase(y[0], y[1], fs, exclude_hz=[f0, 2 * f0, 3 * f0])
loaded = sorted(m for m in ("scipy", "dask", "pyfftw.interfaces") if m in sys.modules)
assert not loaded, loaded
import pyfftw.interfaces.numpy_fft as nf
assert np.allclose(nf.rfft(y[0]), np.fft.rfft(y[0]))
print("ok")
"""
    env = {**os.environ, "GRANCHUTE_FFT_BACKEND": ""}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=False)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"


def test_averaged_spectrum_for_report_is_a_named_result():
    from granchute.recording import Recording

    fs, f0 = 2000.0, 5.0
    t = np.arange(40000) / fs
    c = np.round(100 + 10000 * np.exp(-0.05 * np.cos(2 * np.pi * f0 * t))).astype(np.int16)
    rec = Recording(intensity=np.vstack([c, c]), fs_hz=fs, probe_x_m=np.array([0.1, 0.2]), dark_counts=100.0,
                    forcing_hz=f0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DataQualityWarning)
        res = signal.averaged_spectrum_for_report(rec)
    assert res.dh.shape == (2, res.t_s.size) and res.psd.shape == (2, res.frequency_hz.size)
    assert res.x_m == [0.1, 0.2] and res.unit == "L_a"
    t_s, _dh, _x_m, _f, psd = res  # the figure's positional arguments, in order
    assert t_s is res.t_s and psd is res.psd
