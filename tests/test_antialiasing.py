"""Anti-aliasing: ``render(..., antialiasing=n)`` averages n x n samples on a regular grid in each pixel."""

from __future__ import annotations

import numpy as np
import pytest

import hybrid_shearwarp as hsw
from hybrid_shearwarp.core import render as render_module
from hybrid_shearwarp.core import shapes
from hybrid_shearwarp.core.phantom import head_phantom
from render_support import psnr


def _props_scene() -> hsw.Scene:
    """The phantom with an opaque sphere, a translucent plane through it and a cutting plane: every kind of edge."""
    return hsw.Scene(volume=head_phantom(), transfer=hsw.TransferFunction.ct_bone(),
                     meshes=[shapes.uv_sphere((10, -30, 30), 20, (1, 0.2, 0.1, 1.0)),
                             shapes.quad((0, 0, 0), (60, 0, 0), (0, 0, 60), (0.3, 0.6, 1.0, 0.5))],
                     lights=[hsw.Light((1, -1, 1))],
                     cutting_planes=[hsw.CuttingPlane((0, 0, 0), (0.3, -1, 0.2), show=True)])


def _cameras() -> list[hsw.Camera]:
    return [hsw.Camera.look_at((300, -400, 150), (0, 0, 0), width=96, height=72, fov_degrees=35),
            hsw.Camera.look_at((-250, -300, 200), (0, 0, 0), width=80, height=64, ortho_scale=260)]


def _box_average(image: np.ndarray, n: int) -> np.ndarray:
    h, w = image.shape[0] // n, image.shape[1] // n
    return image.reshape(h, n, w, n, 4).mean(axis=(1, 3), dtype=np.float64)


@pytest.mark.parametrize("n", [2, 3])
def test_antialiased_pixels_average_the_supersampled_frame(n):
    """Each pixel is the mean of its n x n samples: the render of the camera with n x n pixels for each,
    averaged."""
    scene = _props_scene()
    for camera in _cameras():
        stats: dict = {}
        image = hsw.render(scene, camera, antialiasing=n, stats=stats)
        assert image.shape == (camera.height, camera.width, 4) and image.dtype == np.float32
        assert stats["antialiasing"] == n and stats["tiles"] == 1
        # Measured: 2.4e-7 (the mean taken in double, then rounded to float32).
        np.testing.assert_allclose(image, _box_average(hsw.render(scene, camera.supersampled(n)), n), atol=1e-6)


def test_antialiased_renders_in_tiles_match_one_piece(monkeypatch):
    """Large images are rendered in tiles of the supersampled frame, each a region of it, to bound the memory: tiles
    give the image one piece gives, to the rounding of a region's render (3e-6); so does a region of the image."""
    scene, camera = _props_scene(), _cameras()[0]
    whole = hsw.render(scene, camera, antialiasing=3)
    monkeypatch.setattr(render_module, "_SAMPLES_PER_TILE", 3000)
    stats: dict = {}
    tiled = hsw.render(scene, camera, antialiasing=3, stats=stats)
    assert stats["tiles"] > 20
    np.testing.assert_allclose(tiled, whole, atol=1e-5)  # measured 3.5e-6
    region = hsw.render(scene, camera.region(17, 9, 40, 30), antialiasing=3)
    np.testing.assert_allclose(region, whole[9:39, 17:57], atol=1e-5)


def test_antialiased_render_matches_the_antialiased_reference():
    """The reference ray caster takes the same samples: the two agree as single-sample renders do (>= 33 dB)."""
    scene = _props_scene()
    exact = {"max_ray_opacity": 1.0, "zlist_opacity_threshold": 1.0}
    for camera in _cameras():
        image = hsw.render(scene, camera, antialiasing=2, **exact)
        reference = hsw.render_reference(scene, camera, antialiasing=2)
        assert psnr(image, reference) >= 33.0  # measured 41-45 dB


@pytest.mark.parametrize("theta", [0.3, 1.1])
def test_antialiased_edges_cover_pixels_by_area(theta):
    """An opaque unlit polygon's opacity in each pixel approaches the share of the pixel it covers, computed here by
    dense sampling (128 x 128 points a pixel): a straight edge is off by less than 1/n with n x n samples (each of
    the n rows of samples misses less than one sample's width), and by 0 away from edges."""
    size, width_in_world = 32, 32.0
    normal = np.array([np.cos(theta), np.sin(theta), 0.0])
    along = np.array([-np.sin(theta), np.cos(theta), 0.0])
    offset = 0.37  # the polygon covers normal . p <= offset
    polygon = shapes.quad(normal * (offset - 100), normal * 100, along * 100, (1, 1, 1, 1), lit=False)
    camera = hsw.Camera.look_at((0, 0, 10), (0, 0, 0), (0, 1, 0), width=size, height=size, ortho_scale=width_in_world)
    k = 128
    s = (np.arange(size * k) + 0.5) / k  # in pixels, from the left and from the top
    x, y = (s - size / 2) * width_in_world / size, (size / 2 - s) * width_in_world / size
    covered = (normal[0] * x[None, :] + normal[1] * y[:, None] <= offset).reshape(size, k, size, k).mean(axis=(1, 3))
    edge = (covered > 0) & (covered < 1)
    for n in (1, 2, 4, 8):
        alpha = hsw.render(hsw.Scene(meshes=[polygon]), camera, antialiasing=n)[..., 3]
        error = np.abs(alpha - covered)
        assert error.max() < 1.0 / n, (n, error.max())  # measured 0.48, 0.17, 0.059, 0.029
        # Measured over the edge's pixels: 0.18-0.20, 0.048-0.061, 0.017-0.021, 0.005-0.011.
        assert error[edge].mean() <= 0.35 / n ** 1.5, (n, error[edge].mean())
        assert error[~edge].max() == 0.0


@pytest.mark.parametrize("bad", [0, 9, 1.5, True, "2", None])
def test_bad_antialiasing_is_refused(bad):
    scene, camera = _props_scene(), _cameras()[1]
    for renderer in (hsw.render, hsw.render_reference):
        with pytest.raises(ValueError, match="antialiasing must be an integer in 1..8"):
            renderer(scene, camera, antialiasing=bad)


@pytest.mark.parametrize("width, height, n", [(1920, 1080, 2), (1920, 1080, 4), (16384, 100, 8), (7, 5000, 8),
                                              (640, 480, 2), (1, 1, 8), (3000, 17, 3)])
def test_tiles_are_few_within_the_limits_and_squarish(width, height, n):
    """Tiles hold at most _SAMPLES_PER_TILE samples and 16384 per side, as few as can, and as square as that allows
    (a long strip's oblique view needs a far larger intermediate image than its share)."""
    tile_width, tile_height = render_module._tile_size(width, height, n)
    assert tile_width * tile_height * n * n <= render_module._SAMPLES_PER_TILE
    assert max(tile_width, tile_height) * n <= 16384
    count = -(-width // tile_width) * -(-height // tile_height)
    least = -(-width * height * n * n // render_module._SAMPLES_PER_TILE)
    assert count <= 2 * least + 1
    if (width, height, n) == (1920, 1080, 2):
        assert (tile_width, tile_height) == (960, 1080)  # two halves side by side, not two strips


def test_tiled_renders_report_progress_and_can_be_cancelled_between_tiles(monkeypatch):
    """Each tile is reported as done, in order, up to 1; a ``cancelled()`` that says so stops the render before the
    next tile with RenderCancelled (the add-on's pipeline then gives up the frame, as on Esc)."""
    scene, camera = _props_scene(), _cameras()[0]
    monkeypatch.setattr(render_module, "_SAMPLES_PER_TILE", 3000)
    fractions: list[float] = []
    hsw.render(scene, camera, antialiasing=2, progress=fractions.append)
    assert len(fractions) > 5 and fractions == sorted(fractions) and fractions[-1] == 1.0
    asked: list[int] = []

    def cancel_after_two() -> bool:
        asked.append(1)
        return len(asked) > 2

    with pytest.raises(hsw.RenderCancelled, match="cancelled after 2 of"):
        hsw.render_with_depth(scene, camera, antialiasing=2, cancelled=cancel_after_two)


def test_a_render_is_cancelled_while_it_runs():
    """``cancelled()`` is asked every 20 ms or so while the native renderer works, not only between tiles (a render
    of about a second here asks it some fifty times): True stops it at once with RenderCancelled, and the next render
    with the thread's kept buffers comes out as if none had been stopped. What it raises ends the render as an
    error."""
    scene = _props_scene()
    camera = hsw.Camera.look_at((300, -400, 150), (0, 0, 0), width=1600, height=1200, fov_degrees=35)
    asked: list[bool] = []

    def never() -> bool:
        asked.append(False)
        return False

    whole = hsw.render(scene, camera, cancelled=never)
    assert len(asked) >= 4
    stop_at = len(asked) // 2
    calls: list[int] = []

    def halfway() -> bool:
        calls.append(1)
        return len(calls) == stop_at

    with pytest.raises(hsw.RenderCancelled, match="while rendering"):
        hsw.render(scene, camera, cancelled=halfway)
    assert len(calls) == stop_at
    np.testing.assert_array_equal(hsw.render(scene, camera), whole)

    def broken() -> bool:
        raise KeyError("lost the flag")

    with pytest.raises(RuntimeError, match=r"cancelled\(\) raised KeyError"):
        hsw.render(scene, camera, threads=1, cancelled=broken)
