"""Simple closed and open meshes (spheres, boxes, quads, cylinders) for examples, tests and props."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .scene import Mesh

Color = Sequence[float]


def uv_sphere(
    centre: Sequence[float], radius: float, color: Color, segments: int = 24, rings: int = 12,
    smooth: bool = True, lit: bool = True, name: str = "sphere",
) -> Mesh:
    """A closed, consistently wound UV sphere (two poles, ``segments`` x ``rings`` quads split in two)."""
    theta = np.linspace(0, np.pi, rings + 1)[1:-1]
    phi = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    t, p = np.meshgrid(theta, phi, indexing="ij")
    ring = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1).reshape(-1, 3)
    unit = np.vstack([[0, 0, 1], ring, [0, 0, -1]])
    top, bottom = 0, len(unit) - 1
    tris = []
    for s in range(segments):
        s1 = (s + 1) % segments
        tris.append((top, 1 + s, 1 + s1))
        for r in range(rings - 2):
            a, b = 1 + r * segments + s, 1 + r * segments + s1
            c, d = a + segments, b + segments
            tris += [(a, c, b), (b, c, d)]
        last = 1 + (rings - 2) * segments
        tris.append((last + s, bottom, last + s1))
    vertices = np.asarray(centre, dtype=np.float64) + radius * unit
    return Mesh(vertices, np.array(tris), np.tile(np.asarray(color, np.float32), (len(tris), 1)),
                normals=unit if smooth else None, lit=lit, name=name)


def box(lo: Sequence[float], hi: Sequence[float], color: Color, lit: bool = True, name: str = "box") -> Mesh:
    """An axis-aligned closed box with outward winding (flat shaded)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    corners = np.array([[hi[0] if c & 1 else lo[0], hi[1] if c & 2 else lo[1], hi[2] if c & 4 else lo[2]]
                        for c in range(8)])
    faces = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    tris = [t for a, b, c, d in faces for t in ((a, b, c), (a, c, d))]
    return Mesh(corners, np.array(tris), np.tile(np.asarray(color, np.float32), (12, 1)), lit=lit, name=name)


def quad(
    centre: Sequence[float], u: Sequence[float], v: Sequence[float], color: Color, lit: bool = True,
    name: str = "quad", subdivisions: int = 1, texture: object | None = None,
) -> Mesh:
    """A flat parallelogram ``centre +- u +- v``, split into ``subdivisions`` x ``subdivisions`` cells; with a
    ``texture`` (see ``Mesh``) the image spans it, its rows along ``v`` (top at ``+v``), its columns along ``u``."""
    n = max(1, int(subdivisions))
    s = np.linspace(-1, 1, n + 1)
    a, b = np.meshgrid(s, s, indexing="ij")
    vertices = (np.asarray(centre, float) + a.reshape(-1, 1) * np.asarray(u, float)
                + b.reshape(-1, 1) * np.asarray(v, float))
    tris = []
    for i in range(n):
        for j in range(n):
            p = i * (n + 1) + j
            tris += [(p, p + n + 1, p + n + 2), (p, p + n + 2, p + 1)]
    uvs = np.stack([a.ravel(), b.ravel()], axis=1) * 0.5 + 0.5 if texture is not None else None
    return Mesh(vertices, np.array(tris), np.tile(np.asarray(color, np.float32), (len(tris), 1)), lit=lit,
                name=name, uvs=uvs, texture=texture)


def cylinder(
    base: Sequence[float], axis: Sequence[float], radius: float, color: Color, segments: int = 24,
    capped: bool = True, lit: bool = True, name: str = "cylinder",
) -> Mesh:
    """A cylinder from ``base`` along ``axis`` (its length is the height), optionally closed by caps."""
    base, axis = np.asarray(base, float), np.asarray(axis, float)
    w = axis / np.linalg.norm(axis)
    u = np.cross(w, (1.0, 0.0, 0.0) if abs(w[0]) < 0.9 else (0.0, 1.0, 0.0))
    u /= np.linalg.norm(u)
    v = np.cross(w, u)
    phi = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    rim = radius * (np.cos(phi)[:, None] * u + np.sin(phi)[:, None] * v)
    vertices = np.vstack([base + rim, base + axis + rim, [base], [base + axis]])
    bottom, top = 2 * segments, 2 * segments + 1
    tris = []
    for s in range(segments):
        s1 = (s + 1) % segments
        tris += [(s, s1, segments + s1), (s, segments + s1, segments + s)]
        if capped:
            tris += [(bottom, s1, s), (top, segments + s, segments + s1)]
    return Mesh(vertices, np.array(tris), np.tile(np.asarray(color, np.float32), (len(tris), 1)), lit=lit,
                name=name)


def merge(meshes: Sequence[Mesh], name: str = "merged") -> Mesh:
    """One mesh of several (per-triangle colours; normals dropped unless every part has them). Textured meshes
    keep their own images, and meshes with different materials their own lighting: render them as meshes of their
    own."""
    textured = [m.name for m in meshes if m.texture is not None]
    if textured:
        raise ValueError(f"cannot merge textured meshes {textured}: pass them to the Scene as meshes of their own")
    materials = {m.material for m in meshes}
    if len(materials) > 1:
        raise ValueError(f"cannot merge meshes with different materials {[m.name for m in meshes]}: pass them to the "
                         "Scene as meshes of their own")
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes])[:-1]
    colors = [m.colors if not m.per_vertex_colors else m.colors[m.triangles].mean(axis=1) for m in meshes]
    normals = None
    if all(m.normals is not None for m in meshes):
        normals = np.vstack([m.normals for m in meshes])
    points = None  # the points parts name, so that their solids stay solids
    if any(m.points is not None for m in meshes):
        points = np.concatenate([(m.points if m.points is not None else np.arange(len(m.vertices))) + o
                                 for m, o in zip(meshes, offsets, strict=True)])
    emission = None
    if any(m.emission is not None for m in meshes):
        emission = np.vstack([m.emission if m.emission is not None else np.zeros((len(m.triangles), 3), np.float32)
                              for m in meshes])
    return Mesh(np.vstack([m.vertices for m in meshes]),
                np.vstack([m.triangles + o for m, o in zip(meshes, offsets, strict=True)]),
                np.vstack(colors), normals=normals, lit=all(m.lit for m in meshes), name=name, points=points,
                emission=emission, material=meshes[0].material if meshes else None)
