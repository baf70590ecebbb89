"""Opaque closed meshes skip the triangles facing away from the eye: the image must not change, only the work."""

from __future__ import annotations

import numpy as np
import pytest

import hybrid_shearwarp as hsw
from hybrid_shearwarp.core import shapes

LIGHTS = [hsw.Light((0.3, -1.0, 0.6))]


def _solids() -> list[hsw.Mesh]:
    return [shapes.uv_sphere((3, -2, 1), 20, (0.9, 0.2, 0.1, 1.0), segments=24, rings=12),  # smooth
            shapes.box((-10, -5, -8), (12, 9, 6), (0.2, 0.9, 0.3, 1.0)),  # flat
            shapes.cylinder((0, 0, -10), (0, 0, 25), 9, (0.3, 0.3, 0.9, 1.0), segments=20)]


def _posed(mesh: hsw.Mesh, rotation: np.ndarray, shift: np.ndarray, *, shared: bool = True, welded: bool = False,
           colors: np.ndarray | None = None, flip: bool = False) -> hsw.Mesh:
    """The mesh turned and moved; with `shared=False` the same triangles with a vertex each (nothing closed, so
    nothing is culled), `welded` too telling the renderer which point each stands for (closed again, as the
    add-on's flat-shaded objects); `flip` reverses every triangle's winding."""
    vertices = (mesh.vertices.astype(float) @ rotation.T + shift).astype(np.float32)
    normals = None if mesh.normals is None else (mesh.normals @ rotation.T).astype(np.float32)
    triangles = mesh.triangles[:, ::-1] if flip else mesh.triangles
    colors = mesh.colors if colors is None else colors
    if shared:
        return hsw.Mesh(vertices, triangles, colors, normals=normals, lit=mesh.lit)
    assert not mesh.per_vertex_colors
    corners = triangles.reshape(-1)
    return hsw.Mesh(vertices[corners], np.arange(len(corners)).reshape(-1, 3), colors,
                    normals=None if normals is None else normals[corners], lit=mesh.lit,
                    points=corners if welded else None)


def _pose(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    # Generic poses: a pixel centre exactly on a silhouette edge, where a face and one behind it have the same
    # depth and either may show, then never happens.
    q = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    return q * np.sign(np.linalg.det(q)), rng.uniform(-5, 5, 3)


def _camera(rng: np.random.Generator, perspective: bool, distance: float = 120.0) -> hsw.Camera:
    a, b = rng.uniform(0, 2 * np.pi), rng.uniform(-1.4, 1.4)
    eye = distance * np.array([np.cos(b) * np.sin(a), -np.cos(b) * np.cos(a), np.sin(b)])
    lens = {"fov_degrees": 35.0} if perspective else {"ortho_scale": 70.0}
    return hsw.Camera.look_at(eye, (0, 0, 0), width=96, height=80, **lens)


def _render(mesh: hsw.Mesh, camera: hsw.Camera, **settings) -> tuple[np.ndarray, dict]:
    stats: dict = {}
    image = hsw.render(hsw.Scene(meshes=[mesh], lights=LIGHTS), camera, stats=stats, **settings)
    return image, stats


@pytest.mark.parametrize("perspective", [False, True])
@pytest.mark.parametrize("flip", [False, True], ids=["outward", "inward"])
def test_solid_meshes_skip_back_faces_and_render_the_same(perspective, flip):
    rng = np.random.default_rng(11 + perspective + 2 * flip)
    for trial in range(12):
        solid = _solids()[trial % 3]
        rotation, shift = _pose(rng)
        camera = _camera(rng, perspective)
        for rate in (1.0, None):
            culled, stats = _render(_posed(solid, rotation, shift, flip=flip), camera, sampling_rate=rate)
            drawn, open_stats = _render(_posed(solid, rotation, shift, shared=False, flip=flip), camera,
                                        sampling_rate=rate)
            welded, welded_stats = _render(_posed(solid, rotation, shift, shared=False, welded=True, flip=flip),
                                           camera, sampling_rate=rate)
            np.testing.assert_array_equal(culled, drawn)
            np.testing.assert_array_equal(welded, drawn)
            assert open_stats["triangles_culled"] == 0
            assert welded_stats["triangles_culled"] == stats["triangles_culled"]
            # About half of a solid faces away. Measured over these views: 0.33-0.51 of the triangles still drawn,
            # and 0.50-0.68 culled (culling comes before the exact coverage test, so some would have drawn nothing).
            assert stats["triangles_drawn"] <= 0.55 * open_stats["triangles_drawn"], (trial, stats, open_stats)
            assert stats["triangles_culled"] >= 0.45 * open_stats["triangles_drawn"], (trial, stats, open_stats)


@pytest.mark.parametrize("welded", [False, True])
def test_shells_touching_at_a_point_are_solids_of_their_own(welded):
    # A box and a smaller one wound inside out, sharing one corner: joined through that point they would be one
    # part with the big box's winding, and the small one's visible side would be culled.
    big, small = shapes.box((-2, -2, -2), (0, 0, 0), (1, 0, 0, 1)), shapes.box((0, 0, 0), (1, 1, 1), (0, 0, 1, 1))
    shared_big = int(np.flatnonzero((big.vertices == 0).all(1))[0])
    shared_small = int(np.flatnonzero((small.vertices == 0).all(1))[0])
    renumber = np.arange(len(small.vertices)) + len(big.vertices)
    renumber[shared_small] = shared_big
    vertices = np.vstack([big.vertices, small.vertices])
    triangles = np.vstack([big.triangles, renumber[small.triangles[:, ::-1]]])
    colors = np.vstack([big.colors, small.colors])
    corners = triangles.ravel()
    mesh = (hsw.Mesh(vertices[corners], np.arange(len(corners)).reshape(-1, 3), colors, points=corners) if welded
            else hsw.Mesh(vertices, triangles, colors))
    whole = hsw.Mesh(vertices[corners], np.arange(len(corners)).reshape(-1, 3), colors)
    camera = hsw.Camera.look_at((20, -30, 25), (0, 0, 0), width=96, height=80, fov_degrees=30.0)
    image, stats = _render(mesh, camera)
    assert stats["triangles_culled"] > 0
    np.testing.assert_array_equal(image, _render(whole, camera)[0])


@pytest.mark.parametrize("points, message", [
    (np.zeros(7, int), "points must be"), (np.full(8, 8), "points must be"), (np.zeros(8, float), "points must be"),
])
def test_bad_points_are_rejected_naming_the_mesh(points, message):
    box = shapes.box((0, 0, 0), (1, 1, 1), (1, 0, 0, 1))
    with pytest.raises(ValueError, match=message) as error:
        hsw.Mesh(box.vertices, box.triangles, box.colors, name="implant", points=points)
    assert "'implant'" in str(error.value)


def test_no_culling_where_back_faces_may_show():
    rng = np.random.default_rng(7)
    sphere = _solids()[0]
    rotation, shift = _pose(rng)
    camera = _camera(rng, perspective=False)
    cases = {
        "translucent": _posed(sphere, rotation, shift,
                              colors=np.tile(np.float32([0.9, 0.2, 0.1, 0.99]), (len(sphere.triangles), 1))),
        "open (one triangle missing)": hsw.Mesh(sphere.vertices, sphere.triangles[1:], sphere.colors[1:],
                                                normals=sphere.normals),
        "one translucent triangle": hsw.Mesh(sphere.vertices, sphere.triangles,
                                             np.vstack([sphere.colors[:1] * [1, 1, 1, 0.5], sphere.colors[1:]]),
                                             normals=sphere.normals),
    }
    for name, mesh in cases.items():
        assert _render(mesh, camera)[1]["triangles_culled"] == 0, name
    # The eye inside the sphere: the near plane cuts it open, and its inside shows.
    inside = hsw.Camera.look_at((3, -2, 1), (3, 30, 1), width=64, height=64, fov_degrees=60.0)
    image, stats = _render(sphere, inside)
    assert stats["triangles_culled"] == 0 and stats["triangles_drawn"] > 0
    assert (image[..., 3] == 1.0).all()


def test_each_solid_part_of_a_mesh_is_culled_on_its_own():
    """Props merged into one mesh (as the add-on merges a scene's objects): the parts that are solids, wound either
    way, lose their back faces; an open quad and a translucent solid beside them draw whole."""
    rng = np.random.default_rng(3)
    rotation, shift = _pose(rng)
    sphere, box, cylinder = (_posed(m, rotation, shift) for m in _solids())
    glass = _posed(_solids()[0], np.eye(3), np.array([0.0, 0.0, 40.0]),
                   colors=np.tile(np.float32([0.5, 0.8, 1.0, 0.4]), (len(sphere.triangles), 1)))
    quad = shapes.quad((0, 0, -30), (30, 0, 0), (0, 30, 0), (0.9, 0.9, 0.2, 1.0))
    solids = [sphere, _posed(box, np.eye(3), np.array([45.0, 0, 0]), flip=True), cylinder]
    merged = shapes.merge(solids + [glass, quad])
    for perspective in (False, True):
        camera = _camera(rng, perspective, distance=200.0)
        culled, stats = _render(merged, camera)
        drawn, open_stats = _render(_posed(merged, np.eye(3), np.zeros(3), shared=False), camera)
        np.testing.assert_array_equal(culled, drawn)
        assert open_stats["triangles_culled"] == 0
        solid_triangles = sum(len(solid.triangles) for solid in solids)
        # About half of the solids' triangles face away (measured: 0.50 and 0.54 of them culled in these views).
        assert 0.4 * solid_triangles <= stats["triangles_culled"] <= solid_triangles


def test_a_solid_around_the_eye_draws_whole_and_the_others_still_cull():
    """The eye inside a box (the near plane cuts it, and its inside shows), a sphere and a cylinder in front, all
    one mesh: the box's triangles are all drawn, the others lose their back faces."""
    sphere, _, cylinder = _solids()
    room = shapes.box((-150, -150, -150), (150, 150, 150), (0.7, 0.7, 0.7, 1.0))
    merged = shapes.merge([room, sphere, cylinder])
    rng = np.random.default_rng(9)
    for perspective in (False, True):
        camera = _camera(rng, perspective, distance=120.0)
        culled, stats = _render(merged, camera)
        drawn, _ = _render(_posed(merged, np.eye(3), np.zeros(3), shared=False), camera)
        np.testing.assert_array_equal(culled, drawn)
        assert (culled[..., 3] == 1.0).all()  # the room's walls behind everything
        solid_triangles = len(sphere.triangles) + len(cylinder.triangles)
        # Measured: 0.50 and 0.57 of the sphere's and cylinder's triangles culled in these views.
        assert 0.35 * solid_triangles <= stats["triangles_culled"] <= solid_triangles


def test_culling_leaves_the_hybrid_image_unchanged():
    """A solid half inside a volume (centred at the origin, 48 x 48 x 47 world units): the same image as its
    triangles unconnected."""
    from hybrid_shearwarp.core.phantom import head_phantom

    rng = np.random.default_rng(5)
    volume = head_phantom((40, 44, 36), spacing=(1.2, 1.1, 1.3))
    transfer = hsw.TransferFunction.ct_skin(0.4)
    rotation, shift = _pose(rng)
    ball = shapes.uv_sphere((0, 0, 0), 9, (0.9, 0.2, 0.1, 1.0), segments=20, rings=10)
    ball = _posed(ball, rotation, shift + (0.0, 0.0, 22.0))  # through the top of the head
    for perspective in (False, True):
        camera = _camera(rng, perspective)
        images = []
        for mesh in (ball, _posed(ball, np.eye(3), np.zeros(3), shared=False), None):
            scene = hsw.Scene(volume=volume, transfer=transfer, meshes=[mesh] if mesh else [], lights=LIGHTS)
            images.append(hsw.render(scene, camera))
        np.testing.assert_array_equal(images[0], images[1])
        assert np.abs(images[0] - images[2]).max(axis=2).astype(bool).sum() > 100  # the ball shows


def test_merged_welded_solids_stay_solids():
    """shapes.merge keeps the points its parts name: a flat-shaded (welded) box merged with a quad still culls,
    and draws what the unculled mesh draws."""
    box = _posed(_solids()[1], np.eye(3), np.zeros(3), shared=False, welded=True)
    quad = shapes.quad((0, 0, -30), (30, 0, 0), (0, 30, 0), (0.9, 0.9, 0.2, 1.0))
    merged = shapes.merge([quad, box])
    camera = _camera(np.random.default_rng(4), perspective=True)
    culled, stats = _render(merged, camera)
    drawn, open_stats = _render(_posed(merged, np.eye(3), np.zeros(3), shared=False), camera)
    assert stats["triangles_culled"] > 0 and open_stats["triangles_culled"] == 0
    np.testing.assert_array_equal(culled, drawn)
