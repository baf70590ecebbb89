"""Volume objects -> ``hsw.Volume``: grids read with the OpenVDB module bundled with Blender, cached by file.

A grid from a file is cached under (file, modification time, size, grid name), so re-rendering the same
frame reads nothing and a VDB sequence re-reads only when the frame's file changes. Grids produced by
modifiers or geometry nodes have no file: they are written out with ``grids.save()`` to a temporary file and
read back on every render. The dense array spans the grid's active voxels; voxel centres sit at integer index
coordinates (OpenVDB's convention), so the array offset is a translation by the active bounding box's minimum
corner.
"""

from __future__ import annotations

import os
import sys
import tempfile
from collections import OrderedDict
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

import bpy
import numpy as np

from ..core.scene import Volume
from ..ui.properties import DEFAULT_GRID_NAME
from .errors import SceneError

SCALAR_GRID_TYPES = ("FLOAT", "DOUBLE", "INT")
MAX_DENSE_VOXELS = 1 << 29  # 2 GiB of float32: beyond this a dense copy is not a sensible default
CACHE_ENTRIES = 4


@dataclass
class DenseGrid:
    """A grid's active bounding box as a dense array, plus the native volume built from it last."""

    data: np.ndarray  # (nz, ny, nx) float32, read-only
    index_to_object: np.ndarray  # 4x4: index of ``data`` -> volume object space
    value_range: tuple[float, float]
    # The native grid keeps classification caches, so it is reused while the object's matrix stays the same.
    _volume: Volume | None = field(default=None, repr=False)

    def volume(self, matrix_world: np.ndarray) -> Volume:
        index_to_world = matrix_world @ self.index_to_object
        if self._volume is None or not np.array_equal(self._volume.index_to_world, index_to_world):
            self._volume = Volume(self.data, index_to_world)
        return self._volume


class GridCache:
    """A small LRU of dense grids read from files, with hit/miss counters for tests and statistics."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.hits = 0
        self.misses = 0
        self._entries: OrderedDict[tuple[Any, ...], DenseGrid] = OrderedDict()

    def get(self, key: tuple[Any, ...]) -> DenseGrid | None:
        entry = self._entries.get(key)
        if entry is None:
            self.misses += 1
        else:
            self.hits += 1
            self._entries.move_to_end(key)
        return entry

    def put(self, key: tuple[Any, ...], entry: DenseGrid) -> None:
        self._entries[key] = entry
        self._entries.move_to_end(key)
        while len(self._entries) > self.capacity:
            self._entries.popitem(last=False)

    def clear(self) -> None:
        self._entries.clear()
        self.hits = self.misses = 0


grid_cache = GridCache(CACHE_ENTRIES)


def openvdb_module() -> ModuleType:
    """The ``openvdb`` module bundled with Blender (exposed on sys.path by Blender 4.4+ on request)."""
    try:
        import openvdb
    except ImportError:
        if hasattr(bpy.utils, "expose_bundled_modules"):
            bpy.utils.expose_bundled_modules()
        else:
            version = f"python{sys.version_info.major}.{sys.version_info.minor}"
            sys.path.append(os.path.join(bpy.utils.resource_path("LOCAL"), "python", "lib", version,
                                         "site-packages"))
        try:
            import openvdb
        except ImportError as exc:
            raise SceneError(f"this Blender has no OpenVDB module to read Volume objects: {exc}") from None
    return openvdb


def choose_grid(grids: list[tuple[str, str]], requested: str, object_name: str) -> str:
    """The name of the grid to render among ``(name, data_type)`` pairs: ``requested`` if it exists; for the
    default request ('density', or empty) the first scalar grid when there is no such grid."""
    types = dict(grids)
    listing = ", ".join(f"{name} ({kind.lower()})" for name, kind in grids) or "none"
    if requested in types:
        if types[requested] not in SCALAR_GRID_TYPES:
            raise SceneError(
                f"Volume object '{object_name}': grid '{requested}' holds {types[requested].lower()} values;"
                f" only scalar grids (float, double, int) can be rendered (grids: {listing})"
            )
        return requested
    if requested not in ("", DEFAULT_GRID_NAME):
        raise SceneError(f"Volume object '{object_name}' has no grid '{requested}' (grids: {listing})")
    scalars = [name for name, kind in grids if kind in SCALAR_GRID_TYPES]
    if not scalars:
        raise SceneError(f"Volume object '{object_name}' has no scalar grid to render (grids: {listing})")
    return scalars[0]


def read_dense_grid(path: str, grid_name: str, object_name: str) -> DenseGrid | None:
    """Read one grid's active voxels from a VDB file; None when the grid has no active voxels."""
    vdb = openvdb_module()
    try:
        grid = vdb.read(path, grid_name)
    except (OSError, KeyError, RuntimeError, ValueError) as exc:
        raise SceneError(
            f"Volume object '{object_name}': cannot read grid '{grid_name}' from '{path}': {exc}"
        ) from None
    try:
        return _dense(vdb, grid, f"Volume object '{object_name}': grid '{grid_name}'")
    finally:
        del grid  # nanobind warns about grids still alive at exit


def _dense(vdb: ModuleType, grid: Any, what: str) -> DenseGrid | None:
    dtypes = {vdb.FloatGrid: np.float32, vdb.DoubleGrid: np.float64, vdb.Int32Grid: np.int32,
              vdb.Int64Grid: np.int64}
    dtype = dtypes.get(type(grid))
    if dtype is None:
        raise SceneError(f"{what} holds {grid.valueTypeName} values; only scalar grids can be rendered")
    if not grid.transform.isLinear:
        raise SceneError(f"{what} has a non-linear (frustum) transform, which is not supported")
    low, high = (np.array(corner, dtype=np.int64) for corner in grid.evalActiveVoxelBoundingBox())
    if np.any(high < low):
        return None
    shape_xyz = high - low + 1
    if int(np.prod(shape_xyz)) > MAX_DENSE_VOXELS:
        raise SceneError(
            f"{what} spans {'x'.join(map(str, shape_xyz))} voxels, more than the {MAX_DENSE_VOXELS} that a"
            " dense copy allows; lower its resolution"
        )
    values_xyz = np.empty(tuple(shape_xyz), dtype=dtype)
    grid.copyToArray(values_xyz, ijk=tuple(int(c) for c in low))
    # OpenVDB's arrays are [x][y][z]; hsw.Volume wants data[k, j, i].
    data = np.ascontiguousarray(values_xyz.transpose(2, 1, 0), dtype=np.float32)
    del values_xyz
    if not np.isfinite(data).all():
        raise SceneError(f"{what} contains NaN or infinite values")
    data.flags.writeable = False
    # A constant grid's range is a point; TransferFunction.fit widens it into a visible ramp.
    return DenseGrid(data, _index_to_object(grid.transform) @ _translation(low),
                     (float(data.min()), float(data.max())))


def _index_to_object(transform: Any) -> np.ndarray:
    origin = np.array(transform.indexToWorld((0.0, 0.0, 0.0)))
    matrix = np.eye(4)
    for axis in range(3):
        unit = [0.0, 0.0, 0.0]
        unit[axis] = 1.0
        matrix[:3, axis] = np.array(transform.indexToWorld(tuple(unit))) - origin
    matrix[:3, 3] = origin
    return matrix


def _translation(offset: np.ndarray) -> np.ndarray:
    matrix = np.eye(4)
    matrix[:3, 3] = offset
    return matrix


def dense_grid_of(obj: Any, is_instance: bool, requested_grid: str,
                  object_name: str) -> tuple[str, DenseGrid | None]:
    """The grid to render of an evaluated Volume object (or a volume instance from geometry nodes), as
    ``(grid name, dense grid or None when empty)``; None as well for a volume without grids, such as a VDB
    sequence outside its frame range. Grids of unmodified Volume objects come from their file (cached);
    evaluated grids of modified or generated volumes are saved to a temporary file first."""
    volume = obj.data
    grids = volume.grids
    if not grids.is_loaded:
        grids.load()
    file_path = _source_file(obj, is_instance)
    if grids.error_message or (file_path and not os.path.isfile(file_path)):
        reason = grids.error_message or "file not found"
        if volume.is_sequence and not grids.frame_filepath:  # file_path is then the sequence's first file
            raise SceneError(f"Volume object '{object_name}': cannot load frame {grids.frame} of the VDB sequence "
                             f"'{file_path or volume.filepath}': {reason}")
        shown = file_path or grids.frame_filepath or "its grids"
        raise SceneError(f"Volume object '{object_name}': cannot load '{shown}': {reason}")
    if not len(grids):
        return requested_grid, None
    name = choose_grid([(g.name, g.data_type) for g in grids], requested_grid, object_name)
    if file_path is None:
        return name, _read_evaluated_grids(grids, name, object_name)
    stat = os.stat(file_path)
    key = (os.path.realpath(file_path), stat.st_mtime_ns, stat.st_size, name)
    entry = grid_cache.get(key)
    if entry is None:
        entry = read_dense_grid(file_path, name, object_name)
        if entry is None:
            return name, None
        grid_cache.put(key, entry)
    return name, entry


def _source_file(obj: Any, is_instance: bool) -> str | None:
    """The VDB file holding exactly the evaluated grids; None when modifiers or geometry nodes made them."""
    original = obj.original
    if is_instance or original.type != "VOLUME" or len(original.modifiers):
        return None
    path = obj.data.grids.frame_filepath or original.data.filepath
    if not path:
        return None
    # Relative paths of a linked volume are relative to its library's .blend file.
    return os.path.normpath(bpy.path.abspath(path, library=original.data.library))


def _read_evaluated_grids(grids: Any, name: str, object_name: str) -> DenseGrid | None:
    with tempfile.TemporaryDirectory(prefix="hybrid_shearwarp_") as folder:
        path = os.path.join(folder, "grids.vdb")
        if not grids.save(path):
            raise SceneError(f"Volume object '{object_name}': could not write out its generated grids")
        return read_dense_grid(path, name, object_name)


@dataclass(frozen=True)
class VolumeFacts:
    """What a transfer-function preset may read besides the object's settings: the rendered grid's value range,
    and for From Material the grid's name, the object's grids and material, and the smallest voxel spacing."""

    value_range: tuple[float, float]
    grid_name: str = DEFAULT_GRID_NAME
    grid_names: tuple[str, ...] = ()
    unit_length: float = 1.0  # world units
    material: Any = None


def volume_material(obj: Any) -> Any:
    """The material a volume object renders with, as in Blender: its first slot's (None: the default volume)."""
    slots = obj.material_slots
    return slots[0].material if len(slots) else None


def volume_facts(obj: Any, grid_name: str, dense: DenseGrid | None, volume: Volume | None) -> VolumeFacts:
    """The facts of the evaluated Volume object ``obj`` (or volume instance) rendering ``dense`` as ``volume``
    (both None: empty)."""
    material = volume_material(obj)
    grid_names = tuple(grid.name for grid in obj.data.grids)
    if dense is None or volume is None:
        return VolumeFacts((0.0, 1.0), grid_name, grid_names, 1.0, material)
    return VolumeFacts(dense.value_range, grid_name, grid_names, float(volume.spacing.min()), material)


def volume_facts_of(depsgraph: Any, obj: Any) -> VolumeFacts:
    """The facts of what ``obj`` (a Volume object, or one whose geometry nodes make a volume) renders; the
    value range (0, 1) for an empty grid."""
    settings = obj.hybrid_shearwarp.volume
    for instance in depsgraph.object_instances:
        if instance.object.type == "VOLUME" and instance.object.original == obj:
            grid_name, dense = dense_grid_of(instance.object, instance.is_instance, settings.grid_name, obj.name)
            try:
                volume = dense.volume(np.array(instance.matrix_world)) if dense is not None else None
            except ValueError as exc:
                raise SceneError(f"Volume object '{obj.name}': {exc}") from None
            return volume_facts(instance.object, grid_name, dense, volume)
    raise SceneError(f"Object '{obj.name}' has no volume to take a value range from")
