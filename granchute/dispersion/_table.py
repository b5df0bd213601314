"""Result types of the dispersion analysis: one row per pair or fit, and the table of one recording."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

    from granchute.dispersion._cycles import CycleResolution
    from granchute.signal import Harmonics

__all__ = ["DispersionEntry", "DispersionTable"]


@dataclass(frozen=True)
class DispersionEntry:
    """One row of a dispersion table (the ``analyze`` rows of docs/cli.md).

    Attributes
    ----------
    harmonic : int
        1 for the fundamental.
    frequency_hz : float
        k f0 [Hz].
    probe_indices : tuple of int
        Probes used (recording order), upstream first.
    method : {"pair", "fit", "scan"}
        Two-probe formula (Forterre & Pouliquen 2003, eqs. 3.1–3.2), multi-probe exponential fit (their
        fig. 7), or a moved-probe scan over several recordings (their fig. 10; :func:`analyze_scan`).
    extraction : {"lsq", "fft"}
        Harmonic extraction used.
    sigma_per_m, sigma_err_per_m : float or None
        Spatial growth rate σ and its 1σ error [1/m].
    phase_velocity_m_s, phase_velocity_err_m_s : float or None
        Phase velocity v_φ and its 1σ error [m/s]; None when the cycle count is unresolved.
    cycle_resolution : str or None
        How the integer cycle count was fixed (docs/cycles.md), or None.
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
    method: Literal["pair", "fit", "scan"]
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
        ``"given"``, ``"estimated"`` (none given) or ``"measured"`` (the record's mean frequency,
        where it contradicts the given one), by :func:`analyze_recording`.
    forcing_hz : float or None
        Forcing frequency f0 the harmonics are multiples of [Hz] (set by :func:`analyze_recording`).
    block : int or None
        Counts averaged before the log (set by :func:`analyze_recording`).
    n_nonpositive : tuple of int or None
        Counts at or below the dark level, per probe (set by :func:`analyze_recording`).
    n_saturated : tuple of int or None
        Counts at or beyond the ADC range, per probe (set by :func:`analyze_recording`).
    error_factor : ndarray, shape (K, n_probes, n_probes), or None
        Pair variance factors f_ij the errors were scaled with (:func:`pair_error_factors`), so that
        the rows can be rebuilt with other cycle counts (:func:`with_cycles`).
    """

    entries: tuple[DispersionEntry, ...]
    x_m: NDArray[np.float64]
    harmonics: Harmonics
    cycles: CycleResolution
    warnings: tuple[str, ...] = ()
    recording: str | None = None
    forcing_hz_source: str | None = None
    forcing_hz: float | None = None
    block: int | None = None
    n_nonpositive: tuple[int, ...] | None = None
    n_saturated: tuple[int, ...] | None = None
    error_factor: NDArray[np.float64] | None = None

    def to_dict(self) -> list[dict[str, Any]]:
        """The rows as dicts with the keys of :class:`DispersionEntry` (plus ``recording`` when known)."""
        rows = []
        for e in self.entries:
            d = e.to_dict()
            if self.recording is not None:
                d = {"recording": self.recording, **d}
            rows.append(d)
        return rows

    def to_frame(self) -> pd.DataFrame:
        """One row per entry (pandas)."""
        return entries_frame(self.to_dict())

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


def entries_frame(rows: list[dict[str, Any]]) -> pd.DataFrame:
    """Dispersion entries (``to_dict`` rows) as a DataFrame, ``probe_indices`` written ``0,2``."""
    import pandas as pd

    for r in rows:
        r["probe_indices"] = ",".join(str(i) for i in r["probe_indices"])
    return pd.DataFrame(rows)
