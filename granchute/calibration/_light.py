"""The mean light of a recording per probe, dark subtracted, with its error from block means.

Read chunk by chunk, in bounded memory, for the calibration (one recording per layer) and for the
mean thickness ``granchute analyze --calibration`` reports.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from granchute.calibration._law import CalibrationError
from granchute.errors import DataQualityWarning

if TYPE_CHECKING:  # pragma: no cover - the recording package is imported when a file is read
    from granchute.recording import Recording

__all__ = ["dark_per_probe", "mean_light", "mean_light_of_file"]

FloatArray = NDArray[np.float64]
BlockMeansInput = tuple[int, int, float, Iterable[NDArray[Any]]]
"""(n_probes, n_samples, fs [Hz], the sample chunks in order)."""

_BLOCK_S = 0.1
_MIN_BLOCKS = 8


class _BlockMeans:
    """Per-probe sums of consecutive blocks of ~0.1 s, fed chunk by chunk (bounded memory)."""

    def __init__(self, n_probes: int, n_samples: int, fs_hz: float) -> None:
        self.block = max(1, min(round(_BLOCK_S * fs_hz), n_samples // _MIN_BLOCKS))
        self.n_blocks = max(1, n_samples // self.block)
        self.sums = np.zeros((n_probes, self.n_blocks + 1))
        self.counts = np.zeros(self.n_blocks + 1)
        self.start = 0

    def add(self, chunk: NDArray[Any]) -> None:
        idx = np.minimum((self.start + np.arange(chunk.shape[1])) // self.block, self.n_blocks)
        self.counts += np.bincount(idx, minlength=self.n_blocks + 1)
        for p in range(chunk.shape[0]):
            self.sums[p] += np.bincount(idx, weights=chunk[p].astype(np.float64), minlength=self.n_blocks + 1)
        self.start += chunk.shape[1]

    def result(self, dark: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Mean of every sample minus ``dark``, and the error of the mean from the block means' scatter."""
        mean = self.sums.sum(axis=1) / self.start - dark
        full = self.counts[: self.n_blocks] > 0
        blocks = self.sums[:, : self.n_blocks][:, full] / self.counts[: self.n_blocks][full]
        if blocks.shape[1] < 2:
            return mean, np.full_like(mean, np.nan)
        return mean, blocks.std(axis=1, ddof=1) / math.sqrt(blocks.shape[1])


def _light(source: str, blocks: BlockMeansInput, dark: Any) -> tuple[FloatArray, FloatArray]:
    n_probes, n_samples, fs, chunks = blocks
    acc = _BlockMeans(n_probes, n_samples, fs)
    for chunk in chunks:
        acc.add(chunk)
    return acc.result(dark_per_probe(dark, n_probes, source))


def mean_light(rec: Recording, *, dark: float | Sequence[float] | None = None) -> tuple[FloatArray, FloatArray]:
    """Per-probe mean light of a recording, dark subtracted, and the 1σ error of each mean.

    The error comes from the scatter of block means of about 0.1 s (at least 8 blocks), so slow
    lamp drift and the flow's own fluctuations count in it, not only the detector noise.

    Parameters
    ----------
    rec : Recording
        The recording (counts or volts).
    dark : float or sequence of float, optional
        Dark level [the file's unit], one or one per probe; default ``rec.dark_counts``, else 0.

    Returns
    -------
    mean, mean_err : ndarray, shape (n_probes,)
        [the file's unit]
    """
    d = rec.dark_counts if dark is None else dark
    return _light(rec.source or "recording", (rec.n_probes, rec.n_samples, rec.fs_hz, [rec.intensity]), d)


def mean_light_of_file(path: str | Path, *, flags: Any = None, profile: Any = None,
                       dark: float | Sequence[float] | None = None, chunk_samples: int = 1 << 20,
                       **overrides: Any) -> tuple[FloatArray, FloatArray, str | None]:
    """:func:`mean_light` of a file read chunk by chunk, and its unit (``"counts"`` for integer samples).

    With ``flags`` or ``profile`` (:class:`granchute.recording.InputMapping`) the file is read
    through the lab mapping; otherwise as granchute writes it, with ``overrides`` (None ignored).
    """
    import granchute.recording as gr

    if flags is not None or profile is not None:
        header = gr.mapped_header(path, flags, profile)  # type: ignore[attr-defined]
        chunks = gr.iter_mapped_chunks(path, flags, profile, chunk_samples=chunk_samples)  # type: ignore[attr-defined]
    else:
        kw = {k: v for k, v in overrides.items() if v is not None}
        header = gr.read_header(path, **kw)
        chunks = gr.iter_chunks(path, chunk_samples=chunk_samples, **kw)
    d = header.dark_counts if dark is None else dark
    if d is None:
        warnings.warn(f"{path}: no dark level known; the mean light keeps the detector offset, which biases I0, "
                      f"L_a and the mean thickness; give --dark-counts or --dark-file", DataQualityWarning,
                      stacklevel=2)
    mean, err = _light(str(path), (header.n_probes, header.n_samples, header.fs_hz, (b for _, b in chunks)), d)
    return mean, err, "counts" if np.dtype(header.dtype).kind in "iu" else None


def dark_per_probe(dark: float | Sequence[float] | NDArray[Any] | None, n_probes: int, what: str) -> FloatArray:
    """``dark`` (None: 0; one value; one per probe) as one value per probe [the file's unit]."""
    d = np.zeros(n_probes) if dark is None else np.atleast_1d(np.asarray(dark, dtype=np.float64))
    if d.size == 1:
        d = np.full(n_probes, float(d[0]))
    if d.shape != (n_probes,):
        raise CalibrationError(f"{what}: {d.size} dark values for {n_probes} probes; give one value or one per probe")
    return d
