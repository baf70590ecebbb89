"""CT and MRI files -> a VDB file and a Volume object placed at the data's patient coordinates.

``import_volume`` reads a DICOM series, NIfTI, NRRD, TIFF/PNG stack, raw file or VolPack .den with the core
readers (voxel centres in patient RAS millimetres), scales the matrix to Blender units (millimetres to metres
by default) and hands the arrays to ``create_volume_object``, which also serves data made in code. That writes
one FloatGrid 'density' whose transform is the index-to-world matrix, so that the Volume object, left at the
identity, shows every voxel centre at its RAS position; the object gets the add-on's volume settings with a
transfer-function preset chosen from the values (CT bone for Hounsfield units, else the fitted ramp).

The VDB goes into the chosen folder, else next to the saved .blend (referenced relative to it), else into a
temporary folder. An existing file is replaced only with ``overwrite=True``; otherwise the next free name
(``head.001.vdb``...) is taken.
"""

from __future__ import annotations

import os
import tempfile
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import bpy
import numpy as np

from ..core.io import DEFAULT_MAX_VOXELS, FORMATS, detect_format, read_volume_arrays, suggest_transfer
from ..core.scene import TransferFunction
from ..ui.properties import DEFAULT_GRID_NAME
from .errors import SceneError
from .transfer import _ABSOLUTE_PRESETS
from .volumes import openvdb_module

MILLIMETRES_TO_METRES = 0.001
# Presets for what ``suggest_transfer`` finds: Hounsfield units, or values of unknown meaning.
SUGGESTED_PRESETS = {"ct": "CT_BONE", "mr": "FIT"}
UNSAVED_FOLDER = Path(tempfile.gettempdir()) / "hybrid_shearwarp_volumes"
_CHUNK_VOXELS = 1 << 24  # float32 staging memory per copy into the grid: 64 MiB
_VOLUME_SUFFIXES = (".nii.gz", ".nii", ".hdr", ".img", ".nrrd", ".nhdr", ".den", ".raw", ".dcm", ".ima",
                    ".tif", ".tiff", ".png", ".jpg", ".jpeg", ".bmp")


@dataclass
class ImportedVolume:
    object: Any  # the new Volume object
    vdb_path: Path
    shape: tuple[int, int, int]  # (nx, ny, nz)
    transfer_preset: str  # the add-on's preset set on the object
    warnings: list[str] = field(default_factory=list)

    def summary(self) -> str:
        nx, ny, nz = self.shape
        return (f"Volume object '{self.object.name}': {nx}x{ny}x{nz} voxels, transfer function "
                f"{self.transfer_preset}, file '{self.vdb_path}'")


def import_volume(
    path: str | os.PathLike[str],
    collection: Any = None,
    *,
    file_format: str | None = None,
    series_uid: str | None = None,
    spacing: Sequence[float] | None = None,
    raw_shape: Sequence[int] | None = None,
    raw_dtype: str | None = None,
    raw_byteorder: str = "<",
    raw_offset: int = 0,
    downsample: int = 1,
    scale: float = MILLIMETRES_TO_METRES,
    max_voxels: int = DEFAULT_MAX_VOXELS,
    directory: str | None = None,
    overwrite: bool = False,
) -> ImportedVolume:
    """Read a volume file (or DICOM/slice folder) into a new Volume object linked into ``collection``
    (default: the active collection, where it becomes the selected and active object).

    ``file_format`` is a key of ``core.io.FORMATS`` (default: from the file). ``spacing`` (mm) applies to the
    formats that store none (image stacks, raw, .den) and is ignored for the others; ``raw_*`` give a raw
    file's layout (shape ``(nx, ny, nz)``, numpy dtype, byte order '<' or '>', header bytes) and are used for
    raw files only. ``directory`` is where the VDB goes (a ``//`` path is relative to the .blend). Raises
    ``VolumeReadError`` (a ``ValueError``, naming the file) for unreadable or oversized input and
    ``SceneError`` when the VDB cannot be written.
    """
    path = Path(bpy.path.abspath(os.fspath(path)))
    fmt = file_format or detect_format(path)
    options: dict[str, Any] = {"series_uid": series_uid}
    if fmt in FORMATS and "spacing" in FORMATS[fmt][1]:
        options["spacing"] = spacing
    if fmt == "raw":
        options.update(shape=raw_shape, dtype=raw_dtype, byteorder=raw_byteorder, offset=raw_offset)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        data, index_to_world = read_volume_arrays(path, format=fmt, downsample=downsample, scale=scale,
                                                  max_voxels=max_voxels, **options)
    imported = create_volume_object(data, index_to_world, volume_name(path, fmt), collection,
                                    directory=directory, overwrite=overwrite)
    imported.warnings[:0] = [str(w.message) for w in caught]
    return imported


def volume_name(path: Path, fmt: str) -> str:
    """The object and file name for a volume read from ``path``: a folder's (or a DICOM file's folder's) name,
    else the file name without its volume suffix."""
    if path.is_dir() or fmt == "dicom":
        name = (path if path.is_dir() else path.parent).name
    else:
        lower = path.name.lower()
        suffix = next((s for s in _VOLUME_SUFFIXES if lower.endswith(s)), "")
        name = path.name[: len(path.name) - len(suffix)]
    return name or "Volume"


def create_volume_object(
    data: np.ndarray,
    index_to_world: np.ndarray,
    name: str,
    collection: Any = None,
    *,
    directory: str | None = None,
    overwrite: bool = False,
    transfer: str | TransferFunction | None = None,
) -> ImportedVolume:
    """Write ``data`` ((nz, ny, nx) scalars, ``data[k, j, i]`` at ``index_to_world @ (i, j, k, 1)`` in Blender
    units) to ``<name>.vdb`` and link a new Volume object showing it into ``collection``. ``transfer`` is a
    preset of the add-on's settings or a ``TransferFunction`` (see ``set_transfer``); by default the preset
    that ``suggest_transfer`` picks for the values (``SUGGESTED_PRESETS``)."""
    folder, warning = _output_folder(directory)
    vdb_path = write_vdb(data, index_to_world, folder / f"{name}.vdb", overwrite=overwrite)
    volume = bpy.data.volumes.new(name)
    volume.filepath = _blend_relative(vdb_path)
    if not volume.grids.load():
        bpy.data.volumes.remove(volume)
        raise SceneError(f"Blender cannot load the volume it just wrote to '{vdb_path}': the file is unusable")
    obj = bpy.data.objects.new(name, volume)
    active_collection = bpy.context.collection
    (collection or active_collection).objects.link(obj)
    settings = obj.hybrid_shearwarp.volume
    settings.grid_name = DEFAULT_GRID_NAME
    if isinstance(transfer, TransferFunction):
        set_transfer(settings, transfer)
    else:
        settings.transfer_preset = transfer or SUGGESTED_PRESETS[suggest_transfer(data)]
    if collection is None or collection == active_collection:
        _make_active(obj)
    return ImportedVolume(obj, vdb_path, data.shape[::-1], settings.transfer_preset,
                          [warning] if warning else [])


def set_transfer(settings: Any, transfer: TransferFunction) -> None:
    """Volume settings that render as ``transfer``: its preset when it is one of the absolute presets (with its
    default opacity), else Custom Points, which carry no gradient-opacity table or unit length."""
    for name, preset in _ABSOLUTE_PRESETS.items():
        if preset() == transfer:
            settings.transfer_preset = name
            return
    if transfer.gradient_opacity is not None or transfer.unit_length is not None:
        raise ValueError("only the add-on's presets carry a gradient-opacity table or a unit length; give the"
                         " transfer function as points alone")
    settings.points.clear()
    for value, r, g, b, alpha in transfer.points:
        point = settings.points.add()
        point.value, point.color, point.alpha = value, (r, g, b), alpha
    settings.transfer_preset = "CUSTOM"


def write_vdb(data: np.ndarray, index_to_world: np.ndarray, path: Path, *, overwrite: bool = False) -> Path:
    """Write ``data`` as the FloatGrid 'density' with ``index_to_world`` as its transform, every voxel active.
    Without ``overwrite`` an existing ``path`` is kept and the next free name is used. Returns the path."""
    data = np.asarray(data)
    matrix = np.asarray(index_to_world, dtype=np.float64)
    if data.ndim != 3 or data.size == 0 or data.dtype.kind not in "biuf":
        raise ValueError(f"'{path.name}': a volume needs (nz, ny, nx) scalars, got {data.dtype} {data.shape}")
    if (matrix.shape != (4, 4) or not np.isfinite(matrix).all() or not np.array_equal(matrix[3], (0, 0, 0, 1))
            or np.linalg.det(matrix[:3, :3]) == 0):
        raise ValueError(f"'{path.name}': index_to_world must be a finite invertible affine 4x4 matrix")
    vdb = openvdb_module()
    low, high = float(data.min()), float(data.max())
    try:
        grid = vdb.FloatGrid(_background(low, high))
        nz, ny, nx = data.shape
        step = max(1, _CHUNK_VOXELS // (ny * nz))
        for i0 in range(0, nx, step):
            # OpenVDB's arrays are [x][y][z] and must be C-contiguous (other strides are misread silently).
            chunk = np.ascontiguousarray(data[:, :, i0:i0 + step].transpose(2, 1, 0), dtype=np.float32)
            grid.copyFromArray(chunk, ijk=(i0, 0, 0))
            del chunk
        grid.name = DEFAULT_GRID_NAME
        grid.transform = vdb.createLinearTransform(matrix.T.tolist())  # OpenVDB multiplies row vectors
        return _write_new_file(lambda target: vdb.write(str(target), grids=[grid]), path, overwrite)
    except MemoryError:
        nx, ny, nz = data.shape[::-1]
        raise SceneError(
            f"'{path.name}': not enough memory for a grid of {nx}x{ny}x{nz} voxels; import it with a larger"
            " downsample factor"
        ) from None
    finally:
        grid = None  # nanobind warns about grids still alive at exit


def _background(low: float, high: float) -> float:
    """A float32 value outside [low, high]: copyFromArray leaves voxels equal to the background inactive, and
    Blender and the engine would then see a grid cropped to the other voxels."""
    below = np.float32(low) - np.float32(1.0)
    if below < low:
        return float(below)
    for value in (np.nextafter(np.float32(low), np.float32(-np.inf)),
                  np.nextafter(np.float32(high), np.float32(np.inf))):
        if np.isfinite(value) and not low <= value <= high:
            return float(value)
    raise ValueError("the volume spans the whole float32 range: no background value is left")


def _write_new_file(write: Callable[[str], None], path: Path, overwrite: bool) -> Path:
    """Write through ``write(target)`` into a temporary file next to ``path``, then move it into place."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SceneError(f"cannot write volume files into '{path.parent}': {exc}; choose another folder") from None
    partial = str(path.with_name(f".{path.name}.{os.getpid()}.partial"))
    try:
        write(partial)
        target = path if overwrite else _free_path(path)
        os.replace(partial, target)
        return target
    except OSError as exc:
        raise SceneError(f"cannot write the volume file '{path}': {exc}; choose another folder") from None
    finally:
        if os.path.exists(partial):
            os.remove(partial)


def _free_path(path: Path) -> Path:
    """``path``, or the first of ``name.001.vdb``, ``name.002.vdb``... that does not exist."""
    candidate, number = path, 0
    while candidate.exists():
        number += 1
        candidate = path.with_name(f"{path.stem}.{number:03d}{path.suffix}")
    return candidate


def _output_folder(directory: str | None) -> tuple[Path, str | None]:
    """Where the VDB goes, and a warning when that is a temporary folder."""
    if directory:
        return Path(bpy.path.abspath(directory)), None
    if bpy.data.filepath:
        return Path(bpy.data.filepath).parent, None
    return UNSAVED_FOLDER, (
        f"the .blend file is not saved yet, so the volume file went to the temporary folder '{UNSAVED_FOLDER}';"
        " choose an output folder, or save the .blend first, to keep it with your project"
    )


def _blend_relative(path: Path) -> str:
    if not bpy.data.filepath:
        return str(path)
    try:
        return bpy.path.relpath(str(path))
    except ValueError:  # another drive than the .blend's
        return str(path)


def _make_active(obj: Any) -> None:
    """Select the new object alone and make it active in the current view layer."""
    for other in bpy.context.selected_objects:
        other.select_set(False)
    obj.select_set(True)
    bpy.context.view_layer.objects.active = obj
