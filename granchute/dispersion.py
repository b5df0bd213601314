"""Dispersion relation from probes: spatial growth rate σ(f) and phase velocity v_φ(f).

Forterre & Pouliquen (2003), §3.3, eqs. (3.1)–(3.2): with δh_f = a_0 e^{σx} cos(2π f (t − x/v_φ)),

    σ(f) = ln(a_f(x2)/a_f(x1)) / (x2 − x1),        v_φ(f) = 2π (x2 − x1) f / (φ_f(x2) − φ_f(x1)),

for every probe pair, and (their fig. 7) from exponential fits over all probes: ln a = ln a0 + σ x
and φ = φ0 + (2π f / v_φ) x, weighted by the 1σ errors of each harmonic.

**The integer cycle count.** Measured phases are known modulo 2π; Δφ = Δφ_wrapped + 2π n. The
harmonics of one forcing carry no information about n (REFERENCE §5). It is fixed per harmonic
and probe, relative to the most upstream probe, by the first of these that is safe:

1. ``"progressive"`` (spatial): a prediction from the wavenumber of probes already resolved at
   this harmonic, closer to the reference; accepted when its 3σ statistical error is below half a
   cycle and the measured phase lies within ``margin_min`` cycles of it.
2. ``"broadband"``: the cross-spectral phase of broadband content (natural noise, transients)
   integrated up from f = 0 (:func:`granchute.signal.cross_spectral_phase`) — the phase delay,
   not the group delay that a cross-correlation gives (REFERENCE §5: the two differ by 2–8 % at
   1–3 Hz, a wrong cycle at 40 cycles). Used only when that content propagates
   (:attr:`granchute.signal.CrossPhase.propagating`): common-mode lamp drift and detector noise
   carry no delay and would give a zero cycle count.
3. ``"progressive"`` (harmonic chain): for the probe next to the reference, the lower harmonic's
   phase scaled by k/(k − 1), when the assumed dispersion (``dispersion_tolerance``) cannot move it
   by half a cycle.
4. ``"speed-guess"``: the user's phase-velocity guess (``--speed-guess-m-s``), or the one a
   campaign passes from the previous frequency on the same flow. An explicit prior comes before
   the close-pair premise, which fails silently once the closest pair spans more than a wavelength.
5. ``"close-pair"``: for the fundamental at the probe next to the reference, the premise that the
   pair is less than one wavelength apart, 0 < Δφ < 2π (used by default only with ≥ 3 probes whose
   closest pair is at most a third of the array).

Every method must give a positive phase delay (Δφ > 0 for a downstream probe): forced waves travel
downstream.

The margin reported is 0.5 − |residual| in cycles (how far the measured phase is from the
ambiguity with the next cycle count). When no method is safe the phase velocity is ``None`` with a
warning — never a silent guess. σ never needs the cycle count.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from granchute.errors import DataQualityWarning, RecordingError
from granchute.signal import (
    DEFAULT_METHOD,
    CrossPhase,
    DeltaH,
    Harmonics,
    NoiseSpectra,
    cross_spectral_phase,
    estimate_forcing_hz,
    extract_harmonics,
    noise_spectra,
    recording_to_dh,
)

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

    from granchute.recording import Recording

__all__ = [
    "CycleResolution",
    "DispersionEntry",
    "DispersionTable",
    "analyze_file",
    "analyze_recording",
    "dispersion_from_probes",
    "pair_error_factor",
    "resolve_cycles",
]

MAINS_HZ = (50.0, 60.0)
"""Mains frequencies whose multiples (lamp flicker) are bridged in broadband cross-spectra."""


@dataclass(frozen=True)
class DispersionEntry:
    """One row of a dispersion table (DESIGN.md ``analyze`` contract).

    Attributes
    ----------
    harmonic : int
        1 for the fundamental.
    frequency_hz : float
        k f0 [Hz].
    probe_indices : tuple of int
        Probes used (recording order), upstream first.
    method : {"pair", "fit"}
        Two-probe formula (eqs. 3.1–3.2) or multi-probe exponential fit (fig. 7).
    extraction : {"lsq", "fft"}
        Harmonic extraction used.
    sigma_per_m, sigma_err_per_m : float or None
        Spatial growth rate σ and its 1σ error [1/m].
    phase_velocity_m_s, phase_velocity_err_m_s : float or None
        Phase velocity v_φ and its 1σ error [m/s]; None when the cycle count is unresolved.
    cycle_resolution : str or None
        How the integer cycle count was fixed (see the module docstring), or None.
    cycle_margin : float or None
        Distance to the next cycle-count ambiguity [cycles], ≤ 0.5.
    cycles : int or None
        Whole cycles in Δφ, floor(Δφ / 2π).
    delta_phase_rad : float or None
        Unwrapped phase difference (pairs) [rad].
    chi2 : float or None
        χ² of the amplitude fit (fits with ≥ 3 probes).
    """

    harmonic: int
    frequency_hz: float
    probe_indices: tuple[int, ...]
    method: Literal["pair", "fit"]
    extraction: str
    sigma_per_m: float | None
    sigma_err_per_m: float | None
    phase_velocity_m_s: float | None
    phase_velocity_err_m_s: float | None
    cycle_resolution: str | None
    cycle_margin: float | None
    cycles: int | None = None
    delta_phase_rad: float | None = None
    chi2: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """The row as a dict of plain Python values."""
        return {
            "harmonic": self.harmonic, "frequency_hz": self.frequency_hz,
            "probe_indices": list(self.probe_indices), "method": self.method, "extraction": self.extraction,
            "sigma_per_m": self.sigma_per_m, "sigma_err_per_m": self.sigma_err_per_m,
            "phase_velocity_m_s": self.phase_velocity_m_s, "phase_velocity_err_m_s": self.phase_velocity_err_m_s,
            "cycle_resolution": self.cycle_resolution, "cycle_margin": self.cycle_margin,
            "cycles": self.cycles, "delta_phase_rad": self.delta_phase_rad, "chi2": self.chi2,
        }


@dataclass(frozen=True, eq=False)
class CycleResolution:
    """Unwrapped phases of every probe and harmonic, relative to the most upstream probe.

    Attributes
    ----------
    reference : int
        Index of the reference (most upstream) probe.
    phase_rad : ndarray, shape (n_probes, K)
        Unwrapped φ_p − φ_ref [rad]; NaN where unresolved (0 for the reference).
    method : ndarray of object, shape (n_probes, K)
        Resolution method per entry (None where unresolved or for the reference).
    margin : ndarray, shape (n_probes, K)
        Margin [cycles] (NaN where unresolved; +inf for the reference).
    """

    reference: int
    phase_rad: NDArray[np.float64]
    method: NDArray[np.object_]
    margin: NDArray[np.float64]
    warnings: tuple[str, ...] = ()


def _wrap(x: float) -> float:
    return float(np.pi - np.mod(np.pi - x, 2 * np.pi))


def _check(res_rad: float) -> tuple[int, float]:
    """(n, margin) for a prediction minus the measured wrapped phase."""
    c = res_rad / (2 * np.pi)
    n = round(c)
    return int(n), float(0.5 - abs(c - n))


def resolve_cycles(
    harmonics: Harmonics,
    x_m: ArrayLike,
    *,
    dh: DeltaH | ArrayLike | None = None,
    fs_hz: float | None = None,
    speed_guess_m_s: float | None = None,
    margin_min: float = 0.25,
    close_pair_premise: bool | Literal["auto"] = "auto",
    dispersion_tolerance: float = 0.05,
    exclude_hz: Sequence[float] = (),
) -> CycleResolution:
    """Fix the integer cycle count of every probe's phase relative to the most upstream probe.

    See the module docstring for the methods and their order.

    Parameters
    ----------
    harmonics : Harmonics
        Harmonics of every probe.
    x_m : array_like, shape (n_probes,)
        Probe positions downstream of the nozzle [m].
    dh : DeltaH or array_like, optional
        δh of the same probes, for the broadband cross-spectral method.
    fs_hz : float, optional
        Rate of an array ``dh`` [Hz].
    speed_guess_m_s : float, optional
        A phase-velocity guess [m/s].
    margin_min : float, keyword-only
        Smallest accepted margin [cycles].
    close_pair_premise : bool or "auto", keyword-only
        Allow the close-pair premise 0 < Δφ < 2π at the fundamental. ``"auto"``: with ≥ 3 probes
        whose closest pair spans at most a third of the array.
    dispersion_tolerance : float, keyword-only
        Fractional change of v_φ allowed between successive harmonics in the harmonic chain.
    exclude_hz : sequence of float, keyword-only
        Further lines to bridge in the cross-spectra [Hz].
    """
    x = np.asarray(x_m, dtype=np.float64)
    P, K = harmonics.complex_amplitude.shape
    if x.shape != (P,):
        raise RecordingError(f"x_m has {x.size} positions for {P} probes; give one per probe")
    order = np.argsort(x, kind="stable")
    ref = int(order[0])
    phase = np.full((P, K), np.nan)
    meth = np.full((P, K), None, dtype=object)
    marg = np.full((P, K), np.nan)
    phase[ref] = 0.0
    marg[ref] = np.inf
    span = x[order[-1]] - x[ref]
    if close_pair_premise == "auto":
        premise = P >= 3 and (x[order[1]] - x[ref]) <= span / 3.0
    else:
        premise = bool(close_pair_premise)
    phi = harmonics.phase_rad
    perr = harmonics.phase_err_rad
    freqs = harmonics.frequency_hz
    warns: list[str] = []
    cross: dict[int, CrossPhase | None] = {}

    def broadband(p: int) -> CrossPhase | None:
        if dh is None:
            return None
        if p not in cross:
            fs: float | None
            if isinstance(dh, DeltaH):
                y, fs, m = dh.dh, dh.fs_hz, dh.mask
            else:
                y, fs, m = np.atleast_2d(np.asarray(dh)), fs_hz, None
            if fs is None:
                raise RecordingError("fs_hz is needed with an array dh for the broadband method")
            fmax = float(freqs[-1])
            lines = [*freqs.tolist(), *exclude_hz]
            for mains in MAINS_HZ:
                lines += [mains * j for j in range(1, int(fmax / mains) + 2)]
            mm = None if m is None else (m[ref] | m[p])
            cross[p] = cross_spectral_phase(y[ref], y[p], fs, exclude_hz=lines, f_max_hz=fmax, mask=mm,
                                            f_low_hz=0.25 * float(freqs[0]))
        return cross[p]

    for k in range(K):
        f = float(freqs[k])
        for p in (int(q) for q in order[1:]):
            dx = x[p] - x[ref]
            dw = _wrap(phi[p, k] - phi[ref, k])
            stat = math.hypot(perr[p, k], perr[ref, k])
            chosen: tuple[str, float, float] | None = None  # method, unwrapped, margin
            # 1. spatial progressive from resolved probes between
            rs = [q for q in order[1:] if q != p and x[q] < x[p] and np.isfinite(phase[q, k])]
            if rs and dx > 0:
                xq = np.array([x[q] - x[ref] for q in rs])
                ph = np.array([phase[q, k] for q in rs])
                wq = 1.0 / np.array([max(perr[q, k] ** 2 + perr[ref, k] ** 2, 1e-30) for q in rs])
                kap = float(np.sum(wq * xq * ph) / np.sum(wq * xq**2))
                kap_err = float(1.0 / math.sqrt(np.sum(wq * xq**2)))
                pred = kap * dx
                n, mg = _check(pred - dw)
                u = 3 * math.hypot(kap_err * dx, stat) / (2 * np.pi)
                if u < 0.5 and mg >= margin_min and dw + 2 * np.pi * n > 0:
                    chosen = ("progressive", dw + 2 * np.pi * n, mg)
            # 2. broadband cross-spectral phase, when the broadband content propagates
            if chosen is None:
                cp = broadband(p)
                th = cp.phase_at(f) if cp is not None and cp.propagating else None
                if cp is not None and th is not None and cp.gap_fraction(f) <= 0.5:
                    n, mg = _check(th - dw)
                    if mg >= margin_min and dw + 2 * np.pi * n > 0:
                        chosen = ("broadband", dw + 2 * np.pi * n, mg)
            # 3. harmonic chain at the probe next to the reference
            if chosen is None and p == order[1] and k > 0 and np.isfinite(phase[p, k - 1]):
                pred = phase[p, k - 1] * (k + 1) / k
                n, mg = _check(pred - dw)
                u = dispersion_tolerance * abs(pred) / (2 * np.pi) + 3 * stat * (k + 1) / k / (2 * np.pi)
                if u < 0.5 and mg >= margin_min and dw + 2 * np.pi * n > 0:
                    chosen = ("progressive", dw + 2 * np.pi * n, mg)
            # 4. speed guess
            guess_n = None
            if speed_guess_m_s is not None and speed_guess_m_s > 0 and dx > 0:
                pred = 2 * np.pi * f * dx / speed_guess_m_s
                gn, gmg = _check(pred - dw)
                guess_n = (gn, gmg)
                if chosen is None and gmg >= margin_min and dw + 2 * np.pi * gn > 0:
                    chosen = ("speed-guess", dw + 2 * np.pi * gn, gmg)
            # 5. close-pair premise 0 < Δφ < 2π at the fundamental
            if chosen is None and premise and k == 0 and p == order[1]:
                un = dw if dw > 0 else dw + 2 * np.pi
                mg = min(0.5, 1.0 - un / (2 * np.pi))
                if mg >= margin_min:
                    chosen = ("close-pair", un, mg)
            if chosen is None:
                continue
            mname, un, mg = chosen
            if guess_n is not None and mname != "speed-guess":
                gn, _ = guess_n
                if round((un - dw) / (2 * np.pi)) != gn:
                    warns.append(
                        f"harmonic {k + 1} ({f:g} Hz), probe {p}: the {mname} cycle count disagrees with "
                        f"--speed-guess-m-s {speed_guess_m_s:g} by {round((un - dw) / (2 * np.pi)) - gn:+d} cycles; "
                        f"kept the data's ({mname})"
                    )
            phase[p, k] = un
            meth[p, k] = mname
            marg[p, k] = mg
    return CycleResolution(reference=ref, phase_rad=phase, method=meth, margin=marg, warnings=tuple(warns))


def _delay_fit(q_i: NDArray[np.complex128], q_j: NDArray[np.complex128], nu: NDArray[np.float64], *,
               max_delay_s: float) -> tuple[float, complex, float, int]:
    """Fit q_j = g e^{−2πiντ} q_i on a uniform grid of bins (0 where unused): (τ [s], g, coherence, N)."""
    used = (q_i != 0) & (q_j != 0)
    N = int(used.sum())
    qi = np.where(used, q_i, 0)
    Si = float(np.sum(np.abs(qi) ** 2))
    Sj = float(np.sum(np.abs(np.where(used, q_j, 0)) ** 2))
    if N < 2 or not (Si > 0 and Sj > 0):
        return 0.0, 0j, 0.0, N
    C = np.conj(qi) * np.where(used, q_j, 0)
    bin_hz = float(nu[1] - nu[0])
    L = 8 * int(2 ** math.ceil(math.log2(C.size)))
    a = np.abs(np.fft.ifft(C, L))  # Σ_m C_m e^{2πi m t/L}: delay τ = t / (L bin_hz)
    tmax = min(L - 1, int(max_delay_s * L * bin_hz))
    t = int(np.argmax(a[: tmax + 1]))
    tt = float(t)
    if 0 < t < L - 1:
        den = a[t - 1] - 2 * a[t] + a[t + 1]
        if den < 0:
            tt = t + 0.5 * (a[t - 1] - a[t + 1]) / den
    tau = tt / (L * bin_hz)
    zt = complex(np.sum(C * np.exp(2j * np.pi * nu * tau)))
    return tau, zt / Si, abs(zt) ** 2 / (Si * Sj), N


def pair_error_factor(ns: NoiseSpectra, i: int, j: int, k: int, *, max_delay_fraction: float = 0.5,
                      false_alarm: float = 1e-3) -> float:
    """Variance of ln(c_j/c_i) at harmonic k over its value for independent probe noises.

    Noise that propagates from probe i to probe j (broadband natural noise) gives both harmonic
    estimates nearly the same relative error, which cancels in the ratio c_j/c_i that σ and v_φ
    come from (Forterre & Pouliquen 2003, eqs. 3.1–3.2). What is left is (a) the noise not common
    to the probes (detector noise, a gain g ≠ 1 of common content such as lamp flicker) and (b) the
    noise that enters probe j's record, or leaves probe i's, during the group delay τ: two
    independent segments of length τ, of variance 2 (τ/T) v_coh for a record of length T and a
    coherent relative variance v_coh per probe.

    Next to the harmonic the residual spectra relative to the harmonics obey
    q_j(ν) = g e^{−2πiντ} q_i(ν) + w(ν) (:class:`granchute.signal.NoiseSpectra`). τ is the peak of
    the phase transform of conj(q_i) q_j (between 0 and ``max_delay_fraction`` of the record). The
    incoherent part (a) is measured on windows shifted by τ, which hold the same propagated noise
    and so no edge terms:

        v_inc = ⟨|q′_j − ĝ e^{−2πiντ} q′_i|²⟩ + |ĝ − 1|² ⟨|q′_i|²⟩,   v_coh = (⟨|q_i|²⟩ + ⟨|q_j|²⟩ − v_inc)/2,

    and f = (v_inc + 2 (τ/T) v_coh) / (⟨|q_i|²⟩ + ⟨|q_j|²⟩). The edge term enters through its
    expectation: in one record it is a single random draw, which neighbouring bins do not sample
    independently. When the coherence is not significant (a chance peak at ``false_alarm`` among
    the delays searched), f is exactly 1: the probes' noises are treated as independent.

    Parameters
    ----------
    ns : NoiseSpectra
        From :func:`granchute.signal.noise_spectra` (with residuals).
    i, j : int
        Upstream and downstream probe.
    k : int
        Harmonic index (0 for the fundamental).
    max_delay_fraction : float, keyword-only
        Largest delay searched, as a fraction of the record.
    false_alarm : float, keyword-only
        Probability that independent noises pass the coherence test.

    Returns
    -------
    float
        f ≥ 0 (1 for independent noise), by which var(σ) and var(Δφ) of the pair scale.
    """
    nu = ns.offset_hz[k]
    q_i, q_j = ns.ratio[i, k], ns.ratio[j, k]
    T = 1.0 / ns.bin_hz
    tau, _, coh, N = _delay_fit(q_i, q_j, nu, max_delay_s=max_delay_fraction * T)
    if N < 6:
        return 1.0
    trials = max(1.0, max_delay_fraction * N)
    if coh < 1.0 - (false_alarm / trials) ** (1.0 / (N - 1)):
        return 1.0
    used = (q_i != 0) & (q_j != 0)
    v_tot = float(np.sum(np.abs(q_i[used]) ** 2) + np.sum(np.abs(q_j[used]) ** 2)) / N
    lag = round(tau * ns.fs_hz)
    a_i, a_j, nu2, frac = ns.aligned(i, j, lag, k)
    u2 = (a_i != 0) & (a_j != 0)
    N2 = int(u2.sum())
    if N2 < 6:
        return 1.0
    Si2 = float(np.sum(np.abs(a_i[u2]) ** 2))
    zt = complex(np.sum((np.conj(a_i) * a_j * np.exp(2j * np.pi * nu2 * tau))[u2]))
    g = zt / Si2
    resid = float(np.sum(np.abs(a_j - g * np.exp(-2j * np.pi * nu2 * tau) * a_i)[u2] ** 2))
    dof = N2 - 1.0
    v_inc = (resid / dof + max(abs(g - 1.0) ** 2 * Si2 / N2 - resid / (dof * N2), 0.0)) * frac
    v_coh = max(v_tot - v_inc, 0.0) / 2.0
    return float(min((v_inc + 2.0 * (tau / T) * v_coh) / v_tot, 1e3))


@dataclass(frozen=True, eq=False)
class DispersionTable:
    """σ(f) and v_φ(f) per harmonic, probe pair and multi-probe fit.

    Attributes
    ----------
    entries : tuple of DispersionEntry
        Pairs first, then fits, per harmonic.
    x_m : ndarray, shape (n_probes,)
        Probe positions [m].
    harmonics : Harmonics
        The harmonics the table was computed from.
    cycles : CycleResolution
        The unwrapped phases.
    warnings : tuple of str
        Why any value is None, and data-quality notes.
    recording : str or None
        Source of the recording (as given).
    forcing_hz_source : str or None
        ``"given"`` or ``"estimated"`` (by :func:`analyze_recording`).
    """

    entries: tuple[DispersionEntry, ...]
    x_m: NDArray[np.float64]
    harmonics: Harmonics
    cycles: CycleResolution
    warnings: tuple[str, ...] = ()
    recording: str | None = None
    forcing_hz_source: str | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> list[dict[str, Any]]:
        """The rows as dicts with the DESIGN.md keys (plus ``recording`` when known)."""
        rows = []
        for e in self.entries:
            d = e.to_dict()
            if self.recording is not None:
                d = {"recording": self.recording, **d}
            rows.append(d)
        return rows

    def to_frame(self) -> pd.DataFrame:
        """One row per entry (pandas)."""
        import pandas as pd

        rows = self.to_dict()
        for r in rows:
            r["probe_indices"] = ",".join(str(i) for i in r["probe_indices"])
        return pd.DataFrame(rows)

    def probes_frame(self) -> dict[str, Any]:
        """Keyword arguments of ``plots.plot_amplitude_vs_x``: x_m, amplitude_m (n_probes, K) in metres
        (units of L_a when L_a is unknown), frequency_hz and the fitted (or far-pair) sigma_per_m."""
        h = self.harmonics
        sig: list[float] = []
        for k in h.harmonic:
            rows = [e for e in self.entries if e.harmonic == k and e.sigma_per_m is not None]
            fits = [e for e in rows if e.method == "fit"]
            best = fits[0] if fits else max(rows, key=lambda e: abs(self.x_m[e.probe_indices[-1]]
                                                                   - self.x_m[e.probe_indices[0]]))
            sig.append(float(best.sigma_per_m) if best.sigma_per_m is not None else float("nan"))
        return {"x_m": self.x_m, "amplitude_m": h.amplitude, "frequency_hz": h.frequency_hz.tolist(),
                "sigma_per_m": sig}

    def probes(self) -> list[dict[str, Any]]:
        """Per-probe amplitudes (metres, None when L_a is unknown) and wrapped phases, per harmonic."""
        h = self.harmonics
        out = []
        for p in range(h.n_probes):
            amp: list[float | None] = h.amplitude[p].tolist() if h.unit == "m" else [None] * h.harmonic.size
            d: dict[str, Any] = {"x_m": float(self.x_m[p]), "amplitude_m": amp,
                                 "phase_rad": h.phase_rad[p].tolist(),
                                 "amplitude_err_m": h.amplitude_err[p].tolist() if h.unit == "m" else None,
                                 "phase_err_rad": h.phase_err_rad[p].tolist()}
            if self.recording is not None:
                d = {"recording": self.recording, **d}
            out.append(d)
        return out


def dispersion_from_probes(
    harmonics: Harmonics,
    x_m: ArrayLike,
    *,
    dh: DeltaH | ArrayLike | None = None,
    fs_hz: float | None = None,
    speed_guess_m_s: float | None = None,
    margin_min: float = 0.25,
    close_pair_premise: bool | Literal["auto"] = "auto",
    recording: str | None = None,
    correlated_errors: bool = True,
    broadband: bool = True,
) -> DispersionTable:
    """σ(f) and v_φ(f) from every probe pair (eqs. 3.1–3.2) and from multi-probe fits (fig. 7).

    Errors are 1σ, propagated from the harmonics' errors (noise around each harmonic and
    cycle-to-cycle scatter): err(σ) = √((δa1/a1)² + (δa2/a2)²)/Δx and
    err(v_φ)/v_φ = √(δφ1² + δφ2²)/Δφ (REFERENCE §5) for independent probe noises. When ``dh`` is
    given, noise correlated between probes (broadband natural noise propagating downstream) is
    measured from the residual spectra next to each harmonic and both errors of a pair scale by
    √f (:func:`pair_error_factor`); the fits are then generalised least squares with the
    covariance between probes C_ij = (1 − f_ij)(v_i + v_j)/2 that the pairs imply.

    Parameters
    ----------
    harmonics : Harmonics
        From :func:`granchute.signal.extract_harmonics`.
    x_m : array_like, shape (n_probes,)
        Probe positions [m].
    dh, fs_hz, speed_guess_m_s, margin_min, close_pair_premise
        Passed to :func:`resolve_cycles`.
    recording : str, optional
        Name carried in the rows.
    correlated_errors : bool, keyword-only
        Measure the noise correlation between probes from ``dh`` (default); False treats the
        probes' noises as independent.
    broadband : bool, keyword-only
        Let ``dh`` fix cycle counts by the broadband cross-spectral method (default).

    Returns
    -------
    DispersionTable
    """
    x = np.asarray(x_m, dtype=np.float64)
    P, K = harmonics.complex_amplitude.shape
    if P < 2:
        raise RecordingError(f"{P} probe: the dispersion relation needs at least two probes")
    if np.unique(x).size != x.size:
        raise RecordingError(f"probe_x_m={x.tolist()} holds equal positions; give distinct probe positions")
    cyc = resolve_cycles(harmonics, x, dh=dh if broadband else None, fs_hz=fs_hz, speed_guess_m_s=speed_guess_m_s,
                         margin_min=margin_min, close_pair_premise=close_pair_premise)
    warns = list(cyc.warnings)
    factor = np.ones((K, P, P))

    def order_pair(i: int, j: int) -> tuple[int, int]:
        return (i, j) if x[i] <= x[j] else (j, i)

    if dh is not None and correlated_errors:
        ns = noise_spectra(dh, harmonics, fs_hz if not isinstance(dh, DeltaH) else None)
        for k in range(K):
            for i in range(P):
                for j in range(i + 1, P):
                    factor[k, i, j] = factor[k, j, i] = pair_error_factor(ns, order_pair(i, j)[0],
                                                                          order_pair(i, j)[1], k)
    a, ae = harmonics.amplitude, harmonics.amplitude_err
    pe = harmonics.phase_err_rad
    with np.errstate(divide="ignore", invalid="ignore"):
        lna = np.log(a)
        lna_err = ae / a
    order = [int(i) for i in np.argsort(x, kind="stable")]
    entries: list[DispersionEntry] = []
    ext = harmonics.method

    def fnum(v: float) -> float | None:
        return float(v) if v is not None and math.isfinite(v) else None

    for k in range(K):
        f = float(harmonics.frequency_hz[k])
        for ii in range(P):
            for jj in range(ii + 1, P):
                i, j = order[ii], order[jj]
                dx = x[j] - x[i]
                sig = (lna[j, k] - lna[i, k]) / dx
                corr = math.sqrt(factor[k, i, j])
                sig_e = math.hypot(lna_err[i, k], lna_err[j, k]) * corr / dx
                dphi = cyc.phase_rad[j, k] - cyc.phase_rad[i, k]
                v = v_e = None
                res = None
                margin = None
                ncyc = None
                if math.isfinite(dphi):
                    ms = [m for m in (cyc.method[i, k], cyc.method[j, k]) if m is not None]
                    res = "+".join(dict.fromkeys(ms)) if ms else None
                    margin = float(min(cyc.margin[i, k], cyc.margin[j, k]))
                    ncyc = math.floor(dphi / (2 * np.pi))
                    if dphi != 0:
                        v = 2 * np.pi * f * dx / dphi
                        v_e = abs(v) * math.hypot(pe[i, k], pe[j, k]) * corr / abs(dphi)
                    if dphi <= 0:
                        warns.append(f"harmonic {k + 1} ({f:g} Hz), probes {i}-{j}: the phase decreases "
                                     f"downstream (Δφ = {dphi:.3g} rad): an upstream-travelling wave?")
                else:
                    warns.append(
                        f"harmonic {k + 1} ({f:g} Hz), probes {i}-{j}: the integer cycle count is unresolved "
                        f"(no safe close pair, no coherent broadband content, no speed guess); phase velocity "
                        f"is null: give --speed-guess-m-s"
                    )
                entries.append(DispersionEntry(
                    harmonic=k + 1, frequency_hz=f, probe_indices=(i, j), method="pair", extraction=ext,
                    sigma_per_m=fnum(sig), sigma_err_per_m=fnum(sig_e), phase_velocity_m_s=fnum(v) if v else None,
                    phase_velocity_err_m_s=fnum(v_e) if v_e is not None else None, cycle_resolution=res,
                    cycle_margin=fnum(margin) if margin is not None else None, cycles=ncyc,
                    delta_phase_rad=fnum(dphi)))
        if P >= 3:
            entries.append(_fit_entry(k, f, x=x, lna=lna[:, k], lna_err=lna_err[:, k], cyc=cyc, pe=pe[:, k],
                                      ext=ext, warns=warns, factor=factor[k]))
    hw = list(harmonics.warnings)
    for k in range(K):
        for p in range(P):
            if a[p, k] < 3 * ae[p, k]:
                hw.append(f"harmonic {k + 1} at probe {p}: amplitude below 3σ of the noise (SNR "
                          f"{a[p, k] / ae[p, k]:.2g}); its σ and v_φ are noise-dominated")
    return DispersionTable(entries=tuple(entries), x_m=x, harmonics=harmonics, cycles=cyc,
                           warnings=tuple(hw + warns), recording=recording)


def _wls_slope(x: NDArray[np.float64], y: NDArray[np.float64], e: NDArray[np.float64],
               factor: NDArray[np.float64] | None = None) -> tuple[float, float, float]:
    """Straight-line fit y = a + s x: (slope, 1σ error, χ²).

    Weighted least squares with errors ``e``; with ``factor`` (pair variance factors f_ij,
    :func:`pair_error_factor`), generalised least squares with C_ii = e_i², C_ij = (1 − f_ij)(e_i² + e_j²)/2.
    """
    v = e**2
    if factor is None or np.all(factor == 1.0):
        Ci = np.diag(1.0 / v)
    else:
        C = (1.0 - factor) * (v[:, None] + v[None, :]) / 2.0
        np.fill_diagonal(C, v)
        lam, U = np.linalg.eigh(C)
        lam = np.maximum(lam, 1e-6 * float(np.max(lam)))
        Ci = (U / lam) @ U.T
    X = np.column_stack([np.ones_like(x), x])
    F = X.T @ Ci @ X
    Fi = np.linalg.inv(F)
    beta = Fi @ (X.T @ Ci @ y)
    r = y - X @ beta
    chi2 = float(r @ Ci @ r)
    return float(beta[1]), float(math.sqrt(Fi[1, 1])), chi2


def _fit_entry(k: int, f: float, *, x: NDArray[np.float64], lna: NDArray[np.float64], lna_err: NDArray[np.float64],
               cyc: CycleResolution, pe: NDArray[np.float64], ext: str, warns: list[str],
               factor: NDArray[np.float64] | None = None) -> DispersionEntry:
    ok = np.isfinite(lna) & np.isfinite(lna_err) & (lna_err > 0)
    sig = sig_e = chi2 = None
    fac = np.ones((x.size, x.size)) if factor is None else factor
    if ok.sum() >= 2:
        s, se, c2 = _wls_slope(x[ok], lna[ok], lna_err[ok], fac[np.ix_(ok, ok)])
        sig, sig_e, chi2 = s, se, c2
    resolved = np.isfinite(cyc.phase_rad[:, k]) & (pe > 0)
    v = v_e = None
    res = margin = None
    if resolved.sum() >= 3:
        kap, kap_e, _ = _wls_slope(x[resolved], cyc.phase_rad[resolved, k], pe[resolved],
                                   fac[np.ix_(resolved, resolved)])
        if kap > 0:
            v = 2 * np.pi * f / kap
            v_e = v * kap_e / kap
        ms = [m for m in cyc.method[resolved, k] if m is not None]
        res = "+".join(dict.fromkeys(ms)) or None
        margin = float(np.min(cyc.margin[resolved, k]))
    else:
        warns.append(f"harmonic {k + 1} ({f:g} Hz), fit: fewer than 3 probes have a resolved cycle count; "
                     f"the fit's phase velocity is null")
    idx = tuple(int(i) for i in np.argsort(x, kind="stable"))
    return DispersionEntry(harmonic=k + 1, frequency_hz=f, probe_indices=idx, method="fit", extraction=ext,
                           sigma_per_m=sig, sigma_err_per_m=sig_e, phase_velocity_m_s=v, phase_velocity_err_m_s=v_e,
                           cycle_resolution=res, cycle_margin=margin, chi2=chi2)


def analyze_recording(
    rec: Recording,
    *,
    harmonics: int = 10,
    method: Literal["lsq", "fft"] = DEFAULT_METHOD,
    speed_guess_m_s: float | None = None,
    block: int | Literal["auto"] = "auto",
    margin_min: float = 0.25,
    broadband: bool = True,
    chunks: Iterable[NDArray[Any]] | None = None,
    chunk_samples: int = 1 << 20,
) -> DispersionTable:
    """The whole chain on one recording: counts → δh → harmonics → σ(f), v_φ(f).

    Uses the recording's metadata: ``forcing_hz`` (estimated and refined from the data when
    absent), ``la_m`` (or the named ``material``'s; amplitudes are in units of L_a with a warning
    when neither is known), ``dark_counts``, the ADC range and ``t0_s``. Harmonics above the
    Nyquist frequency of the block-averaged signal are dropped with a warning.

    Parameters
    ----------
    rec : Recording
        The recording (an array or a memmap intensity; read in chunks).
    harmonics : int, keyword-only
        K [-].
    method : {"lsq", "fft"}, keyword-only
        Harmonic extraction.
    speed_guess_m_s : float, keyword-only
        Phase-velocity guess for the cycle count [m/s].
    block : int or "auto", keyword-only
        Counts averaged before the log (see :func:`granchute.signal.counts_to_dh`).
    margin_min : float, keyword-only
        Smallest accepted cycle margin [cycles].
    broadband : bool, keyword-only
        Allow the broadband cross-spectral method; False also skips the noise-correlation
        measurement of the errors (the probes' noises are then treated as independent).
    chunks : iterable of ndarray, keyword-only
        Blocks of counts (n_probes, m) to read instead of ``rec.intensity`` (bounded memory);
        ``rec`` then supplies the metadata only (see :func:`analyze_file`).
    chunk_samples : int, keyword-only
        Samples per probe read at a time.

    Returns
    -------
    DispersionTable
        With ``recording`` set to the recording's source and ``forcing_hz_source``.
    """
    warns: list[str] = []
    la: float | None = rec.la_m
    if la is None and rec.material is not None:
        from granchute.materials import get_material

        try:
            la = get_material(rec.material).la_m
        except Exception as exc:  # an unknown material name only loses L_a
            warns.append(f"{rec.source}: material {rec.material!r} is unknown ({exc}); L_a not taken from it")
    if la is None:
        warns.append(f"{rec.source or 'recording'}: L_a is unknown (no --la-mm, no la_m in the file, no material): "
                     f"amplitudes in metres are null; σ and v_φ do not need it")
    if la is not None and la != rec.la_m:
        rec = rec.with_overrides(la_m=la)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", DataQualityWarning)
        dh = recording_to_dh(rec, chunks=chunks, block=block, chunk_samples=chunk_samples)
    warns += [str(w.message) for w in caught]
    if rec.forcing_hz is not None:
        f0 = rec.forcing_hz
        src = "given"
    else:
        est = estimate_forcing_hz(dh, harmonics=harmonics)
        f0 = est.frequency_hz
        src = "estimated"
        warns.append(f"{rec.source or 'recording'}: forcing frequency estimated from the data: "
                     f"{f0:.6f} ± {est.frequency_err_hz:.2g} Hz (give --forcing-hz to fix it)")
    K = int(harmonics)
    kmax = math.floor((dh.fs_hz / 2.0) / f0 * 0.999)
    if K > kmax:
        warns.append(f"{rec.source or 'recording'}: only {kmax} harmonics of {f0:g} Hz lie below the Nyquist "
                     f"frequency {dh.fs_hz / 2:g} Hz; analysed {kmax}")
        K = kmax
    if K < 1:
        raise RecordingError(f"{rec.source}: forcing frequency {f0:g} Hz is above the Nyquist frequency of the "
                             f"block-averaged signal ({dh.fs_hz / 2:g} Hz); use a shorter block")
    H = extract_harmonics(dh, f0_hz=f0, harmonics=K, method=method)
    table = dispersion_from_probes(H, rec.probe_x_m, dh=dh if broadband else None,
                                   speed_guess_m_s=speed_guess_m_s, margin_min=margin_min,
                                   recording=rec.source)
    return DispersionTable(entries=table.entries, x_m=table.x_m, harmonics=H, cycles=table.cycles,
                           warnings=tuple(warns) + table.warnings, recording=rec.source,
                           forcing_hz_source=src, extra={"forcing_hz": f0, "block": dh.block,
                                                         "n_nonpositive": dh.n_nonpositive.tolist(),
                                                         "n_saturated": dh.n_saturated.tolist()})


def analyze_file(path: str, *, chunk_samples: int = 1 << 20, **options: Any) -> DispersionTable:
    """:func:`analyze_recording` on a file, read chunk by chunk in bounded memory.

    Parameters
    ----------
    path : str
        Recording file (any registered format); the name is carried in the rows as given.
    chunk_samples : int, keyword-only
        Samples per probe read at a time.
    **options
        Recording overrides (``la_m``, ``forcing_hz``, ``probe_x_m``, ``dark_counts``, ``fs_hz``;
        None values are ignored) and :func:`analyze_recording` options (``harmonics``, ``method``,
        ``speed_guess_m_s``, ``block``, ``margin_min``, ``broadband``).
    """
    from granchute.recording import iter_chunks, read_header

    analysis_keys = ("harmonics", "method", "speed_guess_m_s", "block", "margin_min", "broadband")
    opts = {k: options.pop(k) for k in analysis_keys if k in options}
    overrides = {k: v for k, v in options.items() if v is not None}
    header = read_header(path, **overrides)
    meta = header.meta.with_overrides(source=str(path))
    blocks = (blk for _, blk in iter_chunks(path, chunk_samples=chunk_samples, **overrides))
    return analyze_recording(meta, chunks=blocks, chunk_samples=chunk_samples, **opts)
