"""Holdouts: meshes (and the volume) rendered as mattes, as Blender's holdout objects are: where one is seen, what
lies behind it is hidden and the image stays transparent, so only what lies in front of it shows."""

from __future__ import annotations

import numpy as np
import pytest

import hybrid_shearwarp as hsw
from hybrid_shearwarp.core import shapes
from hybrid_shearwarp.core.phantom import head_phantom
from render_support import box_centre_size, orbit_camera, psnr


def _translucent_head() -> hsw.Scene:
    """The CT phantom's skin and soft tissue, translucent enough that most rays cross the whole head."""
    volume = head_phantom((48, 48, 40), spacing=(4.4, 4.4, 5.2))
    transfer = hsw.TransferFunction([(-600, 0.9, 0.7, 0.6, 0.0), (-300, 0.9, 0.7, 0.6, 0.15),
                                     (300, 1.0, 0.95, 0.9, 0.3), (3000, 1.0, 1.0, 1.0, 0.3)])
    return hsw.Scene(volume=volume, transfer=transfer, lights=[hsw.Light((0.3, -1.0, 0.6))])


def _held(mesh: hsw.Mesh) -> hsw.Mesh:
    mesh.holdout = True
    return mesh


def _camera(size: int = 64) -> hsw.Camera:
    """Looking along +y at the head's centre."""
    return orbit_camera(np.zeros(3), 600.0, np.array([0.0, -1.0, 0.0]), False, size, 240.0)


def test_an_opaque_holdout_in_front_of_everything_leaves_its_footprint_empty():
    scene = _translucent_head()
    holdout = _held(shapes.quad((0, -150, 0), (40, 0, 0), (0, 0, 40), (1, 0, 0, 1)))
    passes = hsw.render_passes(hsw.Scene(volume=scene.volume, transfer=scene.transfer, lights=scene.lights,
                                         meshes=[holdout]), _camera())
    plain = hsw.render(scene, _camera())
    footprint, elsewhere = passes.holdout > 1 - 1e-6, passes.holdout == 0
    # The quad's 80 x 80 of the view's 240 x 240: a ninth of the pixels, and the others untouched.
    assert footprint.mean() == pytest.approx(1 / 9, abs=0.02) and (footprint | elsewhere).mean() > 0.97
    assert np.abs(passes.image[footprint]).max() < 1e-6  # nothing shows through, nothing of its own (red) shows
    np.testing.assert_array_equal(passes.image[elsewhere], plain[elsewhere])  # elsewhere, the same render


@pytest.mark.parametrize("perspective", [False, True])
def test_a_holdout_plane_inside_the_volume_keeps_what_lies_in_front_as_a_cutting_plane_does(perspective):
    """Seen through a holdout plane across the head, each pixel keeps the volume in front of the plane, which is
    what a cutting plane removing the volume behind it leaves (two code paths: fragments split samples at their
    key, clipping cuts them at the plane)."""
    scene = _translucent_head()
    camera = orbit_camera(np.zeros(3), 600.0, np.array([0.3, -1.0, 0.2]), perspective, 64, 240.0)
    plane = _held(shapes.quad((0, 10, 0), (300, 0, 0), (0, 0, 300), (0.2, 0.4, 1.0, 1.0)))
    held = hsw.render(hsw.Scene(volume=scene.volume, transfer=scene.transfer, lights=scene.lights, meshes=[plane]),
                      camera, max_ray_opacity=1.0)
    cut = hsw.render(hsw.Scene(volume=scene.volume, transfer=scene.transfer, lights=scene.lights,
                               cutting_planes=[hsw.CuttingPlane((0, 10, 0), (0, 1, 0))]), camera, max_ray_opacity=1.0)
    whole = hsw.render(scene, camera, max_ray_opacity=1.0)
    assert np.abs(whole - cut).max() > 0.1  # the plane hides a good part of the head
    # Measured at most 7e-7 apart (orthographic) and 1.2e-7 (perspective): rounding.
    assert np.abs(held - cut).max() < 1e-5
    reference = hsw.render_reference(hsw.Scene(volume=scene.volume, transfer=scene.transfer, lights=scene.lights,
                                               meshes=[plane]), camera)
    assert psnr(held, reference) > 33  # as the zlist tests ask of every hybrid render (measured 47.8 and 43.3 dB)


def test_a_translucent_prop_in_front_of_a_holdout_shows_alone():
    scene = _translucent_head()
    glass = shapes.quad((0, -40, 0), (50, 0, 0), (0, 0, 50), (0.2, 0.9, 0.3, 0.5), lit=False)
    wall = _held(shapes.quad((0, -20, 0), (300, 0, 0), (0, 0, 300), (1, 1, 1, 1)))
    image = hsw.render(hsw.Scene(volume=scene.volume, transfer=scene.transfer, lights=scene.lights,
                                 meshes=[glass, wall]), _camera(), max_ray_opacity=1.0)
    front = hsw.render(hsw.Scene(volume=scene.volume, transfer=scene.transfer, lights=scene.lights, meshes=[glass],
                                 cutting_planes=[hsw.CuttingPlane((0, -20, 0), (0, 1, 0))]), _camera(),
                       max_ray_opacity=1.0)
    assert np.abs(image - front).max() < 1e-5  # measured 3e-7


def test_the_volume_held_out_and_the_props_held_out_add_up_to_the_whole_render():
    """Compositing is linear: the props' share (the volume held out) plus the volume's share (the props held out)
    is the whole image, colour and alpha."""
    scene = _translucent_head()
    centre, size = box_centre_size(scene.volume)
    props = [shapes.uv_sphere(centre + (20, 30, 0), 25, (0.9, 0.2, 0.1, 1.0)),
             shapes.quad(centre, (0.4 * size[0], 0, 0), (0, 0, 0.4 * size[2]), (0.2, 0.5, 1.0, 0.4))]
    camera = orbit_camera(centre, 600.0, np.array([0.4, -1.0, 0.3]), True, 64, 260.0)
    whole = hsw.render(hsw.Scene(volume=scene.volume, transfer=scene.transfer, lights=scene.lights, meshes=props),
                       camera, max_ray_opacity=1.0)
    volume_held = hsw.Scene(volume=scene.volume, transfer=scene.transfer, lights=scene.lights, meshes=props,
                            volume_holdout=True)
    props_held = hsw.Scene(volume=scene.volume, transfer=scene.transfer, lights=scene.lights,
                           meshes=[_held(shapes.merge(props))])
    stats: dict = {}
    passes = hsw.render_passes(volume_held, camera, stats=stats, max_ray_opacity=1.0)
    props_share, volume_share = passes.image, hsw.render(props_held, camera, max_ray_opacity=1.0)
    assert stats["holdout_passes"] == 2
    np.testing.assert_allclose(props_share + volume_share, whole, atol=2e-5)
    assert props_share[..., 3].max() > 0.3 and volume_share[..., 3].max() > 0.3  # both shares are substantial
    np.testing.assert_allclose(passes.holdout, whole[..., 3] - props_share[..., 3], atol=2e-5)


def test_holdouts_anti_alias_and_give_depth_like_any_render():
    scene = _translucent_head()
    plane = _held(shapes.quad((0, 10, 0), (60, 0, 0), (0, 0, 60), (1, 1, 1, 1)))
    held = hsw.Scene(volume=scene.volume, transfer=scene.transfer, lights=scene.lights, meshes=[plane])
    progress: list[float] = []
    image, depth = hsw.render_with_depth(held, _camera(32), antialiasing=2, progress=progress.append)
    assert progress and progress[-1] == 1.0 and progress == sorted(progress)
    plain, plain_depth = hsw.render_with_depth(hsw.Scene(volume=scene.volume, transfer=scene.transfer,
                                                         lights=scene.lights), _camera(32), antialiasing=2)
    outside = plain_depth == hsw.DEPTH_NONE
    np.testing.assert_array_equal(image[outside], plain[outside])
    assert image[..., 3].max() <= plain[..., 3].max() + 1e-6


def _facing(size: int = 24) -> hsw.Camera:
    """Looking down -Z at the origin."""
    return hsw.Camera.look_at((0, 0, 10), (0, 0, 0), (0, 1, 0), width=size, height=size, ortho_scale=4)


def test_a_translucent_holdout_holds_out_as_much_as_it_is_opaque():
    """As Cycles does: a holdout of opacity 0.5 in front of an opaque red emitter leaves half the red, at half
    alpha (Cycles 5.0 gives (0.5, 0, 0, 0.5) there)."""
    red = shapes.quad((0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 0, 0, 1), lit=False)
    matte = _held(shapes.quad((0, 0, 1), (1, 0, 0), (0, 1, 0), (0, 1, 0, 0.5)))
    passes = hsw.render_passes(hsw.Scene(meshes=[red, matte]), _facing(), max_ray_opacity=1.0,
                               zlist_opacity_threshold=1.0)
    np.testing.assert_allclose(passes.image[12, 12], (0.5, 0, 0, 0.5), atol=1e-6)
    assert passes.holdout[12, 12] == pytest.approx(0.5, abs=1e-6)
    # A texture's opacity holds out too: its left half transparent, its right half opaque.
    texels = np.ones((2, 2, 4), np.float32)
    texels[:, 0, 3] = 0.0
    labelled = _held(shapes.quad((0, 0, 1), (1, 0, 0), (0, 1, 0), (0.3, 0.3, 0.3, 1.0),
                                 texture=hsw.Texture(texels, interpolation="closest", extension="extend")))
    image = hsw.render(hsw.Scene(meshes=[red, labelled]), _facing())
    np.testing.assert_allclose(image[12, 8], (1, 0, 0, 1), atol=1e-6)  # left: the red shows
    np.testing.assert_allclose(image[12, 16], 0.0, atol=1e-6)  # right: held out


def test_depth_behind_a_holdout_is_the_background_s():
    """Blender's Z pass keeps the background depth where a holdout is seen: what shows there never becomes half
    opaque. A translucent layer in front of the holdout that is half opaque itself keeps its depth."""
    back = shapes.quad((0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 0, 0, 1), lit=False)
    matte = _held(shapes.quad((0, 0, 1), (1, 0, 0), (0, 1, 0), (1, 1, 1, 1)))
    _, depth = hsw.render_with_depth(hsw.Scene(meshes=[back, matte]), _facing())
    assert depth[12, 12] == hsw.DEPTH_NONE
    glass = shapes.quad((0, 0, 2), (0.5, 0, 0), (0, 0.5, 0), (0, 0, 1, 0.6), lit=False)
    image, depth = hsw.render_with_depth(hsw.Scene(meshes=[back, matte, glass]), _facing())
    assert depth[12, 12] == pytest.approx(8.0) and image[12, 12, 3] == pytest.approx(0.6, abs=1e-6)


def test_cancelling_between_the_two_passes_stops_the_render():
    matte = _held(shapes.quad((0, 0, 1), (1, 0, 0), (0, 1, 0), (1, 1, 1, 1)))
    asked: list[int] = []

    def cancelled() -> bool:
        asked.append(1)
        return True

    with pytest.raises(hsw.RenderCancelled, match="between the two passes"):
        hsw.render(hsw.Scene(meshes=[matte]), _facing(), cancelled=cancelled)
    assert len(asked) == 1
