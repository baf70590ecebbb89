"""Hybrid rendering: props in the zlist-buffer composited inside the volume, against the reference ray caster."""

from __future__ import annotations

import numpy as np
import pytest

import hybrid_shearwarp as hsw
from hybrid_shearwarp.core import shapes
from hybrid_shearwarp.core.phantom import head_phantom
from render_support import box_centre_size, brainsmall_volume, figure4_props, orbit_camera, psnr, view_directions

EXACT = {"max_ray_opacity": 1.0, "zlist_opacity_threshold": 1.0}


def _compare(volume, transfer, perspective, size, seed, views=52):
    c, box = box_centre_size(volume)
    extent = 1.3 * float(np.linalg.norm(box))  # room for the box that sticks out
    scene = hsw.Scene(volume=volume, transfer=transfer, meshes=figure4_props(volume),
                      lights=[hsw.Light((0.3, 0.3, 1.0))])
    values = []
    for d in view_directions(seed, views):
        camera = orbit_camera(c, 2.0 * extent, d, perspective, size, extent)
        values.append(psnr(hsw.render(scene, camera, **EXACT), hsw.render_reference(scene, camera)))
    return np.array(values)


# PSNR in dB over the views (min, mean), measured with the base plane through the volume's centre (through the
# centre of all the content on 2026-12-13: the phantom's means 0.3 dB lower, brainsmall's perspective minimum
# 0.5 dB); the bound is 33 dB. Prop edges dominate the error: the reference point-samples each pixel,
# shear-warp resamples the intermediate image bilinearly.
@pytest.mark.parametrize("perspective, measured", [(False, "min 36.1, mean 39.3"), (True, "min 36.4, mean 40.5")])
def test_phantom_figure4_matches_reference(perspective, measured):
    volume = head_phantom((48, 52, 40), spacing=(4.0, 3.6, 4.5))
    values = _compare(volume, hsw.TransferFunction.ct_skin(0.4), perspective, 128, seed=3)
    print(f"phantom fig4 perspective={perspective}: min {values.min():.1f} mean {values.mean():.1f} ({measured})")
    assert values.min() >= 33.0, values


@pytest.mark.parametrize("perspective, measured", [(False, "min 34.6, mean 38.1"), (True, "min 37.7, mean 40.5")])
def test_brainsmall_figure4_matches_reference(perspective, measured):
    volume = brainsmall_volume()
    values = _compare(volume, hsw.TransferFunction.volpack_brain(), perspective, 256, seed=5)
    print(f"brainsmall fig4 perspective={perspective}: min {values.min():.1f} mean {values.mean():.1f} ({measured})")
    assert values.min() >= 33.0, values


def _small_scene(**kwargs) -> tuple[hsw.Scene, hsw.Camera]:
    volume = head_phantom((40, 40, 32), spacing=(4, 4, 4.5))
    scene = hsw.Scene(volume=volume, transfer=hsw.TransferFunction.ct_skin(0.4), meshes=figure4_props(volume),
                      lights=[hsw.Light((0.5, -1, 0.7))], **kwargs)
    c, _ = box_centre_size(volume)
    return scene, orbit_camera(c, 500.0, (0.6, -1.0, 0.45), True, 120, 260.0)


def test_mesh_and_triangle_order_change_nothing():
    scene, camera = _small_scene()
    expected = hsw.render(scene, camera)
    rng = np.random.default_rng(0)
    shuffled = []
    for mesh in reversed(scene.meshes):
        order = rng.permutation(len(mesh.triangles))
        tris = np.roll(mesh.triangles[order], 1, axis=1)  # also rotate each triangle's corners
        colors = mesh.colors[order] if not mesh.per_vertex_colors else mesh.colors
        shuffled.append(hsw.Mesh(mesh.vertices, tris, colors, normals=mesh.normals, lit=mesh.lit))
    scene2 = hsw.Scene(volume=scene.volume, transfer=scene.transfer, meshes=shuffled, lights=scene.lights)
    assert np.array_equal(expected, hsw.render(scene2, camera))


@pytest.mark.parametrize("with_volume", [True, False], ids=["volume and props", "meshes only"])
@pytest.mark.parametrize("perspective", [False, True])
@pytest.mark.parametrize("sampling_rate", [None, 1.0])
def test_a_prop_moving_in_depth_changes_nothing_else(with_volume, perspective, sampling_rate):
    # A tiny triangle behind the scene at two depths. The base plane once sat at the centre of all the content, so
    # that moving the triangle moved it, and with it the rays everything else is resampled on: the rest of the image
    # changed by up to 0.27-0.71 (of about 1). Now only the intermediate image's extent may change, by whole pixels.
    if with_volume:
        scene, _ = _small_scene()
        centre, _ = box_centre_size(scene.volume)
    else:
        centre = np.zeros(3)
        scene = hsw.Scene(meshes=[shapes.uv_sphere(centre, 60, (0.9, 0.1, 0.1, 1), smooth=False),
                                  shapes.box((-80, 40, -30), (-20, 90, 30), (0.2, 0.9, 0.3, 0.5))],
                          lights=[hsw.Light((0.5, -1, 0.7))])
    camera = orbit_camera(centre, 500.0, (0.6, -1.0, 0.45), perspective, 120, 260.0)
    images, beside = [], np.ones((120, 120), bool)
    for depth in (150.0, 260.0):
        at = centre + (-40.0, depth, 20.0)
        triangle = hsw.Mesh([at, at + (1, 0, 0), at + (0, 0, 1)], [(0, 1, 2)], [(1, 1, 1, 1)], lit=False)
        moved = hsw.Scene(volume=scene.volume, transfer=scene.transfer, meshes=[*scene.meshes, triangle],
                          lights=scene.lights)
        images.append(hsw.render(moved, camera, sampling_rate=sampling_rate))
        clip = camera.projection @ camera.world_to_camera @ np.array((*at, 1.0))
        x, y = ((clip[0] / clip[3] + 1) * 60).astype(int), ((1 - clip[1] / clip[3]) * 60).astype(int)
        beside[max(y - 3, 0):y + 4, max(x - 3, 0):x + 4] = False  # the triangle and the warp's reach around it
    assert images[0][..., 3].mean() > 0.1
    assert np.array_equal(images[0][beside], images[1][beside])


@pytest.mark.parametrize("perspective", [False, True])
@pytest.mark.parametrize("sampling_rate", [None, 1.0])
def test_regions_of_a_frame_render_its_pixels(perspective, sampling_rate):
    # A render border or tiles: each region, a camera of its own, renders the pixels of the whole frame's render.
    # The same rays on the same intermediate lattice: only the rounding of each region's projection and warp
    # differs (at most 2.8e-6 measured). Before regions knew their frame, each took its own automatic sampling rate
    # (in perspective, probed at its own corners) and the tiles differed by up to 0.40 at the props' edges.
    scene, _ = _small_scene()
    centre, _ = box_centre_size(scene.volume)
    camera = orbit_camera(centre, 500.0, (0.6, -1.0, 0.45), perspective, 90, 260.0)
    whole = hsw.render(scene, camera, sampling_rate=sampling_rate)
    assert whole[..., 3].mean() > 0.1
    tiles = np.zeros_like(whole)
    for y0, y1 in ((0, 37), (37, 90)):
        for x0, x1 in ((0, 50), (50, 90)):
            tiles[y0:y1, x0:x1] = hsw.render(scene, camera.region(x0, y0, x1 - x0, y1 - y0),
                                             sampling_rate=sampling_rate)
    np.testing.assert_allclose(tiles, whole, rtol=0, atol=1e-5)
    # A region of a region is a region of the frame.
    inner = camera.region(10, 20, 60, 50).region(5, 7, 30, 20)
    assert inner.frame == (15, 27, 90, 90)
    np.testing.assert_allclose(hsw.render(scene, inner, sampling_rate=sampling_rate), whole[27:47, 15:45],
                               rtol=0, atol=1e-5)


def test_threads_change_nothing_with_props():
    scene, camera = _small_scene(cutting_planes=[hsw.CuttingPlane((0, 0, 0), (0.3, -1, 0.2), show=True)])
    one = hsw.render(scene, camera, threads=1)
    for threads in (0, 2, 5):
        assert np.array_equal(one, hsw.render(scene, camera, threads=threads))


def test_kept_buffers_leave_nothing_behind_as_frame_sizes_change():
    # Each thread keeps its working memory between renders and never shrinks it; a turntable's views alternate
    # between larger and smaller intermediate images. Every render must equal one made with fresh memory.
    from hybrid_shearwarp.core.render import release_render_buffers

    scene, _ = _small_scene(cutting_planes=[hsw.CuttingPlane((0, 0, 0), (0.3, -1, 0.2), show=True)])
    c, _ = box_centre_size(scene.volume)
    cameras = [orbit_camera(c, 500.0, d, perspective, size, 260.0)
               for d, perspective, size in (((0.6, -1.0, 0.45), True, 140), ((1.0, 0.1, 0.2), False, 48),
                                            ((0.2, -1.0, -0.3), True, 160), ((0.1, 0.3, 1.0), False, 72))]
    fresh = []
    for camera in cameras:
        release_render_buffers()
        fresh.append(hsw.render(scene, camera, threads=2))
    for camera, expected in zip(cameras + cameras[::-1], fresh + fresh[::-1], strict=True):
        assert np.array_equal(hsw.render(scene, camera, threads=2), expected)


@pytest.mark.parametrize("merged", [False, True], ids=["one mesh each", "one mesh of all"])
@pytest.mark.parametrize("offset", [(0, 0, 0), (1e4, -1e4, 5e3)], ids=["at the origin", "1e4 away"])
def test_translucent_polygons_alone_match_sorted_reference(merged, offset):
    # 1e4 away, the base plane (through the world origin without a volume) lies 1e4 from the polygons.
    rng = np.random.default_rng(4)
    quads = []
    for n in range(12):
        centre = np.asarray(offset) + rng.uniform(-1, 1, 3)
        u, v = rng.normal(size=3), rng.normal(size=3)
        # Merged, every quad but one shares a colour, and that one (among the largest in view) is merged last:
        # per-triangle colours that differ only at the end of the mesh.
        color = (0.2, 0.5, 0.9, 0.4) if merged and n != 6 else (*rng.uniform(0, 1, 3), rng.uniform(0.2, 0.7))
        quads.append(shapes.quad(centre, 2 * u / np.linalg.norm(u), 2 * v / np.linalg.norm(v), color, lit=False,
                                 name=f"q{n}"))
    if merged:
        quads.append(quads.pop(6))
    scene = hsw.Scene(meshes=[shapes.merge(quads)] if merged else quads)
    for perspective in (False, True):
        camera = orbit_camera(np.asarray(offset, float), 8.0, (0.3, -1.0, 0.4), perspective, 96, 6.0)
        reference, covered = _assert_sorted_composite_away_from_edges(scene, camera)
        assert reference[covered][:, 3].max() > 0.9


def _assert_sorted_composite_away_from_edges(scene: hsw.Scene, camera: hsw.Camera) -> tuple[np.ndarray, np.ndarray]:
    """Away from polygon edges (where the reference's 5x5 neighbourhood is constant: the bilinear warp reaches
    about one intermediate pixel) the image is the reference's per-pixel sorted composite, up to float rounding.
    The frame's outer two pixels never count: an edge just outside the frame is not in the reference. Returns
    the reference and the covered pixels compared."""
    image, reference = hsw.render(scene, camera), hsw.render_reference(scene, camera)
    height, width = reference.shape[:2]
    pad = np.pad(reference, ((2, 2), (2, 2), (0, 0)), constant_values=np.nan)
    neighbours = np.stack([pad[dy:dy + height, dx:dx + width] for dy in range(5) for dx in range(5)])
    interior = np.all(np.abs(neighbours - reference) < 1e-7, axis=(0, 3))
    covered = interior & (reference[..., 3] > 0)
    assert covered.mean() > 0.05
    np.testing.assert_allclose(image[interior], reference[interior], atol=1e-5)
    return reference, covered


def _assert_within_the_reference_around(scene: hsw.Scene, camera: hsw.Camera, tolerance: float = 1e-5) -> None:
    """For smooth lit meshes, whose shading varies from pixel to pixel: inside them (the reference's opacity
    constant over a pixel's 3x3 neighbourhood, so no edge within the bilinear warp's reach) each pixel lies within
    the range of the reference's values around it, which the intermediate pixels it blends sample."""
    image, reference = hsw.render(scene, camera), hsw.render_reference(scene, camera)
    h, w = reference.shape[:2]
    pad = np.pad(reference, ((1, 1), (1, 1), (0, 0)), constant_values=np.nan)
    neighbours = np.stack([pad[dy:dy + h, dx:dx + w] for dy in range(3) for dx in range(3)])
    inside = np.all(np.abs(neighbours[..., 3] - reference[..., 3]) < 1e-7, axis=0) & (reference[..., 3] > 0)
    low, high = np.nanmin(neighbours, axis=0), np.nanmax(neighbours, axis=0)
    assert inside.mean() > 0.1
    assert np.all(image[inside] >= low[inside] - tolerance) and np.all(image[inside] <= high[inside] + tolerance)


@pytest.mark.parametrize("perspective", [False, True])
def test_meshes_of_their_own_material_are_lit_with_it_in_both_renderers(perspective):
    """A mesh's Material replaces the scene's for it (a shiny instrument beside a matte implant): each lights as
    the scene's material would light it alone, bit for bit, and the renderer agrees with the reference."""
    shiny, matte = hsw.Material(specular=0.9, shininess=80), hsw.Material(ambient=0.1, diffuse=0.9, specular=0.0)
    lights = [hsw.Light((0.3, -1.0, 0.5))]
    camera = orbit_camera(np.zeros(3), 8.0, (0.3, -1.0, 0.4), perspective, 96, 4.5)
    sphere = shapes.uv_sphere((0.9, 0, 0.2), 0.8, (0.2, 0.3, 0.9, 1.0), segments=24, rings=12)
    box = shapes.box((-1.6, -0.6, -0.8), (-0.4, 0.6, 0.4), (0.8, 0.8, 0.8, 1.0))

    def made(mesh: hsw.Mesh, material: hsw.Material | None) -> hsw.Mesh:
        return hsw.Mesh(mesh.vertices, mesh.triangles, mesh.colors, normals=mesh.normals, material=material,
                        name=mesh.name)

    for material in (shiny, matte):
        for mesh in (sphere, box):
            alone = hsw.render(hsw.Scene(meshes=[made(mesh, None)], lights=lights, material=material), camera)
            own = hsw.render(hsw.Scene(meshes=[made(mesh, material)], lights=lights), camera)
            np.testing.assert_array_equal(own, alone)
    scene = hsw.Scene(meshes=[made(sphere, shiny), made(box, matte)], lights=lights)
    _assert_within_the_reference_around(scene, camera)  # measured: never outside it
    default = hsw.render(hsw.Scene(meshes=[sphere], lights=lights), camera)
    mixed = hsw.render(scene, camera)
    assert mixed[..., :3].max() > default[..., :3].max() + 0.2  # the shiny sphere's highlight
    with pytest.raises(ValueError, match="cannot merge meshes with different materials"):
        shapes.merge([made(sphere, shiny), made(box, matte)])
    assert shapes.merge([made(sphere, shiny), made(box, shiny)]).material == shiny
    with pytest.raises(ValueError, match="material must be a hybrid_shearwarp.Material"):
        made(sphere, (0.2, 0.7, 0.5, 10))  # type: ignore[arg-type]


@pytest.mark.parametrize("perspective", [False, True])
def test_metals_keep_only_a_highlight_of_their_own_colour(perspective):
    """Metallic m scales a surface's ambient, diffuse and white highlight by 1 - m and adds m times a highlight in
    its own colour at full strength: at 1 an orange sphere is dark but where it reflects the light, orange; the
    image is linear in m; renderer and reference agree. Flat metal triangles in perspective (one colour, whose
    highlight varies) and smooth ones both take it."""
    light = hsw.Light((0.5, -1.0, 0.8))
    camera = orbit_camera(np.zeros(3), 60.0, (0.0, -1.0, 0.17), perspective, 96, 30.0)
    orange = (1.0, 0.6, 0.2, 1.0)
    images = {}
    for smooth in (True, False):
        base = shapes.uv_sphere((0, 0, 0), 10, orange, segments=48, rings=24, smooth=smooth)
        for metallic in (0.0, 0.5, 1.0):
            mesh = hsw.Mesh(base.vertices, base.triangles, base.colors, normals=base.normals,
                            material=hsw.Material(shininess=30, metallic=metallic))
            scene = hsw.Scene(meshes=[mesh], lights=[light])
            images[smooth, metallic] = hsw.render(scene, camera, **EXACT)
            # The highlight's exponent magnifies the rounding of single-precision normals: measured up to 3.6e-5
            # outside the range in perspective, for the dielectric as for the metals.
            _assert_within_the_reference_around(scene, camera, tolerance=1e-4)
        metal, dielectric = images[smooth, 1.0], images[smooth, 0.0]
        np.testing.assert_allclose(images[smooth, 0.5], 0.5 * (metal + dielectric), atol=1e-6)  # measured 1.2e-7
        covered = metal[..., 3] > 0.999
        brightest = np.unravel_index(np.argmax(np.where(covered, metal[..., 0], 0)), covered.shape)
        # The highlight is orange at full strength, where the dielectric's is whitened: its channels keep orange's
        # proportions (measured within 1e-7).
        np.testing.assert_allclose(metal[brightest][:3] / metal[brightest][0], (1.0, 0.6, 0.2), atol=1e-5)
        assert metal[brightest][0] > 0.9
        white = dielectric[brightest][:3] - dielectric[brightest][0] * np.array((1.0, 0.6, 0.2))
        assert white.max() > 0.1  # the dielectric's own highlight adds white
        # Away from the highlight the metal keeps no diffuse light: the darkest covered pixels are black.
        assert np.min(np.where(covered, metal[..., :3].sum(axis=2), 9)) < 1e-3
        assert np.min(np.where(covered, dielectric[..., :3].sum(axis=2), 9)) > 0.1  # ambient
    with pytest.raises(ValueError, match=r"metallic must be in \[0, 1\]"):
        hsw.Material(metallic=1.5)


def test_the_scene_material_makes_the_volume_a_metal_too():
    """The scene's material lights the volume as it lights meshes: a metal head, in both renderers (measured PSNR
    35.8 dB as a dielectric, 36.6 dB as a metal, whose light is an eighth of the dielectric's)."""
    volume, transfer = head_phantom(), hsw.TransferFunction.ct_bone()
    head_camera = hsw.Camera.look_at((300, -400, 150), (0, 0, 0), width=96, height=96, ortho_scale=260)
    light = {}
    for metallic in (0.0, 1.0):
        scene = hsw.Scene(volume=volume, transfer=transfer, material=hsw.Material(metallic=metallic))
        image = hsw.render(scene, head_camera, max_ray_opacity=1.0)
        assert psnr(image, hsw.render_reference(scene, head_camera)) > 34.0
        light[metallic] = image[..., :3].sum()
    assert light[1.0] < 0.3 * light[0.0]


@pytest.mark.parametrize("perspective", [False, True])
def test_emission_adds_to_the_shaded_colour_in_both_renderers(perspective):
    """Emission is light a surface gives off: added to its lit (or unlit) colour whatever the lights, scaled by its
    opacity, per triangle; the reference adds it at each hit the same way."""
    rng = np.random.default_rng(11)
    sphere = shapes.uv_sphere((0.3, 0, 0.2), 1.0, (0.2, 0.3, 0.9, 0.5), segments=24, rings=12)
    glowing_sphere = hsw.Mesh(sphere.vertices, sphere.triangles, sphere.colors, normals=sphere.normals,
                              emission=(0.6, 0.3, 0.0), name="smooth, lit")
    box = shapes.box((-1.6, -0.6, -0.8), (-0.4, 0.6, 0.4), (0.8, 0.8, 0.8, 1.0))
    # One emission per face (its two triangles), given per triangle.
    glowing_box = hsw.Mesh(box.vertices, box.triangles, box.colors, name="flat, lit",
                           emission=np.repeat(rng.uniform(0, 0.5, (6, 3)), 2, axis=0))
    label = shapes.quad((0.8, -0.5, -0.6), (0.9, 0, 0), (0, 0, 0.5), (0.1, 0.9, 0.2, 0.7), lit=False)
    glowing_label = hsw.Mesh(label.vertices, label.triangles, label.colors, lit=False, emission=(0.0, 0.2, 0.9),
                             name="unlit")
    lights = [hsw.Light((0.3, -1.0, 0.5))]
    camera = orbit_camera(np.zeros(3), 8.0, (0.3, -1.0, 0.4), perspective, 96, 4.5)
    # Flat and unlit: away from edges, the reference's sorted composite to float rounding (measured 7e-7).
    _assert_sorted_composite_away_from_edges(hsw.Scene(meshes=[glowing_box, glowing_label], lights=lights), camera)
    # Smooth and lit (measured: never outside the reference's neighbourhood; 0.44 outside without the emission).
    _assert_within_the_reference_around(hsw.Scene(meshes=[glowing_sphere], lights=lights), camera)
    # What the emission adds, in the reference (which the render matches above): on the opaque box each covered
    # pixel gains its face's emission exactly.
    plain = hsw.render_reference(hsw.Scene(meshes=[box], lights=lights), camera)
    glowing = hsw.render_reference(hsw.Scene(meshes=[glowing_box], lights=lights), camera)
    gains = np.unique(np.round((glowing - plain)[plain[..., 3] == 1.0][:, :3], 5), axis=0)
    emitted = {tuple(e) for e in np.round(glowing_box.emission, 5)}
    assert len(gains) >= 3 and {tuple(g) for g in gains} <= emitted
    # Merging keeps each triangle's emission (none for a mesh without).
    merged = shapes.merge([glowing_box, label])
    np.testing.assert_array_equal(merged.emission, np.vstack([glowing_box.emission, np.zeros((2, 3))]))


@pytest.mark.parametrize("perspective", [False, True])
def test_closed_translucent_sphere_gives_two_fragments_per_pixel(perspective):
    sphere = shapes.uv_sphere((0.1, -0.2, 0.3), 1.0, (0.3, 0.8, 1.0, 0.4), segments=40, rings=20)
    cube = shapes.box((-3, -3, -1), (-1.5, -1.0, 0.5), (1.0, 0.8, 0.3, 0.3))
    for mesh in (sphere, cube):
        for d in ((0.3, -1.0, 0.4), (1, 0, 0), (0.1, 0.2, 1.0)):
            camera = orbit_camera(np.zeros(3), 12.0, d, perspective, 160, 8.0)
            stats: dict = {}
            hsw.render(hsw.Scene(meshes=[mesh]), camera, stats=stats, **EXACT)
            assert stats["zlist_covered_pixels"] > 500
            assert stats["zlist_longest_list"] == 2
            assert stats["zlist_nodes"] == 2 * stats["zlist_covered_pixels"]


def test_opacity_threshold_bounds_node_counts():
    layers = [shapes.quad((0, 0, z), (2, 0, 0), (0, 2, 0), (0.5, 0.5, 0.5, 0.5), lit=False)
              for z in np.linspace(-1, 1, 2000)]
    camera = orbit_camera(np.zeros(3), 10.0, (0.0, 0.2, 1.0), False, 64, 3.0)
    stats: dict = {}
    hsw.render(hsw.Scene(meshes=[shapes.merge(layers)]), camera, stats=stats, zlist_opacity_threshold=0.99)
    # 1 - 0.5 ** 7 >= 0.99: seven layers complete the threshold, the rest are rejected or freed.
    assert stats["zlist_longest_list"] == 7
    assert stats["zlist_nodes"] == 7 * stats["zlist_covered_pixels"]
    opaque = [shapes.quad((0, 0, z), (2, 0, 0), (0, 2, 0), (0.9, 0.2, 0.1, 1.0), lit=False)
              for z in np.linspace(-1, 1, 3000)]
    hsw.render(hsw.Scene(meshes=[shapes.merge(opaque)]), camera, stats=stats)
    assert stats["zlist_longest_list"] == 1
    assert stats["zlist_peak_nodes"] <= 2 * stats["zlist_covered_pixels"]


@pytest.mark.parametrize("order", ["coplanar", "near_first", "far_first", "random"])
def test_thousands_of_faint_layers_composite_as_their_product(order):
    """3,000 layers of opacity 0.001 never complete the threshold, so every pixel's list holds them all: the
    image's opacity is 1 - 0.999 ** 3000 (0.9503), in whatever order the layers come. Lists take a fragment at
    their end, or in front of it while they are surely not opaque enough to cut, without walking them, and one
    whose place lies far down the list at its end, sorted later (before, every fragment walked its whole list:
    2,000 layers over 64 x 64 pixels took 148 s coplanar and 60 s in random order, now 0.6 s and 1.3 s)."""
    count = 3000
    depths = {"coplanar": np.zeros(count), "near_first": np.linspace(1, -1, count),
              "far_first": np.linspace(-1, 1, count),
              "random": np.random.default_rng(5).permutation(np.linspace(-1, 1, count))}[order]
    layers = shapes.merge([shapes.quad((0, 0, z), (2, 0, 0), (0, 2, 0), (0.5, 0.5, 0.5, 0.001), lit=False)
                           for z in depths])
    camera = hsw.Camera.look_at((0, 0, 10), (0, 0, 0), (0, 1, 0), width=24, height=24, ortho_scale=3)
    stats: dict = {}
    image = hsw.render(hsw.Scene(meshes=[layers]), camera, stats=stats)
    assert stats["zlist_longest_list"] == count
    # Float rounding over 3,000 layers: measured within 2e-5.
    np.testing.assert_allclose(image[12, 12], (0.5 * 0.9503, 0.5 * 0.9503, 0.5 * 0.9503, 0.9503), atol=1e-4)


def test_long_lists_come_out_the_same_in_any_order():
    """Layers of opacity 0.01, each its own colour: 1 - 0.99 ** 299 >= 0.95 > 1 - 0.99 ** 298, so a pixel's list
    keeps the 299 nearest of 2,000 however they come. Drawn far to near, each layer moves the cut; in random order
    most land far down the list: both are placed unsorted and uncut and sorted later, and must leave the lists, and
    so the image, exactly as walking every fragment to its place does (near to far, each is rejected or appended)."""
    count = 2000
    depths = np.linspace(-1, 1, count)  # the camera looks down from z = 10: larger z is nearer
    colours = np.random.default_rng(6).uniform(0.2, 1.0, (count, 3))
    camera = hsw.Camera.look_at((0, 0, 10), (0, 0, 0), (0, 1, 0), width=16, height=16, ortho_scale=3)
    results = {}
    for order, layers in {"near_first": np.arange(count)[::-1], "far_first": np.arange(count),
                          "random": np.random.default_rng(7).permutation(count)}.items():
        quads = [shapes.quad((0, 0, depths[n]), (2, 0, 0), (0, 2, 0), (*colours[n], 0.01), lit=False) for n in layers]
        stats: dict = {}
        image = hsw.render(hsw.Scene(meshes=[shapes.merge(quads)]), camera, stats=stats, zlist_opacity_threshold=0.95)
        results[order] = image, stats
    image, stats = results["near_first"]
    assert stats["zlist_longest_list"] == 299
    assert stats["zlist_nodes"] == 299 * stats["zlist_covered_pixels"]
    for order in ("far_first", "random"):
        other, other_stats = results[order]
        assert np.array_equal(other, image), order
        assert other_stats["zlist_nodes"] == stats["zlist_nodes"]
        assert other_stats["zlist_longest_list"] == 299
    # The 299 nearest layers over one another, front to back (float32 rounding: measured within 3e-7).
    expected = np.zeros(4)
    for n in range(count - 1, count - 300, -1):
        expected += (1 - expected[3]) * 0.01 * np.append(colours[n], 1.0)
    np.testing.assert_allclose(image[8, 8], expected, atol=1e-5)


def test_a_cloud_of_faint_sprites_in_any_order_matches_the_reference():
    """1,500 faint sprites of their own colours, sizes and depths, as a particle system draws them: lists of very
    different lengths (up to some 300 layers), many of them left unsorted and sorted as they fall due, come out as
    when the sprites are drawn near to far, bit for bit, and as the per-pixel sorted reference (measured within
    2.4e-7)."""
    rng = np.random.default_rng(12)
    count = 1500
    centres, sizes = rng.uniform(-1, 1, (count, 2)), rng.uniform(0.1, 0.7, count)
    depths, colours = rng.uniform(-1, 1, count), rng.uniform(0.3, 1.0, (count, 3))

    def sprites(order: np.ndarray) -> hsw.Scene:
        return hsw.Scene(meshes=[shapes.merge([shapes.quad((*centres[n], depths[n]), (sizes[n], 0, 0),
                                                           (0, sizes[n], 0), (*colours[n], 0.02), lit=False)
                                               for n in order])])

    camera = hsw.Camera.look_at((0, 0, 10), (0, 0, 0), (0, 1, 0), width=48, height=48, ortho_scale=2.4)
    stats: dict = {}
    shuffled = hsw.render(sprites(rng.permutation(count)), camera, stats=stats, **EXACT)
    assert stats["zlist_longest_list"] > 200
    np.testing.assert_array_equal(shuffled, hsw.render(sprites(np.argsort(-depths)), camera, **EXACT))
    np.testing.assert_allclose(shuffled, hsw.render_reference(sprites(np.arange(count)), camera), atol=1e-5)


def test_props_outside_the_volume_render_in_order():
    volume = head_phantom((32, 32, 28), spacing=(4, 4, 4))
    c, size = box_centre_size(volume)
    far = shapes.uv_sphere(c + (90, 400, 40), 60, (0.2, 0.9, 0.2, 1.0))  # far behind, as large as the head
    near = shapes.quad(c + (0, -150, 0), (150, 0, 0), (0, 0, 150), (1, 1, 1, 0.3), lit=False)  # in front
    scene = hsw.Scene(volume=volume, transfer=hsw.TransferFunction.ct_skin(0.4), meshes=[far, near])
    # Measured PSNR 32.1 dB (orthographic) and 33.5 dB (perspective): the long edges of the quad dominate.
    for perspective in (False, True):
        camera = orbit_camera(c, 900.0, (0, -1, 0.05), perspective, 128, 420.0)
        image, reference = hsw.render(scene, camera, **EXACT), hsw.render_reference(scene, camera)
        assert psnr(image, reference) > 31.0
        # Where the far sphere shows around the head (seen through the near quad), away from its rim, it shows
        # in both.
        green = reference[..., 1] > reference[..., 0] + 0.1
        for axis in (0, 1):
            green &= np.roll(green, 1, axis) & np.roll(green, -1, axis)
        assert green.sum() > 8
        np.testing.assert_allclose(image[green].mean(axis=0), reference[green].mean(axis=0), atol=0.03)


@pytest.mark.parametrize("perspective", [False, True])
def test_meshes_beyond_the_far_plane_do_not_render(perspective):
    front = shapes.uv_sphere((0, 0, 0), 1.0, (0.9, 0.2, 0.1, 1.0))
    behind = shapes.uv_sphere((0, 40, 0), 8.0, (0.2, 0.9, 0.2, 1.0))  # 32 to 48 from the eye, around the front one
    scene = hsw.Scene(meshes=[front, behind], lights=[hsw.Light((0.3, -1, 0.5))])
    view = {"fov_degrees": 40} if perspective else {"ortho_scale": 20}
    for far in (None, 30.0):
        camera = hsw.Camera.look_at((0, -10, 0), (0, 0, 0), width=96, height=96, far=far, **view)
        for image in (hsw.render(scene, camera), hsw.render_reference(scene, camera)):
            green = image[..., 1] > image[..., 0] + 0.1
            if far is None:
                assert green.sum() > 800  # in view: measured 900 pixels in perspective, 4600 orthographic
            else:
                assert not green.any()
            red = image[..., 0] > image[..., 1] + 0.1
            assert red.sum() > 50  # the front sphere stays: 76 pixels of the reference orthographic, 544 perspective


@pytest.mark.parametrize("perspective", [False, True])
def test_look_at_by_default_clips_nothing_behind(perspective):
    # A fixed default far of 1000 removed both spheres (and the far one of
    # test_props_outside_the_volume_render_in_order, 1360 away). Perspective: no far plane, a sphere 1e5 away;
    # orthographic: one 2000 away, within ten times the eye-target distance plus the view's width (2200).
    if perspective:
        camera = hsw.Camera.look_at((0, -10, 0), (0, 0, 0), width=32, height=32, fov_degrees=40)
        sphere = shapes.uv_sphere((0, 1e5, 0), 2e4, (0.2, 0.9, 0.2, 1.0), lit=False)
    else:
        camera = hsw.Camera.look_at((0, -200, 0), (0, 0, 0), width=32, height=32, ortho_scale=20)
        sphere = shapes.uv_sphere((0, 1800, 0), 5.0, (0.2, 0.9, 0.2, 1.0), lit=False)
    scene = hsw.Scene(meshes=[sphere])
    for image in (hsw.render(scene, camera), hsw.render_reference(scene, camera)):
        assert image[16, 16, 3] == 1.0 and image[16, 16, 1] == pytest.approx(0.9)


@pytest.mark.parametrize("perspective, edge_row", [(False, 48.0), (True, 48.0 * (1 - 0.1 / np.tan(np.radians(20))))])
def test_a_triangle_crossing_the_far_plane_is_cut_where_it_crosses(perspective, edge_row):
    # The quad rises from z = -5 at y = 0 to z = 5 at y = 20; the far plane (25 from the eye at y = -10, and 20
    # orthographic) keeps it up to y = 15, z = 2.5 (seen 2.5 / 25 above the axis), or y = 10, z = 0 orthographic.
    quad = shapes.quad((0, 10, 0), (5, 0, 0), (0, 10, 5), (0.8, 0.7, 0.6, 1.0), lit=False)
    view = {"fov_degrees": 40, "far": 25.0} if perspective else {"ortho_scale": 8, "far": 20.0}
    camera = hsw.Camera.look_at((0, -10, 0), (0, 0, 0), width=96, height=96, **view)
    scene = hsw.Scene(meshes=[quad])
    image, reference = hsw.render(scene, camera), hsw.render_reference(scene, camera)
    columns = slice(40, 57)  # covered from the edge down to the bottom of the image
    # The reference point-samples: its first covered row is the first whose centre lies below the edge.
    first = (reference[:, columns, 3] > 0.5).argmax(axis=0)
    assert (first == np.ceil(edge_row - 0.5)).all(), (first, edge_row)
    # The renderer's edge, from the coverage of each column: measured 0.5 pixel off (orthographic) and 0.3
    # (perspective), the bilinear warp's placement of an edge within one intermediate pixel.
    edge = 96 - image[:, columns, 3].sum(axis=0)
    assert np.abs(edge - edge_row).max() < 0.75, (edge, edge_row)


def test_eye_inside_a_room_sees_its_walls_everywhere():
    """Perspective with the eye inside a closed opaque box around the head: the walls crossing the near plane are
    cut next to the eye, and their pieces must still fill the view (they once left holes and cracks)."""
    volume = head_phantom((32, 32, 28), spacing=(2, 2, 2))
    room = shapes.box((-200, -200, -200), (200, 200, 200), (0.6, 0.6, 0.65, 1.0))
    scene = hsw.Scene(volume=volume, transfer=hsw.TransferFunction.ct_skin(0.4), meshes=[room],
                      lights=[hsw.Light((0.3, -1.0, 0.6))])
    for direction in view_directions(3, 16)[10:16]:
        camera = hsw.Camera.look_at(140 * direction, (0, 0, 0), width=64, height=64, fov_degrees=70.0)
        image, reference = hsw.render(scene, camera, **EXACT), hsw.render_reference(scene, camera)
        assert (image[..., 3] > 0.999).all()
        # Measured 36.6-49.7 dB over these views (before the fix: 7.8-14.2 dB in five of them).
        assert psnr(image, reference) > 34.0


@pytest.mark.parametrize("height", [1.0, 0.01])
def test_highlights_close_to_the_eye_match_the_reference(height):
    # A 2000-unit lit plane seen from just above it, the highlight a few heights ahead: there the direction to the
    # eye is tiny beside the triangle's size, and setting it up in single precision lit it 5% off at height 0.01.
    plane = shapes.quad((-1000, -1000, 0), (2000, 0, 0), (0, 2000, 0), (0.8, 0.7, 0.6, 1.0))
    camera = hsw.Camera.look_at((0, 0, height), (0, 40 * height, 0), width=96, height=72, fov_degrees=70,
                                near=0.01 * height, far=5000)
    scene = hsw.Scene(meshes=[plane], lights=[hsw.Light((0.0, 1.0, 0.3))],
                      material=hsw.Material(specular=1.0, shininess=8))
    image, reference = hsw.render(scene, camera), hsw.render_reference(scene, camera)
    pad = np.pad(reference, ((2, 2), (2, 2), (0, 0)), constant_values=np.nan)
    neighbours = np.stack([pad[dy:dy + 72, dx:dx + 96, 3] for dy in range(5) for dx in range(5)])
    interior = np.all(neighbours == reference[..., 3], axis=0) & (reference[..., 3] > 0)
    assert interior.sum() > 3000 and reference[..., :3].max() > 1.0
    # Measured 1.8e-3 at both heights (the warp's interpolation of the highlight); 0.069 at 0.01 when every span
    # was set up in single precision.
    assert np.abs(image - reference)[interior].max() < 3e-3


def test_meshes_without_volume_and_empty_scene():
    camera = orbit_camera(np.zeros(3), 6.0, (0.2, -1.0, 0.3), True, 64, 3.0)
    image = hsw.render(hsw.Scene(meshes=[shapes.uv_sphere((0, 0, 0), 1.0, (1, 0, 0, 1))]), camera)
    assert image[32, 32, 3] == pytest.approx(1.0)
    assert not np.any(hsw.render(hsw.Scene(), camera))


def test_props_stay_sharp_when_a_small_volume_is_magnified():
    volume = hsw.Volume(np.full((8, 8, 8), 100, np.uint8), np.diag([1.0, 1, 1, 1]))
    quad = shapes.quad((3.5, 3.5, 3.5), (1.37, 0, 0), (0, 0, 5), (1, 1, 1, 1), lit=False)
    scene = hsw.Scene(volume=volume, transfer=hsw.TransferFunction([(0, 1, 1, 1, 0.02)]), meshes=[quad])
    camera = orbit_camera(np.array([3.5, 3.5, 3.5]), 30.0, (0, -1, 0), False, 512, 8.0)  # 64 pixels per voxel
    row = hsw.render(scene, camera)[256, :, :3].mean(axis=1)
    # The quad spans x in [2.13, 4.87]: pixels 256 -+ 87.7. Between the faint volume beside it and the quad,
    # only the two edge pixels may be partly covered.
    volume_level, quad_level = row[256 - 120], row[256]
    assert quad_level > volume_level + 0.5
    edge_pixels = np.count_nonzero((row > volume_level + 0.02) & (row < quad_level - 0.02))
    assert edge_pixels <= 4


def test_cutting_plane_removes_the_outer_side():
    volume = head_phantom((40, 40, 32), spacing=(4, 4, 4.5))
    c, _ = box_centre_size(volume)
    transfer = hsw.TransferFunction.ct_skin(0.5)
    camera = orbit_camera(c, 600.0, (0.0, -1.0, 0.2), False, 96, 240.0)
    whole = hsw.render(hsw.Scene(volume=volume, transfer=transfer), camera)
    planes = [hsw.CuttingPlane(c, (0, 0, 1)), hsw.CuttingPlane(c + (20, 0, 0), (1, 0, 0))]
    for cut_planes in (planes[:1], planes):
        scene = hsw.Scene(volume=volume, transfer=transfer, cutting_planes=cut_planes)
        image = hsw.render(scene, camera, **EXACT)
        assert psnr(image, hsw.render_reference(scene, camera)) > 33.0
        top = image[:30, :, 3]  # above the plane z = centre: removed
        assert top.max() < 1e-6 and whole[:30, :, 3].max() > 0.5
    # A faint volume, so that the plane shows from both sides (from the kept side the volume is in front of it).
    faint = hsw.TransferFunction([(-500, 1, 0.8, 0.7, 0.0), (0, 1, 0.8, 0.7, 0.01)])
    shown = hsw.Scene(volume=volume, transfer=faint, cutting_planes=[
        hsw.CuttingPlane(c, (0, -1, 0), show=True, outer_color=(1, 0, 0, 1), inner_color=(0, 0, 1, 1))])
    front = hsw.render(shown, camera)[48, 48]  # the camera is on the outer (-y) side
    behind = hsw.render(shown, orbit_camera(c, 600.0, (0.0, 1.0, 0.2), False, 96, 240.0))[48, 48]
    assert front[0] > 0.9 and front[2] < 0.1 and behind[2] > 0.5 and behind[0] < 0.5 * behind[2]


def test_bad_meshes_are_rejected_or_handled():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    with pytest.raises(ValueError, match="NaN"):
        hsw.Mesh(np.where(np.eye(3, dtype=bool), np.nan, v), [[0, 1, 2]], [(1, 1, 1, 1)])
    with pytest.raises(ValueError, match="indices"):
        hsw.Mesh(v, [[0, 1, 3]], [(1, 1, 1, 1)])
    with pytest.raises(ValueError, match="colors"):
        hsw.Mesh(v, [[0, 1, 2]], np.ones((2, 4)))
    with pytest.raises(ValueError, match="alpha"):
        hsw.Mesh(v, [[0, 1, 2]], [(1, 1, 1, 2)])
    for emission in ((1, 1), [(1, 1, 1)] * 2, (np.nan, 0, 0), (-0.1, 0, 0)):
        with pytest.raises(ValueError, match="emission must be finite RGB >= 0"):
            hsw.Mesh(v, [[0, 1, 2]], [(1, 1, 1, 1)], emission=emission)
    camera = orbit_camera(np.zeros(3), 5.0, (0, 0, 1), True, 32, 2.0)
    degenerate = hsw.Mesh([[0, 0, 0], [1, 1, 1], [2, 2, 2]], [[0, 1, 2], [0, 0, 0]], [(1, 0, 0, 1)] * 2)
    empty = hsw.Mesh(np.zeros((0, 3)), np.zeros((0, 3), int), np.zeros((0, 4)))
    assert not np.any(hsw.render(hsw.Scene(meshes=[degenerate, empty]), camera))


def test_a_million_triangles_render():
    rng = np.random.default_rng(1)
    centres = rng.uniform(-1, 1, (1_000_000, 3)).astype(np.float32)
    vertices = np.repeat(centres, 3, axis=0) + rng.normal(0, 0.01, (3_000_000, 3)).astype(np.float32)
    colors = np.array([(0.8, 0.8, 1.0, 0.1)]).repeat(1_000_000, 0)
    mesh = hsw.Mesh(vertices, np.arange(3_000_000).reshape(-1, 3), colors)
    camera = orbit_camera(np.zeros(3), 6.0, (0.2, -1.0, 0.3), True, 96, 3.0)
    stats: dict = {}
    image = hsw.render(hsw.Scene(meshes=[mesh]), camera, stats=stats)
    assert np.isfinite(image).all() and image[..., 3].max() > 0.5
    assert stats["zlist_nodes"] <= stats["zlist_inserted"]
