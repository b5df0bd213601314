"""σ(f) and v_φ(f) with their errors from every probe pair and from multi-probe fits.

Forterre & Pouliquen (2003), §3.3, eqs. (3.1)–(3.2): with δh_f = a_0 e^{σx} cos(2π f (t − x/v_φ)),

    σ(f) = ln(a_f(x2)/a_f(x1)) / (x2 − x1),        v_φ(f) = 2π (x2 − x1) f / (φ_f(x2) − φ_f(x1)),

for every probe pair, and (their fig. 7) from exponential fits over all probes: ln a = ln a0 + σ x
and φ = φ0 + (2π f / v_φ) x, weighted by the 1σ errors of each harmonic (docs/signal.md).
σ never needs the cycle count; v_φ does (docs/cycles.md).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from granchute._numerics import weighted_least_squares
from granchute._runtime import single_thread_blas
from granchute.dispersion._cycles import CycleResolution, resolve_cycles
from granchute.dispersion._noise import pair_error_factors
from granchute.dispersion._table import DispersionEntry, DispersionTable
from granchute.errors import RecordingError
from granchute.signal import DeltaH, Harmonics

__all__ = ["dispersion_from_probes", "group_warnings", "with_cycles"]


@dataclass(frozen=True, eq=False)
class _ProbeData:
    """What every row of one table is computed from.

    ``ln_amp``, ``ln_amp_err`` (relative amplitude error) and ``phase_err`` [rad] have shape
    (n_probes, K); ``factor`` (K, n_probes, n_probes) holds the pair variance factors f_ij.
    """

    x: NDArray[np.float64]
    order: tuple[int, ...]
    ln_amp: NDArray[np.float64]
    ln_amp_err: NDArray[np.float64]
    phase_err: NDArray[np.float64]
    factor: NDArray[np.float64]
    cycles: CycleResolution
    extraction: str


def _finite(v: float | None) -> float | None:
    return float(v) if v is not None and math.isfinite(v) else None


def _methods(methods: Iterable[str | None]) -> str | None:
    """The resolution methods of the probes involved, joined with "+" in first-seen order."""
    ms = [part for m in methods if m is not None for part in m.split("+")]
    return "+".join(dict.fromkeys(ms)) or None


_UNRESOLVED = ("the integer cycle count is unresolved (no estimate from the data, no speed guess precise "
               "enough, no checked close pair); the phase velocity is null: give --speed-guess-m-s with its "
               "uncertainty, add a probe closer to the reference, or record longer with natural noise")
_FEW_RESOLVED = "fewer than 3 probes have a resolved cycle count; the fit's phase velocity is null"
_WEAK = "amplitude below 3σ of the noise; σ and v_φ there are noise-dominated"


def _guess_rel(cycles: CycleResolution, probes: Sequence[int], k: int) -> float:
    """Largest relative speed-guess uncertainty the counts of these probes at harmonic k rest on."""
    g = cycles.guess_rel_err
    return 0.0 if g is None else float(max(g[q, k] for q in probes))


def group_warnings(lines: Sequence[str]) -> list[str]:
    """Merge ``"kind\\0where\\0harmonic"`` lines into one line per kind and place, listing the harmonics.

    Other lines are kept as they are, in order; the merged lines take the place of the first of their kind.
    """
    out: list[str | tuple[str, str]] = []
    groups: dict[tuple[str, str], list[str]] = {}
    for w in lines:
        parts = w.split("\0")
        if len(parts) != 3:
            out.append(w)
            continue
        key = (parts[0], parts[1])
        if key not in groups:
            groups[key] = []
            out.append(key)
        if parts[2] not in groups[key]:
            groups[key].append(parts[2])
    merged = []
    for item in out:
        if isinstance(item, tuple):
            ks = groups[item]
            label = "harmonic" if len(ks) == 1 else "harmonics"
            merged.append(f"{label} {', '.join(ks)}, {item[1]}: {item[0]}")
        else:
            merged.append(item)
    return merged


def _pair_entry(d: _ProbeData, k: int, f: float, i: int, j: int, *, warns: list[str]) -> DispersionEntry:
    """Eqs. 3.1–3.2 for probes i upstream of j, with 1σ errors scaled by √f_ij (docs/signal.md)."""
    dx = d.x[j] - d.x[i]
    sig = (d.ln_amp[j, k] - d.ln_amp[i, k]) / dx
    corr = math.sqrt(d.factor[k, i, j])
    sig_e = math.hypot(d.ln_amp_err[i, k], d.ln_amp_err[j, k]) * corr / dx
    dphi = d.cycles.phase_rad[j, k] - d.cycles.phase_rad[i, k]
    v = v_e = res = margin = ncyc = None
    if math.isfinite(dphi):
        res = _methods((d.cycles.method[i, k], d.cycles.method[j, k]))
        margin = float(min(d.cycles.margin[i, k], d.cycles.margin[j, k]))
        ncyc = math.floor(dphi / (2 * np.pi))
        if dphi != 0:
            v = 2 * np.pi * f * dx / dphi
            v_e = abs(v) * math.hypot(d.phase_err[i, k], d.phase_err[j, k]) * corr / abs(dphi)
            v_e = math.hypot(v_e, abs(v) * _guess_rel(d.cycles, (i, j), k))
        if dphi <= 0:
            warns.append(f"harmonic {k + 1} ({f:g} Hz), probes {i}-{j}: the phase decreases "
                         f"downstream (Δφ = {dphi:.3g} rad): an upstream-travelling wave?")
    else:
        warns.append(f"{_UNRESOLVED}\0probes {i}-{j}\0{k + 1}")
    return DispersionEntry(
        harmonic=k + 1, frequency_hz=f, probe_indices=(i, j), method="pair", extraction=d.extraction,
        sigma_per_m=_finite(sig), sigma_err_per_m=_finite(sig_e), phase_velocity_m_s=_finite(v) if v else None,
        phase_velocity_err_m_s=_finite(v_e), cycle_resolution=res, cycle_margin=_finite(margin), cycles=ncyc,
        delta_phase_rad=_finite(dphi))


def _line_fit(x: NDArray[np.float64], y: NDArray[np.float64], e: NDArray[np.float64],
              factor: NDArray[np.float64]) -> tuple[float, float, float]:
    """Straight-line fit y = a + s x: (slope, 1σ error, χ²).

    Weighted least squares with errors ``e``. When some pair variance factor f_ij
    (:func:`pair_error_factor`) differs from 1, the probes' errors are correlated,
    C_ii = e_i², C_ij = (1 − f_ij)(e_i² + e_j²)/2 (docs/signal.md), and the slope's error is
    propagated through C (the sandwich (AᵀWA)⁻¹ AᵀW C WA (AᵀWA)⁻¹, C's negative eigenvalues set to 0)
    rather than fitted with C⁻¹: each f_ij is measured from a few bins next to the harmonic, and a
    generalised least squares would trust a direction in which the measured C happens to be nearly
    singular (an error bar 40× smaller than the best pair's, 57σ off, on a record with common lamp
    noise and no natural noise).

    The error is the larger of the propagated one and the scatter error, the weighted fit's error
    times √(χ²/dof) of its residuals (with uneven spacings an error that the harmonics or the
    correlation between probes misjudge shows as scatter about the line). Only with 2 or more
    degrees of freedom (4 probes): one χ² draw would inflate a 3-probe fit's 1σ coverage to ~75 %.
    """
    design = np.column_stack([np.ones_like(x), x])
    fit = weighted_least_squares(design, y, sigma=e)
    slope, err, chi2 = float(fit.coefficients[1]), float(fit.errors[1]), fit.chi2
    dof = x.size - 2
    scatter = err * math.sqrt(chi2 / dof) if dof >= 2 else 0.0  # the slope's error from the residuals
    if not np.all(factor == 1.0):
        v = e**2
        C = (1.0 - factor) * (v[:, None] + v[None, :]) / 2.0
        np.fill_diagonal(C, v)
        lam, U = np.linalg.eigh(C)
        C = (U * np.maximum(lam, 0.0)) @ U.T
        W = design / v[:, None]                      # W A with W = diag(1/e²)
        B = np.linalg.solve(design.T @ W, W.T)       # (AᵀWA)⁻¹ AᵀW: the fit's weights
        err = float(math.sqrt(max(float(B[1] @ C @ B[1]), 0.0)))
        r = y - design @ np.asarray(fit.coefficients)
        chi2 = float(r @ np.linalg.pinv(C, rcond=1e-6, hermitian=True) @ r)
    return slope, max(err, scatter), chi2


def _fit_entry(d: _ProbeData, k: int, f: float, warns: list[str]) -> DispersionEntry:
    """The exponential fits of fig. 7 over every probe: σ from ln a(x), v_φ from the unwrapped φ(x)."""
    lna, lna_err, pe, fac = d.ln_amp[:, k], d.ln_amp_err[:, k], d.phase_err[:, k], d.factor[k]
    ok = np.isfinite(lna) & np.isfinite(lna_err) & (lna_err > 0)
    sig = sig_e = chi2 = None
    if ok.sum() >= 2:
        sig, sig_e, chi2 = _line_fit(d.x[ok], lna[ok], lna_err[ok], fac[np.ix_(ok, ok)])
    resolved = np.isfinite(d.cycles.phase_rad[:, k]) & (pe > 0)
    v = v_e = res = margin = None
    if resolved.sum() >= 3:
        kap, kap_e, _ = _line_fit(d.x[resolved], d.cycles.phase_rad[resolved, k], pe[resolved],
                                  fac[np.ix_(resolved, resolved)])
        if kap > 0:
            v = 2 * np.pi * f / kap
            v_e = math.hypot(v * kap_e / kap, v * _guess_rel(d.cycles, np.flatnonzero(resolved).tolist(), k))
        res = _methods(d.cycles.method[resolved, k])
        margin = float(np.min(d.cycles.margin[resolved, k]))
    else:
        warns.append(f"{_FEW_RESOLVED}\0fit\0{k + 1}")
    return DispersionEntry(harmonic=k + 1, frequency_hz=f, probe_indices=d.order, method="fit",
                           extraction=d.extraction, sigma_per_m=sig, sigma_err_per_m=sig_e,
                           phase_velocity_m_s=v, phase_velocity_err_m_s=v_e, cycle_resolution=res,
                           cycle_margin=margin, chi2=chi2)


def _weak_harmonic_warnings(harmonics: Harmonics) -> list[str]:
    """The harmonics' own warnings, and one per probe and harmonic whose amplitude is below 3σ."""
    a, ae = harmonics.amplitude, harmonics.amplitude_err
    out = list(harmonics.warnings)
    for k in range(a.shape[1]):
        weak = [p for p in range(a.shape[0]) if a[p, k] < 3 * ae[p, k]]
        if weak:
            out.append(f"{_WEAK}\0probe{'s' if len(weak) > 1 else ''} {', '.join(map(str, weak))}\0{k + 1}")
    return out


def dispersion_from_probes(
    harmonics: Harmonics,
    x_m: ArrayLike,
    *,
    dh: DeltaH | ArrayLike | None = None,
    fs_hz: float | None = None,
    speed_guess_m_s: float | None = None,
    speed_guess_rel_err: float | None = None,
    margin_min: float = 0.25,
    close_pair_premise: bool | Literal["auto"] = "auto",
    recording: str | None = None,
    correlated_errors: bool = True,
    broadband: bool = True,
) -> DispersionTable:
    """σ(f) and v_φ(f) from every probe pair (eqs. 3.1–3.2) and from multi-probe fits (fig. 7).

    Errors are 1σ, propagated from the harmonics' errors (noise around each harmonic and
    cycle-to-cycle scatter): err(σ) = √((δa1/a1)² + (δa2/a2)²)/Δx and
    err(v_φ)/v_φ = √(δφ1² + δφ2²)/Δφ for independent probe noises (docs/signal.md). When ``dh`` is
    given, noise correlated between probes (broadband natural noise propagating downstream) is
    measured from the residual spectra next to each harmonic and both errors of a pair scale by
    √f (:func:`pair_error_factor`); the fits' errors are then propagated through the covariance
    between probes C_ij = (1 − f_ij)(v_i + v_j)/2 that the pairs imply (docs/cycles.md).

    Parameters
    ----------
    harmonics : Harmonics
        From :func:`granchute.signal.extract_harmonics`.
    x_m : array_like, shape (n_probes,)
        Probe positions [m].
    dh, fs_hz, speed_guess_m_s, speed_guess_rel_err, margin_min, close_pair_premise
        Passed to :func:`resolve_cycles`. An entry whose count rests on the guess alone has v_φ's
        error widened by the guess's relative uncertainty (docs/cycles.md).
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
    # products of at most a few columns over one record: BLAS threads cost more than they save
    with single_thread_blas():
        cyc = resolve_cycles(harmonics, x, dh=dh if broadband else None, fs_hz=fs_hz,
                             speed_guess_m_s=speed_guess_m_s, speed_guess_rel_err=speed_guess_rel_err,
                             margin_min=margin_min, close_pair_premise=close_pair_premise)
        if dh is not None and correlated_errors:
            factor = pair_error_factors(dh, harmonics, x, fs_hz)
        else:
            factor = np.ones((K, P, P))
    warns = list(cyc.warnings)
    entries, entry_warns = _entries(harmonics, x, cyc, factor)
    return DispersionTable(entries=entries, x_m=x, harmonics=harmonics, cycles=cyc,
                           warnings=tuple(group_warnings(_weak_harmonic_warnings(harmonics) + warns + entry_warns)),
                           recording=recording, error_factor=factor)


def _entries(harmonics: Harmonics, x: NDArray[np.float64], cyc: CycleResolution,
             factor: NDArray[np.float64]) -> tuple[tuple[DispersionEntry, ...], list[str]]:
    """Every pair row and (with ≥ 3 probes) the fit row of every harmonic, and their warnings."""
    P, K = harmonics.complex_amplitude.shape
    a = harmonics.amplitude
    with np.errstate(divide="ignore", invalid="ignore"):
        lna = np.log(a)
        lna_err = harmonics.amplitude_err / a
    order = tuple(int(i) for i in np.argsort(x, kind="stable"))
    data = _ProbeData(x=x, order=order, ln_amp=lna, ln_amp_err=lna_err, phase_err=harmonics.phase_err_rad,
                      factor=factor, cycles=cyc, extraction=harmonics.method)
    warns: list[str] = []
    entries: list[DispersionEntry] = []
    for k in range(K):
        f = float(harmonics.frequency_hz[k])
        for ii in range(P):
            for jj in range(ii + 1, P):
                entries.append(_pair_entry(data, k, f, order[ii], order[jj], warns=warns))
        if P >= 3:
            entries.append(_fit_entry(data, k, f, warns))
    return tuple(entries), warns


def with_cycles(table: DispersionTable, cycles: CycleResolution, *, warnings: Sequence[str] = ()) -> DispersionTable:
    """The table's rows rebuilt with other cycle counts (σ unchanged; v_φ from the new unwrapped phases).

    The warnings the old rows gave (unresolved cycle counts) are replaced by those of the new rows;
    ``warnings`` are appended. Used when several recordings fix counts together
    (:func:`granchute.dispersion.analyze_same_flow`).
    """
    K, P = table.harmonics.frequency_hz.size, table.x_m.size
    factor = table.error_factor if table.error_factor is not None else np.ones((K, P, P))
    _, old = _entries(table.harmonics, table.x_m, table.cycles, factor)
    entries, new = _entries(table.harmonics, table.x_m, cycles, factor)
    kept = list(table.warnings)
    for w in group_warnings(old):
        if w in kept:
            kept.remove(w)
    return replace(table, entries=entries, cycles=cycles, warnings=tuple(kept + group_warnings(new) + list(warnings)))
