"""The whole analysis chain on one recording or file: counts → δh → harmonics → σ(f), v_φ(f)."""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable
from dataclasses import replace
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray

from granchute.dispersion._fit import dispersion_from_probes
from granchute.dispersion._table import DispersionTable
from granchute.errors import DataQualityWarning, GranchuteWarning, OptionError, RecordingError
from granchute.signal import (
    DEFAULT_METHOD,
    DeltaH,
    Harmonics,
    estimate_forcing_hz,
    extract_harmonics,
    recording_to_dh,
    refine_forcing_hz,
)

if TYPE_CHECKING:  # pragma: no cover
    from granchute.recording import Recording

__all__ = ["analyze_file", "analyze_recording"]

HARMONICS_CAP = 10
"""Most harmonics analysed when their number is taken from the data (``harmonics=None``)."""

FORCING_CLOCK_TOLERANCE = 2e-4
"""Relative difference between a given forcing frequency and the record's mean one that a DAQ clock's
error may make (a DAQ clock is good to 50–100 ppm): within it, or within 3σ of the measurement, the
given value is kept; beyond both the record was not forced at it (a wandering forcing, a wrong value)
and the measured one is used, with a warning."""

EXTRACTION_METHODS = ("lsq", "fft")
"""Harmonic extractions of :func:`granchute.signal.extract_harmonics` (docs/signal.md)."""


def _attenuation_length(rec: Recording, warns: list[str]) -> float | None:
    """L_a [m] from the recording, else from its named material, else None (with a warning)."""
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
    return la


def _forcing_hz(rec: Recording, dh: DeltaH, harmonics: int, warns: list[str]) -> tuple[float, str, float]:
    """(f0 [Hz], "given" or "estimated", its 1σ [Hz]; 0 when given): the recording's forcing frequency,
    else estimated from δh."""
    if rec.forcing_hz is not None:
        return rec.forcing_hz, "given", 0.0
    est = estimate_forcing_hz(dh, harmonics=harmonics)
    warns.append(f"{rec.source or 'recording'}: forcing frequency estimated from the data: "
                 f"{est.frequency_hz:.6f} ± {est.frequency_err_hz:.2g} Hz (give --forcing-hz to fix it)")
    return est.frequency_hz, "estimated", est.frequency_err_hz


def _checked_forcing(H: Harmonics, dh: DeltaH, *, method: Literal["lsq", "fft"], src: str,
                     warns: list[str]) -> tuple[Harmonics, float, float] | None:
    """(harmonics, f̄, its 1σ [Hz]) at the record's mean forcing frequency f̄ where it contradicts the
    given one (:data:`FORCING_CLOCK_TOLERANCE`) and the lines hold more power there, with a warning;
    else None (a warning says when the given frequency cannot be checked, or when no harmonic of
    it stands above the noise but the record holds lines elsewhere)."""
    given = float(H.f0_hz)
    ref = refine_forcing_hz(H)
    if not math.isfinite(ref.frequency_err_hz):
        if np.any(H.amplitude >= 3.0 * H.amplitude_err):
            warns.append(f"{src}: the given forcing frequency {given:g} Hz could not be checked against the "
                         f"record: no harmonic has 4 cycles free of masked samples whose phases stand above "
                         f"the noise cycle by cycle; the table uses the given value (a stronger forcing, a "
                         f"longer or unclipped record would check it)")
            return None
        try:
            est = estimate_forcing_hz(dh, harmonics=int(H.harmonic.size))
        except RecordingError:
            return None  # no line anywhere: the forcing is under the noise, as the table will say
        if abs(est.frequency_hz - given) > 3.0 * est.frequency_err_hz + 0.5 * dh.fs_hz / dh.dh.shape[1]:
            warns.append(f"{src}: no harmonic of the given forcing frequency {given:g} Hz stands above the "
                         f"noise, but the record holds lines of {est.frequency_hz:.6f} ± "
                         f"{est.frequency_err_hz:.2g} Hz; the table is of the given frequency: check "
                         f"--forcing-hz")
        return None
    f, err = ref.frequency_hz, ref.frequency_err_hz
    if not abs(f - given) > max(3.0 * err, FORCING_CLOCK_TOLERANCE * given):
        return None
    try:
        K = _harmonics_below_nyquist(src, dh, f, int(H.harmonic.size), [])  # below Nyquist at f̄ too
    except RecordingError:
        return None  # f̄ itself above Nyquist: the given value stands
    Hm = extract_harmonics(dh, f0_hz=f, harmonics=K, method=method)
    # a slope made by noise (cycles under the noise, jitter) moves the extraction off the lines: the
    # lines hold more power at the record's true frequency
    if not np.nansum(np.abs(Hm.complex_amplitude) ** 2) >= np.nansum(np.abs(H.complex_amplitude[:, :K]) ** 2):
        return None
    again = refine_forcing_hz(Hm)  # once more from there: the first slope is biased by ~1 % of the offset
    if math.isfinite(again.frequency_err_hz) and abs(again.frequency_hz - f) > 0.1 * again.frequency_err_hz:
        f, err = again.frequency_hz, again.frequency_err_hz
        Hm = extract_harmonics(dh, f0_hz=f, harmonics=K, method=method)
    warns.append(f"{src}: the forcing's mean frequency over the record, {f:.6f} ± {err:.2g} Hz, differs from "
                 f"the given {given:g} Hz by {(f - given) / given * 1e6:+.0f} ppm, more than a DAQ clock's "
                 f"error: the forcing wandered or the given value is off; the harmonics and v_φ use the "
                 f"measured frequency, and v_φ's error its uncertainty (give the frequency the record was "
                 f"forced at, or check the forcing's drive)")
    return Hm, f, err


def _with_frequency_error(table: DispersionTable, rel_err: float) -> DispersionTable:
    """The table with every v_φ error widened, in quadrature, by the relative error of the forcing
    frequency (v_φ = 2π f Δx / Δφ is proportional to it)."""
    if not rel_err > 0:
        return table
    entries = tuple(e if e.phase_velocity_m_s is None or e.phase_velocity_err_m_s is None
                    else replace(e, phase_velocity_err_m_s=math.hypot(e.phase_velocity_err_m_s,
                                                                      abs(e.phase_velocity_m_s) * rel_err))
                    for e in table.entries)
    return replace(table, entries=entries)


def _harmonics_below_nyquist(src: str, dh: DeltaH, f0: float, harmonics: int, warns: list[str]) -> int:
    """The number of harmonics of f0 to analyse: at most ``harmonics``, all below the Nyquist frequency."""
    K = int(harmonics)
    kmax = math.floor((dh.fs_hz / 2.0) / f0 * 0.999)
    if K > kmax:
        warns.append(f"{src}: only {kmax} harmonics of {f0:g} Hz lie below the Nyquist "
                     f"frequency {dh.fs_hz / 2:g} Hz; analysed {kmax}")
        K = kmax
    if K < 1:
        raise RecordingError(f"{src}: forcing frequency {f0:g} Hz is above the Nyquist frequency of the "
                             f"block-averaged signal ({dh.fs_hz / 2:g} Hz); use a shorter block")
    return K


FALSE_HARMONIC_RATE = 0.01
"""Chance that noise alone adds a harmonic when the harmonics are chosen from the data."""


def _above_noise(H: Harmonics, src: str, warns: list[str]) -> Harmonics:
    """The harmonics up to the last one that stands above the noise at some probe (at least one).

    "Above the noise" is a false-alarm level for all the harmonics and probes looked at together:
    the amplitude of pure noise is Rayleigh distributed, P(|c| > t σ) = exp(−t²/2), so with
    P probes and K − 1 harmonics beyond the fundamental t = √(2 ln(P (K − 1) / 0.01)) (3.9 for
    2 probes and 10 harmonics), not 3σ, which one noise amplitude in five records of broadband
    natural noise passes.
    """
    P, K = H.amplitude.shape
    t = max(3.0, math.sqrt(2.0 * math.log(max(P * (K - 1), 1) / FALSE_HARMONIC_RATE)))
    strong = np.flatnonzero(np.any(H.amplitude >= t * H.amplitude_err, axis=0))
    K = int(strong[-1]) + 1 if strong.size else 1
    if K == H.harmonic.size:
        return H
    warns.append(f"{src}: {K} harmonic{'s' if K > 1 else ''} above the noise (of {H.harmonic.size} "
                 f"looked at); give --harmonics to analyse more")
    cut = slice(0, K)
    return replace(H, harmonic=H.harmonic[cut], frequency_hz=H.frequency_hz[cut],
                   complex_amplitude=H.complex_amplitude[:, cut], amplitude=H.amplitude[:, cut],
                   phase_rad=H.phase_rad[:, cut], amplitude_err=H.amplitude_err[:, cut],
                   phase_err_rad=H.phase_err_rad[:, cut], cov=H.cov[:, cut], per_cycle=H.per_cycle[:, :, cut],
                   noise_psd=H.noise_psd[:, cut], scatter_ratio=H.scatter_ratio[:, cut],
                   error_source=H.error_source[:, cut])


def analyze_recording(
    rec: Recording,
    *,
    harmonics: int | None = None,
    method: Literal["lsq", "fft"] = DEFAULT_METHOD,
    speed_guess_m_s: float | None = None,
    speed_guess_rel_err: float | None = None,
    emit_warnings: bool = True,
    block: int | Literal["auto"] = "auto",
    margin_min: float = 0.25,
    broadband: bool = True,
    chunks: Iterable[NDArray[Any]] | None = None,
    chunk_samples: int | None = None,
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
        K [-]; by default the harmonics up to the last one 3σ above the noise at some probe, at
        most :data:`HARMONICS_CAP` (10).
    method : {"lsq", "fft"}, keyword-only
        Harmonic extraction.
    speed_guess_m_s : float, keyword-only
        Phase-velocity guess for the cycle count [m/s].
    speed_guess_rel_err : float, keyword-only
        Its relative uncertainty [-] (default 5 %, docs/cycles.md).
    emit_warnings : bool, keyword-only
        Also issue every warning of the table as a :class:`granchute.errors.GranchuteWarning`
        (default), so that a notebook shows them.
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
        Samples per probe read at a time from a memory-mapped intensity (default 2**20; an array
        in memory is read as one piece).

    Returns
    -------
    DispersionTable
        With ``recording`` set to the recording's source, and ``forcing_hz``, ``forcing_hz_source``,
        ``block``, ``n_nonpositive`` and ``n_saturated`` set.

    Raises
    ------
    OptionError
        For a ``method`` other than ``"lsq"`` or ``"fft"``.
    RecordingError
        When the forcing frequency lies above the Nyquist frequency of the block-averaged signal.
    """
    if method not in EXTRACTION_METHODS:
        raise OptionError(f"method={method!r}: choose 'lsq' or 'fft'")
    warns: list[str] = []
    la = _attenuation_length(rec, warns)
    if la is not None and la != rec.la_m:
        rec = rec.with_overrides(la_m=la)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", DataQualityWarning)
        dh = recording_to_dh(rec, chunks=chunks, block=block, chunk_samples=chunk_samples)
    warns += [str(w.message) for w in caught]
    f0, src, f0_err = _forcing_hz(rec, dh, HARMONICS_CAP if harmonics is None else harmonics, warns)
    K = _harmonics_below_nyquist(rec.source or "recording", dh, f0,
                                 HARMONICS_CAP if harmonics is None else harmonics,
                                 warns if harmonics is not None else [])
    H = extract_harmonics(dh, f0_hz=f0, harmonics=K, method=method)
    if src == "given":
        checked = _checked_forcing(H, dh, method=method, src=rec.source or "recording", warns=warns)
        if checked is not None:
            (H, f0, f0_err), src = checked, "measured"
            K = int(H.harmonic.size)
    if harmonics is None:
        H = _above_noise(H, rec.source or "recording", warns)
        if H.harmonic.size < K and dh.mask is not None and dh.mask.any():
            # gaps at the same phase of every cycle (clipped crests) let the harmonics trade off: the
            # harmonics under the noise inflate the errors of those above it, 4-16 fold in the phase
            # at a clipped probe; the record is fitted again with the harmonics it holds
            H = extract_harmonics(dh, f0_hz=f0, harmonics=int(H.harmonic.size), method=method)
    table = dispersion_from_probes(H, rec.probe_x_m, dh=dh if broadband else None,
                                   speed_guess_m_s=speed_guess_m_s, speed_guess_rel_err=speed_guess_rel_err,
                                   margin_min=margin_min, recording=rec.source)
    table = _with_frequency_error(table, f0_err / f0)
    if emit_warnings:
        for w in (*warns, *table.warnings):
            warnings.warn(w, GranchuteWarning, stacklevel=2)
    return DispersionTable(entries=table.entries, x_m=table.x_m, harmonics=H, cycles=table.cycles,
                           warnings=tuple(warns) + table.warnings, recording=rec.source,
                           forcing_hz_source=src, forcing_hz=f0, block=dh.block,
                           n_nonpositive=tuple(int(n) for n in dh.n_nonpositive),
                           n_saturated=tuple(int(n) for n in dh.n_saturated), error_factor=table.error_factor)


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

    analysis_keys = ("harmonics", "method", "speed_guess_m_s", "speed_guess_rel_err", "block", "margin_min",
                     "broadband", "emit_warnings")
    opts = {k: options.pop(k) for k in analysis_keys if k in options}
    overrides = {k: v for k, v in options.items() if v is not None}
    header = read_header(path, **overrides)
    meta = header.meta.with_overrides(source=str(path))
    blocks = (blk for _, blk in iter_chunks(path, chunk_samples=chunk_samples, header=header,
                                             **overrides))
    return analyze_recording(meta, chunks=blocks, chunk_samples=chunk_samples, **opts)
