"""NRRD (.nrrd with attached data, .nhdr with a detached data file), through pynrrd.

pynrrd parses the header. Raw, gzip and bzip2 voxels (nearly every NRRD) are then streamed slab by slab from
the data's position, so that a large file can be downsampled without holding it whole; the rarer text
encoding and multi-file data go through ``nrrd.read_data`` in one piece.
"""

from __future__ import annotations

import bz2
import gzip
import re
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from .common import Source, StreamSlabs, VolumeReadError, check_data_size, reading, require, voxel_count

NRRD_OPTIONS: tuple[str, ...] = ()

_NRRD_TYPES = {
    "i1": ("signed char", "int8", "int8_t"),
    "u1": ("uchar", "unsigned char", "uint8", "uint8_t"),
    "i2": ("short", "short int", "signed short", "signed short int", "int16", "int16_t"),
    "u2": ("ushort", "unsigned short", "unsigned short int", "uint16", "uint16_t"),
    "i4": ("int", "signed int", "int32", "int32_t"),
    "u4": ("uint", "unsigned int", "uint32", "uint32_t"),
    "i8": ("longlong", "long long", "long long int", "signed long long", "signed long long int", "int64",
           "int64_t"),
    "u8": ("ulonglong", "unsigned long long", "unsigned long long int", "uint64", "uint64_t"),
    "f4": ("float",),
    "f8": ("double",),
}
_NRRD_DTYPES = {name: code for code, names in _NRRD_TYPES.items() for name in names}

# Sign flips taking each anatomical NRRD space to RAS; other spaces (scanner-xyz, 3D-right-handed, ...) carry
# no anatomy and are taken as they are.
_TO_RAS = {
    "right-anterior-superior": (1, 1, 1), "ras": (1, 1, 1),
    "left-anterior-superior": (-1, 1, 1), "las": (-1, 1, 1),
    "left-posterior-superior": (-1, -1, 1), "lps": (-1, -1, 1),
}
_TEXT_ENCODINGS = ("ascii", "text", "txt")
_STREAMS: dict[str, Callable[[BinaryIO], BinaryIO]] = {
    "raw": lambda f: f,
    "gzip": lambda f: gzip.GzipFile(fileobj=f, mode="rb"),
    "gz": lambda f: gzip.GzipFile(fileobj=f, mode="rb"),
    "bzip2": lambda f: bz2.BZ2File(f, mode="rb"),
    "bz2": lambda f: bz2.BZ2File(f, mode="rb"),
}


def _field(header: dict[str, Any], name: str, default: Any = None) -> Any:
    """NRRD allows "data file" and "datafile", "byte skip" and "byteskip", ..."""
    return header.get(name, header.get(name.replace(" ", ""), default))


def _dtype(header: dict[str, Any], path: Path) -> np.dtype:
    code = _NRRD_DTYPES.get(str(header.get("type", "")).strip().lower())
    if code is None:
        raise VolumeReadError(f"{path}: unsupported NRRD voxel type {header.get('type')!r}")
    dtype = np.dtype(code)
    if dtype.itemsize > 1 and header["encoding"].lower() not in _TEXT_ENCODINGS:
        endian = header.get("endian")
        if endian not in ("little", "big"):
            raise VolumeReadError(f"{path}: malformed NRRD header: endian is {endian!r}, not little or big")
        dtype = dtype.newbyteorder("<" if endian == "little" else ">")
    return dtype


def _spatial_axes(header: dict[str, Any], path: Path) -> list[int]:
    """The file's spatial axes (fastest first); any other axis must have size 1."""
    sizes = [int(n) for n in header["sizes"]]
    if len(sizes) != int(header["dimension"]):
        raise VolumeReadError(
            f"{path}: malformed NRRD header: {len(sizes)} sizes for dimension {header['dimension']}"
        )
    directions = header.get("space directions")
    kinds = header.get("kinds")
    if directions is not None:
        rows = np.asarray(directions, dtype=np.float64)
        spatial = [a for a, row in enumerate(rows) if not np.isnan(row).all()]
    elif kinds is not None:
        spatial = [a for a, kind in enumerate(kinds) if kind.lower() in ("domain", "space")]
    else:
        spatial = list(range(len(sizes)))
    others = [a for a in range(len(sizes)) if a not in spatial and sizes[a] != 1]
    if others or not 2 <= len(spatial) <= 3 or min(sizes) < 1:
        raise VolumeReadError(
            f"{path}: only scalar 2D/3D NRRD volumes are supported; sizes {sizes} have spatial axes {spatial}"
        )
    return spatial


def _index_to_world(header: dict[str, Any], spatial: list[int], path: Path) -> np.ndarray:
    space = str(header.get("space", "")).strip().lower()
    if space.endswith("time") or int(header.get("space dimension", 3)) > 3:
        raise VolumeReadError(f"{path}: time-varying NRRD spaces ({space!r}) are not supported")
    matrix = np.eye(4)
    directions = header.get("space directions")
    if directions is not None:
        rows = np.asarray(directions, dtype=np.float64)[spatial]
        matrix[: rows.shape[1], : len(spatial)] = rows.T
        origin = header.get("space origin")
        if origin is not None:
            matrix[: len(origin), 3] = np.asarray(origin, dtype=np.float64)
    else:
        spacings = np.asarray(header.get("spacings", [1.0] * len(header["sizes"])), dtype=np.float64)[spatial]
        matrix[range(len(spatial)), range(len(spatial))] = np.where(np.isfinite(spacings), spacings, 1.0)
    if len(spatial) == 2:  # a single slice: its normal, one unit long
        normal = np.cross(matrix[:3, 0], matrix[:3, 1])
        length = float(np.linalg.norm(normal))
        matrix[:3, 2] = normal / length if length > 0 else (0.0, 0.0, 1.0)
    matrix[:3] *= np.array(_TO_RAS.get(space, (1, 1, 1)), dtype=np.float64)[:, None]
    return matrix


def _streamable(header: dict[str, Any], encoding: str, byte_skip: int) -> bool:
    """Raw/gzip/bzip2 voxels in one file; text and multi-file data ("LIST", "%03d.raw 1 9 1") are not."""
    name = str(_field(header, "data file", "")).strip()
    return (encoding in _STREAMS and (byte_skip >= 0 or encoding == "raw")
            and not name.startswith("LIST") and not re.search(r"%\d*d", name))


def _data_file(header: dict[str, Any], path: Path) -> Path:
    name = _field(header, "data file")
    if name is None:
        return path
    data = Path(str(name).strip())
    data = data if data.is_absolute() else path.parent / data
    if not data.is_file():
        raise VolumeReadError(f"{path}: its data file {data} does not exist")
    return data


@contextmanager
def open_nrrd(path: Path) -> Iterator[Source]:
    with ExitStack() as stack:
        nrrd = require("nrrd", "pynrrd", path)
        with reading(path, "the NRRD header"):
            fh = stack.enter_context(open(path, "rb"))
            header = nrrd.read_header(fh)
            for field in ("type", "dimension", "sizes", "encoding"):
                if field not in header:
                    raise VolumeReadError(f"{path}: malformed NRRD header: no {field!r} field")
            dtype = _dtype(header, path)
            spatial = _spatial_axes(header, path)
            matrix = _index_to_world(header, spatial, path)
        dims = [int(header["sizes"][a]) for a in spatial] + [1] * (3 - len(spatial))
        shape = (dims[2], dims[1], dims[0])
        needed = voxel_count(dims) * dtype.itemsize
        encoding = header["encoding"].lower()
        line_skip = int(_field(header, "line skip", 0))
        byte_skip = int(_field(header, "byte skip", 0))
        if not _streamable(header, encoding, byte_skip):
            yield Source(path, shape, matrix, _whole_reader(path, header, fh, shape))
            return
        data_path = _data_file(header, path)
        with reading(data_path, "the NRRD data"):
            data = fh if data_path == path else stack.enter_context(open(data_path, "rb"))
            for _ in range(max(line_skip, 0)):
                data.readline()
            start = data.tell()
            size = data_path.stat().st_size
            if encoding == "raw":
                offset = size - needed if byte_skip == -1 else start + byte_skip
                check_data_size(data_path, needed, size - max(offset, start))
                stream, offset = data, max(offset, start)
            else:
                check_data_size(data_path, needed, size - start, compressed=True)
                stream, offset = stack.enter_context(_STREAMS[encoding](data)), byte_skip
        yield Source(path, shape, matrix, StreamSlabs(data_path, stream, offset, dtype, shape))


def _whole_reader(path: Path, header: dict[str, Any], fh: BinaryIO,
                  shape: tuple[int, int, int]) -> Callable[[int, int], np.ndarray]:
    cache: list[np.ndarray] = []

    def read_slab(k0: int, k1: int) -> np.ndarray:
        if not cache:
            with reading(path, "the NRRD data"):
                nrrd = require("nrrd", "pynrrd", path)
                cache.append(nrrd.read_data(header, fh, str(path), index_order="C").reshape(shape))
        return cache[0][k0:k1]

    return read_slab
