"""``render`` and ``render_reference``: turn a validated Scene into the native renderer's arguments."""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import _core
from .scene import MAX_IMAGE_SIDE, Camera, Scene, TransferFunction

DEFAULT_SETTINGS: dict[str, Any] = {
    "threads": 0,
    "max_ray_opacity": 0.99,
    "zlist_opacity_threshold": 0.99,
    "sampling_rate": None,
    "min_voxel_opacity": 0.0,
    "depth_samples": None,
}


def _settings(kwargs: dict[str, Any]) -> _core.RenderSettings:
    unknown = sorted(set(kwargs) - set(DEFAULT_SETTINGS))
    if unknown:
        raise TypeError(f"unknown render setting(s) {unknown}; known settings: {sorted(DEFAULT_SETTINGS)}")
    values = {**DEFAULT_SETTINGS, **kwargs}
    s = _core.RenderSettings()
    threads = values["threads"]
    if not isinstance(threads, (int, np.integer)) or isinstance(threads, bool) or not 0 <= threads <= 1024:
        raise ValueError(f"threads must be an integer in 0..1024 (0 = all cores), got {threads!r}")
    s.threads = int(threads)
    for name, low, high in (("max_ray_opacity", 0.0, 1.0), ("zlist_opacity_threshold", 0.0, 1.0),
                            ("min_voxel_opacity", 0.0, 1.0)):
        value = float(values[name])
        if not (low < value <= high) and not (name == "min_voxel_opacity" and value == 0.0):
            raise ValueError(f"{name} must be in ({low}, {high}], got {values[name]!r}")
        setattr(s, name, value)
    samples = values["depth_samples"]
    if samples is None:
        s.depth_samples = 0
    elif isinstance(samples, (int, np.integer)) and not isinstance(samples, bool) and 1 <= samples <= 16:
        s.depth_samples = int(samples)
    else:
        raise ValueError(f"depth_samples must be None (automatic) or an integer in 1..16, got {samples!r}")
    rate = values["sampling_rate"]
    if rate is None:
        s.sampling_rate = 0.0
    else:
        rate = float(rate)
        if not math.isfinite(rate) or not 0.05 <= rate <= 64.0:
            raise ValueError(f"sampling_rate must be None (match the output) or in [0.05, 64], got {rate!r}")
        s.sampling_rate = rate
    return s


def _native_scene(scene: Scene, camera: Camera) -> _core.SceneData:
    if not isinstance(scene, Scene):
        raise ValueError(f"render() expects a hybrid_shearwarp.Scene, got {type(scene).__name__}")
    if not isinstance(camera, Camera):
        raise ValueError(f"render() expects a hybrid_shearwarp.Camera, got {type(camera).__name__}")
    data = _core.SceneData()
    volume = scene.volume
    if volume is not None:
        data.volume = volume._grid
        if not volume.is_rgba:
            transfer = scene.transfer
            if transfer is None:
                transfer = TransferFunction.fit(*volume.value_range())
            data.transfer_points = np.array(transfer.points, dtype=np.float64)
            data.gradient_points = np.array(transfer.gradient_opacity or (), dtype=np.float64).reshape(-1, 2)
            data.unit_length = transfer.unit_length or 0.0
        elif scene.transfer is not None and scene.transfer.unit_length:
            data.unit_length = scene.transfer.unit_length
    for mesh in scene.meshes:
        if mesh._native is not None:
            data.add_mesh(mesh._native)
    for light in scene.lights:
        data.add_light(light.to_light, light.color, light.intensity)
    for plane in scene.cutting_planes:
        data.add_cutting_plane(plane.point, plane.normal, plane.show, plane.outer_color, plane.inner_color)
    data.shading = bool(scene.shading)
    data.volume_matte = -1.0 if scene.volume_matte is None else float(scene.volume_matte)
    data.material = scene.material.coefficients()
    data.world_to_camera = camera.world_to_camera
    data.projection = camera.projection
    data.width, data.height = camera.width, camera.height
    if camera.frame is not None:
        data.frame_x, data.frame_y, data.frame_width, data.frame_height = camera.frame
    return data


# Each rendering thread keeps the compositor's working memory and its worker threads between renders (fresh
# pages cost 10-20 % of a frame, starting threads 0.1 ms), unless a render needed more than this many
# intermediate pixels (about 48 bytes each).
_KEEP_BUFFERS_UP_TO_PIXELS = 4 * 1024 * 1024
_per_thread = threading.local()


MAX_ANTIALIASING = 8
# An anti-aliased image is rendered in tiles of at most this many samples, each a region of the supersampled frame
# (which renders the same samples as the whole of it), so that its memory stays that of an ordinary render.
_SAMPLES_PER_TILE = 4 * 1024 * 1024


def render(scene: Scene, camera: Camera, *, stats: dict[str, Any] | None = None, antialiasing: int = 1,
           progress: Callable[[float], None] | None = None, cancelled: Callable[[], bool] | None = None,
           **settings: Any) -> np.ndarray:
    """Render with hybrid shear-warp. Returns ``(height, width, 4)`` float32 premultiplied linear RGBA, row 0 top.

    Settings: ``threads`` (0 = all cores), ``max_ray_opacity``, ``zlist_opacity_threshold``, ``sampling_rate``
    (None = match the output resolution, 1.0 = classic shear-warp), ``depth_samples`` (samples per slice spacing
    along the ray; None = automatic: 1 for cubic voxels, more for thick slices; 1 with an explicit sampling_rate),
    ``min_voxel_opacity`` (voxels at or below it are skipped as transparent). ``antialiasing=n`` averages n x n
    samples on a regular grid in each pixel (a box filter), so that the edges of meshes and cutting planes are
    smooth; it costs about n x n renders (1, the default: one sample at each pixel's centre). Pass a dict as
    ``stats`` to receive timings and zlist node counts. An anti-aliased image too large for one go is rendered in
    tiles: ``progress(fraction)`` hears of each. ``cancelled()`` is asked every 20 ms or so while the render runs,
    on the calling thread (True raises ``RenderCancelled``; what it raises ends the render with a RuntimeError).
    A scene with holdouts (``Mesh(holdout=True)``, ``Scene(volume_holdout=True)``) renders twice; see
    ``render_passes``.
    """
    return render_passes(scene, camera, stats=stats, antialiasing=antialiasing, progress=progress,
                         cancelled=cancelled, **settings).image


def render_with_depth(scene: Scene, camera: Camera, *, stats: dict[str, Any] | None = None, antialiasing: int = 1,
                      progress: Callable[[float], None] | None = None, cancelled: Callable[[], bool] | None = None,
                      **settings: Any) -> tuple[np.ndarray, np.ndarray]:
    """``render``'s image and its depth, as Blender's Z pass has it: ``(height, width)`` float32, per pixel the
    distance along the camera's view direction to where its accumulated opacity first reaches one half (at a
    polygon exactly; inside the volume where the slice's samples, absorbing evenly over the stretch of ray they stand
    for, reach it), the nearest of its samples when anti-aliased;
    ``DEPTH_NONE`` (1e10, what Cycles writes for the background) where it never does."""
    passes = render_passes(scene, camera, depth=True, stats=stats, antialiasing=antialiasing, progress=progress,
                           cancelled=cancelled, **settings)
    assert passes.depth is not None
    return passes.image, passes.depth


@dataclass(frozen=True)
class RenderPasses:
    """What ``render_passes`` renders: the image; the depth (with ``depth=True``, as ``render_with_depth``); and
    with holdouts in the scene, how much of each pixel they cover where seen (``(height, width)`` in [0, 1]): the
    image's alpha leaves it out, and a background composited under the image must leave it out too."""

    image: np.ndarray
    depth: np.ndarray | None = None
    holdout: np.ndarray | None = None


def render_passes(scene: Scene, camera: Camera, *, depth: bool = False, stats: dict[str, Any] | None = None,
                  antialiasing: int = 1, progress: Callable[[float], None] | None = None,
                  cancelled: Callable[[], bool] | None = None, **settings: Any) -> RenderPasses:
    """``render`` (and with ``depth=True`` ``render_with_depth``), with the holdouts' coverage.

    Holdouts are mattes: they hide what lies behind them and add nothing, so that where one is seen the image keeps
    only what lies in front of it. The scene renders twice, its holdouts black and then white (``Scene.matte``):
    everything else renders the same in both, and compositing is linear in colour, so the two differ exactly by the
    holdouts' coverage, which the first image's alpha then leaves out. Twice the time, for scenes with holdouts only;
    ``progress`` hears of the two halves in turn.
    """
    def render_once(this: Scene, with_depth: bool, share: Callable[[float], None] | None,
                    this_stats: dict[str, Any] | None) -> tuple[np.ndarray, np.ndarray | None]:
        return _render(this, camera, this_stats, antialiasing, dict(settings), with_depth, share, cancelled)

    return _held_out(scene, render_once, depth, progress, stats, cancelled)


_RenderOnce = Callable[[Scene, bool, Callable[[float], None] | None, dict[str, Any] | None],
                      tuple[np.ndarray, np.ndarray | None]]


def _held_out(scene: Scene, render_once: _RenderOnce, depth: bool, progress: Callable[[float], None] | None,
              stats: dict[str, Any] | None, cancelled: Callable[[], bool] | None = None) -> RenderPasses:
    """``render_once(scene, depth, progress, stats)``'s image, twice with holdouts (see ``render_passes``); the
    depth is the first pass's where what shows of a pixel is at least half opaque (the crossing lies in front of
    the holdouts there), else DEPTH_NONE."""
    if not isinstance(scene, Scene) or not scene.has_holdouts:
        image, image_depth = render_once(scene, depth, progress, stats)
        return RenderPasses(image, image_depth)
    halves: list[dict[str, Any]] = [{}, {}]

    def half(n: int) -> Callable[[float], None] | None:
        return None if progress is None else (lambda fraction: progress((n + fraction) / 2))

    image, image_depth = render_once(scene.matte(0.0), depth, half(0), halves[0])
    if cancelled is not None and cancelled():
        raise RenderCancelled("cancelled between the two passes of a render with holdouts")
    white, _ = render_once(scene.matte(1.0), False, half(1), halves[1])
    # (Colours beyond float range make inf - inf: such a pixel counts as not held out.)
    coverage = np.clip(np.nan_to_num((white[..., :3] - image[..., :3]).mean(axis=2), nan=0.0), 0.0, 1.0)
    image[..., 3] = np.clip(image[..., 3] - coverage, 0.0, 1.0)
    if image_depth is not None:
        image_depth[(coverage > 0) & (image[..., 3] < _DEPTH_OPACITY)] = DEPTH_NONE
    if stats is not None:
        stats.update(_merged_stats(halves), holdout_passes=2.0)
    return RenderPasses(image, image_depth, coverage)


DEPTH_NONE = 1e10
_DEPTH_OPACITY = 0.5  # the accumulated opacity at which depth is taken (the native kDepthOpacity)


class RenderCancelled(Exception):
    """Raised by a render whose ``cancelled()`` said so: it is asked every 20 ms or so while the native renderer
    works, and before each tile and pass."""


def _render(scene: Scene, camera: Camera, stats: dict[str, Any] | None, antialiasing: int, settings: dict[str, Any],
            depth: bool, progress: Callable[[float], None] | None,
            cancelled: Callable[[], bool] | None) -> tuple[np.ndarray, np.ndarray | None]:
    native_settings = _settings(settings)
    native_settings.depth = depth
    samples = _antialiasing(antialiasing)
    if samples == 1:
        return _render_native(scene, camera, native_settings, stats, cancelled)
    # The native renderer averages each pixel's samples as it warps: the fine frame is never held whole.
    native_settings.antialiasing = samples
    tile_stats: list[dict[str, Any]] = []

    def render_tile(tile: Camera) -> np.ndarray:
        tile_stats.append({})
        return _stacked(*_render_native(scene, tile, native_settings, tile_stats[-1], cancelled))

    tiled = _tiled(camera, samples, render_tile, 5 if depth else 4, progress, cancelled)
    if stats is not None:
        stats.update(_merged_stats(tile_stats), antialiasing=float(samples), tiles=float(len(tile_stats)))
    return _unstacked(tiled)


def _render_native(scene: Scene, camera: Camera, native_settings: _core.RenderSettings,
                   stats: dict[str, Any] | None,
                   cancelled: Callable[[], bool] | None = None) -> tuple[np.ndarray, np.ndarray | None]:
    buffers = getattr(_per_thread, "buffers", None) or _core.RenderBuffers()
    try:
        image, info, depth = _core.render(_native_scene(scene, camera), native_settings, buffers, cancelled)
    except _core.Cancelled:
        raise RenderCancelled("cancelled while rendering") from None
    large = info.get("intermediate_width", 0) * info.get("intermediate_height", 0) > _KEEP_BUFFERS_UP_TO_PIXELS
    _per_thread.buffers = None if large else buffers
    if stats is not None:
        stats.update(info)
    return image, depth


def _antialiasing(value: object) -> int:
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool) and 1 <= value <= MAX_ANTIALIASING:
        return int(value)
    raise ValueError(f"antialiasing must be an integer in 1..{MAX_ANTIALIASING} (samples per pixel along each axis;"
                     f" 1 = none), got {value!r}")


def _tiled(camera: Camera, samples: int, render_tile: Callable[[Camera], np.ndarray], channels: int = 4,
           progress: Callable[[float], None] | None = None, cancelled: Callable[[], bool] | None = None) -> np.ndarray:
    """The image of ``camera`` with ``samples`` x ``samples`` samples a pixel, put together from ``render_tile``'s
    images (of ``channels`` channels) of regions of it (``Camera.region``) of at most _SAMPLES_PER_TILE samples and
    the renderer's largest side, telling ``progress`` of each and asking ``cancelled`` before each."""
    image = np.empty((camera.height, camera.width, channels), np.float32)
    tile_width, tile_height = _tile_size(camera.width, camera.height, samples)
    corners = [(x, y) for y in range(0, camera.height, tile_height) for x in range(0, camera.width, tile_width)]
    for done, (x, y) in enumerate(corners):
        if cancelled is not None and cancelled():
            raise RenderCancelled(f"cancelled after {done} of {len(corners)} tiles")
        width, height = min(tile_width, camera.width - x), min(tile_height, camera.height - y)
        image[y:y + height, x:x + width] = render_tile(camera.region(x, y, width, height))
        if progress is not None:
            progress((done + 1) / len(corners))
    return image


def _stacked(image: np.ndarray, depth: np.ndarray | None) -> np.ndarray:
    """A tile's image with its depth, if any, as a fifth channel (what _tiled puts together)."""
    return image if depth is None else np.concatenate([image, depth[..., None]], axis=2)


def _unstacked(tiled: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """The image and the depth (None without) of tiles put together from _stacked ones."""
    if tiled.shape[2] == 4:
        return tiled, None
    return np.ascontiguousarray(tiled[..., :4]), np.ascontiguousarray(tiled[..., 4])


def _tile_size(width: int, height: int, samples: int) -> tuple[int, int]:
    """Tiles (in pixels) for an image of ``samples`` x ``samples`` samples a pixel: as few as hold at most
    _SAMPLES_PER_TILE samples and the renderer's largest side each, and of those the squarest. A tile renders the
    intermediate image that its view of the content needs, whose bounding box a long strip seen obliquely makes
    larger than the strip's share (the README demo at 1920x1080 with 2 x 2 samples: 19.3M intermediate pixels a
    tile and 10.1-10.7 s in two strips, 15.1M and 7.9-8.7 s in two halves side by side)."""
    pixels_per_tile = max(1, _SAMPLES_PER_TILE // (samples * samples))
    longest = MAX_IMAGE_SIDE // samples
    best: tuple[int, float, int, int] | None = None
    for columns in range(1, min(width, 256) + 1):
        tile_width = -(-width // columns)
        if tile_width > longest:
            continue
        rows = -(-height // max(1, min(longest, pixels_per_tile // tile_width)))
        tile_height = -(-height // rows)
        choice = (columns * rows, max(tile_width / tile_height, tile_height / tile_width), tile_width, tile_height)
        best = choice if best is None or choice[:2] < best[:2] else best
    assert best is not None  # one column of the widest tile the renderer takes always fits
    return best[2], best[3]


def _box_filtered(image: np.ndarray, samples: int) -> np.ndarray:
    """Each ``samples`` x ``samples`` block of pixels of ``image`` averaged: an image of the camera
    ``supersampled(samples)`` made into that camera's anti-aliased image."""
    height, width = image.shape[0] // samples, image.shape[1] // samples
    total = np.zeros((height, width, image.shape[2]), np.float64)
    for j in range(samples):
        for i in range(samples):
            total += image[j::samples, i::samples]
    return (total / (samples * samples)).astype(np.float32)


# Stats of an anti-aliased render's tiles: these add up (timings, and counts of what each tile drew, so that a
# triangle drawn in two tiles counts twice); the others (sizes, peaks, flags) are the largest of any tile.
_SUMMED_STATS = ("triangles_drawn", "triangles_culled", "zlist_inserted", "zlist_rejected", "zlist_freed",
                 "zlist_covered_pixels")


def _merged_stats(tiles: list[dict[str, Any]]) -> dict[str, Any]:
    merged: dict[str, Any] = {}
    for info in tiles:
        for key, value in info.items():
            if key not in merged:
                merged[key] = value
            elif key.endswith("_seconds") or key in _SUMMED_STATS:
                merged[key] += value
            else:
                merged[key] = max(merged[key], value)
    return merged


def release_render_buffers() -> None:
    """Free the working memory and worker threads this thread keeps between renders (the next render makes
    them again). The add-on calls it when it is unregistered."""
    _per_thread.buffers = None


def render_reference(scene: Scene, camera: Camera, step: float | None = None, *, antialiasing: int = 1,
                     **settings: Any) -> np.ndarray:
    """Brute-force ray casting of the same model: trilinear samples every ``step`` world units (default a quarter
    of the smallest voxel spacing) and exact ray-triangle intersections, ``antialiasing`` x ``antialiasing`` rays
    per pixel as in ``render`` (holdouts in two passes, as there). Slow; the truth for tests."""
    image, _ = _render_reference(scene, camera, step, antialiasing, settings, depth=False)
    return image


def render_reference_with_depth(scene: Scene, camera: Camera, step: float | None = None, *, antialiasing: int = 1,
                                **settings: Any) -> tuple[np.ndarray, np.ndarray]:
    """``render_reference``'s image and the depth ``render_with_depth`` stands for: along each ray, where the
    accumulated opacity first reaches one half (within a step, placed where its even absorption makes it so; at a
    polygon exactly)."""
    image, depth = _render_reference(scene, camera, step, antialiasing, settings, depth=True)
    assert depth is not None
    return image, depth


def _render_reference(scene: Scene, camera: Camera, step: float | None, antialiasing: int, settings: dict[str, Any],
                      depth: bool) -> tuple[np.ndarray, np.ndarray | None]:
    def render_once(this: Scene, with_depth: bool, progress: Callable[[float], None] | None,
                    stats: dict[str, Any] | None) -> tuple[np.ndarray, np.ndarray | None]:
        return _render_reference_once(this, camera, step, antialiasing, dict(settings), with_depth)

    passes = _held_out(scene, render_once, depth, None, None)
    return passes.image, passes.depth


def _render_reference_once(scene: Scene, camera: Camera, step: float | None, antialiasing: int,
                           settings: dict[str, Any], depth: bool) -> tuple[np.ndarray, np.ndarray | None]:
    settings.setdefault("max_ray_opacity", 1.0)
    native_settings = _settings(settings)
    native_settings.depth = depth
    samples = _antialiasing(antialiasing)
    if step is not None:
        step = float(step)
        if not math.isfinite(step) or step <= 0:
            raise ValueError(f"step must be a positive length, got {step!r}")

    def render_camera(camera: Camera) -> tuple[np.ndarray, np.ndarray | None]:
        return _core.render_reference(_native_scene(scene, camera), native_settings, step or 0.0)

    if samples == 1:
        return render_camera(camera)

    def render_tile(tile: Camera) -> np.ndarray:
        image, fine_depth = render_camera(tile.supersampled(samples))
        image = _box_filtered(image, samples)
        height, width = image.shape[:2]
        nearest = None if fine_depth is None else fine_depth.reshape(height, samples, width, samples).min(axis=(1, 3))
        return _stacked(image, nearest)

    return _unstacked(_tiled(camera, samples, render_tile, 5 if depth else 4))
