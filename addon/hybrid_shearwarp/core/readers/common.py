"""What every reader shares: the error type, the lazy ``Source`` it returns, size checks and slab streaming.

A reader never reads voxels when it opens a file: it checks the header against the file's size and returns a
``Source`` whose ``read_slab`` hands out slices on demand, so that ``io.read_volume_arrays`` can refuse an
oversized volume, and downsample a large one slab by slab, before anything big is allocated.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import BinaryIO

import numpy as np

# zlib and bzip2 cannot shrink data by more than about 1032:1; a header claiming more is lying.
MAX_COMPRESSION_RATIO = 1100


class VolumeReadError(ValueError):
    """A volume file is missing, malformed, truncated, inconsistent or too large (the message names it)."""


@dataclass(frozen=True)
class Source:
    """An opened volume whose voxels are read on demand.

    ``shape`` is ``(nz, ny, nx)``; ``index_to_world`` maps ``(i, j, k, 1)`` to patient RAS millimetres;
    ``read_slab(k0, k1)`` returns the slices ``k0 <= k < k1`` as an array ``(k1 - k0, ny, nx)`` of any numeric
    dtype. Slabs are requested in increasing order of ``k``.
    """

    path: Path
    shape: tuple[int, int, int]
    index_to_world: np.ndarray
    read_slab: Callable[[int, int], np.ndarray]


@contextmanager
def reading(path: Path, what: str) -> Iterator[None]:
    """Turn any failure of a third-party reader into a ``VolumeReadError`` naming the file."""
    try:
        yield
    except VolumeReadError:
        raise
    except EOFError as exc:  # what gzip, bz2 and pydicom raise where the data stops early
        raise VolumeReadError(f"{path}: truncated: the file ends while reading {what} ({exc})") from exc
    except MemoryError:
        raise VolumeReadError(
            f"{path}: not enough memory to read {what}; load it with downsample=2 (or more)"
        ) from None
    except Exception as exc:  # third-party readers raise anything from OSError to KeyError on bad files
        raise VolumeReadError(f"{path}: cannot read {what}: {type(exc).__name__}: {exc}") from exc


def require(module: str, package: str, path: Path) -> ModuleType:
    """Import a reader's library on first use, so that one missing package only disables its own format."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise VolumeReadError(
            f"{path}: reading this format needs the Python package {package!r}, which is not installed"
        ) from None


def check_data_size(path: Path, needed: int, available: int, *, compressed: bool = False) -> None:
    """Refuse a header whose voxels cannot fit in the bytes the file holds (before anything is allocated)."""
    if compressed:
        if needed > MAX_COMPRESSION_RATIO * available + (1 << 20):
            raise VolumeReadError(
                f"{path}: the header claims {needed:,} bytes of voxels but the compressed data is only "
                f"{available:,} bytes, more than any compression achieves: the header is malformed"
            )
    elif available < needed:
        raise VolumeReadError(
            f"{path}: truncated or malformed: the header needs {needed:,} bytes of voxels but the file holds "
            f"{max(available, 0):,}"
        )


def positive_ints(value: object, count: int, name: str) -> tuple[int, ...]:
    """``count`` positive integers, or ``VolumeReadError`` naming the option or field."""
    try:
        items = tuple(value)  # type: ignore[call-overload]
        if len(items) != count or any(isinstance(v, bool) or int(v) != v or int(v) < 1 for v in items):
            raise ValueError
    except (TypeError, ValueError):
        raise VolumeReadError(f"{name} must be {count} positive integers, got {value!r}") from None
    return tuple(int(v) for v in items)


def spacing_matrix(spacing: object, name: str) -> np.ndarray:
    """Diagonal index-to-world matrix for voxel sizes ``(sx, sy, sz)`` in millimetres."""
    try:
        s = np.array(spacing, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        s = np.array([])
    if s.shape != (3,) or not np.isfinite(s).all() or (s <= 0).any():
        raise VolumeReadError(f"{name} must be 3 positive voxel sizes (sx, sy, sz) in mm, got {spacing!r}")
    return np.diag([*s, 1.0])


def voxel_count(shape: Sequence[int]) -> int:
    return math.prod(int(n) for n in shape)


class StreamSlabs:
    """``read_slab`` for voxels stored x fastest, then y, then z, at ``offset`` in a binary stream.

    The stream may be a plain file or a decompressing one (``gzip``/``bz2``): slabs come in increasing order,
    so seeking only ever moves forward.
    """

    def __init__(self, path: Path, stream: BinaryIO, offset: int, dtype: np.dtype,
                 shape: tuple[int, int, int]) -> None:
        self.path, self.stream, self.offset, self.dtype = path, stream, offset, np.dtype(dtype)
        self.slice_bytes = shape[1] * shape[2] * self.dtype.itemsize
        self.shape = shape

    def __call__(self, k0: int, k1: int) -> np.ndarray:
        want = (k1 - k0) * self.slice_bytes
        with reading(self.path, f"slices {k0}..{k1 - 1}"):
            self.stream.seek(self.offset + k0 * self.slice_bytes)
            buffer = self.stream.read(want)
        if len(buffer) != want:
            raise VolumeReadError(
                f"{self.path}: truncated: the data ends inside slice {k0 + len(buffer) // self.slice_bytes} "
                f"of {self.shape[0]}"
            )
        return np.frombuffer(buffer, self.dtype).reshape(k1 - k0, self.shape[1], self.shape[2])
