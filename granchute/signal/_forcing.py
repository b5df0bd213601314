"""Forcing frequency f0 from the data: the harmonic comb of the strong spectral lines, refined by a joint
least-squares fit of all its harmonics.

docs/signal.md, "Forcing estimate".
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from granchute.errors import RecordingError
from granchute.signal._common import as_input, fast_len
from granchute.signal._harmonics import Harmonics

__all__ = ["ForcingEstimate", "estimate_forcing_hz", "refine_forcing_hz"]

_SPECTRUM_RATE_HZ = 4000.0  # block means bring δh to about this rate before the spectrum
_ALIAS_FREE = 0.1  # lines are sought below this fraction of the block-mean rate (block-mean aliases are weak)
_MAINS_HZ = (50.0, 60.0)  # lamp flicker: lines at its multiples need not be harmonics of f0
_DRIFT_DEGREE = 3  # Legendre drift removed with the harmonics
MIN_INCREMENT_COHERENCE = 0.9
"""Mean resultant length of a harmonic's cycle-to-cycle phase increments below which
:func:`refine_forcing_hz` does not use it: 0.9 is a 0.46 rad spread of the increments, 0.32 rad of
each cycle's phase, so that no increment wraps."""
_UNEXPLAINED = 1e-3  # line power a comb may leave unexplained (fraction of the total)


@dataclass(frozen=True)
class ForcingEstimate:
    """Forcing frequency estimated from the data.

    Attributes
    ----------
    frequency_hz : float
        f0 [Hz].
    frequency_err_hz : float
        1σ error [Hz], from the joint least-squares fit of the harmonics (white residual assumed).
    coarse_hz : float
        The spectral estimate before refinement [Hz]: the comb fitted to the strong lines.
    harmonic_orders : tuple of int
        Order k of each strong spectral line the comb explains (1 is the fundamental; the air jet can
        make k = 2 or 3 the strongest).
    harmonics_fitted : int
        Harmonics used in the refinement.
    """

    frequency_hz: float
    frequency_err_hz: float
    coarse_hz: float
    harmonic_orders: tuple[int, ...] = ()
    harmonics_fitted: int = 0


class _Lines(NamedTuple):
    """Strong spectral lines: frequency [Hz], power (arbitrary), and the bin width 1/T [Hz]."""

    freq: NDArray[np.float64]
    power: NDArray[np.float64]
    bin_hz: float


def estimate_forcing_hz(
    dh: Any | ArrayLike,
    fs_hz: float | None = None,
    *,
    harmonics: int = 10,
    f_min_hz: float = 0.3,
    f_max_hz: float | None = None,
    iterations: int = 3,
) -> ForcingEstimate:
    """Estimate and refine the forcing frequency f0, for any record length and sampling rate.

    Coarse: the strong lines of a windowed, zero-padded periodogram of the block-averaged, detrended δh
    (all probes); f0 is the highest frequency of which every strong line is a harmonic, with a line at
    f0 itself or at both 2 f0 and 3 f0 (the blow-only air jet can make a harmonic stronger than the
    fundamental, paper figure 5; a sub-multiple with no line of its own is never taken). Refined:
    Gauss-Newton on f0 of the least-squares fit of a Legendre drift and the harmonics 1..K to every
    probe jointly (variable projection); the error comes from the same fit.

    Parameters
    ----------
    dh : DeltaH or array_like, shape (n_probes, n)
        δh (all probes are used).
    fs_hz : float, optional
        Rate of an array ``dh`` [Hz].
    harmonics : int, keyword-only
        Harmonics used in the refinement, at most.
    f_min_hz, f_max_hz : float, keyword-only
        Range of f0 [Hz]; f_max defaults to min(50 Hz, fs/(2 K)).
    iterations : int, keyword-only
        Gauss-Newton steps at full K at most (two more run with K ≤ 3 first).

    Returns
    -------
    ForcingEstimate

    Raises
    ------
    RecordingError
        When the record is too short for the range, or no spectral line stands above the noise.
    """
    y, fs, _, _, m, _, _, _ = as_input(dh, fs_hz, None, None)
    n = y.shape[1]
    duration = n / fs
    fmax = f_max_hz if f_max_hz is not None else min(50.0, fs / (2.0 * max(harmonics, 1)))
    b = max(1, int(fs // _SPECTRUM_RATE_HZ))
    z, w = _block_means(y, m, b)
    fs_d = fs / b
    ceiling = min(4.0 * fmax, (_ALIAS_FREE if fs_d < fs else 0.4) * fs_d)
    lo = max(f_min_hz, 1.5 / duration)
    if z.shape[1] < 16 or ceiling <= lo or fmax <= lo:
        raise RecordingError(f"the record ({duration:g} s at {fs:g} Hz) is too short to estimate f0 in "
                             f"[{f_min_hz:g}, {fmax:g}] Hz; record longer or give --forcing-hz")
    coarse, orders = _comb(z, w, fs_d, duration=duration, lo=lo, fmax=fmax, ceiling=ceiling)
    K = max(1, min(harmonics, int(0.4 * fs_d / coarse)))
    f0, err = _refine(z, w, fs_d, coarse, K=K, iterations=iterations)
    if not abs(f0 - coarse) < 0.5 / duration:
        f0, err = coarse, 0.1 / duration  # the fit left the line: keep the spectral estimate
    else:  # the fit's error assumes white residuals; the phase wander of the record bounds it from below
        err = max(err, _phase_wander_err(z, w, fs_d, f0, K=K))
    return ForcingEstimate(frequency_hz=float(f0), frequency_err_hz=float(err), coarse_hz=float(coarse),
                           harmonic_orders=tuple(orders), harmonics_fitted=K)


def refine_forcing_hz(harmonics: Harmonics, *, min_snr: float = 3.0) -> ForcingEstimate:
    """The record's mean forcing frequency near the one its harmonics were extracted at, from the
    phase progression of its cycle-by-cycle amplitudes.

    A forcing that wanders puts its lines at the record's mean frequency f̄, not at the nominal one
    a lab writes down; extracted at f0, harmonic k's cycle-by-cycle phase then turns at
    2π k (f̄ − f0) rad/s. Per probe and harmonic of amplitude ``min_snr`` σ or more whose
    cycle-to-cycle phase increments are coherent (mean resultant length
    :data:`MIN_INCREMENT_COHERENCE` or more: the cycle phases hold on their own and do not wrap at
    random), the slope of the unwrapped cycle phases against time is fitted by least squares; its
    error comes from the scatter of the phases about the line (which holds the wander within the
    record and coloured noise). The estimate is their inverse-variance mean; its error is that of
    the best single one (the probes see the same forcing: their errors are not independent), or
    their weighted spread when larger (noise that turns the phases differently at each probe and
    harmonic).

    Parameters
    ----------
    harmonics : Harmonics
        From :func:`extract_harmonics` at the given frequency (one block per cycle or more).
    min_snr : float, keyword-only
        Smallest amplitude over its error of a harmonic that is used.

    Returns
    -------
    ForcingEstimate
        ``frequency_hz`` f̄ and its 1σ error [Hz], ``coarse_hz`` the frequency of the extraction,
        ``harmonic_orders`` the harmonics used; the given frequency with an infinite error when no
        harmonic has 4 usable cycles (``harmonics_fitted`` 0).
    """
    h = harmonics
    f0 = float(h.f0_hz)
    est, var, orders = [], [], set()
    nb = h.per_cycle.shape[1]
    t = (np.arange(nb) + 0.5) * h.block_s
    for (p, j), amp in np.ndenumerate(h.amplitude):
        if not amp >= min_snr * h.amplitude_err[p, j]:
            continue
        c = h.per_cycle[p, :, j]
        ok = np.isfinite(c)
        if ok.sum() < 4:
            continue
        inc = c[ok][1:] * np.conj(c[ok][:-1])
        # the cycle phases must hold on their own: a harmonic above the noise over the record can be
        # under it in each cycle, or jitter, and its increments then wrap at random
        if not abs(np.mean(inc / np.maximum(np.abs(inc), 1e-300))) >= MIN_INCREMENT_COHERENCE:
            continue
        # unwrap through the increments between usable cycles (a slow drift turns little per cycle)
        ph = np.concatenate([[0.0], np.cumsum(np.angle(inc))])
        tt = t[ok] - t[ok].mean()
        slope = float(tt @ (ph - ph.mean()) / (tt @ tt))
        res = ph - ph.mean() - slope * tt
        se = math.sqrt(float(res @ res) / (tt.size - 2) / float(tt @ tt))
        k = float(h.harmonic[j])
        e = max(se, 1e-12) / (2 * np.pi * k)
        est.append(slope / (2 * np.pi * k))
        var.append(e**2)
        orders.add(int(h.harmonic[j]))
    if not est:
        return ForcingEstimate(f0, math.inf, f0, (), 0)
    w = 1.0 / np.asarray(var)
    e_all = np.asarray(est)
    off = float(np.sum(w * e_all) / np.sum(w))
    # estimates that disagree beyond their errors (noise that turns the phases, not the forcing): their
    # weighted spread
    spread = math.sqrt(float(np.sum(w * (e_all - off) ** 2) / np.sum(w)))
    best = math.sqrt(min(var))
    return ForcingEstimate(f0 + off, max(best, spread), f0, tuple(sorted(orders)), len(orders))


def _phase_wander_err(z: NDArray[np.float64], w: NDArray[np.float64], fs_d: float, f0: float, *, K: int,
                      n_segments: int = 12) -> float:
    """The 1σ error of f0 [Hz] from the scatter of the strongest harmonic's phase over the record.

    The record is cut into ``n_segments`` segments (each at least 2 cycles of f0); in each, every
    probe's phase of harmonic k at f0 is fitted with a local offset and slope. The probes' phase
    deviations, averaged with weights A², are regressed on time: a frequency error is a slope, and
    the slope's standard error from the scatter holds what the white-noise model of the fit leaves
    out: slow, coloured natural noise that the probes share. 0 when the record has too few cycles.
    """
    P, nb = z.shape
    n_seg = min(n_segments, int(nb / fs_d * f0 / 2.0))
    if n_seg < 4:
        return 0.0
    L = nb // n_seg
    t_all = np.arange(n_seg * L) / fs_d
    best_k, best_power, best_phases = 0, np.zeros(P), np.zeros((P, n_seg))
    for k in range(1, min(K, 3) + 1):
        phases = np.empty((P, n_seg))
        power = np.zeros(P)
        for j in range(n_seg):
            sl = slice(j * L, (j + 1) * L)
            t = t_all[sl]
            X = np.column_stack([np.ones(L), t - t.mean(), np.cos(2 * np.pi * k * f0 * t),
                                 np.sin(2 * np.pi * k * f0 * t)])
            for p in range(P):
                sw = np.sqrt(w[p, sl])
                coef = np.linalg.lstsq(X * sw[:, None], z[p, sl] * sw, rcond=None)[0]
                phases[p, j] = math.atan2(coef[3], coef[2])
                power[p] += coef[2] ** 2 + coef[3] ** 2
        if power.sum() > best_power.sum():
            best_k, best_power, best_phases = k, power, phases
    if best_k == 0:
        return 0.0
    dev = np.unwrap(best_phases - best_phases[:, :1], axis=1)
    dev -= dev.mean(axis=1, keepdims=True)
    d = (best_power[:, None] * dev).sum(axis=0) / best_power.sum()
    tc = (np.arange(n_seg) + 0.5) * L / fs_d
    tc -= tc.mean()
    slope = float(tc @ d / (tc @ tc))
    res = d - slope * tc
    se = math.sqrt(float(res @ res) / (n_seg - 2) / float(tc @ tc))
    return se / (2.0 * math.pi * best_k)


def _block_means(y: NDArray[Any], m: NDArray[np.bool_] | None,
                 b: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """δh averaged over blocks of ``b`` samples, shape (P, n // b), and the weight of each block (its
    unmasked fraction)."""
    P, n = y.shape
    nb = n // b
    if m is None:
        return y[:, :nb * b].reshape(P, nb, b).sum(axis=2, dtype=np.float64) / b, np.ones((P, nb))
    good = ~m[:, :nb * b].reshape(P, nb, b)
    cnt = good.sum(axis=2)
    z = np.where(good, y[:, :nb * b].reshape(P, nb, b), 0.0).sum(axis=2, dtype=np.float64)
    return z / np.maximum(cnt, 1), cnt / b


def _detrended(z: NDArray[np.float64], w: NDArray[np.float64]) -> NDArray[np.float64]:
    """z minus its weighted Legendre drift, scaled to unit rms, 0 at empty blocks."""
    V = np.polynomial.legendre.legvander(np.linspace(-1.0, 1.0, z.shape[1]), _DRIFT_DEGREE)
    out = np.empty_like(z)
    for p in range(z.shape[0]):
        sw = np.sqrt(w[p])
        c, *_ = np.linalg.lstsq(V * sw[:, None], z[p] * sw, rcond=None)
        r = (z[p] - V @ c) * (w[p] > 0)
        out[p] = r / max(float(np.sqrt(np.mean(r * r))), 1e-300)
    return out


def _blackman_harris(n: int) -> NDArray[np.float64]:
    """4-term Blackman-Harris window (sidelobes below −92 dB, main lobe ±4 bins)."""
    x = 2.0 * np.pi * np.arange(n) / n
    return 0.35875 - 0.48829 * np.cos(x) + 0.14128 * np.cos(2 * x) - 0.01168 * np.cos(3 * x)


def _strong_lines(r: NDArray[np.float64], fs_d: float, lo: float, hi: float, *, narrow: bool) -> _Lines:
    """Local maxima of the zero-padded periodogram (summed over probes) in [lo, hi] that stand above the
    noise (a running median, with a false-alarm margin for the number of bins) and above the window's
    leakage (−60 dB of the strongest line for Blackman-Harris, −25 dB for Hann when ``narrow``).
    Frequencies by parabolic interpolation of the log power."""
    from granchute import fft as _fft

    nb = r.shape[1]
    win = np.hanning(nb) if narrow else _blackman_harris(nb)
    nf = fast_len(2 * nb)
    zp = np.zeros((r.shape[0], nf))
    zp[:, :nb] = r * win
    S = np.sum(np.abs(_fft.rfft(zp)) ** 2, axis=0)
    df = fs_d / nf
    i0, i1 = max(2, int(lo / df)), min(S.size - 2, math.ceil(hi / df) + 1)
    bin_hz = fs_d / nb
    half = max(8, round(8 * bin_hz / df))  # running median over ±8 record bins (at least)
    seg = S[max(0, i0 - half):min(S.size, i1 + half)]
    off = max(0, i0 - half)
    from numpy.lib.stride_tricks import sliding_window_view

    pad = np.pad(seg, (half, half), mode="edge")
    step = max(1, half // 4)
    med_c = np.median(sliding_window_view(pad, 2 * half + 1)[::step], axis=1)
    med = np.interp(np.arange(seg.size), np.arange(med_c.size) * step, med_c)
    k = np.arange(i0, i1)
    P, Pl, Pr = S[k], S[k - 1], S[k + 1]
    floor = med[k - off]
    n_bins = max(1.0, (hi - lo) / bin_hz)
    factor = max(10.0, 1.44 * math.log(100.0 * n_bins))
    ok = (P > Pl) & (P >= Pr) & (P > factor * floor)
    if ok.any():
        ok &= P > (3e-3 if narrow else 1e-6) * P[ok].max()
    idx = k[ok]
    a, b_, c = (np.log(S[idx - 1] + 1e-300), np.log(S[idx] + 1e-300), np.log(S[idx + 1] + 1e-300))
    den = a - 2 * b_ + c
    shift = np.where(den != 0, 0.5 * (a - c) / np.where(den != 0, den, 1.0), 0.0)
    return _Lines((idx + shift) * df, S[idx], bin_hz)


def _harmonic_orders(lines: _Lines, c: float) -> tuple[float, NDArray[np.int64], float]:
    """(comb spacing refitted to the lines [Hz], order of each line (0: not a harmonic), power fraction
    of the lines left unexplained, mains lines excused). Lines are taken in rising frequency; each one
    within 0.4 bin of a multiple of the current spacing joins the fit f_j = k_j f."""
    tol = 0.4 * lines.bin_hz
    orders = np.zeros(lines.freq.size, dtype=np.int64)
    num = den = 0.0
    for j in np.argsort(lines.freq):
        f = lines.freq[j]
        k = round(f / c)
        if k >= 1 and abs(f - k * c) <= tol:
            orders[j] = k
            num += f * k
            den += k * k
            c = num / den
    mains = np.array([any(abs(f - round(f / h) * h) <= tol and f > 0.5 * h for h in _MAINS_HZ)
                      for f in lines.freq], dtype=bool)
    left = (orders == 0) & ~mains
    return c, orders, float(lines.power[left].sum() / max(lines.power.sum(), 1e-300))


def _supported(orders: NDArray[np.int64]) -> bool:
    """A comb needs its own line, or lines at both 2 f and 3 f (whose difference is f)."""
    have = set(orders.tolist())
    return 1 in have or {2, 3} <= have


def _fundamental(lines: _Lines, lo: float, hi: float, duration: float) -> tuple[float, list[int]] | None:
    """The highest supported comb spacing in [lo, hi] that explains the strong lines, else the supported
    one that explains most of their power; None without lines."""
    best: tuple[float, float, float, NDArray[np.int64]] | None = None  # (unexplained, -f, f, orders)
    for f_line in lines.freq:
        for d in range(1, 7):
            c0 = f_line / d
            if not (lo <= c0 <= hi) or c0 * duration < 1.5:
                continue
            c, orders, left = _harmonic_orders(lines, c0)
            if not _supported(orders):
                continue
            key = (max(left, _UNEXPLAINED), -c)
            if best is None or key < (best[0], best[1]):
                best = (key[0], key[1], c, orders)
    if best is None:
        return None
    return best[2], sorted({int(k) for k in best[3] if k > 0})


def _comb(z: NDArray[np.float64], w: NDArray[np.float64], fs_d: float, *, duration: float, lo: float,
          fmax: float, ceiling: float) -> tuple[float, list[int]]:
    """Coarse f0 [Hz] and the orders of the strong lines: Blackman-Harris first; Hann when the comb holds
    fewer than 8 cycles per record (or none was found), so that close harmonics stay apart."""
    r = _detrended(z, w)
    lo_bh = max(lo, 4.0 / duration)
    found = _fundamental(_strong_lines(r, fs_d, lo_bh, ceiling, narrow=False), lo, fmax, duration)
    if found is None or found[0] * duration < 8.0:
        narrow = _fundamental(_strong_lines(r, fs_d, max(lo, 2.0 / duration), ceiling, narrow=True),
                              lo, fmax, duration)
        found = narrow if narrow is not None else found
    if found is None:
        raise RecordingError(f"no spectral line of the record ({duration:g} s) stands above the noise in "
                             f"[{lo:g}, {fmax:g}] Hz; give --forcing-hz")
    return found


def _refine(z: NDArray[np.float64], w: NDArray[np.float64], fs_d: float, f0: float, *, K: int,
            iterations: int) -> tuple[float, float]:
    """f0 [Hz] and its 1σ error [Hz]: Gauss-Newton (variable projection) on the least-squares fit of a
    Legendre drift and harmonics 1..K to all probes, each weighted by its residual variance; the blocks
    are averaged further to about 10 K f0 samples per second first."""
    b2 = max(1, int(fs_d // max(10.0 * K * f0, 100.0)))
    P, nb = z.shape
    n2 = nb // b2
    ww = w[:, :n2 * b2].reshape(P, n2, b2)
    y = (z[:, :n2 * b2].reshape(P, n2, b2) * ww).sum(axis=2) / np.maximum(ww.sum(axis=2), 1e-300)
    wt = ww.mean(axis=2)
    T = n2 * b2 / fs_d
    t = (np.arange(n2) + 0.5) * (b2 / fs_d) - 0.5 * T
    drift = np.polynomial.legendre.legvander(2.0 * t / T, _DRIFT_DEGREE)
    err = math.inf
    schedule = [min(K, 3)] * 2 + [K] * max(1, iterations) if K > 3 else [K] * max(2, iterations)
    for kk in schedule:
        kt = 2.0 * np.pi * f0 * np.outer(t, np.arange(1, kk + 1))
        cos, sin = np.cos(kt), np.sin(kt)
        X = np.hstack([drift, cos, sin])
        num = den = 0.0
        for p in range(P):
            sw = np.sqrt(wt[p])
            Q, R = np.linalg.qr(X * sw[:, None])
            yp = y[p] * sw
            coef = np.linalg.solve(R, Q.T @ yp)
            res = yp - Q @ (Q.T @ yp)
            a, b = coef[drift.shape[1]:drift.shape[1] + kk], coef[drift.shape[1] + kk:]
            ks = 2.0 * np.pi * np.arange(1, kk + 1)
            J = (t * ((-sin * a + cos * b) @ ks)) * sw
            Jp = J - Q @ (Q.T @ J)
            var = float(res @ res) / max(n2 - X.shape[1] - 1, 1)
            if var <= 0:
                continue
            num += float(Jp @ res) / var
            den += float(Jp @ Jp) / var
        if den <= 0:
            break
        step = num / den
        f0 += step
        err = 1.0 / math.sqrt(den)
        if kk == K and abs(step) < 1e-3 * err:
            break
    return f0, err
