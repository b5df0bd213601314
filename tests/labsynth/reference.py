# ruff: noqa: PLR0917
"""An independent reference for the cycle count between two probes, from the broadband natural noise.

Written from the physics alone (no granchute code). The natural thickness noise propagates from
probe 0 to probe p with the phase delay tau(f) = dx / v(f), so the cross-spectrum
X(f) = Y_p(f) Y_0(f)* turns as exp(-i theta(f)), theta(f) = 2 pi f tau(f), theta(0) = 0. Fitting a
smooth tau(f) to the per-bin cross-spectral phases of one full-record FFT, by maximum likelihood
(each bin weighted by its coherence), gives the unwrapped theta at each forced harmonic.

Method
------
1. Forced lines (and mains lines) are removed by a masked least-squares fit of sinusoids whose
   complex amplitude is a low-order Legendre polynomial in time (the degree grows until the line's
   neighbourhood holds no excess power: this follows a wandering forcing); their neighbourhoods are
   left out. Unusable (clipped) samples are bridged linearly in the line-free residual.
2. The common lamp noise is a real (zero-delay) part of X; it is measured where there is no natural
   noise (35 Hz and above), fitted by a power law A f**-alpha and subtracted.
3. Grid searches (one inverse FFT per slope) of tau(f) = a + b f, a from dx/5 to dx/0.05 s and b
   within the group/phase-velocity prior, on the lowest band and on the whole band, give a few
   starts; from each, Fisher-scoring Newton steps fit a piecewise-linear tau(f) (knots at 0, at each
   harmonic and at the band top), the band widened knot by knot (a continuation), maximising
   sum_j kappa_j Re(X_j exp(i theta_j)) with kappa = 2 g / (P0 Pp - g**2) (smoothed auto-spectra,
   smoothed coherent cross-power g, capped by the record overlap 1 - tau/T), plus a prior that the
   group and phase velocities differ by at most ~25 %. The best solution wins; the Fisher
   information gives the error.
4. Cross-checks: the same search on the even and on the odd bins (two nearly independent
   estimates); the wrapped phase of the forced line (a lock-in) gives the candidates
   theta = phi + 2 pi n; a profile likelihood ratio of the best candidate against n - 1 and n + 1
   (theta at the harmonic held there by a penalty, everything else refitted; or any other solution
   found with that count, whichever is better).
5. Confident when the error is below pi/4, the estimate lies within 2.5 errors of its nearest
   candidate, both sub-estimates snap to that candidate, and twice the log-likelihood ratio against
   either neighbour exceeds ``LR_MIN``.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numpy.polynomial import legendre

LR_MIN = 25.0
_MODES = (True,)           # continuation knot by knot (True) and/or the whole band at once (False)
_BOUNDS = (0.33, 0.2, 1.0)  # f tau'/tau at most +0.33 / -0.2 (v_g / v within 25 %); wall at 1.0 of that
"""Twice the log-likelihood ratio of the count over either neighbour needed to be confident."""


class RefCount(NamedTuple):
    """The reference's phase delay at one forced harmonic.

    Attributes
    ----------
    frequency_hz : float
        Harmonic frequency [Hz].
    phase_delay_rad : float or None
        Unwrapped phase delay 2 pi f tau(f) at the harmonic, from the broadband noise [rad].
    err_rad : float or None
        Its one-sigma error [rad].
    confident : bool
        The data fix the integer count (see the module docstring).
    line_phase_rad : float or None
        Wrapped phase delay of the forced line itself, in (-pi, pi] [rad].
    cycles : float or None
        The snapped phase delay (line phase + 2 pi n, nearest the noise estimate) in cycles.
    """

    frequency_hz: float
    phase_delay_rad: float | None
    err_rad: float | None
    confident: bool
    line_phase_rad: float | None = None
    cycles: float | None = None


def _remove_lines(y: np.ndarray, valid: np.ndarray, fs: float, lines: Sequence[tuple[float, int]]) -> np.ndarray:
    """Residual of ``y`` after a masked least-squares fit of a trend and Legendre-modulated lines."""
    n = y.size
    u = np.linspace(-1.0, 1.0, n)
    t = np.arange(n) / fs
    cols = [legendre.legval(u, np.eye(3)[d]) for d in range(3)]
    for f, deg in lines:
        c, s = np.cos(2 * np.pi * f * t), np.sin(2 * np.pi * f * t)
        for d in range(deg + 1):
            p = legendre.legval(u, np.eye(deg + 1)[d])
            cols += [p * c, p * s]
    a = np.column_stack(cols)
    av = a[valid]
    coef = np.linalg.solve(av.T @ av, av.T @ y[valid])
    res = y - a @ coef
    if not valid.all():
        # the residual is smooth (the natural noise lives below ~30 Hz): bridge short gaps linearly
        idx = np.arange(n)
        res = np.interp(idx, idx[valid], res[valid])
    return res


def _line_degrees(y0: np.ndarray, yp: np.ndarray, v0: np.ndarray, vp: np.ndarray, fs: float, harm: list[float],
                  mains: list[float]) -> list[int]:
    """Per harmonic, the lowest Legendre degree of the line's complex amplitude (1, 2, 4 or 6) after
    which the bins next to the line hold no more power than those a little further out."""
    n = y0.size
    dur = n / fs
    freq = np.fft.rfftfreq(n, 1.0 / fs)
    w = np.hanning(n)
    degs = [1] * len(harm)
    for i, f in enumerate(harm):
        for deg in (1, 2, 4, 6):
            degs[i] = deg
            if deg == 6:
                break
            lines = [(g, d) for g, d in zip(harm, degs, strict=True)] + [(g, 2) for g in mains if g < fs / 2]
            worst = 0.0
            for y, v in ((y0, v0), (yp, vp)):
                spec = np.abs(np.fft.rfft(_remove_lines(y, v, fs, lines) * w)) ** 2
                d = np.abs(freq - f)
                inner = spec[(d > (deg / 2.0 + 0.5) / dur) & (d <= (deg / 2.0 + 2.0) / dur)].mean()
                outer = spec[(d > (deg / 2.0 + 3.0) / dur) & (d <= (deg / 2.0 + 8.0) / dur)].mean()
                worst = max(worst, inner / outer)
            if worst < 3.0:
                break
    return degs


def _smooth(values: np.ndarray, use: np.ndarray, half: int) -> np.ndarray:
    """Running mean of ``values`` over the bins in ``use``, +-``half`` bins."""
    k = np.ones(2 * half + 1)
    num = np.convolve(np.where(use, values, 0.0), k, "full")[half: half + values.size]
    den = np.convolve(use.astype(float), k, "full")[half: half + values.size]
    return num / np.maximum(den, 1.0)


def _lamp(freq: np.ndarray, x: np.ndarray, use: np.ndarray) -> tuple[float, float]:
    """Power law ``A f**-alpha`` fitted to the real part of ``x`` over the bins ``use`` (A = 0 if absent)."""
    f, r = freq[use], x.real[use]
    if f.size < 50:
        return 0.0, 1.0
    edges = np.geomspace(f[0], f[-1] * 1.0001, 13)
    lf, lr, wt = [], [], []
    for lo, hi in itertools.pairwise(edges):
        sel = (f >= lo) & (f < hi)
        if sel.sum() < 10:
            continue
        m, s = r[sel].mean(), r[sel].std() / np.sqrt(sel.sum())
        if m > 3 * s:
            lf.append(np.log(f[sel].mean()))
            lr.append(np.log(m))
            wt.append(m / s)
    if len(lf) < 3:
        return 0.0, 1.0
    slope, _ = np.polyfit(lf, lr, 1, w=wt)
    alpha = float(np.clip(-slope, 0.0, 2.0))
    # refit the amplitude with the exponent fixed
    amp = float(np.exp(np.average(np.array(lr) + alpha * np.array(lf), weights=np.square(wt))))
    return amp, alpha


def _hat_basis(freq: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """Piecewise-linear (hat) basis of tau(f) on ``knots``, times 2 pi f: theta = H @ p."""
    b = np.zeros((freq.size, knots.size))
    for m in range(knots.size):
        e = np.zeros(knots.size)
        e[m] = 1.0
        b[:, m] = np.interp(freq, knots, e)
    return 2 * np.pi * freq[:, None] * b


class _Fit(NamedTuple):
    params: np.ndarray
    cov: np.ndarray
    ok: bool
    q: float


class _Ctx(NamedTuple):
    """The bins of one fit and what the fit needs of them."""

    f: np.ndarray
    z: np.ndarray
    p0: np.ndarray
    pp: np.ndarray
    h: np.ndarray
    knots: np.ndarray
    tops: list[float]
    half: int
    dur: float


def _grid(f: np.ndarray, norm: np.ndarray, dx: float, a_max: float, dur: float,
          n_best: int = 3) -> list[tuple[float, float]]:
    """The ``n_best`` best local peaks (over a) of the score Re sum norm exp(i 2 pi f (a + b f)) of
    tau = a + b f: a from dx/5 to dx/0.05 s (and below ``a_max``), b f_top / a in [-0.25, 0.4] (group
    and phase velocities within ~25 %). The bins are those of a record of ``dur`` seconds, so for each
    b the scores over a uniform grid of a are one inverse FFT."""
    ftop = f.max()
    m = np.rint(f * dur).astype(int)                         # bin indices
    n_fft = int(2 ** np.ceil(np.log2(max(5.0 * ftop * dur, 16.0))))
    a_grid = np.arange(n_fft) * dur / n_fft
    a_hi = max(min(dx / 0.05, a_max), 2 * dx / 5.0)
    in_a = (a_grid >= dx / 5.0) & (a_grid <= a_hi)
    b_step = 1.0 / (5.0 * ftop**2)
    b_vals = np.arange(-0.25 * a_hi / ftop, 0.4 * a_hi / ftop + b_step, b_step)
    env = np.full(n_fft, -np.inf)
    env_b = np.zeros(n_fft)
    for b in b_vals:
        d = np.zeros(n_fft, complex)
        np.add.at(d, m % n_fft, norm * np.exp(2j * np.pi * b * f**2))
        score = np.real(np.fft.ifft(d)) * n_fft
        beta = b * ftop / np.maximum(a_grid, 1e-12)
        ok = in_a & (beta >= -0.25) & (beta <= 0.4) & (score > env)
        env[ok] = score[ok]
        env_b[ok] = b
    idx = np.flatnonzero(np.isfinite(env))
    if idx.size == 0:
        return []
    e = env[idx]
    peaks = [i for i in range(idx.size) if (i == 0 or e[i] >= e[i - 1]) and (i == idx.size - 1 or e[i] >= e[i + 1])]
    peaks.sort(key=lambda i: -e[i])
    return [(float(a_grid[idx[i]]), float(env_b[idx[i]])) for i in peaks[:n_best]]


class _Prior:
    """Prior on the knot-to-knot changes of tau: group and phase velocities within ~25 %
    (0.75 <= v_g / v <= 1.25), i.e. -0.2 <= f tau'/tau <= 0.33 on each segment. In units r of that
    bound, -log prior is r**2 / (2 * 1.5**2) (a weak smoothness) plus a steep wall
    (|r| - 1)**2 / (2 * 0.1**2) beyond it."""

    def __init__(self, knots: np.ndarray, tau_ref: float) -> None:
        self.diff = np.diff(np.eye(knots.size), axis=0)
        f_mid = 0.5 * (knots[1:] + knots[:-1])
        rel = np.where(knots[:-1] > 0, np.diff(knots) / np.maximum(f_mid, 1e-9), 1.0)
        self.up = _BOUNDS[0] * rel * max(tau_ref, 1e-6)
        self.down = _BOUNDS[1] * rel * max(tau_ref, 1e-6)

    def __call__(self, p: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """-log prior, its gradient and its (Gauss-Newton) Hessian at ``p``."""
        d = self.diff @ p
        scale = np.where(d >= 0, self.up, self.down)
        r = d / scale
        over = np.maximum(np.abs(r) - _BOUNDS[2], 0.0)
        value = float(np.sum(r**2 / (2 * 1.5**2) + over**2 / (2 * 0.1**2)))
        d_r = r / 1.5**2 + np.sign(r) * over / 0.1**2
        dd_r = 1.0 / 1.5**2 + (over > 0) / 0.1**2
        grad = self.diff.T @ (d_r / scale)
        hess = self.diff.T @ np.diag(dd_r / scale**2) @ self.diff
        return value, grad, hess


def _kappa(ctx: _Ctx, p: np.ndarray, cap: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-bin weight 2 g / (P0 Pp - g**2), g the smoothed coherent cross-power under the model ``p``."""
    ref = np.sqrt(ctx.p0 * ctx.pp)
    rot = ctx.z * np.exp(1j * (ctx.h @ p))
    g = np.clip(_smooth(rot.real, np.ones(ctx.f.size, bool), ctx.half), 1e-3 * ref, cap * ref)
    return 2 * g / (ctx.p0 * ctx.pp - g**2), g


def _q(ctx: _Ctx, p: np.ndarray, kappa: np.ndarray, prior: _Prior) -> float:
    """Log-likelihood (up to a constant) of the model ``p`` with the weights ``kappa``, and the prior."""
    return float(np.sum(kappa * np.real(ctx.z * np.exp(1j * (ctx.h @ p)))) - prior(p)[0])


def _newton(ctx: _Ctx, sel: np.ndarray, tie: np.ndarray, p: np.ndarray, prior: _Prior, cap: float,
            pen: tuple[np.ndarray, float, float] | None = None, n_iter: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Fisher scoring of the log-likelihood over the bins ``sel``, the knots tied by ``tie`` (full =
    tie @ reduced); ``pen`` = (row, target, weight) adds -weight (row @ p - target)**2 / 2."""
    h = ctx.h[sel] @ tie
    z, p0, pp = ctx.z[sel], ctx.p0[sel], ctx.pp[sel]
    ref = np.sqrt(p0 * pp)
    red = np.linalg.lstsq(tie, p, rcond=None)[0]
    cov = np.full((red.size, red.size), np.inf)
    for _ in range(n_iter):
        rot = z * np.exp(1j * (h @ red))
        g = np.clip(_smooth(rot.real, np.ones(z.size, bool), ctx.half), 1e-3 * ref, cap * ref)
        kappa = 2 * g / (p0 * pp - g**2)
        _, pg, ph = prior(tie @ red)
        grad = -(kappa * rot.imag) @ h - tie.T @ pg
        fisher = (h * (kappa * g)[:, None]).T @ h + tie.T @ ph @ tie
        if pen is not None:
            row = pen[0] @ tie
            grad = grad - pen[2] * (row @ red - pen[1]) * row
            fisher = fisher + pen[2] * np.outer(row, row)
        cov = np.linalg.pinv(fisher)
        step = cov @ grad
        turn = float(np.max(np.abs(h @ step)))
        red = red + step * min(1.0, 1.0 / max(turn, 1e-12))
        if turn < 1e-4:
            break
    return tie @ red, tie @ cov @ tie.T


def _cap(tau: float, dur: float) -> float:
    """Largest coherence a delay ``tau`` leaves in a record of ``dur`` (the shared stretch)."""
    return float(np.clip(0.95 * (1.0 - tau / dur), 0.05, 0.95))


def _continue(ctx: _Ctx, p: np.ndarray, staged: bool = True) -> tuple[np.ndarray, np.ndarray, _Prior]:
    """Newton on the hat-basis tau(f) from ``p``: the band widened knot by knot (a continuation), or
    (``staged`` False) on the whole band at once."""
    nk = ctx.knots.size
    tau_ref = float(np.interp(ctx.knots[1], ctx.knots, p))
    prior = _Prior(ctx.knots, float(np.mean(p)))
    cap = _cap(tau_ref, ctx.dur)
    cov = np.full((nk, nk), np.inf)
    stages = list(enumerate(ctx.tops)) if staged else [(nk, ctx.tops[-1])]
    for s, top in stages:
        sel = ctx.f <= top
        n_act = min(s + 2, nk)
        tie = np.zeros((nk, n_act))
        tie[np.arange(nk), np.minimum(np.arange(nk), n_act - 1)] = 1.0
        p, cov = _newton(ctx, sel, tie, p, prior, cap)
    return p, cov, prior


def _context(freq: np.ndarray, xn: np.ndarray, p0s: np.ndarray, pps: np.ndarray, use: np.ndarray,
             knots: np.ndarray, half: int, dur: float) -> _Ctx:
    f = freq[use]
    tops = [0.5 * (knots[s] + knots[s + 1]) for s in range(1, knots.size - 1)] + [knots[-1] + 1e-9]
    return _Ctx(f, xn[use], p0s[use], pps[use], _hat_basis(f, knots), knots, tops, half, dur)


def _fit(ctx: _Ctx, dx: float, a_max: float) -> tuple[_Fit, list[_Fit]]:
    """Grid searches of tau = a + b f (on the lowest band and on the whole band), a continuation from
    each of their best peaks; the best solution and all of them."""
    nk = ctx.knots.size
    bad = _Fit(np.zeros(nk), np.full((nk, nk), np.inf), False, -np.inf)
    low = ctx.f <= ctx.tops[0]
    if low.sum() < 5:
        return bad, []
    norm = ctx.z / np.sqrt(ctx.p0 * ctx.pp)
    starts = _grid(ctx.f[low], norm[low], dx, a_max, ctx.dur) + _grid(ctx.f, norm, dx, a_max, ctx.dur)
    sols = []
    for a0, b0 in starts:
        for staged in _MODES:
            p, cov, prior = _continue(ctx, a0 + b0 * ctx.knots, staged)
            kappa, _ = _kappa(ctx, p, _cap(float(np.interp(ctx.knots[1], ctx.knots, p)), ctx.dur))
            sols.append(_Fit(p, cov, bool(np.all(np.isfinite(cov))), _q(ctx, p, kappa, prior)))
    ok = [s for s in sols if s.ok]
    return (max(ok, key=lambda s: s.q) if ok else bad), ok


def _profile_lr(ctx: _Ctx, best: _Fit, hk: np.ndarray, shift: int, others: Sequence[_Fit] = ()) -> float:
    """Log-likelihood ratio of the best solution against the best one whose phase delay at the harmonic
    (row ``hk``) is ``shift`` cycles away, both weighted by the coherence of the best solution."""
    nk = ctx.knots.size
    target = float(hk @ best.params) + 2 * np.pi * shift
    f_h = float(hk.sum() / (2 * np.pi))
    start = best.params + shift / max(f_h, 1e-9)
    tau_ref = float(np.interp(ctx.knots[1], ctx.knots, best.params))
    prior = _Prior(ctx.knots, float(np.mean(best.params)))
    cap = _cap(tau_ref, ctx.dur)
    var = float(hk @ best.cov @ hk)
    alt, _ = _newton(ctx, np.ones(ctx.f.size, bool), np.eye(nk), start, prior, cap,
                     pen=(hk, target, 1e4 / max(var, 1e-12)))
    # the weights (the data's coherence) are those of the best solution; the alternative is the
    # better of the profile fit and any other solution found whose count is the shifted one
    kappa, _ = _kappa(ctx, best.params, cap)
    alts = [alt] + [o.params for o in others if abs(float(hk @ o.params) - target) < np.pi]
    return _q(ctx, best.params, kappa, prior) - max(_q(ctx, a, kappa, prior) for a in alts)


def _lockin_phase(y: np.ndarray, valid: np.ndarray, fs: float, f: float) -> float:
    """Phase [rad] of ``y`` at ``f`` (convention A cos(2 pi f t + phi)) by a Hann-windowed lock-in."""
    n = y.size
    t = np.arange(n) / fs
    w = np.hanning(n) * valid
    yc = y - np.sum(y * w) / w.sum()
    return float(np.angle(np.sum(yc * w * np.exp(-2j * np.pi * f * t))))


def reference_count(y0: np.ndarray, yp: np.ndarray, fs_hz: float, *, f0_hz: float, harmonics_hz: Sequence[float],
                    dx_m: float, lines_hz: Sequence[float] = (), valid0: np.ndarray | None = None,
                    validp: np.ndarray | None = None) -> list[RefCount]:
    """Unwrapped phase delay of each forced harmonic between two probes, from the broadband noise.

    Parameters
    ----------
    y0, yp : ndarray
        Thickness fluctuation -L_a ln(I - dark) at the upstream and the downstream probe [m].
    fs_hz : float
        Sampling rate [Hz].
    f0_hz : float
        Forcing frequency [Hz].
    harmonics_hz : sequence of float
        Forced harmonic frequencies [Hz].
    dx_m : float
        Downstream distance between the probes [m] (> 0).
    lines_hz : sequence of float
        Other lines to leave out (mains lamp flicker) [Hz].
    valid0, validp : ndarray of bool, optional
        Usable samples (False where clipped); all by default.

    Returns
    -------
    list of RefCount
        One per harmonic.
    """
    y0 = np.asarray(y0, dtype=float)
    yp = np.asarray(yp, dtype=float)
    n = y0.size
    fs = float(fs_hz)
    dur = n / fs
    v0 = np.ones(n, bool) if valid0 is None else np.asarray(valid0, bool).copy()
    vp = np.ones(n, bool) if validp is None else np.asarray(validp, bool).copy()
    v0 &= np.isfinite(y0)
    vp &= np.isfinite(yp)
    y0 = np.where(v0, y0, 0.0)
    yp = np.where(vp, yp, 0.0)
    harm = [float(f) for f in harmonics_hz]
    mains = [float(f) for f in lines_hz]
    degs = _line_degrees(y0, yp, v0, vp, fs, harm, mains)
    line_list = list(zip(harm, degs, strict=True)) + [(f, 2) for f in mains if f < fs / 2]
    r0 = _remove_lines(y0, v0, fs, line_list)
    rp = _remove_lines(yp, vp, fs, line_list)
    w = np.ones(n)
    taper = max(1, int(0.05 * n))
    ramp = 0.5 * (1 - np.cos(np.pi * np.arange(taper) / taper))
    w[:taper], w[-taper:] = ramp, ramp[::-1]
    scale = np.sqrt(2.0 / (fs * np.sum(w**2)))
    yf0 = np.fft.rfft(r0 * w) * scale
    yfp = np.fft.rfft(rp * w) * scale
    freq = np.fft.rfftfreq(n, 1.0 / fs)
    x = yfp * np.conj(yf0)
    p0, pp = np.abs(yf0) ** 2, np.abs(yfp) ** 2
    # bins near lines are unusable
    near = np.zeros(freq.size, bool)
    for f, deg in zip(harm, degs, strict=True):
        near |= np.abs(freq - f) <= max((deg / 2.0 + 1.5) / dur, 0.25)
    # other multiples of the forcing: left out only where the spectra show a line there
    df = freq[1]
    k_max = min(int(min(1500.0, 0.4 * fs) / max(f0_hz, 1e-3)), 2000)
    for k in range(1, k_max + 1):
        fk = k * f0_hz
        if min((abs(fk - f) for f in harm), default=np.inf) < 1.0 / dur:
            continue
        c = round(fk / df)
        lo, hi = max(c - int(np.ceil(12.0 / (dur * df))), 0), c + int(np.ceil(12.0 / (dur * df))) + 1
        d = np.abs(freq[lo:hi] - fk)
        inner, outer = d <= 1.5 / dur, (d > 4.0 / dur) & (d <= 12.0 / dur)
        if inner.any() and outer.any() and max(np.max(p0[lo:hi][inner]) / np.median(p0[lo:hi][outer]),
                                               np.max(pp[lo:hi][inner]) / np.median(pp[lo:hi][outer])) > 30.0:
            near[lo:hi] |= d <= 3.0 / dur
    for f in mains:
        for k in range(1, int(fs / 2 / f) + 1):
            near |= np.abs(freq - k * f) <= 3.0
    # common lamp noise: the real cross-power where no natural noise lives
    lamp_use = (freq >= 35.0) & (freq <= min(1500.0, 0.4 * fs)) & ~near
    amp, alpha = _lamp(freq, x, lamp_use)
    xn = x.copy()
    pos = freq > 0
    xn[pos] -= amp * freq[pos] ** -alpha
    # analysis band
    f_lo = max(0.25, 2.0 / dur)
    f_hi = min(28.0, 1.5 * max(harm) + 1.0)
    use = (freq >= f_lo) & (freq <= f_hi) & ~near
    half = max(4, round(0.75 * dur))
    p0s = _smooth(p0, use, half)
    pps = _smooth(pp, use, half)
    knots = np.unique(np.concatenate([[0.0], harm, [f_hi]]))
    ctx = _context(freq, xn, p0s, pps, use, knots, half, dur)
    full, sols = _fit(ctx, dx_m, 0.8 * dur)
    idx = np.flatnonzero(use)
    subs = []
    for parity in (0, 1):
        u = np.zeros(freq.size, bool)
        u[idx[parity::2]] = True
        # every other bin: a delay is known modulo dur / 2 only
        subs.append(_fit(_context(freq, xn, p0s, pps, u, knots, half, dur), dx_m, 0.45 * dur)[0])
    out = []
    for f in harm:
        hk = _hat_basis(np.array([f]), knots)[0]
        phi = _lockin_phase(y0, v0, fs, f) - _lockin_phase(yp, vp, fs, f)
        phi = float(np.angle(np.exp(1j * phi)))
        if not full.ok:
            out.append(RefCount(f, None, None, False, phi, None))
            continue
        th = float(hk @ full.params)
        err = float(np.sqrt(max(hk @ full.cov @ hk, 0.0)))
        nn = round((th - phi) / (2 * np.pi))
        snapped = phi + 2 * np.pi * nn
        sub_n = [round((float(hk @ s.params) - phi) / (2 * np.pi)) if s.ok else None for s in subs]
        confident = (err < np.pi / 4 and abs(th - snapped) < 2.5 * err and all(m == nn for m in sub_n))
        if confident:
            lr = min(_profile_lr(ctx, full, hk, s, sols) for s in (-1, 1))
            confident = 2.0 * lr > LR_MIN
        out.append(RefCount(f, th, err, bool(confident), phi, snapped / (2 * np.pi)))
    return out
