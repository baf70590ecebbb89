"""NIfTI-1/2 (.nii, .nii.gz, .hdr/.img pairs), through nibabel.

``img.affine`` is nibabel's best affine (sform, else qform, else the voxel sizes) and maps (i, j, k) to RAS mm
already. nibabel's array is indexed ``[i, j, k]``; slabs are read through its array proxy (only the requested
slices) and transposed to ``[k, j, i]``.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .common import Source, VolumeReadError, check_data_size, reading, require, voxel_count

NIFTI_OPTIONS: tuple[str, ...] = ()
_COMPRESSED_SUFFIXES = (".gz", ".bz2", ".zst")


@contextmanager
def open_nifti(path: Path) -> Iterator[Source]:
    nibabel = require("nibabel", "nibabel", path)
    with reading(path, "the NIfTI header"):
        img = nibabel.load(str(path), keep_file_open=True)  # one handle: a .gz is decompressed once
        proxy = img.dataobj
        shape = tuple(int(n) for n in img.shape)
        dtype = np.dtype(img.get_data_dtype())
        matrix = np.array(img.affine, dtype=np.float64)
        image_file = Path(img.file_map["image"].filename)
        offset = int(getattr(proxy, "offset", 0))
    if dtype.kind not in "biuf" or len(dtype) or dtype.itemsize > 8:
        raise VolumeReadError(f"{path}: NIfTI voxels of type {dtype} (colour, complex) are not supported")
    if len(shape) < 2 or min(shape) < 1:
        raise VolumeReadError(f"{path}: malformed NIfTI dimensions {shape}")
    volumes = voxel_count(shape[3:])
    if len(shape) > 4 and volumes > 1:
        raise VolumeReadError(f"{path}: NIfTI with dimensions {shape} (vectors, tensors) is not supported")
    check_data_size(image_file, voxel_count(shape) * dtype.itemsize, image_file.stat().st_size - offset,
                    compressed=image_file.suffix.lower() in _COMPRESSED_SUFFIXES)
    if volumes > 1:
        warnings.warn(f"{path}: holds {volumes} volumes {shape[3:]} (a time series?); reading the first",
                      stacklevel=4)
    nx, ny = shape[:2]
    nz = shape[2] if len(shape) > 2 else 1

    def read_slab(k0: int, k1: int) -> np.ndarray:
        index = (slice(None), slice(None), slice(k0, k1), *(0,) * (len(shape) - 3))
        with reading(path, f"slices {k0}..{k1 - 1}"):
            block = np.asarray(proxy[index]) if len(shape) > 2 else np.asarray(proxy[:, :])[:, :, None]
        return block.transpose(2, 1, 0)

    yield Source(path, (nz, ny, nx), matrix, read_slab)
