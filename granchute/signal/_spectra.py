"""Power spectra averaged over segments of whole forcing cycles (Forterre & Pouliquen 2003, fig. 6b, d)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from granchute.errors import RecordingError
from granchute.signal._common import as_input, fast_len
from granchute.signal._counts import DeltaH, recording_to_dh
from granchute.signal._forcing import estimate_forcing_hz

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

    from granchute.recording import Recording

__all__ = ["Spectrum", "TracesAndSpectra", "averaged_spectrum_for_report", "power_spectrum"]


@dataclass(frozen=True, eq=False)
class Spectrum:
    """Power spectral density averaged over segments (paper fig. 6b, d).

    Attributes
    ----------
    frequency_hz : ndarray, shape (n_freq,)
        [Hz].
    psd : ndarray, shape (n_probes, n_freq)
        One-sided PSD [unit²/Hz].
    n_segments : int
        Segments averaged.
    segment_s : float
        Segment length [s].
    window : str
        ``"hann"`` or ``"boxcar"``.
    unit : str
        Unit of δh (``"m"`` or ``"L_a"``).
    """

    frequency_hz: NDArray[np.float64]
    psd: NDArray[np.float64]
    n_segments: int
    segment_s: float
    window: str
    unit: str

    def to_frame(self) -> pd.DataFrame:
        """Columns ``frequency_hz`` and ``psd_<probe>``."""
        import pandas as pd

        d: dict[str, Any] = {"frequency_hz": self.frequency_hz}
        for p in range(self.psd.shape[0]):
            d[f"psd_{p}"] = self.psd[p]
        return pd.DataFrame(d)


def power_spectrum(
    dh: DeltaH | ArrayLike,
    fs_hz: float | None = None,
    f0_hz: float | None = None,
    *,
    cycles_per_segment: int = 4,
    segment_s: float | None = None,
    window: Literal["hann", "boxcar"] = "hann",
) -> Spectrum:
    """Power spectra averaged over segments of whole forcing cycles (paper fig. 6b, d).

    Segments of ``cycles_per_segment`` cycles of f0 (or ``segment_s`` seconds) are windowed and
    transformed together (one reused FFTW plan), and |X|² is averaged: G(f) = 2⟨|X|²⟩/(fs Σw²).

    Parameters
    ----------
    dh : DeltaH or array_like, shape (n_probes, n)
        δh.
    fs_hz : float, optional
        Rate of an array ``dh`` [Hz].
    f0_hz : float, optional
        Forcing frequency [Hz], to cut segments on whole cycles.
    cycles_per_segment : int, keyword-only
        Cycles per segment (with ``f0_hz``).
    segment_s : float, keyword-only
        Segment length [s] (overrides the cycles).
    window : {"hann", "boxcar"}, keyword-only
        Window of each segment.

    Returns
    -------
    Spectrum

    Raises
    ------
    RecordingError
        When a segment would be shorter than 8 samples or longer than the record.
    """
    from granchute import fft as _fft

    y, fs, _, _, _, _, _, unit = as_input(dh, fs_hz, None, None)
    n = y.shape[1]
    if segment_s is not None:
        L = round(segment_s * fs)
    elif f0_hz is not None:
        L = round(cycles_per_segment * fs / f0_hz)
    else:
        L = fast_len(max(16, n // 8))
    if L < 8 or L > n:
        raise RecordingError(f"segment of {L} samples does not fit the record of {n} samples; "
                             f"choose a shorter segment_s or fewer cycles_per_segment")
    nseg = n // L
    seg = y[:, : nseg * L].reshape(y.shape[0], nseg, L).astype(np.float64)
    seg = seg - seg.mean(axis=2, keepdims=True)
    w = np.hanning(L) if window == "hann" else np.ones(L)
    X = _fft.rfft(seg * w)
    psd = 2.0 * np.mean(np.abs(X) ** 2, axis=1) / (fs * np.sum(w**2))
    psd[:, 0] /= 2.0
    if L % 2 == 0:
        psd[:, -1] /= 2.0
    return Spectrum(frequency_hz=np.arange(X.shape[-1]) * fs / L, psd=psd, n_segments=nseg,
                    segment_s=L / fs, window=window, unit=unit)


@dataclass(frozen=True, eq=False)
class TracesAndSpectra:
    """δh traces of a recording and their averaged power spectra (the paper's figure 6).

    The fields are, in order, the arguments of ``plots.plot_traces_and_spectra``; iterating yields
    them in that order, so that ``plot_traces_and_spectra(*result)`` keeps working.

    Attributes
    ----------
    t_s : ndarray, shape (n,)
        Sample times [s] (the block mean's delay included).
    dh : ndarray, shape (n_probes, n)
        δh [m], or units of L_a when L_a is unknown (see ``unit``).
    x_m : list of float
        Probe positions [m].
    frequency_hz : ndarray, shape (n_freq,)
        Frequencies of the spectra [Hz].
    psd : ndarray, shape (n_probes, n_freq)
        One-sided PSD [unit²/Hz].
    unit : str
        ``"m"`` or ``"L_a"``.
    """

    t_s: NDArray[np.float64]
    dh: NDArray[np.floating[Any]]
    x_m: list[float]
    frequency_hz: NDArray[np.float64]
    psd: NDArray[np.float64]
    unit: str = "m"

    def __iter__(self) -> Iterator[Any]:
        """(t_s, dh, x_m, frequency_hz, psd), the positional arguments of the figure."""
        return iter((self.t_s, self.dh, self.x_m, self.frequency_hz, self.psd))


def averaged_spectrum_for_report(rec: Recording, *, cycles_per_segment: int = 4,
                                 **_options: Any) -> TracesAndSpectra:
    """δh of a recording and its power spectra averaged over segments of whole cycles (paper fig. 6).

    f0 is the recording's forcing frequency, else estimated (:func:`estimate_forcing_hz`). Other
    keyword options of the analysis are accepted and ignored.

    Parameters
    ----------
    rec : Recording
        The recording.
    cycles_per_segment : int, keyword-only
        Forcing cycles per averaged segment.

    Returns
    -------
    TracesAndSpectra
    """
    dh = recording_to_dh(rec)
    f0 = rec.forcing_hz
    if f0 is None:
        f0 = estimate_forcing_hz(dh).frequency_hz
    spec = power_spectrum(dh, f0_hz=f0, cycles_per_segment=cycles_per_segment)
    t = dh.t0_s + dh.delay_s + np.arange(dh.dh.shape[1]) / dh.fs_hz
    return TracesAndSpectra(t_s=t, dh=dh.dh, x_m=rec.probe_x_m.tolist(), frequency_hz=spec.frequency_hz,
                            psd=spec.psd, unit=dh.unit)
