"""Evaluated meshes -> world-space triangle arrays, merged into few ``hsw.Mesh``: lit (one per material highlight)
and unlit, with colour attributes or not, and one per image texture.

Where every corner of a vertex has the vertex's normal (smooth shading without sharp edges, or one flat face),
triangles index the mesh's vertices: a third of the data, and the renderer recognises a closed opaque object as a
solid and skips its back faces. Elsewhere they index mesh *corners*, so that flat and custom-split normals come
through exactly. Every triangle carries its material's flat colour, or, where the material's colour comes from a
Color Attribute node, that colour attribute's colour at each corner, or, from an Image Texture node, that image at
each corner's UV coordinates (textured triangles index corners).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..core.linalg import normal_matrices
from ..core.scene import Material, Mesh, Texture
from .errors import SceneError
from .materials import ImageTexture, SurfaceColor, surface_color
from .textures import make_texture


@dataclass(frozen=True)
class TriangleMesh:
    """A mesh datablock's triangulation in its own (object) space."""

    positions: np.ndarray  # (V, 3) float32
    corner_verts: np.ndarray  # (L,) int32: vertex of each corner
    corner_normals: np.ndarray  # (L, 3) float32
    triangles: np.ndarray  # (M, 3) int32 corner indices
    material_indices: np.ndarray  # (M,) int32
    # Colour attribute ("": the default one, which a Color Attribute node without a name reads) -> (L, 4) linear
    # RGBA, and those of them stored per vertex.
    corner_colors: dict[str, np.ndarray] = field(default_factory=dict)
    point_colors: frozenset[str] = frozenset()
    corner_uvs: dict[str, np.ndarray] = field(default_factory=dict)  # UV map ("": active render one) -> (L, 2)


def triangulate(mesh: Any) -> TriangleMesh:
    """Read an (evaluated) mesh's triangles and their corners with ``foreach_get`` only: no per-element Python. No
    colour attributes or UV maps: ``with_attributes`` adds those a use of the mesh needs."""
    mesh.calc_loop_triangles()
    n_verts, n_corners, n_tris = len(mesh.vertices), len(mesh.loops), len(mesh.loop_triangles)
    if n_tris == 0:
        # Nothing to draw (no vertices, or only loose edges and points): such a mesh has no corner attribute,
        # nor a position attribute when it is empty, to read.
        return TriangleMesh(np.empty((0, 3), np.float32), np.empty(0, np.int32), np.empty((0, 3), np.float32),
                            np.empty((0, 3), np.int32), np.empty(0, np.int32))
    positions = np.empty(n_verts * 3, np.float32)
    mesh.attributes["position"].data.foreach_get("vector", positions)
    corner_verts = np.empty(n_corners, np.int32)
    mesh.attributes[".corner_vert"].data.foreach_get("value", corner_verts)
    corner_normals = np.empty(n_corners * 3, np.float32)
    mesh.corner_normals.foreach_get("vector", corner_normals)
    triangles = np.empty(n_tris * 3, np.int32)
    mesh.loop_triangles.foreach_get("loops", triangles)
    material_indices = np.zeros(n_tris, np.int32)
    face_materials = mesh.attributes.get("material_index")
    if face_materials is not None and n_tris:
        per_face = np.empty(len(mesh.polygons), np.int32)
        face_materials.data.foreach_get("value", per_face)
        triangle_faces = np.empty(n_tris, np.int32)
        mesh.loop_triangle_polygons.foreach_get("value", triangle_faces)
        material_indices = per_face[triangle_faces]
    return TriangleMesh(positions.reshape(-1, 3), corner_verts, corner_normals.reshape(-1, 3),
                        triangles.reshape(-1, 3), material_indices)


def with_attributes(mesh: Any, triangulated: TriangleMesh, colors: tuple[str, ...],
                    uv_maps: tuple[str, ...]) -> TriangleMesh:
    """The mesh's triangulation with the colour attributes and UV maps named (those it has): objects sharing a mesh
    whose own materials read different ones triangulate it once."""
    if not (colors or uv_maps) or not len(triangulated.triangles):
        return triangulated
    corner_colors, point_colors = _corner_colors(mesh, triangulated.corner_verts, colors)
    return replace(triangulated, corner_colors=corner_colors, point_colors=point_colors,
                   corner_uvs=_corner_uvs(mesh, triangulated.corner_verts, uv_maps))


def _corner_uvs(mesh: Any, corner_verts: np.ndarray, names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The named UV maps ("": the active render one) the mesh has, per corner (2D vectors on corners, or on points
    as geometry nodes may store them)."""
    render = next((layer.name for layer in mesh.uv_layers if layer.active_render), None)
    uvs: dict[str, np.ndarray] = {}
    read: dict[str, np.ndarray] = {}  # per attribute: "" and the active map's own name read it once
    for name in names:
        attribute = mesh.attributes.get(name or render or "")
        if attribute is None or attribute.domain not in ("CORNER", "POINT") or attribute.data_type != "FLOAT2":
            continue
        if attribute.name not in read:
            values = _corner_values(attribute, corner_verts, "vector", 2)
            read[attribute.name] = np.nan_to_num(values, nan=0.0, posinf=0.0, neginf=0.0)
        uvs[name] = read[attribute.name]
    return uvs


def _corner_colors(mesh: Any, corner_verts: np.ndarray,
                   names: tuple[str, ...]) -> tuple[dict[str, np.ndarray], frozenset[str]]:
    """The named colour attributes ("": the default one) the mesh has on points or corners, corner by corner
    (scene-linear, as bpy reads both float and byte colours), and which of them are per point; face-domain ones
    are left out (their colour is the flat one)."""
    default = mesh.color_attributes.default_color_name or ""
    colors: dict[str, np.ndarray] = {}
    read: dict[str, np.ndarray] = {}  # per attribute: "" and the default's own name read it once
    per_point: set[str] = set()
    for name in names:
        attribute = mesh.color_attributes.get(name or default)
        if attribute is None or attribute.domain not in ("POINT", "CORNER"):
            continue
        if attribute.name not in read:  # colours may be any float; NaN and infinities read as 0, once per mesh
            values = _corner_values(attribute, corner_verts, "color", 4)
            read[attribute.name] = np.nan_to_num(values, nan=0.0, posinf=0.0, neginf=0.0)
        colors[name] = read[attribute.name]
        if attribute.domain == "POINT":
            per_point.add(name)
    return colors, frozenset(per_point)


def _corner_values(attribute: Any, corner_verts: np.ndarray, field_name: str, width: int) -> np.ndarray:
    """A point or corner attribute's values (``width`` floats each), corner by corner."""
    values = np.empty(len(attribute.data) * width, np.float32)
    attribute.data.foreach_get(field_name, values)
    values = values.reshape(-1, width)
    return values[corner_verts] if attribute.domain == "POINT" else values


@dataclass
class _Chunk:
    vertices: np.ndarray
    normals: np.ndarray
    triangles: np.ndarray
    colors: np.ndarray
    uvs: np.ndarray | None = None  # per vertex, for textured chunks
    # Per vertex of a chunk that indexes corners: the point of the mesh it stands for, numbered within the chunk
    # (None: the vertices are the points), so that closed opaque objects stay solids the renderer culls.
    points: np.ndarray | None = None
    emission: np.ndarray | None = None  # per triangle, linear RGB (None: none)


def _attribute_colors(mesh: TriangleMesh, surfaces: list[SurfaceColor],
                      slots: np.ndarray) -> tuple[np.ndarray | None, np.ndarray, bool]:
    """Per corner, the colours of the triangles whose material takes a colour attribute (see
    ``SurfaceColor.attribute``); which triangles those are; and whether they all read one per-vertex attribute
    with one material (their colours then hold per vertex)."""
    by_attribute = np.zeros(len(slots), bool)
    corner_rgba = None
    used = set()
    for index, surface in enumerate(surfaces):
        triangles = slots == index
        if surface.attribute is None or not triangles.any():
            continue
        name = surface.attribute
        values = mesh.corner_colors.get(name)
        if corner_rgba is None:
            corner_rgba = np.zeros((len(mesh.corner_verts), 4), np.float32)
        corners = mesh.triangles[triangles].ravel()
        rgb = values[corners, :3] if values is not None else 0.0  # a missing attribute reads as black, as in Blender
        corner_rgba[corners, :3] = np.maximum(rgb, 0.0) * np.asarray(surface.rgba[:3], np.float32)
        corner_rgba[corners, 3] = surface.rgba[3]
        by_attribute |= triangles
        used.add((surface, name))
    per_vertex = len(used) == 1 and next(iter(used))[1] in mesh.point_colors
    return corner_rgba, by_attribute, per_vertex


def _compacted(ids: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """The distinct values of ``ids`` (each in [0, count)) in increasing order, and each id's place among them:
    what ``np.unique(ids, return_inverse=True)`` gives, in linear time (a 200k-triangle mesh's corners: a sort
    took 18 ms for every instance)."""
    used = np.zeros(count, bool)
    used[ids] = True
    return np.flatnonzero(used), (np.cumsum(used) - 1)[ids]


def _dense_points(vertex_ids: np.ndarray, vertex_count: int) -> np.ndarray:
    """The vertices corners name, numbered 0, 1, ... in order: the points a chunk's corners stand for, numbered
    within the chunk (loose vertices would number past its corners)."""
    return _compacted(vertex_ids, vertex_count)[1].astype(np.uint32)


def _vertex_normals(corner_verts: np.ndarray, corner_normals: np.ndarray, vertex_count: int) -> np.ndarray | None:
    """Per-vertex normals (K, V, 3) of K instances' corner normals (K, L, 3) where every corner has its vertex's
    normal, else None."""
    normals = np.zeros((len(corner_normals), vertex_count, 3), np.float32)
    normals[:, corner_verts] = corner_normals
    return normals if np.array_equal(normals[:, corner_verts], corner_normals) else None


def _transformed(points: np.ndarray, linear: np.ndarray) -> np.ndarray:
    """``points @ linear[k].T`` for each of a stack of (K, 3, 3) matrices: (K, P, 3), without BLAS. numpy hands even
    (n, 3) x (3, 3) products of big meshes to OpenBLAS, whose threads then spin (sched_yield) for a tenth of a
    second and take the cores from the render that follows: that made the engine's renders 1.5x slower."""
    p = points.astype(np.float64, copy=False)[None]
    columns = linear[:, None]  # (K, 1, 3, 3)
    return p[..., 0:1] * columns[..., 0] + p[..., 1:2] * columns[..., 1] + p[..., 2:3] * columns[..., 2]


def _instances(per_instance: np.ndarray) -> np.ndarray:
    """K instances' (K, n, ...) values as one array of K * n."""
    return per_instance.reshape(-1, *per_instance.shape[2:])


def _indices_of_instances(indices: np.ndarray, count: int, stride: int) -> np.ndarray:
    """Indices into one instance's ``stride`` elements, repeated for ``count`` instances laid end to end."""
    offsets = (np.arange(count, dtype=np.int64) * stride).reshape((-1,) + (1,) * indices.ndim)
    return (indices[None] + offsets).reshape(-1, *indices.shape[1:])


def _repeated(values: np.ndarray | None, count: int) -> np.ndarray | None:
    """Per-triangle (or per-vertex) values of one instance, for ``count`` instances laid end to end."""
    return None if values is None else np.tile(values, (count,) + (1,) * (values.ndim - 1))


# Vertices (or corners) of the instances transformed at once (float64 positions and normals: about 100 MB).
_BATCH_VERTICES = 1 << 22


# How a group of triangles is lit: lit or not (emitting only), and by its own material (None: the scene's).
_Finish = tuple[bool, Material | None]


@dataclass
class MeshCollector:
    """Accumulates object instances in world space; ``meshes()`` merges them for the renderer."""

    # Per finish (lit or not, and the material lighting it: see ``_Finish``).
    _chunks: dict[_Finish, list[_Chunk]] = field(default_factory=dict)
    _attribute_chunks: dict[_Finish, list[_Chunk]] = field(default_factory=dict)
    # Per image texture (its image and node settings) and finish.
    _textured_chunks: dict[tuple[ImageTexture, _Finish], list[_Chunk]] = field(default_factory=dict)
    _colors: dict[int, SurfaceColor] = field(default_factory=dict)
    bounds_min: np.ndarray = field(default_factory=lambda: np.full(3, np.inf))
    bounds_max: np.ndarray = field(default_factory=lambda: np.full(3, -np.inf))
    warnings: list[str] = field(default_factory=list)

    def add(self, object_name: str, mesh: TriangleMesh, matrices: np.ndarray, materials: list[Any]) -> None:
        """Files instances of ``mesh`` with these materials, one per world matrix of ``matrices`` ((4, 4) or
        (K, 4, 4)): what the instances share (colours, masks, points) is worked out once for all of them (a
        scatter of 5,041 instances: 2.1 s to export one by one)."""
        if not len(mesh.triangles):
            return
        matrices = np.asarray(matrices, np.float64).reshape(-1, 4, 4)
        count, vertex_count = len(matrices), len(mesh.positions)
        batch = max(1, _BATCH_VERTICES // max(1, vertex_count, len(mesh.corner_verts)))
        if count > batch:  # in batches, so that the instances' working arrays stay a few hundred MB at most
            for first in range(0, count, batch):
                self.add(object_name, mesh, matrices[first:first + batch], materials)
            return
        linear, offset = matrices[:, :3, :3], matrices[:, :3, 3]
        world_positions = (_transformed(mesh.positions, linear) + offset[:, None]).astype(np.float32)
        if not np.isfinite(world_positions).all():
            raise SceneError(f"Object '{object_name}': vertex positions are NaN or infinite in world space")
        self.bounds_min = np.minimum(self.bounds_min, world_positions.min(axis=(0, 1)))
        self.bounds_max = np.maximum(self.bounds_max, world_positions.max(axis=(0, 1)))
        corner_normals = _transformed(mesh.corner_normals, normal_matrices(linear))
        lengths = np.linalg.norm(corner_normals, axis=-1, keepdims=True)
        corner_normals = (corner_normals / np.maximum(lengths, 1e-20)).astype(np.float32)
        surfaces = [self._surface(material) for material in materials] or [self._surface(None)]
        palette = np.array([s.rgba for s in surfaces], np.float32)
        finishes = list(dict.fromkeys(map(_finish, surfaces)))  # each once, in slot order
        finish_palette = np.array([finishes.index(_finish(s)) for s in surfaces])
        # Blender clamps out-of-range material indices to the last slot.
        slots = np.clip(mesh.material_indices, 0, len(surfaces) - 1)
        if any(surface.note for surface in surfaces):
            used = np.bincount(slots, minlength=len(surfaces)) > 0
            for material, surface, in_use in zip(materials, surfaces, used, strict=False):
                if surface.note and in_use:
                    self._warn(f"Object '{object_name}': material '{material.name}': {surface.note}")
        colors, finish_of = palette[slots], finish_palette[slots]
        emission_palette = np.array([s.emission for s in surfaces], np.float32)
        emission = emission_palette[slots] if emission_palette.any() else None
        textured = self._add_textured(object_name, mesh, surfaces, slots, world_positions, corner_normals)
        visible = (colors[:, 3] > 0) & ~textured
        if not visible.any():  # all textured or invisible: nothing more to file
            return
        corner_rgba, by_attribute, per_vertex = _attribute_colors(mesh, surfaces, slots)
        vertex_normals = _vertex_normals(mesh.corner_verts, corner_normals, vertex_count)
        # The points corners stand for, where the triangles index corners (read at most once per object).
        needs_points = vertex_normals is None or (by_attribute.any() and not per_vertex)
        corner_points = _dense_points(mesh.corner_verts, vertex_count) if needs_points else None
        corner_count = len(mesh.corner_verts)
        by_corner = None  # the instances' vertices one per corner, their normals and points (made once, if needed)

        def corner_layout() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            nonlocal by_corner
            if by_corner is None:
                by_corner = (_instances(world_positions[:, mesh.corner_verts]), _instances(corner_normals),
                             _indices_of_instances(corner_points, count, corner_count))
            return by_corner

        def chunk(layout: tuple[np.ndarray, np.ndarray, np.ndarray | None], triangles: np.ndarray, stride: int,
                  which: np.ndarray, colors: np.ndarray) -> _Chunk:
            """The instances' triangles ``which`` of one instance's ``triangles`` (into ``stride`` vertices)."""
            vertices, normals, points = layout
            return _Chunk(vertices, normals, _indices_of_instances(triangles[which], count, stride), colors,
                          points=points, emission=_repeated(emission[which] if emission is not None else None, count))

        if vertex_normals is not None:
            layout = (_instances(world_positions), _instances(vertex_normals), None)
            triangles, stride = mesh.corner_verts[mesh.triangles], vertex_count
        else:
            layout, triangles, stride = corner_layout(), mesh.triangles, corner_count
        for index, finish in enumerate(finishes):
            keep = visible & (finish_of == index)
            plain = keep & ~by_attribute
            if plain.any():
                self._chunks.setdefault(finish, []).append(chunk(layout, triangles, stride, plain,
                                                                 _repeated(colors[plain], count)))
            attributed = keep & by_attribute
            if not attributed.any():
                continue
            if vertex_normals is not None and per_vertex:  # smooth, one colour per vertex: solids stay solids
                vertex_rgba = np.zeros((vertex_count, 4), np.float32)
                corners = mesh.triangles[attributed].ravel()
                vertex_rgba[mesh.corner_verts[corners]] = corner_rgba[corners]
                self._attribute_chunks.setdefault(finish, []).append(chunk(layout, triangles, stride, attributed,
                                                                           _repeated(vertex_rgba, count)))
            else:
                self._attribute_chunks.setdefault(finish, []).append(
                    chunk(corner_layout(), mesh.triangles, corner_count, attributed, _repeated(corner_rgba, count)))

    def _add_textured(self, object_name: str, mesh: TriangleMesh, surfaces: list[SurfaceColor], slots: np.ndarray,
                      world_positions: np.ndarray, corner_normals: np.ndarray) -> np.ndarray:
        """Files the triangles whose material takes an image texture under it, indexing the corners they use (which
        carry the UV coordinates), for each instance ((K, V, 3) positions, (K, L, 3) corner normals); returns
        which triangles those are."""
        textured = np.zeros(len(slots), bool)
        count, vertex_count = world_positions.shape[:2]
        for index, surface in enumerate(surfaces):
            triangles = slots == index
            texture = surface.texture
            if texture is None or not triangles.any():
                continue
            textured |= triangles
            for caveat in texture.caveats:
                self._warn(f"Object '{object_name}': the Image Texture of '{texture.image.name}': {caveat}")
            uvs = mesh.corner_uvs.get(texture.uv_map)
            if uvs is None:
                which = f"UV map '{texture.uv_map}'" if texture.uv_map else "active render UV map"
                self._warn(f"Object '{object_name}': no {which} for image '{texture.image.name}': read as (0, 0) "
                           "everywhere, as Blender does")
                uvs = np.zeros((len(mesh.corner_verts), 2), np.float32)
            if not surface.rgba[3] > 0:  # an invisible material draws nothing
                continue
            corners, renumbered = _compacted(mesh.triangles[triangles], len(mesh.corner_verts))
            points = _dense_points(mesh.corner_verts[corners], vertex_count)
            drawn = count * np.count_nonzero(triangles)
            colors = np.broadcast_to(np.asarray(surface.rgba, np.float32), (drawn, 4))
            emission = np.broadcast_to(np.asarray(surface.emission, np.float32), (drawn, 3)) if any(
                surface.emission) else None
            vertices = _instances(world_positions[:, mesh.corner_verts[corners]])
            self._textured_chunks.setdefault((texture, _finish(surface)), []).append(
                _Chunk(vertices, _instances(corner_normals[:, corners]),
                       _indices_of_instances(renumbered.reshape(-1, 3), count, len(corners)), colors,
                       _repeated(uvs[corners], count), _indices_of_instances(points, count, len(corners)), emission))
        return textured

    def _warn(self, message: str) -> None:
        if message not in self.warnings:
            self.warnings.append(message)

    def color_attributes(self, materials: list[Any]) -> tuple[str, ...]:
        """The colour attributes these materials take their colour from ("": the mesh's default one)."""
        return tuple(sorted({surface.attribute for surface in map(self._surface, materials)
                             if surface.attribute is not None}))

    def uv_maps(self, materials: list[Any]) -> tuple[str, ...]:
        """The UV maps these materials' image textures read ("": the active render one)."""
        return tuple(sorted({surface.texture.uv_map for surface in map(self._surface, materials)
                             if surface.texture is not None}))

    def _surface(self, material: Any) -> SurfaceColor:
        key = material.as_pointer() if material is not None else 0
        if key not in self._colors:
            self._colors[key] = surface_color(material)
        return self._colors[key]

    def meshes(self) -> list[Mesh]:
        result = []
        for per_vertex, groups in ((False, self._chunks), (True, self._attribute_chunks)):
            for finish, chunks in groups.items():
                name = _finish_name(finish) + (", colour attributes" * per_vertex)
                result.append(_merged(chunks, per_vertex, finish, name))
        textures = {}  # one renderer texture per image and node settings, shared by its lit and unlit meshes
        decoded: dict[int, tuple[np.ndarray, bool]] = {}  # each image's texels, whatever the nodes' settings
        for (source, finish), chunks in self._textured_chunks.items():
            if source not in textures:
                textures[source] = make_texture(source, self.warnings, decoded)
            name = f"{_finish_name(finish)} textured with '{source.image.name}'"
            result.append(_merged(chunks, False, finish, name, textures[source]))
        return result

    @property
    def is_empty(self) -> bool:
        return not any(self._chunks.values()) and not any(self._attribute_chunks.values()) and not any(
            self._textured_chunks.values())


def _finish(surface: SurfaceColor) -> _Finish:
    return (surface.lit, surface.finish if surface.lit else None)


def _finish_name(finish: _Finish) -> str:
    lit, material = finish
    if not lit:
        return "emitting surfaces"
    if material is None:
        return "lit surfaces"
    metal = f", metallic {material.metallic:g}" if material.metallic else ""
    return f"lit surfaces (specular {material.specular:g}, shininess {material.shininess:g}{metal})"


def _merged(chunks: list[_Chunk], per_vertex: bool, finish: _Finish, name: str, texture: Texture | None = None) -> Mesh:
    """One renderer mesh of chunks alike."""
    starts = np.cumsum([0] + [len(c.vertices) for c in chunks[:-1]])
    vertices = np.concatenate([c.vertices for c in chunks])
    normals = np.concatenate([c.normals for c in chunks])
    uvs = np.concatenate([c.uvs for c in chunks]) if texture is not None else None
    triangles = np.concatenate([c.triangles + start for c, start in zip(chunks, starts, strict=True)])
    points = None
    if any(c.points is not None for c in chunks):
        points = np.concatenate([(c.points if c.points is not None else np.arange(len(c.vertices))) + start
                                 for c, start in zip(chunks, starts, strict=True)])
    if not per_vertex and len(vertices) == len(triangles):
        # Colours come per triangle, and with as many vertices they would read as per vertex: one unused vertex
        # more settles it.
        vertices, normals = np.vstack([vertices, vertices[:1]]), np.vstack([normals, normals[:1]])
        uvs = np.vstack([uvs, uvs[:1]]) if uvs is not None else None
        points = np.append(points, len(points)) if points is not None else None
    emission = None
    if any(c.emission is not None for c in chunks):
        emission = np.concatenate([c.emission if c.emission is not None else np.zeros((len(c.triangles), 3), np.float32)
                                   for c in chunks])
    lit, material = finish
    return Mesh(vertices, triangles, np.concatenate([c.colors for c in chunks]), normals=normals, lit=lit, name=name,
                uvs=uvs, texture=texture, points=points, emission=emission, material=material)
