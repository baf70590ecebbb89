"""Volume files to voxels in patient RAS millimetres: ``load_volume`` and ``read_volume_arrays``.

Formats: a DICOM series (a folder, or any file of the series; single-frame slices or enhanced multi-frame
images), NIfTI (.nii, .nii.gz, .hdr/.img), NRRD (.nrrd, .nhdr), a multi-page TIFF or a folder of TIFF/PNG/JPEG
slices, a headerless raw file and VolPack's .den. Each reader in ``readers/`` only checks its header when it
opens a file; the voxels are then read slab by slab here, downsampled on the way if asked, into the smallest of
the renderer's dtypes (uint8, uint16, int16, float32) that holds them exactly. A volume over ``max_voxels`` is
refused before anything big is allocated.

Options (an option given as ``None`` counts as not given):

- every format: ``format=`` ('dicom', 'nifti', 'nrrd', 'images', 'raw', 'den'; default: from the extension
  and the content), ``scale=`` (multiplies the matrix, e.g. 0.001 for metres), ``downsample=`` (an integer
  factor: each output voxel is the mean of a factor^3 block; a remainder at the far end of an axis is
  dropped), ``max_voxels=`` (default ``DEFAULT_MAX_VOXELS``, checked after downsampling);
- DICOM: ``series_uid=`` (default: the series of the given file, or the largest series of the folder; the
  others are reported with ``warnings.warn``);
- raw: ``shape=(nx, ny, nz)``, ``dtype=``, ``byteorder=`` ('<' default, '>'), ``spacing=(sx, sy, sz)`` mm,
  ``offset=`` header bytes; voxels x fastest;
- image stacks and .den: ``spacing=`` (default 1 mm).
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Callable
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

import numpy as np

from .readers import binary, dicom, images, nifti, nrrd
from .readers.common import Source, VolumeReadError, reading, voxel_count
from .scene import Volume

__all__ = ["DEFAULT_MAX_VOXELS", "FORMATS", "VolumeReadError", "detect_format", "find_dicom_series",
           "load_volume", "read_volume_arrays", "suggest_transfer"]

# 512 x 512 x 1024: 0.5 GB as int16, before the renderer's own per-voxel data.
DEFAULT_MAX_VOXELS = 1 << 28

Opener = Callable[..., AbstractContextManager[Source]]
FORMATS: dict[str, tuple[Opener, tuple[str, ...]]] = {
    "dicom": (dicom.open_dicom, dicom.DICOM_OPTIONS),
    "nifti": (nifti.open_nifti, nifti.NIFTI_OPTIONS),
    "nrrd": (nrrd.open_nrrd, nrrd.NRRD_OPTIONS),
    "images": (images.open_images, images.IMAGE_OPTIONS),
    "raw": (binary.open_raw, binary.RAW_OPTIONS),
    "den": (binary.open_den, binary.DEN_OPTIONS),
}
_EXTENSIONS = (
    (".nii.gz", "nifti"), (".nii", "nifti"), (".hdr", "nifti"), (".nrrd", "nrrd"), (".nhdr", "nrrd"),
    (".den", "den"), (".dcm", "dicom"), (".ima", "dicom"), (".raw", "raw"),
    *((ext, "images") for ext in images.IMAGE_EXTENSIONS),
)
_STORAGE_DTYPES = tuple(np.dtype(t) for t in (np.uint8, np.uint16, np.int16, np.float32))
_SLAB_BYTES = 64 << 20  # float64 working memory per slab


def find_dicom_series(path: str | os.PathLike[str]) -> list[dicom.DicomSeries]:
    """The DICOM image series in a folder (or in the folder of one file), largest first: for choosing one."""
    return dicom.find_series(Path(path).expanduser().resolve())


def detect_format(path: str | os.PathLike[str]) -> str:
    """The reader for ``path`` (a key of ``FORMATS``), from its extension or else its content."""
    path = Path(path)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.is_file())
        if any(dicom.is_dicom_file(f) for f in files):
            return "dicom"
        if images.image_files(path):
            return "images"
        if any(dicom.is_dicom_file(Path(root) / name) for root, _, names in os.walk(path) for name in names):
            return "dicom"
        raise VolumeReadError(f"{path}: the folder holds no DICOM files and no slice images")
    name = path.name.lower()
    for ext, fmt in _EXTENSIONS:
        if name.endswith(ext):
            return fmt
    if name.endswith(".img") and path.with_suffix(".hdr").is_file():
        return "nifti"
    with reading(path, "the file"), open(path, "rb") as f:
        head = f.read(348)
    if head[128:132] == b"DICM":
        return "dicom"
    if head.startswith(b"NRRD"):
        return "nrrd"
    if head[344:348] in (b"n+1\0", b"ni1\0") or head[4:8] == b"n+2\0":
        return "nifti"
    raise VolumeReadError(
        f"{path}: unknown volume format; readable are DICOM, NIfTI, NRRD, TIFF/PNG stacks and .den; "
        "for a headerless file give shape=(nx, ny, nz) and dtype= (format='raw')"
    )


def read_volume_arrays(path: str | os.PathLike[str], **options: Any) -> tuple[np.ndarray, np.ndarray]:
    """``(data, index_to_world)``: data ``(nz, ny, nx)`` with ``data[k, j, i]`` = voxel (i, j, k), of dtype
    uint8, uint16, int16 or float32; index_to_world a 4x4 float64 matrix to patient RAS mm (times ``scale``).

    Raises ``VolumeReadError`` (a ``ValueError``) naming the file for missing, unknown, malformed, truncated,
    inconsistent or oversized input. See the module docstring for the options.
    """
    options = {key: value for key, value in options.items() if value is not None}
    path = Path(path).expanduser().resolve()
    if not path.exists():
        raise VolumeReadError(f"{path}: no such file or folder")
    fmt = options.pop("format", None) or ("raw" if "shape" in options else detect_format(path))
    scale = _positive_float(options.pop("scale", 1.0), "scale", path)
    factor = _positive_int(options.pop("downsample", 1), "downsample", path)
    max_voxels = _positive_int(options.pop("max_voxels", DEFAULT_MAX_VOXELS), "max_voxels", path)
    if fmt not in FORMATS:
        raise VolumeReadError(f"{path}: unknown format={fmt!r}; known formats: {', '.join(FORMATS)}")
    opener, accepted = FORMATS[fmt]
    extra = sorted(set(options) - set(accepted))
    if extra:
        raise VolumeReadError(
            f"{path}: option(s) {', '.join(extra)} do not apply to {fmt} files "
            f"(they accept {', '.join(accepted) or 'no options'} besides format, scale, downsample and "
            "max_voxels)"
        )
    with opener(path, **options) as source:
        matrix = _checked_matrix(source)
        data, factors = _assemble(source, factor, max_voxels)
    pool = np.eye(4)
    for axis, f in enumerate(factors[::-1]):  # output voxel i' is the mean of input voxels f*i' ... f*i'+f-1
        pool[axis, axis], pool[axis, 3] = f, (f - 1) / 2
    matrix = matrix @ pool
    matrix[:3] *= scale
    flat = [axis for axis, n in zip("zyx", data.shape[:3], strict=True) if n == 1]
    if flat:
        warnings.warn(f"{path}: the volume is one voxel thick along {' and '.join(flat)} ({data.shape[2]} x "
                      f"{data.shape[1]} x {data.shape[0]} voxels): it spans the voxel centres, so it has no depth "
                      "there and renders invisible; load more slices", stacklevel=2)
    return data, matrix


def load_volume(path: str | os.PathLike[str], **options: Any) -> Volume:
    """Read a volume file into a ``Volume`` in patient RAS millimetres (see ``read_volume_arrays``)."""
    return Volume(*read_volume_arrays(path, **options))


def suggest_transfer(data: np.ndarray) -> str:
    """'ct' when the values look like Hounsfield units (air near -1000, or padding down to about -3024,
    and something denser than soft tissue), else 'mr'."""
    data = np.asarray(data)
    if data.ndim != 3 or data.size == 0:
        raise ValueError(f"suggest_transfer needs a scalar (nz, ny, nx) volume, got shape {data.shape}")
    low, high = float(data.min()), float(data.max())
    return "ct" if -3100.0 <= low <= -500.0 and high > 300.0 else "mr"


def _positive_float(value: Any, name: str, path: Path) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if not math.isfinite(v) or v <= 0.0:
        raise VolumeReadError(f"{path}: {name} must be a positive number, got {value!r}")
    return v


def _positive_int(value: Any, name: str, path: Path) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise VolumeReadError(f"{path}: {name} must be a positive integer, got {value!r}")
    return int(value)


def _checked_matrix(source: Source) -> np.ndarray:
    m = np.array(source.index_to_world, dtype=np.float64)
    if (m.shape != (4, 4) or not np.isfinite(m).all() or not np.allclose(m[3], (0, 0, 0, 1))
            or abs(np.linalg.det(m[:3, :3])) < 1e-12 * max(np.abs(m[:3, :3]).max(), 1e-300) ** 3):
        raise VolumeReadError(
            f"{source.path}: the file's voxel-to-patient matrix is unusable (NaN, infinite or singular):\n{m}"
        )
    return m


def _pooled_shape(shape: tuple[int, int, int], factor: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
    factors = tuple(min(factor, n) for n in shape)
    return tuple(n // f for n, f in zip(shape, factors, strict=True)), factors


def _check_size(source: Source, factor: int, max_voxels: int) -> None:
    out, _ = _pooled_shape(source.shape, factor)
    if voxel_count(out) <= max_voxels:
        return
    suggestion = next(f for f in range(factor + 1, max(source.shape) + 2)
                      if voxel_count(_pooled_shape(source.shape, f)[0]) <= max_voxels)
    fitting = "x".join(str(n) for n in _pooled_shape(source.shape, suggestion)[0][::-1])
    nz, ny, nx = source.shape
    after = f", {'x'.join(str(n) for n in out[::-1])} after downsample={factor}," if factor > 1 else ""
    raise VolumeReadError(
        f"{source.path}: {nx}x{ny}x{nz} voxels{after} = {voxel_count(out):,} is more than "
        f"max_voxels={max_voxels:,}; load it with downsample={suggestion} ({fitting} voxels), or raise "
        "max_voxels if the memory is there"
    )


def _pool(slab: np.ndarray, factors: tuple[int, ...]) -> np.ndarray:
    """Mean over factor-sized blocks (integers rounded back to their type)."""
    if factors == (1, 1, 1):
        return slab
    (m, ny, nx), (fz, fy, fx) = slab.shape, factors
    total = np.zeros((m // fz, ny // fy, nx // fx))
    for dz, dy, dx in np.ndindex(fz, fy, fx):  # one strided pass per block position: faster than mean(axis=)
        total += slab[dz::fz, dy: ny // fy * fy: fy, dx: nx // fx * fx: fx]
    mean = total / (fz * fy * fx)
    return np.rint(mean).astype(slab.dtype) if slab.dtype.kind in "biu" else mean


def _storage_dtype(slab: np.ndarray) -> np.dtype:
    """The renderer's dtype for these values: their own if it is one, else the smallest exact one."""
    native = slab.dtype.newbyteorder("=")
    for dtype in _STORAGE_DTYPES:
        if native == dtype:
            return dtype  # numpy's own instance: the native module compares dtypes by identity
    if native.kind == "b":
        return np.dtype(np.uint8)
    if native.kind == "f" and not (np.isfinite(slab).all() and (np.rint(slab) == slab).all()):
        return np.dtype(np.float32)
    low, high = slab.min(), slab.max()
    if low >= -32768 and high <= 32767:
        return np.dtype(np.int16)
    if low >= 0 and high <= 65535:
        return np.dtype(np.uint16)
    return np.dtype(np.float32)


def _join(a: np.dtype, b: np.dtype) -> np.dtype:
    """The smallest storage dtype holding both."""
    if a == b:
        return a
    for small, large in ((np.uint8, np.uint16), (np.uint8, np.int16)):
        if (a, b) in ((small, large), (large, small)):
            return np.dtype(large)
    return np.dtype(np.float32)


def _assemble(source: Source, factor: int, max_voxels: int) -> tuple[np.ndarray, tuple[int, ...]]:
    """Read the source slab by slab into one array of a storage dtype, pooled by ``factor``."""
    _check_size(source, factor, max_voxels)
    out_shape, factors = _pooled_shape(source.shape, factor)
    nz, ny, nx = source.shape
    fz = factors[0]
    step = max(fz, _SLAB_BYTES // (ny * nx * 8) // fz * fz)
    end = out_shape[0] * fz
    data: np.ndarray | None = None
    for k0 in range(0, end, step):
        k1 = min(k0 + step, end)
        slab = np.asarray(source.read_slab(k0, k1))
        if slab.shape != (k1 - k0, ny, nx) or slab.dtype.kind not in "biuf":
            raise VolumeReadError(
                f"{source.path}: slices {k0}..{k1 - 1} read as {slab.dtype} {slab.shape}, "
                f"expected {(k1 - k0, ny, nx)} scalars"
            )
        slab = _pool(slab, factors)
        dtype = _storage_dtype(slab)
        if data is None:
            data = np.empty(out_shape, dtype)
        elif _join(data.dtype, dtype) != data.dtype:
            data = data.astype(_join(data.dtype, dtype))
        data[k0 // fz: k1 // fz] = slab
    assert data is not None  # every axis has at least one voxel
    if data.dtype.kind == "f":
        _replace_non_finite(source.path, data)
    return data, factors


def _replace_non_finite(path: Path, data: np.ndarray) -> None:
    """NaN/inf voxels (masked regions) become the smallest finite value, with a warning."""
    finite_min, bad = math.inf, 0
    for k in range(data.shape[0]):
        finite = np.isfinite(data[k])
        bad += int(finite.size - np.count_nonzero(finite))
        if finite.any():
            finite_min = min(finite_min, float(data[k][finite].min()))
    if bad:
        fill = finite_min if math.isfinite(finite_min) else 0.0
        for k in range(data.shape[0]):
            data[k][~np.isfinite(data[k])] = fill
        warnings.warn(f"{path}: {bad:,} NaN or infinite voxel(s) set to {fill:g}, the smallest finite value",
                      stacklevel=3)
