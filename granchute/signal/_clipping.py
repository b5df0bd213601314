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


def _runs_at_least(eq: NDArray[np.bool_], r: int) -> NDArray[np.bool_]:
    """Where ``eq`` is True inside runs of at least ``r`` consecutive Trues."""
    d = np.diff(np.concatenate([[0], eq.view(np.int8), [0]]))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    keep = (ends - starts) >= r
    out = np.zeros(eq.size + 1, dtype=np.int32)
    np.add.at(out, starts[keep], 1)
    np.add.at(out, ends[keep], -1)
    return np.cumsum(out[:-1]) > 0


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

    def update(self, raw: NDArray[Any], bad: NDArray[np.bool_] | None,
               extremes: tuple[NDArray[Any], NDArray[Any]] | None = None) -> None:
        """Record one piece (n_probes, m) of counts, m a multiple of the block; ``bad`` = already masked.

        ``extremes``: each probe's (max, min) of the piece when the caller has them already.
        """
        top_v, bottom_v = extremes if extremes is not None else (None, None)
        self.top.append(self._side(raw, bad, top=True, v_all=top_v))
        self.bottom.append(self._side(raw, bad, top=False, v_all=bottom_v))

    def _side(self, raw: NDArray[Any], bad: NDArray[np.bool_] | None, *, top: bool,
              v_all: NDArray[Any] | None = None) -> _Side:
        P, m = raw.shape
        sign = 1.0 if top else -1.0
        ext, cand = self._extreme[top], self._candidate[top]
        if bad is None:  # the common case: one reduction for every probe, and most pieces stop here
            v = (raw.max(axis=1) if top else raw.min(axis=1)) if v_all is None else v_all
            v64 = np.asarray(v, dtype=np.float64)
            if np.all(sign * v64 < cand):
                return _Side(v64, self._zeros, self._no_next[top], self._zeros, self._zeros, None)
        val = np.empty(P)
        nval = np.zeros(P, dtype=np.int64)
        nxt = np.full(P, -np.inf if top else np.inf)
        nnxt = np.zeros(P, dtype=np.int64)
        nruns = np.zeros(P, dtype=np.int64)
        blocks: NDArray[np.int32] | None = None
        for p in range(P):
            row = raw[p] if bad is None else raw[p][~bad[p]]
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
            eq = raw[p] == v
            if bad is not None:
                eq &= ~bad[p]
            if nval[p] >= FLAT_MIN_RUN:
                nruns[p] = int(np.count_nonzero(_runs_at_least(eq, FLAT_MIN_RUN)))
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
