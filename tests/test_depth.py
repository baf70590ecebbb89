"""Depth: ``render_with_depth`` gives each pixel the distance along the view direction to where its accumulated
opacity first reaches one half (Blender's Z pass), checked against the geometry of polygons and of a volume cube."""

from __future__ import annotations

import numpy as np
import pytest

import hybrid_shearwarp as hsw
from hybrid_shearwarp.core import render as render_module
from hybrid_shearwarp.core import shapes
from hybrid_shearwarp.core.phantom import head_phantom
from render_support import box_centre_size, figure4_props, orbit_camera, view_directions


def _facing_camera(perspective: bool) -> hsw.Camera:
    """Looking down -Z from z = 10 at the origin."""
    return hsw.Camera.look_at((0, 0, 10), (0, 0, 0), (0, 1, 0), width=40, height=30,
                              ortho_scale=None if perspective else 16, fov_degrees=60 if perspective else None)


def _quad(z: float, alpha: float) -> hsw.Mesh:
    return shapes.quad((0.3, -0.2, z), (5, 0, 0), (0, 4, 0), (1, 0.5, 0.2, alpha), lit=False)


@pytest.mark.parametrize("perspective", [False, True])
@pytest.mark.parametrize("antialiasing", [1, 2])
def test_a_polygon_s_depth_is_its_distance_from_the_camera_plane(perspective, antialiasing):
    """Opaque polygons facing the camera at z = 2: depth 8 wherever the pixel is half covered (exactly: fragments
    keep their keys), Blender's background depth 1e10 where nothing is."""
    camera = _facing_camera(perspective)
    image, depth = hsw.render_with_depth(hsw.Scene(meshes=[_quad(2.0, 1.0)]), camera, antialiasing=antialiasing)
    assert depth.shape == (camera.height, camera.width) and depth.dtype == np.float32
    covered = image[..., 3] >= 0.5
    assert covered.mean() > 0.3
    np.testing.assert_allclose(depth[covered], 8.0, rtol=1e-5)
    # Anti-aliased, a pixel takes the nearest of its samples: some edge pixels under half covered have one.
    assert np.all(depth[image[..., 3] == 0] == hsw.DEPTH_NONE)
    np.testing.assert_array_equal(hsw.render(hsw.Scene(meshes=[_quad(2.0, 1.0)]), camera, antialiasing=antialiasing),
                                  image)


def test_depth_is_where_the_accumulated_opacity_reaches_one_half():
    """Translucent layers count together: one of opacity 0.3 is not enough, a second behind it (0.3 + 0.7 * 0.3 =
    0.51) is; an opaque layer behind a 0.3 one is where the depth lies."""
    camera = _facing_camera(False)
    for layers, expected in (([_quad(2.0, 0.3)], None), ([_quad(2.0, 0.3), _quad(-1.0, 0.3)], 11.0),
                             ([_quad(2.0, 0.3), _quad(0.5, 1.0)], 9.5), ([_quad(2.0, 0.6), _quad(0.5, 1.0)], 8.0)):
        image, depth = hsw.render_with_depth(hsw.Scene(meshes=layers), camera)
        inside = image[..., 3] > 0.25
        if expected is None:
            assert np.all(depth == hsw.DEPTH_NONE)
        else:
            np.testing.assert_allclose(depth[inside], expected, rtol=1e-5)


def _cube_scene() -> tuple[hsw.Scene, float]:
    """A cube of opaque voxels (opacity 0.9 per voxel spacing) in an empty grid of spacing 2, centred: its faces lie
    midway between the outer voxel centres inside and outside it, at +-32."""
    n, spacing = 48, 2.0
    data = np.zeros((n, n, n), np.float32)
    data[8:40, 8:40, 8:40] = 1.0
    index_to_world = np.diag([spacing, spacing, spacing, 1.0])
    index_to_world[:3, 3] = -spacing * (n - 1) / 2
    transfer = hsw.TransferFunction([(0, 1, 1, 1, 0.0), (1, 1, 1, 1, 0.9)])
    return hsw.Scene(volume=hsw.Volume(data, index_to_world), transfer=transfer, shading=False), spacing


def _box_depth(camera: hsw.Camera, half: float) -> np.ndarray:
    """Per pixel centre, the distance along the view direction to the ray's entry into the cube [-half, half]^3
    (inf: it misses), by slab intersection of the rays the camera's matrices give."""
    inverse = np.linalg.inv(camera.projection @ camera.world_to_camera)
    px, py = np.meshgrid(np.arange(camera.width) + 0.5, np.arange(camera.height) + 0.5)
    ndc = np.stack([2 * px / camera.width - 1, 1 - 2 * py / camera.height], axis=-1)

    def unprojected(z: float) -> np.ndarray:
        points = np.concatenate([ndc, np.full(ndc.shape[:2] + (1,), z), np.ones(ndc.shape[:2] + (1,))], axis=-1)
        world = points @ inverse.T
        return world[..., :3] / world[..., 3:]

    near, far = unprojected(-1.0), unprojected(0.0)  # NDC z = +1 may be at infinity
    direction = far - near
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (-half - near) / direction, (half - near) / direction
        entry = np.nanmax(np.minimum(t0, t1), axis=-1)
        leave = np.nanmin(np.maximum(t0, t1), axis=-1)
        hit = near + direction * entry[..., None]
    eye = np.linalg.inv(camera.world_to_camera)[:3, 3]
    forward = -camera.world_to_camera[2, :3]
    return np.where(entry < leave, (hit - eye) @ forward, np.inf)


@pytest.mark.parametrize("perspective", [False, True])
def test_a_volume_s_depth_lies_where_its_surface_turns_opaque(perspective):
    """Inside the volume the depth is where the opacity reaches one half, the slice's samples absorbing evenly
    across the keys they stand for: on the cube, between the ray's entry into the trilinear ramp of its faces (the
    outer voxel centres at +-33, where the density starts to rise) and its entry past it (+-31, where it is whole)
    plus one slice spacing along the ray, away from the silhouette; face on, where the continuous model puts it."""
    scene, spacing = _cube_scene()
    for eye, extent in (((0, 0, 200), 120), ((120, -90, 140), 150), ((-60, -170, 40), 140)):
        camera = hsw.Camera.look_at(eye, (0, 0, 0), width=60, height=60, ortho_scale=None if perspective else extent,
                                    fov_degrees=40 if perspective else None)
        image, depth = hsw.render_with_depth(scene, camera)
        ramp_starts, ramp_ends = _box_depth(camera, 33.0), _box_depth(camera, 31.0)
        # Away from the silhouette: the neighbouring rays enter the whole cube too.
        pad = np.pad(ramp_ends, 2, constant_values=np.inf)
        interior = np.all([np.isfinite(pad[2 + dy:2 + dy + 60, 2 + dx:2 + dx + 60])
                           for dy in range(-2, 3) for dx in range(-2, 3)], axis=0)
        assert interior.mean() > 0.1 and np.all(image[..., 3][interior] >= 0.5)
        # A slice spacing along these rays is at most sqrt(3) spacings long.
        early = ramp_starts[interior] - depth[interior]
        late = depth[interior] - (ramp_ends[interior] + np.sqrt(3) * spacing)
        if eye == (0, 0, 200):
            # Face on, exactly: the density rises linearly over the 2 units of the ramp, the opacity per spacing to
            # 0.9, so the transmittance halves where 1.151 s^2 / 4 = ln 2, 1.55 units into it.
            # Measured: within 0.052 of it in both projections (the slices sample the ramp at its ends).
            assert np.abs(depth[interior] - (ramp_starts[interior] + 1.55)).max() < 0.1
        # Measured: at least 1.59 beyond the ramp's start and 2.98 short of the bound, both projections.
        assert early.max() <= 1e-3 and late.max() <= 1e-3, (eye, early.max(), late.max())
        assert np.all(depth[image[..., 3] == 0] == hsw.DEPTH_NONE)


def test_anti_aliased_depth_is_the_nearest_of_each_pixel_s_samples(monkeypatch):
    """With n x n samples, each pixel's depth is the least of its samples' (those of the supersampled camera), and
    tiles give the depth one piece gives."""
    scene, _ = _cube_scene()
    scene = hsw.Scene(volume=scene.volume, transfer=scene.transfer, shading=False, meshes=[_quad(40.0, 1.0)])
    camera = hsw.Camera.look_at((120, -90, 140), (0, 0, 0), width=30, height=24, fov_degrees=40)
    image, depth = hsw.render_with_depth(scene, camera, antialiasing=2)
    fine_image, fine_depth = hsw.render_with_depth(scene, camera.supersampled(2))
    np.testing.assert_array_equal(depth, fine_depth.reshape(24, 2, 30, 2).min(axis=(1, 3)))
    monkeypatch.setattr(render_module, "_SAMPLES_PER_TILE", 400)
    stats: dict = {}
    tiled_image, tiled_depth = hsw.render_with_depth(scene, camera, antialiasing=2, stats=stats)
    assert stats["tiles"] > 4 and tiled_image.flags.c_contiguous and tiled_depth.flags.c_contiguous
    np.testing.assert_allclose(tiled_image, image, atol=1e-5)
    same = depth == tiled_depth  # tiles may move a sample's nearest intermediate pixel by rounding
    assert same.mean() > 0.99


# Depth against the reference's, in voxels (about 4 units), over 10 seeded views of the phantom at 64 px, at the
# worst view: measured medians 0.07-0.12 and 90th percentiles 0.45-1.06 (skull behind skin, with and without the Fig.
# 4 props); 1.3-2.0% of pixels have a depth in one only (half opaque in one, not quite in the other, at edges).
@pytest.mark.parametrize("perspective", [False, True])
@pytest.mark.parametrize("transfer, props", [("ct_bone", True), ("ct_skin", False)])
def test_depth_agrees_with_the_reference(perspective, transfer, props):
    """The reference ray caster finds the same depth (where its opacity, sampled every quarter voxel and exactly at
    polygons, first reaches one half) on the CT phantom's skull and skin, with the Fig. 4 props."""
    volume = head_phantom((48, 52, 40), spacing=(4.0, 3.6, 4.5))
    scene = hsw.Scene(volume=volume, transfer=getattr(hsw.TransferFunction, transfer)(),
                      meshes=figure4_props(volume) if props else [], lights=[hsw.Light((0.3, 0.3, 1.0))])
    centre, box = box_centre_size(volume)
    extent = 1.3 * float(np.linalg.norm(box))
    for direction in view_directions(3, 10):
        camera = orbit_camera(centre, 2.0 * extent, direction, perspective, 64, extent)
        _, depth = hsw.render_with_depth(scene, camera, max_ray_opacity=1.0, zlist_opacity_threshold=1.0)
        _, reference = hsw.render_reference_with_depth(scene, camera)
        both = (depth < hsw.DEPTH_NONE) & (reference < hsw.DEPTH_NONE)
        assert both.mean() > 0.05
        error = np.abs(depth[both] - reference[both]) / 4.0
        assert np.median(error) <= 0.25 and np.percentile(error, 90) <= 1.5, (direction, np.median(error))
        assert ((depth < hsw.DEPTH_NONE) != (reference < hsw.DEPTH_NONE)).mean() <= 0.03


def test_depth_does_not_depend_on_the_thread_count():
    """Like the image, bit for bit: each pixel's depth comes from its own samples whatever the blocks' split."""
    volume = head_phantom((48, 52, 40), spacing=(4.0, 3.6, 4.5))
    scene = hsw.Scene(volume=volume, transfer=hsw.TransferFunction.ct_skin(0.4), meshes=figure4_props(volume),
                      lights=[hsw.Light((0.3, 0.3, 1.0))])
    centre, _ = box_centre_size(volume)
    for perspective in (False, True):
        camera = orbit_camera(centre, 600.0, (0.4, -1.0, 0.5), perspective, 160, 300.0)
        for antialiasing in (1, 2):
            one, two = (hsw.render_with_depth(scene, camera, threads=t, antialiasing=antialiasing) for t in (1, 2))
            np.testing.assert_array_equal(one[1], two[1])
            np.testing.assert_array_equal(one[0], two[0])
