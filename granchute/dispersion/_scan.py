"""A spatial scan: a fixed reference probe and a second probe moved between recordings.

Forterre & Pouliquen (2003), fig. 10: the wave's amplitude and phase along the chute, measured
with one probe fixed and one moved. Each recording gives, per harmonic, the moved probe's
amplitude relative to the reference probe of that same recording (which removes run-to-run
differences of the forcing) and its phase referred to the reference probe. Over the positions,
σ is the slope of the weighted straight-line fit of ln(a/a_ref) against x (eq. 3.1 over many
positions), and v_φ = 2π f / κ with κ the slope of the phase, unwrapped progressively along x
(docs/cycles.md, "A spatial scan").
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray

from granchute._numerics import weighted_least_squares, wrap_phase
from granchute.dispersion._strategies import cycle_count
from granchute.dispersion._table import DispersionEntry, DispersionTable
from granchute.errors import OptionError, RecordingError

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

__all__ = ["ScanResult", "analyze_scan"]

TWO_PI = 2 * np.pi
POSITION_ATOL_M = 1e-6
"""Probe positions closer than this are the same position [m]."""


@dataclass(frozen=True, eq=False)
class ScanResult:
    """The profile of a scan and its σ(f), v_φ(f).

    Attributes
    ----------
    entries : tuple of DispersionEntry
        One per harmonic, ``method="scan"``, ``probe_indices`` (reference, moved).
    x_m : ndarray, shape (n,)
        Positions: the reference first, then the moved probe's, in increasing x [m].
    amplitude_ratio : ndarray, shape (n, K)
        a/a_ref per position and harmonic (1 at the reference) [-].
    amplitude_ratio_err : ndarray, shape (n, K)
        Its 1σ error [-].
    phase_rad : ndarray, shape (n, K)
        φ − φ_ref, wrapped to (−π, π] [rad].
    phase_unwrapped_rad : ndarray, shape (n, K)
        Unwrapped along x; NaN beyond a gap the data cannot bridge [rad].
    phase_err_rad : ndarray, shape (n, K)
        1σ errors [rad].
    reference_amplitude_m : ndarray, shape (K,)
        Mean amplitude at the reference probe over the recordings [m], NaN when L_a is unknown.
    recordings : tuple of str
        The recording of each position (the reference's: all, joined with " + ").
    warnings : tuple of str
    """

    entries: tuple[DispersionEntry, ...]
    x_m: NDArray[np.float64]
    amplitude_ratio: NDArray[np.float64]
    amplitude_ratio_err: NDArray[np.float64]
    phase_rad: NDArray[np.float64]
    phase_unwrapped_rad: NDArray[np.float64]
    phase_err_rad: NDArray[np.float64]
    reference_amplitude_m: NDArray[np.float64]
    recordings: tuple[str, ...]
    warnings: tuple[str, ...] = ()

    @property
    def recording(self) -> str:
        """The scan's recordings joined with " + " (the ``recording`` of its rows)."""
        return self.recordings[0]

    def to_dict(self) -> list[dict[str, Any]]:
        """The rows, with the keys of the ``analyze`` dispersion entries."""
        return [{"recording": self.recording, **e.to_dict()} for e in self.entries]

    def to_frame(self) -> pd.DataFrame:
        """One row per harmonic (pandas)."""
        from granchute.dispersion._table import entries_frame

        return entries_frame(self.to_dict())

    def probes(self) -> list[dict[str, Any]]:
        """The profile along x: per position, amplitudes normalised by the reference probe and phases referred to it."""
        out = []
        for i, x in enumerate(self.x_m):
            amp = self.amplitude_ratio[i] * self.reference_amplitude_m
            amp_e = self.amplitude_ratio_err[i] * self.reference_amplitude_m
            out.append({"recording": self.recordings[i], "x_m": float(x), "scan": True,
                        "amplitude_m": [_num(v) for v in amp], "amplitude_err_m": [_num(v) for v in amp_e],
                        "amplitude_ratio": [_num(v) for v in self.amplitude_ratio[i]],
                        "amplitude_ratio_err": [_num(v) for v in self.amplitude_ratio_err[i]],
                        "phase_rad": [_num(v) for v in self.phase_rad[i]],
                        "phase_unwrapped_rad": [_num(v) for v in self.phase_unwrapped_rad[i]],
                        "phase_err_rad": [_num(v) for v in self.phase_err_rad[i]]})
        return out


def _num(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _reference_probe(tables: Sequence[DispersionTable]) -> tuple[list[int], list[int]]:
    """(reference index, moved index) per recording: the position every recording shares, and the other."""
    common = [x for x in tables[0].x_m if all(np.any(np.abs(t.x_m - x) <= POSITION_ATOL_M) for t in tables)]
    if len(common) != 1:
        raise RecordingError(f"the recordings share {len(common)} probe positions "
                             f"({[float(c) for c in common]}); a scan needs exactly one fixed reference probe "
                             f"(the same x_m in every recording)")
    refs, moved = [], []
    for t in tables:
        if t.x_m.size != 2:
            raise RecordingError(f"{t.recording}: {t.x_m.size} probes; a scan takes two per recording, the fixed "
                                 f"reference and the moved probe (select them with --channels)")
        r = int(np.argmin(np.abs(t.x_m - common[0])))
        refs.append(r)
        moved.append(1 - r)
    return refs, moved


def _unwrap_along_x(dx: NDArray[np.float64], wrapped: NDArray[np.float64], err: NDArray[np.float64],
                    margin_min: float) -> tuple[NDArray[np.float64], NDArray[np.float64], list[str], int]:
    """Unwrap φ − φ_ref along x from the reference: (phases, margins, methods used, refused index or -1).

    The first position downstream is taken with 0 < Δφ < 2π (the close-pair premise: the step is
    under a wavelength), each next one from the wavenumber κ fitted through the positions already
    unwrapped; a step whose prediction is uncertain by half a cycle, or lies within ``margin_min`` of
    the ambiguity, stops the unwrapping there.
    """
    n = dx.size
    out = np.full(n, np.nan)
    marg = np.full(n, np.nan)
    used: list[str] = []
    refused = -1
    order = np.argsort(dx, kind="stable")
    for i in order:
        d = dx[i]
        done = np.isfinite(out)
        if not d > 0:
            refused = int(i) if refused < 0 else refused
            break
        if not done.any():
            un = wrapped[i] if wrapped[i] > 0 else wrapped[i] + TWO_PI
            mg = min(0.5, 1.0 - un / TWO_PI)
            if mg < margin_min:
                refused = int(i)
                break
            out[i], marg[i] = un, mg
            used.append("close-pair")
            continue
        w = 1.0 / np.maximum(err[done] ** 2, 1e-30)
        xs, ph = dx[done], out[done]
        kap = float(np.sum(w * xs * ph) / np.sum(w * xs**2))
        kap_err = float(1.0 / math.sqrt(np.sum(w * xs**2)))
        u = 3 * math.hypot(kap_err * d, err[i]) / TWO_PI
        k, mg = cycle_count(kap * d - wrapped[i])
        if u >= 0.5 or mg < margin_min or mg - u <= 0:
            refused = int(i)
            break
        out[i], marg[i] = wrapped[i] + TWO_PI * k, mg - u
        used.append("progressive")
    return out, marg, list(dict.fromkeys(used)), refused


SCATTER_DOF_MIN = 4
"""Degrees of freedom from which a scan's errors come from the points' scatter about the line."""


def _line(x: NDArray[np.float64], y: NDArray[np.float64], e: NDArray[np.float64]) -> tuple[float, float, float]:
    """Weighted straight-line fit y = a + s x: (slope, 1σ error, χ²).

    The recordings of a scan are independent, so the scatter of the positions about the line
    measures their errors directly: from ``SCATTER_DOF_MIN`` degrees of freedom the slope's error is
    scaled by √(χ²/dof) (the weights ``e`` then fix only the relative weights); below, it is the
    propagated statistical error.
    """
    scale: Literal["residual", "absolute"] = "residual" if x.size - 2 >= SCATTER_DOF_MIN else "absolute"
    fit = weighted_least_squares(np.column_stack([np.ones_like(x), x]), y, sigma=e, scale=scale)
    return float(fit.coefficients[1]), float(fit.errors[1]), float(fit.chi2)


def analyze_scan(tables: Sequence[DispersionTable], *, margin_min: float = 0.25) -> ScanResult:
    """σ(f) and v_φ(f) from a scan: a fixed reference probe and a moved one (Forterre & Pouliquen 2003, fig. 10).

    Parameters
    ----------
    tables : sequence of DispersionTable
        One per recording, from :func:`analyze_recording`, two probes each, one of them at the
        same position in every recording; the forcing frequency and harmonics are those of the
        first (all must have the same).
    margin_min : float, keyword-only
        Smallest accepted cycle margin of each unwrapping step [cycles].

    Returns
    -------
    ScanResult

    Raises
    ------
    OptionError
        For fewer than three recordings (σ and κ are fitted with an intercept).
    RecordingError
        For recordings without exactly one common probe position, or of different forcing
        frequencies or numbers of harmonics, or with two recordings at one position.
    """
    if len(tables) < 3:
        raise OptionError(f"{len(tables)} recordings: --scan needs at least three positions of the moved probe")
    refs, moved = _reference_probe(tables)
    f0 = tables[0].harmonics.frequency_hz
    for t in tables[1:]:
        if t.harmonics.frequency_hz.shape != f0.shape or not np.allclose(t.harmonics.frequency_hz, f0, rtol=1e-3):
            raise RecordingError(f"{t.recording}: harmonics at {t.harmonics.frequency_hz.tolist()} Hz but "
                                 f"{tables[0].recording} at {f0.tolist()} Hz; a scan holds one forcing "
                                 f"(give --forcing-hz and --harmonics)")
    xr = float(tables[0].x_m[refs[0]])
    xs = np.array([float(t.x_m[m]) for t, m in zip(tables, moved, strict=True)])
    if np.unique(np.round(xs / POSITION_ATOL_M)).size != xs.size:
        raise RecordingError(f"moved-probe positions {xs.tolist()} repeat; give one recording per position")
    K = f0.size
    ratio, ratio_e, ph, ph_e = (np.empty((xs.size, K)) for _ in range(4))
    aref = np.empty((xs.size, K))
    for i, (t, r, m) in enumerate(zip(tables, refs, moved, strict=True)):
        h = t.harmonics
        ratio[i] = h.amplitude[m] / h.amplitude[r]
        ratio_e[i] = ratio[i] * np.hypot(h.amplitude_err[m] / h.amplitude[m], h.amplitude_err[r] / h.amplitude[r])
        ph[i] = wrap_phase(h.phase_rad[m] - h.phase_rad[r])
        ph_e[i] = np.hypot(h.phase_err_rad[m], h.phase_err_rad[r])
        if t.error_factor is not None:  # noise shared by the two probes (docs/signal.md) cancels in the ratio
            corr = np.sqrt(t.error_factor[:, r, m])
            ratio_e[i] *= corr
            ph_e[i] *= corr
        aref[i] = h.amplitude[r] if h.unit == "m" else np.nan
    names = [str(t.recording) for t in tables]
    warns: list[str] = []
    entries: list[DispersionEntry] = []
    unwrapped = np.full((xs.size, K), np.nan)
    for k in range(K):
        e, uw, w = _scan_entry(k, float(f0[k]), xs - xr, ratio=ratio[:, k], ratio_e=ratio_e[:, k], ph=ph[:, k],
                               ph_e=ph_e[:, k], probes=(refs[0], moved[0]), extraction=tables[0].harmonics.method,
                               margin_min=margin_min, names=names)
        entries.append(e)
        unwrapped[:, k] = uw
        warns += w
    order = np.argsort(xs, kind="stable")
    one = np.ones((1, K))
    return ScanResult(
        entries=tuple(entries), x_m=np.concatenate([[xr], xs[order]]),
        amplitude_ratio=np.vstack([one, ratio[order]]), amplitude_ratio_err=np.vstack([0 * one, ratio_e[order]]),
        phase_rad=np.vstack([0 * one, ph[order]]), phase_unwrapped_rad=np.vstack([0 * one, unwrapped[order]]),
        phase_err_rad=np.vstack([0 * one, ph_e[order]]), reference_amplitude_m=np.mean(aref, axis=0),
        recordings=(" + ".join(names), *(names[i] for i in order)), warnings=tuple(warns))


def _scan_entry(k: int, f: float, dx: NDArray[np.float64], *, ratio: NDArray[np.float64],
                ratio_e: NDArray[np.float64], ph: NDArray[np.float64], ph_e: NDArray[np.float64],
                probes: tuple[int, int], extraction: str, margin_min: float,
                names: list[str]) -> tuple[DispersionEntry, NDArray[np.float64], list[str]]:
    """One harmonic of a scan: the entry (σ from ln(a/a_ref)(x), v_φ from the unwrapped φ(x)), phases, warnings."""
    warns: list[str] = []
    ok = (ratio > 0) & np.isfinite(ratio_e) & (ratio_e > 0)
    sig = sig_e = chi2 = None
    if ok.sum() >= 3:
        sig, sig_e, chi2 = _line(dx[ok], np.log(ratio[ok]), ratio_e[ok] / ratio[ok])
    uw, marg, used, refused = _unwrap_along_x(dx, ph, ph_e, margin_min)
    done = np.isfinite(uw)
    v = v_e = res = margin = None
    if refused >= 0:
        warns.append(f"scan, harmonic {k + 1} ({f:g} Hz): the phase cannot be unwrapped from "
                     f"{dx[done].max() if done.any() else 0.0:.4g} m to {dx[refused]:.4g} m downstream of the "
                     f"reference ({names[refused]}): the step is too large for the data (its cycle count is "
                     f"ambiguous); add positions in between")
    if refused < 0 and done.sum() >= 3:
        kap, kap_e, _ = _line(dx[done], uw[done], ph_e[done])
        if kap > 0:
            v, v_e = TWO_PI * f / kap, TWO_PI * f / kap * kap_e / kap
        res, margin = "+".join(used), float(np.min(marg[done]))
    elif refused < 0:
        warns.append(f"scan, harmonic {k + 1} ({f:g} Hz): fewer than 3 positions unwrapped; v_φ is null")
    else:
        warns.append(f"scan, harmonic {k + 1} ({f:g} Hz): the phase velocity is null")
    entry = DispersionEntry(harmonic=k + 1, frequency_hz=f, probe_indices=probes, method="scan", extraction=extraction,
                            sigma_per_m=sig, sigma_err_per_m=sig_e, phase_velocity_m_s=v, phase_velocity_err_m_s=v_e,
                            cycle_resolution=res, cycle_margin=margin, chi2=chi2)
    return entry, uw, warns
