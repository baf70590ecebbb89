"""Image-textured props (labels, decals): texels sampled at the fragments' texture coordinates, against the
reference ray caster, which samples the same texture at its exact ray-triangle hits."""

from __future__ import annotations

import numpy as np
import pytest

import hybrid_shearwarp as hsw
from hybrid_shearwarp.core import shapes
from hybrid_shearwarp.core.phantom import head_phantom
from render_support import orbit_camera, psnr, view_directions

EXACT = {"max_ray_opacity": 1.0, "zlist_opacity_threshold": 1.0}

# A 2x2 texture whose red grows to the right and green to the top: between its texel centres (texture
# coordinates 0.25 to 0.75) bilinear sampling makes each channel affine across the image.
GRADIENT = np.array([[(0.0, 1.0, 0.5, 0.8), (1.0, 1.0, 0.5, 0.8)],
                     [(0.0, 0.0, 0.5, 0.8), (1.0, 0.0, 0.5, 0.8)]], np.float32)


def _label(uv_lo: float = 0.25, uv_hi: float = 0.75, texture: np.ndarray = GRADIENT, lit: bool = False,
           color: tuple[float, float, float, float] = (1, 1, 1, 1)) -> hsw.Mesh:
    """A 20 x 20 quad in the plane y = 0 facing -y, texture coordinates (u, v) along (+x, +z). Off the views'
    pixel grid: the reference counts a ray through the shared diagonal twice."""
    vertices = np.array([(-10, 0, -10), (10, 0, -10), (10, 0, 10), (-10, 0, 10)]) + (0.137, 0, 0.071)
    uvs = [(uv_lo, uv_lo), (uv_hi, uv_lo), (uv_hi, uv_hi), (uv_lo, uv_hi)]
    return hsw.Mesh(vertices, [(0, 1, 2), (0, 2, 3)], [color, color], lit=lit, uvs=uvs, texture=texture)


def _interior(reference: np.ndarray, margin: int) -> np.ndarray:
    """Pixels covered by the prop with `margin` covered pixels around them (the bilinear warp blurs edges)."""
    covered = reference[..., 3] > 0
    inner = covered.copy()
    for dy in range(-margin, margin + 1):
        for dx in range(-margin, margin + 1):
            inner &= np.roll(np.roll(covered, dy, 0), dx, 1)
    inner[:margin], inner[-margin:], inner[:, :margin], inner[:, -margin:] = False, False, False, False
    return inner


@pytest.mark.parametrize("perspective", [False, True])
def test_texture_is_sampled_where_the_reference_hits_it(perspective):
    scene = hsw.Scene(meshes=[_label()])
    camera = orbit_camera(np.zeros(3), 60.0, (0.4, -1.0, 0.3), perspective, 96, 26.0)
    image, reference = hsw.render(scene, camera), hsw.render_reference(scene, camera)
    inner = _interior(reference, 3)
    assert inner.mean() > 0.3
    # Every channel is affine over the quad (in perspective, projective in the image, with little curvature), so
    # the warp's bilinear filter reproduces it up to float rounding: measured 2026-12-17, 1.2e-7 in both.
    np.testing.assert_allclose(image[inner], reference[inner], atol=1e-5)
    # The image's orientation: row 0 of the texture on top, its column 0 on the left (as the camera sees +x
    # to the right and +z up). Premultiplied by the texels' opacity 0.8.
    rows, cols = np.nonzero(inner)
    top_left = image[rows.min() + 1, cols.min() + 1]
    bottom_right = image[rows.max() - 1, cols.max() - 1]
    assert top_left[0] < 0.1 < 0.7 < top_left[1] and bottom_right[1] < 0.1 < 0.7 < bottom_right[0]
    np.testing.assert_allclose(image[inner][:, 3], 0.8, atol=1e-6)


def test_texture_repeats_beyond_the_unit_square():
    scene = hsw.Scene(meshes=[_label(0.0, 3.0)])  # three repeats across the quad
    once = hsw.Scene(meshes=[_label(0.0, 1.0)])
    camera = orbit_camera(np.zeros(3), 60.0, (0.0, -1.0, 0.0), False, 96, 26.0)
    image, single = hsw.render_reference(scene, camera), hsw.render_reference(once, camera)
    rows, cols = np.nonzero(image[..., 3] > 0)
    red = image[(rows.min() + rows.max()) // 2, cols.min():cols.max() + 1, 0]
    # Red rises from 0.5 (between the last column and, wrapped around, the first) to 1 and falls back three times
    # where the single copy does so once.
    crossings = lambda r: np.count_nonzero(np.diff(np.sign(r - 0.5)) != 0)  # noqa: E731
    single_red = single[(rows.min() + rows.max()) // 2, cols.min():cols.max() + 1, 0]
    assert crossings(red) >= 3 * crossings(single_red) - 1 and crossings(single_red) >= 1
    np.testing.assert_allclose(hsw.render(scene, camera)[_interior(image, 3)], image[_interior(image, 3)], atol=0.05)


# Measured on 2026-12-17, PSNR in dB over 16 views (min, mean): orthographic 36.5, 39.1; perspective 35.9, 40.2
# (the same quad with a flat colour: 36.6, 39.3; its edges, not its texture, limit both).
@pytest.mark.parametrize("perspective", [False, True])
def test_lit_textured_props_inside_the_volume_match_the_reference(perspective):
    volume = head_phantom((48, 48, 40))
    rng = np.random.default_rng(7)
    texture = rng.uniform(0.2, 1.0, (6, 8, 4)).astype(np.float32)
    texture[..., 3] = rng.uniform(0.3, 0.9, (6, 8))
    lo = (volume.index_to_world @ np.array([0, 0, 0, 1.0]))[:3]
    hi = (volume.index_to_world @ np.array([*(np.array(volume.shape) - 1), 1.0]))[:3]
    centre, half = (lo + hi) / 2, np.abs(hi - lo) / 2
    label = shapes.quad(centre, (0.7 * half[0], 0, 0), (0, 0.3 * half[1], 0.6 * half[2]), (1, 1, 1, 1),
                        texture=texture, subdivisions=2)
    scene = hsw.Scene(volume=volume, transfer=hsw.TransferFunction.ct_soft_tissue(), meshes=[label],
                      lights=[hsw.Light((0.3, -1.0, 0.5))])
    extent = 1.3 * float(np.linalg.norm(hi - lo))
    values = [psnr(hsw.render(scene, camera, **EXACT), hsw.render_reference(scene, camera))
              for camera in (orbit_camera(centre, 2.0 * extent, d, perspective, 128, extent)
                             for d in view_directions(11, 16))]
    assert min(values) >= 33.0, values


def test_eight_bit_textures_are_srgb_and_alpha_is_optional():
    rgb = np.full((2, 2, 3), 128, np.uint8)
    mesh = shapes.quad((0, 0, 0), (1, 0, 0), (0, 0, 1), (1, 1, 1, 1), texture=rgb)
    assert mesh.texture.shape == (2, 2, 4) and mesh.texture.texels.dtype == np.float32
    np.testing.assert_allclose(mesh.texture.texels[0, 0], (0.2158605, 0.2158605, 0.2158605, 1.0), rtol=1e-5)
    sixteen = hsw.Texture(np.full((1, 1, 4), 65535, np.uint16))
    np.testing.assert_allclose(sixteen.texels[0, 0], 1.0)


def _at_u(uv_hi: float = 2.0):
    """The column of `_row_through_label`'s row at texture coordinate u."""
    quad = np.nonzero(_row_through_label(hsw.Texture(np.ones((1, 1, 4), np.float32)), uv_hi)[0][:, 3] > 0)[0]
    return lambda u: int(round(quad.min() + u / uv_hi * (quad.max() - quad.min())))


def _row_inside(row: np.ndarray, margin: int = 3) -> np.ndarray:
    """The pixels of a row with `margin` covered pixels either side (the bilinear warp blurs edges)."""
    covered = row[:, 3] > 0
    return covered & np.roll(covered, margin) & np.roll(covered, -margin)


def _row_through_label(texture: hsw.Texture, uv_hi: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """The reference's and the renderer's middle row (v = 0.5) through an unlit quad with this texture, head on,
    u from 0 to `uv_hi` across it."""
    vertices = np.array([(-10, 0, -10), (10, 0, -10), (10, 0, 10), (-10, 0, 10)]) + (0.137, 0, 0.071)
    uvs = [(0, 0), (uv_hi, 0), (uv_hi, 1), (0, 1)]
    scene = hsw.Scene(meshes=[hsw.Mesh(vertices, [(0, 1, 2), (0, 2, 3)], (1, 1, 1, 1), lit=False, uvs=uvs,
                                       texture=texture)])
    camera = orbit_camera(np.zeros(3), 60.0, (0.0, -1.0, 0.0), False, 96, 26.0)
    return hsw.render_reference(scene, camera)[48], hsw.render(scene, camera)[48]


def test_transparent_texels_lend_no_colour_to_their_neighbours():
    # Opaque red beside transparent white: filtered premultiplied, the edge fades red into nothing, never pink.
    texture = hsw.Texture(np.array([[(1, 0, 0, 1), (1, 1, 1, 0)]], np.float32), extension="extend")
    reference, image = _row_through_label(texture)
    fading = (reference[:, 3] > 0.05) & (reference[:, 3] < 0.95)
    assert fading.sum() >= 4
    np.testing.assert_allclose(reference[fading][:, 1:3], 0.0, atol=1e-6)  # premultiplied green and blue
    np.testing.assert_allclose(reference[fading][:, 0], reference[fading][:, 3], rtol=1e-5)
    inner = _row_inside(reference)
    np.testing.assert_allclose(image[inner], reference[inner], atol=2e-3)


@pytest.mark.parametrize("extension, expected", [
    # Texture coordinates 0 to 2 over a red | blue texture: what the right half of the quad shows.
    ("repeat", "red then blue"), ("extend", "blue"), ("mirror", "blue then red"), ("clip", "nothing"),
])
def test_extensions_beyond_the_unit_square(extension, expected):
    texture = hsw.Texture(np.array([[(1, 0, 0, 1), (0, 0, 1, 1)]], np.float32), extension=extension)
    reference, image = _row_through_label(texture, uv_hi=2.0)
    assert reference[:48, 3].max() > 0.95  # the unit square itself is drawn whatever the extension
    # Texture coordinates 1.3 to 1.95 (past the half texel a clipped texture fades over), pure colours in order.
    at = _at_u()
    right = reference[at(1.3):at(1.95)]
    names = ["red" if p[0] > 0.9 else "blue" if p[2] > 0.9 else "-" for p in right]
    runs = [c for i, c in enumerate(names) if c != "-" and (i == 0 or names[i - 1] != c)]
    assert (" then ".join(runs) if runs else "nothing") == expected
    assert expected != "nothing" or right[:, 3].max() == 0.0  # clipped: transparent
    # The renderer too; the warp's bilinear filter rounds off the kinks where the extension turns the texture (a
    # texel's change over 25 pixels: measured 2026-12-17, at most 0.015 there).
    inner = _row_inside(reference)
    np.testing.assert_allclose(image[inner], reference[inner], atol=0.03)


def test_closest_interpolation_takes_the_nearest_texel():
    texels = np.array([[(1, 0, 0, 1), (0, 0, 1, 1)]], np.float32)
    reference, _ = _row_through_label(hsw.Texture(texels, interpolation="closest"))
    covered = np.nonzero(reference[:, 3] > 0.99)[0]
    names = ["red" if tuple(c) == (1, 0, 0) else "blue" if tuple(c) == (0, 0, 1) else "blend"
             for c in reference[covered][:, :3]]
    assert len(names) > 40 and "blend" not in names  # no filtering
    assert names[:3] == ["red"] * 3 and names[-3:] == ["blue"] * 3  # the left texel on the left
    with pytest.raises(ValueError, match="interpolation"):
        hsw.Texture(texels, interpolation="cubic")
    with pytest.raises(ValueError, match="extension"):
        hsw.Texture(texels, extension="wrap")
    with pytest.raises(ValueError, match="alpha"):
        hsw.Texture(texels, alpha="multiply")


@pytest.mark.parametrize("alpha, inside, outside", [
    # A texel of straight colour (1, 0.5, 0) at opacity 0.5, clipped beyond [0, 1]: what the renderer composites
    # (premultiplied) inside the image and beyond it.
    ("opacity", (0.5, 0.25, 0.0, 0.5), (0, 0, 0, 0)),
    ("ignore", (1.0, 0.5, 0.0, 1.0), (0, 0, 0, 1)),
    ("premultiply", (0.5, 0.25, 0.0, 1.0), (0, 0, 0, 1)),
])
def test_the_alpha_is_opacity_or_only_colour(alpha, inside, outside):
    texture = hsw.Texture(np.full((8, 8, 4), (1, 0.5, 0, 0.5), np.float32), extension="clip", alpha=alpha)
    reference, image = _row_through_label(texture, uv_hi=2.0)
    at = _at_u()
    np.testing.assert_allclose(reference[at(0.5)], inside, atol=1e-6)
    np.testing.assert_allclose(reference[at(1.5)], outside, atol=1e-6)
    np.testing.assert_allclose(image[at(0.5)], inside, atol=1e-5)
    np.testing.assert_allclose(image[at(1.5)], outside, atol=1e-5)


def test_textures_with_translucent_texels_are_not_culled_as_solids():
    def textured_box(alpha: float) -> hsw.Mesh:
        box = shapes.box((-5, -5, -5), (5, 5, 5), (1, 1, 1, 1))
        texture = np.ones((2, 2, 4), np.float32)
        texture[..., 3] = alpha
        uvs = box.vertices[:, :2] / 20 + 0.5
        return hsw.Mesh(box.vertices, box.triangles, box.colors, uvs=uvs, texture=texture)

    camera = orbit_camera(np.zeros(3), 60.0, (0.3, -1.0, 0.2), False, 64, 20.0)
    opaque, translucent, clipped = {}, {}, {}
    hsw.render(hsw.Scene(meshes=[textured_box(1.0)]), camera, stats=opaque)
    image = hsw.render(hsw.Scene(meshes=[textured_box(0.5)]), camera, stats=translucent)
    assert opaque["triangles_culled"] > 0 and translucent["triangles_culled"] == 0
    # Clipped, even opaque texels leave the box transparent beyond them.
    box = textured_box(1.0)
    clip = hsw.Texture(box.texture.texels, extension="clip")
    hsw.render(hsw.Scene(meshes=[hsw.Mesh(box.vertices, box.triangles, box.colors, uvs=box.uvs + 0.6,
                                          texture=clip)]), camera, stats=clipped)
    assert clipped["triangles_culled"] == 0
    # Seen through, the translucent box's far faces count: two layers of 0.5 where both cover.
    assert image[..., 3].max() == pytest.approx(0.75, abs=1e-6)


@pytest.mark.parametrize("kwargs, message", [
    ({"uvs": [(0, 0)] * 4}, "give both or neither"),
    ({"texture": GRADIENT}, "give both or neither"),
    ({"uvs": [(0, 0)] * 3, "texture": GRADIENT}, "uvs must be finite"),
    ({"uvs": [(0, np.nan)] * 4, "texture": GRADIENT}, "uvs must be finite"),
    ({"uvs": [(0, 0)] * 4, "texture": np.ones((4, 4))}, "must be an"),
    ({"uvs": [(0, 0)] * 4, "texture": np.full((2, 2, 4), np.nan, np.float32)}, "finite"),
    ({"uvs": [(0, 0)] * 4, "texture": np.full((2, 2, 4), 2.0, np.float32)}, "alpha in"),
    ({"uvs": [(0, 0)] * 4, "texture": np.ones((2, 2, 4), bool)}, "floats"),
    ({"uvs": [(0, 0)] * 4, "texture": np.ones((0, 2, 4), np.float32)}, "must be an"),
])
def test_bad_textures_are_rejected_naming_the_mesh(kwargs, message):
    with pytest.raises(ValueError, match=message) as error:
        hsw.Mesh([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)], [(0, 1, 2), (0, 2, 3)], (1, 1, 1, 1), name="label",
                 **kwargs)
    assert "'label'" in str(error.value)


def test_oversized_textures_are_refused_before_conversion():
    huge = np.broadcast_to(np.float32(1.0), (hsw.Texture.MAX_SIDE + 1, 1, 4))
    with pytest.raises(ValueError, match="scale it down"):
        hsw.Mesh([(0, 0, 0), (1, 0, 0), (1, 1, 0)], [(0, 1, 2)], (1, 1, 1, 1), uvs=[(0, 0)] * 3, texture=huge)


def test_textured_meshes_are_not_merged():
    label = shapes.quad((0, 0, 0), (1, 0, 0), (0, 0, 1), (1, 1, 1, 1), texture=GRADIENT, name="label")
    with pytest.raises(ValueError, match="label"):
        shapes.merge([label, shapes.box((0, 0, 0), (1, 1, 1), (1, 0, 0, 1))])
