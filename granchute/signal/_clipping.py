"""Clipped samples without a known ADC range (flat tops), and the σ bias of an unknown dark level.

docs/signal.md, "Clipping" and "Dark level".
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "CLIP_MARGIN_SIGMAS",
    "DARK_REFERENCE_FRACTION",
    "FLAT_MIN_FRACTION",
    "FLAT_MIN_RUN",
    "FLAT_PILE_UP",
    "FlatTopTracker",
    "clip_band_mask",
    "dark_bias_message",
    "probe_label",
]

FLAT_MIN_RUN = 4
"""Shortest run of the extreme value counted as clipped [samples at the source rate]."""
FLAT_MIN_FRACTION = 0.002
"""Smallest fraction of a channel's samples in such runs for the channel to count as clipped."""
FLAT_PILE_UP = 3.0
"""The extreme value must hold this many times more samples than the next level inside the channel.

A smooth quantised crest never exceeds 1/(√2 − 1) ≈ 2.4 (the time spent within the top level over
the time spent within the next one); a clipped channel piles its clipped samples on one value."""
CLIP_MARGIN_SIGMAS = 3.0
"""Margin of the model's clip band, in per-count noise rms (see :func:`clip_band_mask`): a count
clips there with a probability of at most 0.13 % per count."""
DARK_REFERENCE_FRACTION = 0.03
"""Hypothetical dark offset of the unknown-dark warning, as a fraction of the brightest probe's mean
level (an amplifier offset of 0.08 V on a 2.7 V signal)."""


def probe_label(p: int, x_m: ArrayLike | None) -> str:
    """``"probe p (x = … m)"`` for messages."""
    x = None if x_m is None else np.asarray(x_m, dtype=np.float64).ravel()
    return f"probe {p}" if x is None or p >= x.size else f"probe {p} (x = {x[p]:g} m)"


def clip_band_mask(model: NDArray[np.float64], clip_dh: NDArray[np.float64], noise_rms: float, *,
                   margin: float = CLIP_MARGIN_SIGMAS) -> NDArray[np.bool_]:
    """Blocks where clipping could have happened for some noise draw, from the fitted model of δh.

    Rule (docs/signal.md, "Clipping"): a block is in the band when the model, at either edge of
    the block (half-way to the neighbouring blocks), comes within ``margin`` × ``noise_rms`` of a
    clip level: below ``clip_dh[0] + margin·s`` or above ``clip_dh[1] − margin·s``. The band is set
    by the model, not by the noise of the block, so masking it takes no sample according to its
    noise (masking only the clipped blocks keeps, near the level, those whose noise leaned away
    from it: a censoring bias of the crests).

    Parameters
    ----------
    model : ndarray, shape (n,)
        Fitted δh at every block [m or L_a].
    clip_dh : ndarray, shape (2,)
        Clip levels in δh: clipped below ``clip_dh[0]`` and above ``clip_dh[1]`` (±inf: none)
        [m or L_a].
    noise_rms : float
        Noise rms of one count in δh units [m or L_a] (the block's residual rms × √block, an upper
        bound for noise that is not white at the source rate).
    margin : float
        Half-width of the band in ``noise_rms``.

    Returns
    -------
    ndarray of bool, shape (n,)
        True in the band.
    """
    m = np.asarray(model, dtype=np.float64)
    prev = np.concatenate([m[:1], m[:-1]])
    nxt = np.concatenate([m[1:], m[-1:]])
    lo = np.minimum(m, 0.5 * (m + np.minimum(prev, nxt)))
    hi = np.maximum(m, 0.5 * (m + np.maximum(prev, nxt)))
    d = margin * noise_rms
    return np.asarray((lo < clip_dh[0] + d) | (hi > clip_dh[1] - d), dtype=bool)


class _Side(NamedTuple):
    """One piece's view of one side (top or bottom) of every probe."""

    value: NDArray[np.float64]
    """Extreme value in the piece, per probe."""
    n_value: NDArray[np.int64]
    """Samples at that value in the piece."""
    next_value: NDArray[np.float64]
    """The nearest value inside the piece (below a top, above a bottom); ±inf when none."""
    n_next: NDArray[np.int64]
    """Samples at ``next_value``."""
    n_runs: NDArray[np.int64]
    """Samples at ``value`` in runs of ≥ FLAT_MIN_RUN."""
    at_blocks: NDArray[np.int32] | None
    """Samples at ``value`` (not already masked) per block, shape (n_probes, m // block); None when
    every sample of the piece is masked."""


_SEGMENT_SAMPLES = 3200
"""Target length of the segments whose extremes locate a piece's extreme value [samples]: long
enough that their reduction costs little more than the piece's own, short enough that a piece's
extreme lies in few of them."""


def _contiguous(segments: NDArray[np.int64], edges: NDArray[np.int64]) -> list[tuple[int, int]]:
    """Sample ranges [a, z) covering runs of consecutive segment indices (segment i spans
    ``edges[i]:edges[i + 1]``)."""
    if segments.size == 0:
        return []
    cut = np.flatnonzero(np.diff(segments) != 1) + 1
    starts = np.concatenate([segments[:1], segments[cut]])
    ends = np.concatenate([segments[cut - 1], segments[-1:]]) + 1
    return [(int(edges[a]), int(edges[z])) for a, z in zip(starts, ends, strict=True)]


class Segments(NamedTuple):
    """Extremes of a piece's segments (see :meth:`FlatTopTracker.segment_extremes`)."""

    max: NDArray[Any]
    """Maximum per probe and segment, shape (n_probes, n_segments)."""
    min: NDArray[Any]
    """Minimum per probe and segment."""
    edges: NDArray[np.int64]
    """Segment i spans samples ``edges[i]:edges[i + 1]`` of the piece (whole blocks)."""

    @staticmethod
    def join(parts: list[Segments], offsets: list[int]) -> Segments:
        """The segments of consecutive pieces starting at ``offsets``, as one piece's."""
        if len(parts) == 1 and offsets[0] == 0:
            return parts[0]
        edges = np.concatenate([parts[0].edges[:1] + offsets[0]]
                               + [s.edges[1:] + o for s, o in zip(parts, offsets, strict=True)])
        return Segments(np.concatenate([s.max for s in parts], axis=1),
                        np.concatenate([s.min for s in parts], axis=1), edges)


def _run_samples(eq: NDArray[np.bool_], breaks: NDArray[np.int64] | None = None) -> int:
    """Samples of ``eq`` in runs of at least :data:`FLAT_MIN_RUN` Trues.

    ``breaks``: indices where an independent stretch starts (a run never spans one).
    """
    d = np.diff(np.concatenate(([0], eq.view(np.int8), [0])))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    if breaks is not None:
        k = breaks[breaks > 0]
        k = k[eq[k] & eq[k - 1]]
        if k.size:
            starts, ends = np.sort(np.concatenate([starts, k])), np.sort(np.concatenate([ends, k]))
    lengths = ends - starts
    return int(lengths[lengths >= FLAT_MIN_RUN].sum())


def _gather(row: NDArray[Any], ranges: list[tuple[int, int]]) -> tuple[NDArray[Any], NDArray[np.int64]]:
    """The samples of ``row`` in ``ranges``, joined, and where each range starts in the result."""
    if len(ranges) == 1:
        a, z = ranges[0]
        return row[a:z], np.zeros(1, dtype=np.int64)
    lengths = np.array([z - a for a, z in ranges], dtype=np.int64)
    starts = np.concatenate(([0], np.cumsum(lengths)[:-1]))
    return np.concatenate([row[a:z] for a, z in ranges]), starts


class FlatTopTracker:
    """Flat tops of channels without an ADC range, found while the counts stream past.

    Rule (docs/signal.md, "Clipping"): the channel's extreme value (its maximum, or its minimum)
    counts as a clipping level when (a) samples at it in runs of at least :data:`FLAT_MIN_RUN`
    consecutive samples make up at least :data:`FLAT_MIN_FRACTION` of the channel, and (b) it holds
    at least :data:`FLAT_PILE_UP` times more samples than the next level inside the channel (the
    pile-up of a clipped channel, which a smooth quantised crest never reaches). Every sample at
    that level is then masked (those outside long runs too: a clipped sample in a noisy stretch is
    as wrong). Each piece records, per probe, its own extreme values, the next
    levels and the run samples per block; :meth:`finish` keeps the pieces whose extreme is the
    channel's, so that the decision needs a single pass (bounded memory).
    """

    def __init__(self, n_probes: int, block: int) -> None:
        self.n_probes = n_probes
        self.block = block
        self.segment = block * max(1, _SEGMENT_SAMPLES // block)
        """Samples per segment of :meth:`segment_extremes` (whole blocks)."""
        self._edge_cache: dict[int, NDArray[np.int64]] = {}
        self.top: list[_Side] = []
        self.bottom: list[_Side] = []
        # Running state per side (top, bottom), as "higher is more extreme" values: the extreme so far,
        # and the best candidate for the level next to it. A piece whose extreme lies below the extreme
        # so far can never hold the channel's extreme (extremes only grow), and one whose extreme also
        # lies below the best next-level candidate can never hold the next level (candidates only
        # grow): such a piece needs one pass (its extreme), not the full bookkeeping. The decision of
        # :meth:`finish` is the same as with every piece in full.
        self._extreme = {True: np.full(n_probes, -np.inf), False: np.full(n_probes, -np.inf)}
        self._candidate = {True: np.full(n_probes, -np.inf), False: np.full(n_probes, -np.inf)}
        self._zeros = np.zeros(n_probes, dtype=np.int64)  # shared by the light pieces; never written
        self._no_next = {True: np.full(n_probes, -np.inf), False: np.full(n_probes, np.inf)}

    def segment_extremes(self, raw: NDArray[Any]) -> Segments:
        """Each probe's max and min over segments of about :data:`_SEGMENT_SAMPLES` whole blocks.

        One reduction over long rows, about as fast as the piece's own max and min (which are the
        extremes of these).
        """
        P, m = raw.shape
        L = self.segment
        full = (m // L) * L
        if full == m:  # the common case: whole segments
            r = raw.reshape(P, -1, L)
            return Segments(r.max(axis=2), r.min(axis=2), self._edges(m))
        parts_max, parts_min = [], []
        if full:
            r = raw[:, :full].reshape(P, -1, L)
            parts_max.append(r.max(axis=2))
            parts_min.append(r.min(axis=2))
        parts_max.append(raw[:, full:].max(axis=1, keepdims=True))
        parts_min.append(raw[:, full:].min(axis=1, keepdims=True))
        return Segments(np.concatenate(parts_max, axis=1), np.concatenate(parts_min, axis=1), self._edges(m))

    def _edges(self, m: int) -> NDArray[np.int64]:
        """Segment edges of a piece of ``m`` samples (cached: pieces mostly share one length)."""
        e = self._edge_cache.get(m)
        if e is None:
            e = np.append(np.arange(0, m, self.segment, dtype=np.int64), m)
            self._edge_cache[m] = e
        return e

    def update(self, raw: NDArray[Any], bad: NDArray[np.bool_] | None,
               segments: Segments | None = None) -> None:
        """Record one piece (n_probes, m) of counts, m a multiple of the block; ``bad`` = already masked.

        ``segments``: the piece's :meth:`segment_extremes` when the caller has them already (the
        segments of consecutive sub-pieces may be joined, edges shifted).
        """
        if bad is None:
            seg = segments if segments is not None else self.segment_extremes(raw)
            self.top.append(self._side_by_segments(raw, seg.max, seg.edges, top=True))
            self.bottom.append(self._side_by_segments(raw, seg.min, seg.edges, top=False))
        else:
            self.top.append(self._side(raw, bad, top=True))
            self.bottom.append(self._side(raw, bad, top=False))

    def _side_by_segments(self, raw: NDArray[Any], seg_ext: NDArray[Any], edges: NDArray[np.int64], *,
                          top: bool) -> _Side:
        """:meth:`_side` for a piece without masked samples, reading only the segments that hold the
        piece's extreme (and its next level): the same numbers, without a pass over the whole piece."""
        P, m = raw.shape
        b = self.block
        sign = 1.0 if top else -1.0
        ext, cand = self._extreme[top], self._candidate[top]
        v64 = np.asarray(seg_ext.max(axis=1) if top else seg_ext.min(axis=1), dtype=np.float64)
        if np.all(sign * v64 < cand):  # most pieces stop here
            return _Side(v64, self._zeros, self._no_next[top], self._zeros, self._zeros, None)
        nval = np.zeros(P, dtype=np.int64)
        nxt = self._no_next[top].copy()
        nnxt = np.zeros(P, dtype=np.int64)
        nruns = np.zeros(P, dtype=np.int64)
        blocks: NDArray[np.int32] | None = None
        dtype = raw.dtype
        beyond = (np.iinfo(dtype).min if top else np.iinfo(dtype).max) if dtype.kind in "iu" else -sign * np.inf
        for p in range(P):
            sv = sign * float(v64[p])
            if sv < cand[p]:
                continue
            v = seg_ext[p].max() if top else seg_ext[p].min()
            ranges = _contiguous(np.flatnonzero(seg_ext[p] == v), edges)
            if sv < ext[p]:  # not the channel's extreme: only a candidate for the next level
                nval[p] = int(np.count_nonzero(_gather(raw[p], ranges)[0] == v))
                cand[p] = sv
                continue
            if sv > ext[p]:
                cand[p] = max(cand[p], ext[p])
                ext[p] = sv
            if blocks is None:
                blocks = np.zeros((P, m // b), dtype=np.int32)
            # the next level: the other segments' extremes, and the other values inside v's segments
            others = seg_ext[p][seg_ext[p] != v]
            w_best = None
            if others.size:
                w_best = others.max() if top else others.min()
            x, starts = _gather(raw[p], ranges)
            eq = x == v
            nval[p] = int(np.count_nonzero(eq))
            if nval[p] >= FLAT_MIN_RUN:
                nruns[p] = _run_samples(eq, starts)
            per_block = eq.reshape(-1, b).sum(axis=1)
            at = np.concatenate([np.arange(a // b, z // b) for a, z in ranges]) if len(ranges) > 1 else None
            if at is None:
                blocks[p, ranges[0][0] // b: ranges[0][1] // b] = per_block
            else:
                blocks[p, at] = per_block
            if nval[p] < x.size:
                w = np.max(x, where=~eq, initial=beyond) if top else np.min(x, where=~eq, initial=beyond)
                if w_best is None or sign * float(w) > sign * float(w_best):
                    w_best = w
            if w_best is None:
                continue
            nxt[p] = float(w_best)
            cand[p] = max(cand[p], sign * float(w_best))
            # samples at the next level lie only in segments whose extreme is v or that level
            at_w = _contiguous(np.flatnonzero((seg_ext[p] == v) | (seg_ext[p] == w_best)), edges)
            nnxt[p] = int(np.count_nonzero(_gather(raw[p], at_w)[0] == w_best))
        return _Side(v64, nval, nxt, nnxt, nruns, blocks)

    def _side(self, raw: NDArray[Any], bad: NDArray[np.bool_], *, top: bool) -> _Side:
        """One side of a piece with masked samples: the full bookkeeping, sample by sample."""
        P, m = raw.shape
        sign = 1.0 if top else -1.0
        ext, cand = self._extreme[top], self._candidate[top]
        val = np.empty(P)
        nval = np.zeros(P, dtype=np.int64)
        nxt = np.full(P, -np.inf if top else np.inf)
        nnxt = np.zeros(P, dtype=np.int64)
        nruns = np.zeros(P, dtype=np.int64)
        blocks: NDArray[np.int32] | None = None
        for p in range(P):
            row = raw[p][~bad[p]]
            if row.size == 0:
                val[p] = -np.inf if top else np.inf
                continue
            v = row.max() if top else row.min()
            val[p] = float(v)
            sv = sign * float(v)
            if sv < ext[p]:  # not the channel's extreme: only a candidate for the next level
                if sv >= cand[p]:
                    nval[p] = int(np.count_nonzero(row == v))
                    cand[p] = sv
                continue
            if sv > ext[p]:
                cand[p] = max(cand[p], ext[p])
                ext[p] = sv
            eq_good = row == v
            nval[p] = int(np.count_nonzero(eq_good))
            rest = row[~eq_good]
            if rest.size:
                w = rest.max() if top else rest.min()
                nxt[p], nnxt[p] = float(w), int(np.count_nonzero(rest == w))
                cand[p] = max(cand[p], sign * float(w))
            eq = (raw[p] == v) & ~bad[p]
            if nval[p] >= FLAT_MIN_RUN:
                nruns[p] = _run_samples(eq)
            if blocks is None:
                blocks = np.zeros((P, m // self.block), dtype=np.int32)
            blocks[p] = eq.reshape(-1, self.block).sum(axis=1)
        return _Side(val, nval, nxt, nnxt, nruns, blocks)

    def finish(self, n_read: int, dark: NDArray[np.float64] | None
               ) -> tuple[list[tuple[NDArray[np.float64], NDArray[np.float64]] | None], list[FlatTop]]:
        """Per piece, (counts to take out of the block sums, samples to take out of the block counts).

        Returns the per-piece corrections (None where nothing is masked) and the flat tops found.
        """
        corr: list[tuple[NDArray[np.float64], NDArray[np.float64]] | None] = [None] * len(self.top)
        found: list[FlatTop] = []
        for sides, top in ((self.top, True), (self.bottom, False)):
            if not sides:
                continue
            values = np.stack([s.value for s in sides])  # (pieces, P)
            ext = values.max(axis=0) if top else values.min(axis=0)
            for p in range(self.n_probes):
                at = np.flatnonzero(values[:, p] == ext[p])
                n_runs = sum(int(sides[i].n_runs[p]) for i in at)
                if n_runs < max(FLAT_MIN_RUN, FLAT_MIN_FRACTION * n_read):
                    continue
                n_at = sum(int(sides[i].n_value[p]) for i in at)
                n_masked = 0
                n_next = self._count_next(sides, p, ext[p], at, top=top)
                if n_next == 0 or n_at < FLAT_PILE_UP * n_next:  # a constant channel is not clipped
                    continue
                level = float(ext[p])
                offset = level - (0.0 if dark is None else float(dark[p]))
                for i in at:
                    rb = sides[i].at_blocks
                    if rb is None or not rb[p].any():
                        continue
                    n_masked += int(rb[p].sum())
                    if corr[i] is None:
                        shape = rb.shape
                        corr[i] = (np.zeros(shape), np.zeros(shape))
                    c = corr[i]
                    assert c is not None
                    c[0][p] += rb[p] * offset
                    c[1][p] += rb[p]
                found.append(FlatTop(p, top, level, n_masked, n_read))
        return corr, found

    @staticmethod
    def _count_next(sides: list[_Side], p: int, ext: float, at: NDArray[np.int64], *, top: bool) -> int:
        """Samples at the channel's next level after ``ext`` (over all pieces)."""
        cands = [float(sides[i].next_value[p]) for i in at]
        cands += [float(s.value[p]) for i, s in enumerate(sides) if i not in set(at.tolist())]
        cands = [c for c in cands if math.isfinite(c)]
        if not cands:
            return 0
        nxt = max(cands) if top else min(cands)
        n = sum(int(sides[i].n_next[p]) for i in at if sides[i].next_value[p] == nxt)
        return n + sum(int(s.n_value[p]) for s in sides if s.value[p] == nxt)


class FlatTop(NamedTuple):
    """A clipping level found by :class:`FlatTopTracker`."""

    probe: int
    top: bool
    level: float
    n_masked: int
    n_samples: int

    def message(self, source: str, x_m: ArrayLike | None) -> str:
        """The warning naming the channel, the level and the masked fraction."""
        side = "maximum" if self.top else "minimum"
        return (f"{source}: {probe_label(self.probe, x_m)}: {100 * self.n_masked / self.n_samples:.3g}% of its "
                f"samples ({self.n_masked} of {self.n_samples}) sit in flat runs at the channel's {side} "
                f"{self.level:g} and were masked as clipped (no ADC range was given); give the range "
                f"(--adc-range-v MIN,MAX) or lower the detector gain and record again")


def dark_bias_message(source: str, mean_level: ArrayLike, x_m: ArrayLike, *, unit: str = "the file's unit") -> str:
    """The unknown-dark warning: the σ bias that a dark offset d of the stated size would cause.

    With an offset d left in the light, J = I + d, the log's fluctuations shrink:
    δ ln J = δI/(Ī + d) = r δ ln I, r = Ī/(Ī + d) = 1 − d/J̄ (J̄ the measured mean level). Each probe's
    amplitudes are scaled by r_p, so a pair's σ is biased by

        Δσ_pq = ln(r_q / r_p) / (x_q − x_p),

    which vanishes for equal mean levels and grows with their contrast. The warning states it for
    d = :data:`DARK_REFERENCE_FRACTION` × the brightest probe's mean (to first order Δσ scales with d);
    the way out is the dark level itself (``--dark-counts``, or ``--dark-file`` with a lamp-off
    recording).

    Parameters
    ----------
    source : str
        Name used in the message.
    mean_level : array_like, shape (n_probes,)
        Measured mean level J̄_p of every probe [file unit].
    x_m : array_like, shape (n_probes,)
        Probe positions [m].
    unit : str
        Name of the file's unit, for the message.
    """
    J = np.asarray(mean_level, dtype=np.float64)
    x = np.asarray(x_m, dtype=np.float64)
    d = DARK_REFERENCE_FRACTION * float(np.max(J))
    bias = dark_sigma_bias(J, x, d)
    r = 1.0 - d / J
    worst = float(np.max(np.abs(bias))) if bias.size else 0.0
    levels = ", ".join(f"{v:.4g}" for v in J)
    return (f"{source}: the dark level is unknown (no --dark-counts, no --dark-file, no dark_counts in the file): "
            f"an offset of d = {d:.3g} {unit} ({100 * DARK_REFERENCE_FRACTION:g}% of the brightest mean level; "
            f"mean levels {levels}) would scale the amplitudes by {', '.join(f'{v:.4f}' for v in r)} and bias "
            f"the pair σ by up to {worst:.2g} 1/m (in proportion to d); give --dark-counts or --dark-file "
            f"(a lamp-off recording)")


def dark_sigma_bias(mean_level: ArrayLike, x_m: ArrayLike, d: float) -> NDArray[np.float64]:
    """Δσ_pq = ln(r_q/r_p)/(x_q − x_p), r = 1 − d/J̄, for every pair p < q [1/m] (see :func:`dark_bias_message`)."""
    J = np.asarray(mean_level, dtype=np.float64)
    x = np.asarray(x_m, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        lr = np.log(np.maximum(1.0 - d / J, 1e-300))
    out = [(lr[q] - lr[p]) / (x[q] - x[p]) for p in range(J.size) for q in range(p + 1, J.size) if x[q] != x[p]]
    return np.asarray(out, dtype=np.float64)
