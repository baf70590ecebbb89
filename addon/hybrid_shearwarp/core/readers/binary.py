"""Headerless raw voxel files (the caller gives the layout) and VolPack's ``.den`` files.

Neither format stores an orientation: index axes i, j, k become world x, y, z, scaled by ``spacing``.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .common import (
    Source,
    StreamSlabs,
    VolumeReadError,
    check_data_size,
    positive_ints,
    reading,
    spacing_matrix,
)

RAW_OPTIONS = ("shape", "dtype", "byteorder", "spacing", "offset")
DEN_OPTIONS = ("spacing",)

# The .den header of Levoy's volume tools, used by VolPack's examples: a version (1), then the original,
# extracted and map boxes as min/max/len triples of shorts, a warp count and the voxel count; unsigned 8-bit
# voxels x fastest follow. Written in "VAX byte order" (little-endian) by the originals; big-endian is
# accepted too.
_DEN_HEADER = {order: struct.Struct(order + "29hi") for order in "<>"}  # 62 bytes
_DEN_MAP_LEN = slice(25, 28)


def _raw_dtype(dtype: object, byteorder: str, path: Path) -> np.dtype:
    if dtype is None:
        raise VolumeReadError(f"{path}: a raw file needs dtype= (e.g. 'uint8', 'int16', 'float32')")
    try:
        dt = np.dtype(dtype)
    except TypeError:
        raise VolumeReadError(f"{path}: dtype={dtype!r} is not a numpy dtype") from None
    if dt.kind not in "biuf" or dt.itemsize > 8:
        raise VolumeReadError(f"{path}: dtype={dtype!r} is not a scalar integer or float type")
    if byteorder not in ("<", ">", "="):
        raise VolumeReadError(f"{path}: byteorder must be '<' (little-endian), '>' or '=', got {byteorder!r}")
    return dt.newbyteorder(byteorder)


@contextmanager
def _slab_file(path: Path, offset: int, dtype: np.dtype, dims: tuple[int, int, int],
               matrix: np.ndarray) -> Iterator[Source]:
    nx, ny, nz = dims
    with reading(path, "the file"):
        stream = open(path, "rb")  # closed below, outside the translation: the caller's errors stay theirs
    with stream:
        yield Source(path, (nz, ny, nx), matrix, StreamSlabs(path, stream, offset, dtype, (nz, ny, nx)))


@contextmanager
def open_raw(path: Path, shape: object = None, dtype: object = None, byteorder: str = "<",
             spacing: object = (1.0, 1.0, 1.0), offset: int = 0) -> Iterator[Source]:
    """A headerless file of ``shape=(nx, ny, nz)`` voxels of ``dtype``, x fastest, after ``offset`` bytes."""
    if shape is None:
        raise VolumeReadError(f"{path}: a raw file needs shape=(nx, ny, nz), dtype= and usually spacing=")
    dims = positive_ints(shape, 3, f"{path}: shape")
    dt = _raw_dtype(dtype, byteorder, path)
    if isinstance(offset, bool) or not isinstance(offset, int | np.integer) or offset < 0:
        raise VolumeReadError(f"{path}: offset must be a number of header bytes >= 0, got {offset!r}")
    matrix = spacing_matrix(spacing, f"{path}: spacing")
    needed = dims[0] * dims[1] * dims[2] * dt.itemsize
    size = path.stat().st_size
    if size != offset + needed:
        extra = size - offset - needed
        hint = (f"; if the file has a {size - needed}-byte header, pass offset={size - needed}"
                if extra > 0 and offset == 0 else "; check shape, dtype and offset")
        raise VolumeReadError(
            f"{path}: shape {dims} of {dt.name} needs {needed:,} bytes after offset {offset}, but the file "
            f"has {size:,} bytes{hint}"
        )
    with _slab_file(path, int(offset), dt, dims, matrix) as source:
        yield source


def den_dimensions(path: Path) -> tuple[int, int, int]:
    """(nx, ny, nz) from a ``.den`` header, checked for consistency and against the file size."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        header = f.read(_DEN_HEADER["<"].size)
    if len(header) < _DEN_HEADER["<"].size:
        raise VolumeReadError(f"{path}: too short for a .den header ({size} bytes, the header alone is 62)")
    for order in "<>":
        fields = _DEN_HEADER[order].unpack(header)
        if fields[0] == 1:
            break
    else:
        raise VolumeReadError(f"{path}: not a VolPack .den file (header version is not 1)")
    dims = fields[_DEN_MAP_LEN]
    count = fields[-1]
    if min(dims) < 1 or dims[0] * dims[1] * dims[2] != count:
        raise VolumeReadError(
            f"{path}: malformed .den header: map size {dims} does not match its voxel count {count}"
        )
    check_data_size(path, count, size - _DEN_HEADER["<"].size)
    return dims


@contextmanager
def open_den(path: Path, spacing: object = (1.0, 1.0, 1.0)) -> Iterator[Source]:
    """VolPack's ``.den``: 8-bit voxels x fastest, the last nx*ny*nz bytes of the file."""
    dims = den_dimensions(path)
    matrix = spacing_matrix(spacing, f"{path}: spacing")
    offset = path.stat().st_size - dims[0] * dims[1] * dims[2]
    with _slab_file(path, offset, np.dtype(np.uint8), dims, matrix) as source:
        yield source
