"""Bounds on what a recording file may make granchute allocate, checked before allocating.

A file declares the sizes of its arrays (an ``.npz`` member's uncompressed size and its ``.npy``
header's shape, a MAT variable's dimensions, an HDF5 dataset's or attribute's shape, a TDMS
channel's length). A crafted or damaged file can declare far more than it holds (a header claiming
10**12 floats) or inflate a few megabytes into gigabytes (a deflate bomb). The readers check each
declared size against these bounds first and refuse, naming the array, the size and the way out.

- metadata (every array but the samples) is small: at most :data:`METADATA_MAX_BYTES` per array;
- the samples may be large (they are streamed), but a compressed array may not inflate more than
  :data:`INFLATION_MAX` times its stored size once it is above :data:`INFLATION_FREE_BYTES` (real
  photodetector counts compress 2-5 fold; a thousand-fold ratio is a constant array or a bomb);
- an uncompressed array cannot declare more bytes than the file holds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from granchute.errors import RecordingError

__all__ = ["INFLATION_FREE_BYTES", "INFLATION_MAX", "METADATA_MAX_BYTES", "check_inflation", "check_metadata_size",
           "check_stored", "declared_bytes"]

METADATA_MAX_BYTES = 16 << 20
"""Largest metadata array a reader allocates [bytes] (16 MiB; granchute's own metadata take a few kB)."""

INFLATION_MAX = 200.0
"""Largest ratio of an array's uncompressed to its stored size, above :data:`INFLATION_FREE_BYTES`."""

INFLATION_FREE_BYTES = 256 << 20
"""Arrays up to this uncompressed size [bytes] are not checked for their inflation ratio (256 MiB)."""


def _gib(n: float) -> str:
    if n < 2**20:
        return f"{int(n)} bytes"
    return f"{n / 2**30:.3g} GiB" if n >= 2**30 else f"{n / 2**20:.3g} MiB"


def declared_bytes(shape: Sequence[int], itemsize: int) -> int:
    """Bytes of an array of ``shape`` and ``itemsize`` (an exact Python integer, never overflowing)."""
    return math.prod(int(s) for s in shape) * int(itemsize)


def check_metadata_size(nbytes: int, name: str, src: str, *, shape: Sequence[int] | None = None) -> None:
    """Refuse a metadata array of more than :data:`METADATA_MAX_BYTES` before it is read."""
    if nbytes > METADATA_MAX_BYTES:
        what = f"shape {tuple(shape)}, " if shape is not None else ""
        raise RecordingError(f"{src}: metadata {name!r} declares {what}{_gib(nbytes)}, above the "
                             f"{_gib(METADATA_MAX_BYTES)} a metadata value may take (corrupt or crafted file?); "
                             f"re-export the recording, or remove {name!r} from it")


def check_inflation(nbytes: int, stored: int, what: str, src: str) -> None:
    """Refuse ``what`` (``"array 'intensity'"``) inflating from ``stored`` to ``nbytes`` bytes more than
    :data:`INFLATION_MAX` fold."""
    if nbytes > INFLATION_FREE_BYTES and nbytes > INFLATION_MAX * max(stored, 1):
        raise RecordingError(f"{src}: {what} inflates from {_gib(stored)} stored to {_gib(nbytes)} "
                             f"({nbytes / max(stored, 1):.0f}-fold, above {INFLATION_MAX:g}-fold: a decompression "
                             f"bomb, a constant or a never-written array); if the recording is genuine, re-save it "
                             f"uncompressed")


def check_stored(nbytes: int, file_bytes: int, name: str, src: str) -> None:
    """Refuse an uncompressed array (``name``: ``"array 'intensity'"``) that declares more bytes than its file holds."""
    if nbytes > file_bytes:
        raise RecordingError(f"{src}: {name} declares {_gib(nbytes)} but the file holds {_gib(file_bytes)} "
                             f"(truncated or corrupt?); re-export or re-copy the file")
