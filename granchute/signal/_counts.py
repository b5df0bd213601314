"""Counts → surface deformation δh = −L_a (ln I − ⟨ln I⟩), with the log bias kept small.

Forterre & Pouliquen (2003, §3.2): I = I0 exp(−h/L_a). Dark offset removed, non-positive and
saturated samples masked and counted, optional block averaging before the log (its gain and
delay corrected at the harmonics), float32 log where precision allows, read in bounded-memory
chunks (docs/signal.md, "Counts to δh" and "Log bias").
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from granchute._runtime import single_thread_blas
from granchute.errors import DataQualityWarning, RecordingError
from granchute.signal._clipping import FlatTopTracker, Segments, dark_bias_message, probe_label

if TYPE_CHECKING:  # pragma: no cover
    from granchute.recording import Recording

__all__ = ["DeltaH", "block_response", "counts_to_dh", "recording_to_dh"]

_CHUNK_SAMPLES = 1 << 20
_SUB_SAMPLES = 1 << 16
"""Samples per probe converted and block-summed at a time: the float copy stays in the L2 cache."""


@dataclass(frozen=True, eq=False)
class DeltaH:
    """Surface deformation δh of every probe, from :func:`counts_to_dh`.

    Attributes
    ----------
    dh : ndarray, shape (n_probes, n)
        δh = −L_a (ln I − ⟨ln I⟩) [m]; in units of L_a (i.e. −δ ln I) when ``la_m`` is None.
        Masked samples hold 0.
    fs_hz : float
        Sampling rate of ``dh`` [Hz]: the recording's rate divided by ``block``.
    t0_s : float
        Time of the recording's first sample [s]; phases are referred to it.
    delay_s : float
        Time of ``dh[:, 0]`` after ``t0_s`` [s]: (block − 1)/(2 fs_source), the block mean's delay.
    block : int
        Number of counts averaged before the log.
    source_fs_hz : float
        Sampling rate of the counts [Hz].
    la_m : float or None
        Attenuation length used [m]; None means ``dh`` is in units of L_a.
    mask : ndarray of bool, shape (n_probes, n), or None
        True where a sample of ``dh`` is unusable (a count in its block non-positive or clipped);
        None when nothing is masked.
    n_nonpositive : ndarray of int, shape (n_probes,)
        Counts at or below the dark level (after removing ``dark_counts``), per probe.
    n_saturated : ndarray of int, shape (n_probes,)
        Clipped counts, per probe: at or beyond the ADC range (``adc_max_counts`` /
        ``adc_min_counts``; for integer counts without a range, the dtype's limits), or in the flat
        tops found without a range (see :class:`granchute.signal._clipping.FlatTopTracker`).
    n_source_samples : int
        Number of counts per probe that were read.
    warnings : tuple of str
        Data-quality messages (also issued as :class:`DataQualityWarning`).
    mean_level : ndarray, shape (n_probes,), or None
        Mean of the usable dark-corrected counts per probe [file unit].
    clip_dh : ndarray, shape (n_probes, 2), or None
        Clip levels of every probe in δh units [m or L_a]: a count with δh below column 0 (the light
        at the top clip level) or above column 1 (the bottom one) is clipped; −inf / +inf where the
        probe has no such level; None when no probe has one. The harmonics use it to widen the clip
        mask by the model (docs/signal.md, "Clipping").
    """

    dh: NDArray[np.floating[Any]]
    fs_hz: float
    t0_s: float
    delay_s: float
    block: int
    source_fs_hz: float
    la_m: float | None
    mask: NDArray[np.bool_] | None
    n_nonpositive: NDArray[np.int64]
    n_saturated: NDArray[np.int64]
    n_source_samples: int
    warnings: tuple[str, ...] = ()
    mean_level: NDArray[np.float64] | None = None
    clip_dh: NDArray[np.float64] | None = None

    @property
    def unit(self) -> str:
        """``"m"`` when ``la_m`` is known, else ``"L_a"``."""
        return "m" if self.la_m is not None else "L_a"

    @property
    def n_probes(self) -> int:
        """Number of probes."""
        return int(self.dh.shape[0])


def block_response(f_hz: ArrayLike, block: int, fs_hz: float) -> NDArray[np.float64]:
    """Gain of the mean of ``block`` consecutive samples at frequency f, delay removed.

    H_B(f) = sin(π f B / fs) / (B sin(π f / fs)); the delay (B − 1)/(2 fs) is pure and is
    corrected by the time stamp :attr:`DeltaH.delay_s`.

    Parameters
    ----------
    f_hz : array_like
        Frequencies [Hz].
    block : int
        Block length B [samples].
    fs_hz : float
        Rate of the averaged samples [Hz].
    """
    f = np.asarray(f_hz, dtype=np.float64)
    if block == 1:
        return np.ones_like(f)
    x = np.pi * f / fs_hz
    with np.errstate(invalid="ignore", divide="ignore"):
        h = np.sin(block * x) / (block * np.sin(x))
    return np.where(x == 0, 1.0, h)


def _auto_block(fs_hz: float) -> int:
    """Default block: the longest ≤ 100 samples that keeps at least 2 kHz after averaging."""
    return int(max(1, min(100, math.floor(fs_hz / 2000.0))))


def _iter_chunks(intensity: Any, chunk: int) -> Iterator[NDArray[Any]]:
    n = intensity.shape[1]
    for s in range(0, n, chunk):
        yield np.asarray(intensity[:, s:s + chunk])



class _BlockTotals(NamedTuple):
    """What :func:`_sum_blocks` gathers over the chunks of a recording."""

    sums: list[NDArray[Any]]
    """Block sums of the usable dark-corrected counts, one (n_probes, m) array per piece."""
    goods: list[NDArray[Any] | None]
    """Usable counts per block, per piece (None: all usable)."""
    any_masked: bool
    """Whether any block lost samples (the flat tops not counted: they are taken out later)."""
    n_read: int
    n_probes: int
    n_nonpositive: NDArray[np.int64]
    n_saturated: NDArray[np.int64]
    flat_tops: FlatTopTracker | None = None
    """Flat tops being tracked (channels without an ADC range)."""


def counts_to_dh(
    intensity: ArrayLike | Iterable[NDArray[Any]],
    fs_hz: float,
    *,
    la_m: float | None = None,
    dark_counts: float | ArrayLike | None = None,
    adc_min_counts: float | None = None,
    adc_max_counts: float | None = None,
    block: int | Literal["auto"] = "auto",
    precision: Literal["auto", "float32", "float64"] = "auto",
    nonpositive: Literal["mask", "raise"] = "mask",
    t0_s: float = 0.0,
    chunk_samples: int | None = None,
    source: str = "recording",
    probe_x_m: ArrayLike | None = None,
) -> DeltaH:
    """Convert transmitted light to surface deformation, δh = −L_a (ln I − ⟨ln I⟩).

    Forterre & Pouliquen (2003), §3.2: I = I0 exp(−h/L_a), so δh is independent of I0 and of the
    detector gain once the dark offset is removed. The counts are read in chunks of
    ``chunk_samples`` per probe, so that a memory-mapped or streamed recording is never loaded
    whole; the block means (and ``dh``) are ``block`` times smaller than the counts.

    Parameters
    ----------
    intensity : array_like, shape (n_probes, n_samples), or iterable of such chunks
        Counts (int16) or float volts/counts. A memmap is read chunk by chunk.
    fs_hz : float
        Sampling rate of the counts [Hz].
    la_m : float, optional
        Attenuation length L_a [m]. Without it ``dh`` is in units of L_a (−δ ln I).
    dark_counts : float or array_like of shape (n_probes,), optional
        Detector output with the light off [same unit as intensity]; subtracted first.
    adc_min_counts, adc_max_counts : float, optional
        ADC range [same unit as intensity]: samples at or beyond it are flagged saturated and
        masked. Without either, integer counts at the dtype's limits are masked, and flat tops
        (runs of a channel's maximum or minimum that pile up on that one value; docs/signal.md,
        "Clipping", and :class:`granchute.signal._clipping.FlatTopTracker`) are masked too, with a
        warning naming the channel and the fraction.
    block : int or "auto", keyword-only
        Counts averaged before the log. ``"auto"`` takes the longest block ≤ 100 that keeps a rate
        ≥ 2 kHz (50 at 100 kHz). Averaging lowers additive noise, hence the log bias, by ``block``;
        its gain and delay are corrected at the harmonics (see :func:`block_response`).
    precision : {"auto", "float32", "float64"}, keyword-only
        Float type of the log. ``"auto"``: float32 for integer counts of ≤ 16 bits and float32
        input (int16 quantisation, σ_lnI ≥ 0.29/I ≥ 9e-6, lies far above float32 resolution of the
        normalised log, ≈ 1e-7), float64 otherwise.
    nonpositive : {"mask", "raise"}, keyword-only
        What to do with counts at or below the dark level (no logarithm exists): mask and count
        them (default), or raise :class:`RecordingError`.
    t0_s : float, keyword-only
        Time of the first sample [s].
    chunk_samples : int, keyword-only
        Samples per probe read at a time from a memory-mapped array (a multiple of ``block`` is
        used; default 2**20). An array in memory is one piece unless it is given.
    source : str, keyword-only
        Name used in messages.
    probe_x_m : array_like, keyword-only
        Probe positions [m], to name the channels in messages.

    Returns
    -------
    DeltaH
        δh with its rate, delay, masks and counts of bad samples.

    Raises
    ------
    RecordingError
        Non-positive counts with ``nonpositive="raise"``, a probe with no usable sample, or
        a bad ``block``/``fs_hz``.
    """
    b = _check_rate_and_block(fs_hz, block, source)
    chunks, in_dtype = _open_chunks(intensity, b, chunk_samples)
    ftype = _log_float_type(precision, in_dtype)
    detect_flat = adc_min_counts is None and adc_max_counts is None
    if detect_flat and in_dtype.kind in "iu":
        adc_min_counts, adc_max_counts = float(np.iinfo(in_dtype).min), float(np.iinfo(in_dtype).max)
    tot = _sum_blocks(chunks, b, ftype, dark_counts=dark_counts, adc_min_counts=adc_min_counts,
                      adc_max_counts=adc_max_counts, nonpositive=nonpositive, source=source,
                      detect_flat=detect_flat)
    warns = _quality_messages(tot, source, probe_x_m)
    flat_msgs, flat_levels = _mask_flat_tops(tot, dark_counts, source, probe_x_m)
    warns += flat_msgs
    total, mask, level = _block_means(tot, b, ftype)
    dh, log_offset = _normalised_log(total, mask, ftype, source)
    scale = -(la_m if la_m is not None else 1.0)
    dh *= ftype(scale)
    clip_dh = _clip_levels_dh(tot.n_probes, adc_min_counts, adc_max_counts, flat_levels=flat_levels,
                              dark_counts=dark_counts, log_offset=log_offset, scale=scale)
    for w in warns:
        warnings.warn(w, DataQualityWarning, stacklevel=2)
    return DeltaH(dh=dh, fs_hz=fs_hz / b, t0_s=float(t0_s), delay_s=(b - 1) / (2.0 * fs_hz), block=b,
                  source_fs_hz=float(fs_hz), la_m=la_m, mask=mask, n_nonpositive=tot.n_nonpositive,
                  n_saturated=tot.n_saturated, n_source_samples=tot.n_read, warnings=tuple(warns),
                  mean_level=level, clip_dh=clip_dh)


def _clip_levels_dh(n_probes: int, adc_min: float | None, adc_max: float | None, *,
                    flat_levels: list[tuple[int, bool, float]], dark_counts: float | ArrayLike | None,
                    log_offset: NDArray[np.float64], scale: float) -> NDArray[np.float64] | None:
    """The clip levels of every probe as δh = scale · (ln(C − dark) − offset) (see ``DeltaH.clip_dh``).

    The top light level (the ADC maximum or a flat top, the lower of the two) bounds δh from below,
    the bottom one from above; a bottom level at or below the dark level has no logarithm and is
    left to the non-positive counts.
    """
    top = np.full(n_probes, np.inf if adc_max is None else float(adc_max))
    bottom = np.full(n_probes, -np.inf if adc_min is None else float(adc_min))
    for p, is_top, lvl in flat_levels:
        if is_top:
            top[p] = min(top[p], lvl)
        else:
            bottom[p] = max(bottom[p], lvl)
    if not (np.isfinite(top).any() or np.isfinite(bottom).any()):
        return None
    dark = np.zeros(n_probes) if dark_counts is None else np.broadcast_to(
        np.asarray(dark_counts, dtype=np.float64).ravel(), (n_probes,))
    with np.errstate(invalid="ignore", divide="ignore"):
        lt = np.where(np.isfinite(top) & (top > dark), np.log(np.maximum(top - dark, 1e-300)), np.inf)
        lb = np.where(np.isfinite(bottom) & (bottom > dark), np.log(np.maximum(bottom - dark, 1e-300)), -np.inf)
        out = np.stack([scale * (lt - log_offset), scale * (lb - log_offset)], axis=1)
    out[~np.isfinite(lt), 0] = -np.inf
    out[~np.isfinite(lb), 1] = np.inf
    return np.asarray(out, dtype=np.float64)


def _mask_flat_tops(tot: _BlockTotals, dark_counts: float | ArrayLike | None, source: str,
                    probe_x_m: ArrayLike | None) -> tuple[list[str], list[tuple[int, bool, float]]]:
    """Take the flat tops' samples out of the block sums (in place): one message per clipped side,
    and the (probe, top, level) of each."""
    if tot.flat_tops is None:
        return [], []
    dark = None if dark_counts is None else np.broadcast_to(
        np.asarray(dark_counts, dtype=np.float64).ravel(), (tot.n_probes,))
    corr, found = tot.flat_tops.finish(tot.n_read, dark)
    b = tot.flat_tops.block
    for i, c in enumerate(corr):
        if c is None:
            continue
        s = tot.sums[i]
        g = tot.goods[i]
        tot.sums[i] = (s - c[0]).astype(s.dtype)
        tot.goods[i] = ((np.full(s.shape, b, dtype=s.dtype) if g is None else g) - c[1]).astype(s.dtype)
    for ft in found:
        tot.n_saturated[ft.probe] += ft.n_masked
    return [ft.message(source, probe_x_m) for ft in found], [(ft.probe, ft.top, ft.level) for ft in found]


def _check_rate_and_block(fs_hz: float, block: int | Literal["auto"], source: str) -> int:
    """The block length to use; raises :class:`RecordingError` for a bad rate or block."""
    if not (fs_hz > 0 and math.isfinite(fs_hz)):
        raise RecordingError(f"{source}: fs_hz={fs_hz!r} must be a positive sampling rate")
    b = _auto_block(fs_hz) if block == "auto" else int(block)
    if b < 1:
        raise RecordingError(f"{source}: block={block!r} must be a positive number of samples (or 'auto')")
    return b


def _open_chunks(intensity: ArrayLike | Iterable[NDArray[Any]], b: int,
                 chunk_samples: int | None) -> tuple[Iterable[NDArray[Any]], np.dtype[Any]]:
    """The counts as an iterable of (n_probes, m) chunks, and their dtype."""
    if isinstance(intensity, np.ndarray) or not isinstance(intensity, Iterable) or hasattr(intensity, "shape"):
        arr = intensity if hasattr(intensity, "shape") else np.asarray(intensity)
        if arr.ndim == 1:  # type: ignore[union-attr]
            arr = arr[np.newaxis, :]  # type: ignore[index]
        if chunk_samples is None:
            # Samples already in memory are one piece (views, no copy; the cache-sized sub-pieces
            # bound the working set), so per-piece bookkeeping such as the flat tops runs once.
            chunk_samples = max(1, arr.shape[-1]) if type(arr) is np.ndarray else _CHUNK_SAMPLES  # type: ignore[union-attr]
        chunk = max(b, (chunk_samples // b) * b)
        return _iter_chunks(arr, chunk), np.dtype(arr.dtype)  # type: ignore[union-attr]
    it = iter(intensity)
    first = np.atleast_2d(np.asarray(next(it)))
    return _chain_first(first, it), first.dtype  # type: ignore[arg-type]


def _log_float_type(precision: str, in_dtype: np.dtype[Any]) -> type[np.floating[Any]]:
    """float32 for ≤ 16-bit integer or float32 counts with ``precision="auto"``, else float64."""
    if precision == "auto":
        small = (in_dtype.kind in "iu" and in_dtype.itemsize <= 2) or in_dtype == np.float32
        return np.float32 if small else np.float64
    return np.float32 if precision == "float32" else np.float64


def _sum_blocks(chunks: Iterable[NDArray[Any]], b: int, ftype: type[np.floating[Any]], *,
                dark_counts: float | ArrayLike | None, adc_min_counts: float | None,
                adc_max_counts: float | None, nonpositive: str, source: str,
                detect_flat: bool = False) -> _BlockTotals:
    """Block sums of every chunk, in cache-sized pieces, on one BLAS thread (entered once)."""
    sums: list[NDArray[Any]] = []
    goods: list[NDArray[Any] | None] = []
    any_masked = False
    n_read = 0
    n_probes = -1
    nonpos = sat = np.zeros(0, dtype=np.int64)
    dark = None
    carry: NDArray[Any] | None = None
    ones = np.ones(b, dtype=ftype)
    sub = b * max(1, (_SUB_SAMPLES // b) // 64 * 64)  # whole groups of 64 blocks (same BLAS row tiling)
    scratch: NDArray[Any] | None = None
    flat: FlatTopTracker | None = None
    with single_thread_blas():
        for piece in chunks:
            raw = np.atleast_2d(np.asarray(piece))
            if n_probes < 0:
                n_probes = raw.shape[0]
                nonpos = np.zeros(n_probes, dtype=np.int64)
                sat = np.zeros(n_probes, dtype=np.int64)
                if dark_counts is not None:
                    dk = np.asarray(dark_counts, dtype=np.float64).reshape(-1, 1)
                    dark = np.broadcast_to(dk, (n_probes, 1)).astype(ftype)
                scratch = np.empty(n_probes * sub, dtype=ftype)
                flat = FlatTopTracker(n_probes, b) if detect_flat else None
            elif raw.shape[0] != n_probes:
                raise RecordingError(f"{source}: a chunk has {raw.shape[0]} probes, expected {n_probes}")
            n_read += raw.shape[1]
            if carry is not None:
                raw = np.concatenate([carry, raw], axis=1)
                carry = None
            usable = (raw.shape[1] // b) * b
            if usable < raw.shape[1]:
                carry = raw[:, usable:]
                raw = raw[:, :usable]
            if usable == 0:
                continue
            assert scratch is not None
            s, g = _chunk_block_sums(raw, scratch, sub, flat, dark=dark, ones=ones, sat=sat, nonpos=nonpos,
                                     adc_min_counts=adc_min_counts, adc_max_counts=adc_max_counts,
                                     nonpositive=nonpositive, dark_counts=dark_counts, source=source)
            any_masked |= g is not None
            sums.append(s)
            goods.append(g)
    if n_probes < 0 or not sums:
        raise RecordingError(f"{source}: no samples to analyse (fewer than block={b} per probe)")
    return _BlockTotals(sums, goods, any_masked, n_read, n_probes, nonpos, sat, flat)


def _chunk_block_sums(raw: NDArray[Any], scratch: NDArray[Any], sub: int, flat: FlatTopTracker | None,
                      **checks: Any) -> tuple[NDArray[Any], NDArray[Any] | None]:
    """Block sums and usable counts (None: all usable) of one chunk (n_probes, m), m whole blocks.

    The chunk is worked through in cache-sized pieces of ``sub`` samples: the conversion, the checks
    and the block sums then read the float copy from cache, and the counts cross memory only once.
    The flat-top tracker books the chunk as one piece, from the pieces' segment extremes.
    """
    usable = raw.shape[1]
    parts: list[tuple[NDArray[Any], NDArray[Any] | None, NDArray[np.bool_] | None, Segments | None]] = []
    for s0 in range(0, usable, sub):
        r = raw[:, s0:s0 + sub]
        parts.append(_block_sums(r, scratch[: r.size].reshape(r.shape), flat=flat, **checks))
    b = checks["ones"].size
    if flat is not None:
        offsets = list(range(0, usable, sub))
        if all(bad is None for _, _, bad, _ in parts):
            flat.update(raw, None, segments=Segments.join([seg for *_, seg in parts if seg is not None], offsets))
        else:  # rare: saturated or non-positive samples; the tracker takes the chunk's mask
            mask = np.zeros(raw.shape, dtype=bool)
            for o, (_, _, bad, _) in zip(offsets, parts, strict=True):
                if bad is not None:
                    mask[:, o:o + bad.shape[1]] = bad
            flat.update(raw, mask)
    sums = parts[0][0] if len(parts) == 1 else np.concatenate([s for s, *_ in parts], axis=1)
    if all(g is None for _, g, _, _ in parts):
        return sums, None
    goods = np.concatenate([np.full(s.shape, b, dtype=s.dtype) if g is None else g for s, g, *_ in parts],
                           axis=1)
    return sums, goods


def _block_means(tot: _BlockTotals, b: int, ftype: type[np.floating[Any]]
                 ) -> tuple[NDArray[Any], NDArray[np.bool_] | None, NDArray[np.float64]]:
    """Block means of the usable counts (1 where none is usable), the mask of such blocks, and the
    mean usable count per probe."""
    total = np.concatenate(tot.sums, axis=1)
    if all(g is None for g in tot.goods):  # nothing masked, flat tops included
        level = np.sum(total, axis=1, dtype=np.float64) / (b * total.shape[1])
        total /= ftype(b)
        return total, None, level
    ngood = np.concatenate([np.full(s.shape, b, dtype=ftype) if g is None else g
                            for s, g in zip(tot.sums, tot.goods, strict=True)], axis=1)
    # A block that lost any count is masked whole: the mean of the rest would sit at another time
    # than the block's (a bias at every clipping edge) and carry a larger variance.
    mask = ngood < b - 0.5
    level = np.sum(np.where(mask, 0, total), axis=1, dtype=np.float64) / np.maximum(
        np.sum(ngood, axis=1, dtype=np.float64), 1)
    means = np.where(mask, 1.0, total / np.maximum(ngood, 1)).astype(ftype)
    if not mask.any():
        return means, None, level
    return means, mask, level


def _normalised_log(total: NDArray[Any], mask: NDArray[np.bool_] | None, ftype: type[np.floating[Any]],
                    source: str) -> tuple[NDArray[Any], NDArray[np.float64]]:
    """ln of the block means minus its mean over the usable samples (0 at masked ones), per probe.

    Each probe is first divided by a reference level (a median), so that the float32 log keeps
    full resolution. Returns the normalised log and the offset subtracted from ln of the block
    means per probe (ln of the reference plus the mean).
    """
    dh = np.empty_like(total)
    offset = np.empty(total.shape[0])
    for p in range(total.shape[0]):
        row = total[p]
        good = ~mask[p] if mask is not None else None
        vals = row[good] if good is not None else row
        if vals.size == 0:
            raise RecordingError(
                f"{source}: probe {p} has no usable sample (all dark or saturated); "
                f"check the detector, --dark-counts and the ADC range"
            )
        ref = float(np.median(vals[:: max(1, vals.size // 4096)]))
        np.multiply(row, ftype(1.0 / ref), out=dh[p])
        np.log(dh[p], out=dh[p])
        if good is not None:
            dh[p][~good] = 0
            mean = float(np.sum(dh[p], dtype=np.float64) / max(1, good.sum()))
            dh[p] -= ftype(mean)
            dh[p][~good] = 0
        else:
            mean = float(np.mean(dh[p], dtype=np.float64))
            dh[p] -= ftype(mean)
        offset[p] = math.log(ref) + float(ftype(mean))
    return dh, offset


def _quality_messages(tot: _BlockTotals, source: str, probe_x_m: ArrayLike | None = None) -> list[str]:
    """One message per probe with masked dark or saturated samples (before the flat tops are added)."""
    warns: list[str] = []
    for p in range(tot.n_probes):
        where = probe_label(p, probe_x_m)
        if tot.n_nonpositive[p]:
            warns.append(f"{source}: {where}: {int(tot.n_nonpositive[p])} of {tot.n_read} samples at or "
                         f"below the dark level were masked")
        if tot.n_saturated[p]:
            frac = 100 * tot.n_saturated[p] / tot.n_read
            warns.append(f"{source}: {where}: {int(tot.n_saturated[p])} of {tot.n_read} samples ({frac:.3g}%) "
                         f"saturated the ADC and were masked")
    return warns


def _block_sums(
    raw: NDArray[Any],
    x: NDArray[Any],
    *,
    dark: NDArray[Any] | None,
    ones: NDArray[Any],
    sat: NDArray[np.int64],
    nonpos: NDArray[np.int64],
    adc_min_counts: float | None,
    adc_max_counts: float | None,
    nonpositive: str,
    dark_counts: Any,
    source: str,
    flat: FlatTopTracker | None = None,
) -> tuple[NDArray[Any], NDArray[Any] | None, NDArray[np.bool_] | None, Segments | None]:
    """Sums of ``ones.size`` consecutive counts minus the dark level, bad samples left out.

    Parameters
    ----------
    raw : ndarray, shape (n_probes, m)
        Counts; m is a multiple of the block length.
    x : ndarray, shape (n_probes, m)
        Float scratch buffer of the log's type, overwritten with the dark-corrected counts.
    dark : ndarray, shape (n_probes, 1), or None
        Dark level in the float type.
    ones : ndarray, shape (block,)
        Ones in the float type (the block sum is a matrix-vector product).
    sat, nonpos : ndarray of int, shape (n_probes,)
        Running counts of saturated and non-positive samples, updated in place.
    adc_min_counts, adc_max_counts : float or None
        ADC range.
    nonpositive : {"mask", "raise"}
        Policy for counts at or below the dark level.
    dark_counts : object
        The user's dark level, for messages.
    source : str
        Name used in messages.
    flat : FlatTopTracker, optional
        Tracker of flat tops: the piece's segment extremes are taken for it.

    Returns
    -------
    sums : ndarray, shape (n_probes, m // block)
        Block sums of the usable dark-corrected counts.
    good : ndarray, shape (n_probes, m // block), or None
        Number of usable counts in each block; None when all are usable.
    bad : ndarray of bool, shape (n_probes, m), or None
        The samples left out; None when none is.
    segments : Segments or None
        The piece's segment extremes, when ``flat`` is given.
    """
    n_probes = raw.shape[0]
    b = ones.size
    integer = raw.dtype.kind in "iu"
    satmask = None
    # each probe's extremes, taken once: the ADC-limit test, the non-positive test and the flat tops
    # use them (the flat tops by segment, of which the piece's extremes are the extremes)
    segments = flat.segment_extremes(raw) if flat is not None else None
    if segments is not None:
        rmax, rmin = segments[0].max(axis=1), segments[1].min(axis=1)
    else:
        rmin = raw.min(axis=1)
        rmax = raw.max(axis=1) if adc_max_counts is not None else None
    if adc_max_counts is not None or adc_min_counts is not None:
        hi = adc_max_counts if adc_max_counts is not None else np.inf
        lo = adc_min_counts if adc_min_counts is not None else -np.inf
        if (rmax is not None and rmax.max() >= hi) or rmin.min() <= lo:
            satmask = (raw >= hi) | (raw <= lo)
            sat += satmask.sum(axis=1)
    if dark is not None:
        np.subtract(raw, dark, out=x, dtype=x.dtype)
    else:
        np.copyto(x, raw, casting="unsafe")
    if integer:
        # x = fl(raw) - fl(dark) is exact in sign (IEEE subtraction is zero only for equal
        # operands), so x <= 0 exactly where raw <= dark: test the narrow counts instead.
        thr = dark[:, 0] if dark is not None else 0
        any_nonpos = bool(np.any(rmin <= thr))
    else:
        any_nonpos = bool(x.min() <= 0)
    bad = satmask
    if any_nonpos:
        npmask = x <= 0
        cnt = npmask.sum(axis=1)
        if nonpositive == "raise":
            raise RecordingError(
                f"{source}: {int(cnt.sum())} samples are at or below the dark level "
                f"(dark_counts={dark_counts!r}); no logarithm exists there. Check --dark-counts, "
                f"or let granchute mask them (nonpositive='mask')"
            )
        nonpos += cnt
        bad = npmask if bad is None else (bad | npmask)
    g = None
    if bad is not None and bad.any():
        x[bad] = 0
        g = ((~bad).astype(x.dtype).reshape(-1, b) @ ones).reshape(n_probes, -1)
    else:
        bad = None
    s = (x.reshape(-1, b) @ ones).reshape(n_probes, -1)
    return s, g, bad, segments


def _chain_first(first: NDArray[Any], rest: Iterator[NDArray[Any]]) -> Iterator[NDArray[Any]]:
    yield first
    yield from rest


def recording_to_dh(rec: Recording, *, chunks: Iterable[NDArray[Any]] | None = None,
                    block: int | Literal["auto"] = "auto",
                    precision: Literal["auto", "float32", "float64"] = "auto",
                    nonpositive: Literal["mask", "raise"] = "mask",
                    chunk_samples: int | None = None) -> DeltaH:
    """:func:`counts_to_dh` with the recording's rate, L_a, dark level, ADC range and t0.

    ``rec.intensity`` (an array or a read-only memmap) is sliced chunk by chunk; or give
    ``chunks``, an iterable of (n_probes, m) blocks (e.g. from ``granchute.recording.iter_chunks``),
    and ``rec`` only supplies the metadata: an out-of-core recording is then read in bounded memory.

    When ``rec.dark_counts`` is None, one :class:`DataQualityWarning` states the σ bias that an
    unknown dark offset could cause at the measured light levels
    (:func:`granchute.signal._clipping.dark_bias_message`; docs/signal.md, "Dark level").
    """
    src: Any = rec.intensity if chunks is None else chunks
    dh = counts_to_dh(src, rec.fs_hz, la_m=rec.la_m, dark_counts=rec.dark_counts,
                      adc_min_counts=rec.adc_min_counts, adc_max_counts=rec.adc_max_counts, block=block,
                      precision=precision, nonpositive=nonpositive, t0_s=rec.t0_s,
                      chunk_samples=chunk_samples, source=rec.source or "recording", probe_x_m=rec.probe_x_m)
    if rec.dark_counts is None and dh.mean_level is not None and dh.n_probes >= 2:
        unit = "counts" if np.dtype(rec.intensity.dtype).kind in "iu" else "(the file's unit)"
        msg = dark_bias_message(rec.source or "recording", dh.mean_level, rec.probe_x_m, unit=unit)
        warnings.warn(msg, DataQualityWarning, stacklevel=2)
        dh = dataclasses.replace(dh, warnings=(*dh.warnings, msg))
    return dh

