"""Export + render + write-back, shared by the render engine and the render-image operator."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any

import numpy as np

from ..core.render import RenderCancelled, render_passes
from .errors import SceneError
from .export import ExportedScene, Eye, export_camera, export_scene
from .image import write_image

# Seconds spent in each stage of the most recent render, for the status bar and benchmarks.
last_timings: dict[str, float] = {}


@dataclass
class RenderedFrame:
    exported: ExportedScene
    image: np.ndarray  # the renderer's image of the rendered region: premultiplied RGBA, row 0 = top
    timings: dict[str, float] = field(default_factory=dict)
    depth: np.ndarray | None = None  # with it: the region's depth (render_with_depth), row 0 = top
    holdout: np.ndarray | None = None  # with holdouts: their coverage (render_passes), row 0 = top

    @cached_property
    def region(self) -> np.ndarray:
        """The rendered region over the background (computed by the write-back, which it is part of)."""
        return self.exported.composite(self.image, self.holdout)

    @property
    def output_image(self) -> np.ndarray:
        """What the saved file shows: the region, or the full frame around it if the border is not cropped."""
        return self.exported.layout.output_image(self.region)


def render_depsgraph(
    depsgraph: Any,
    camera_object: Any = None,
    *,
    eyes: Sequence[Eye | None] = (None,),
    progress: Callable[[float], None] = lambda fraction: None,
    cancelled: Callable[[], bool] = lambda: False,
    depth: bool = False,
) -> list[RenderedFrame] | None:
    """Export once and render a frame per eye (None: the camera itself; an ``Eye``: one view of a stereoscopic
    render), with its depth if asked; None when cancelled. Raises ``SceneError`` for problems in the scene."""
    start = time.perf_counter()
    exported = export_scene(depsgraph, camera_object)
    exported_seconds = time.perf_counter() - start
    progress(0.2)
    frames = []
    for n, eye in enumerate(eyes):
        if cancelled():
            return None
        started = time.perf_counter()
        view = exported if eye is None else replace(
            exported, camera=export_camera(depsgraph, eye.camera_object, exported.layout, eye))
        stats: dict[str, Any] = {}

        def eye_progress(fraction: float, n: int = n) -> None:
            """The eye's share of the progress bar, tile by tile (a large anti-aliased image is tiled)."""
            progress(0.2 + 0.7 * (n + fraction) / len(eyes))

        try:
            passes = render_passes(view.scene, view.camera, depth=depth, stats=stats, progress=eye_progress,
                                   cancelled=cancelled, **view.settings)
        except RenderCancelled:
            return None
        except ValueError as exc:
            raise SceneError(f"the renderer rejected the scene: {exc}") from None
        if stats.get("rays_lost") and _RAYS_LOST not in exported.warnings:
            exported.warnings.append(_RAYS_LOST)
        frames.append(RenderedFrame(view, passes.image, {"export": exported_seconds if n == 0 else 0.0,
                                                         "render": time.perf_counter() - started},
                                    passes.depth, passes.holdout))
        eye_progress(1.0)
    if cancelled():  # since the last time the native render asked
        return None
    return frames


_RAYS_LOST = (
    "the camera is inside the scene's content with a view too wide for shear-warp: rays more than 90 degrees "
    "from the volume's principal axis are not rendered, so parts of the image may stay empty (narrow the "
    "field of view below about 53 degrees, or move the camera out of the volume)")


def record_timings(frame: RenderedFrame, write_back_seconds: float) -> str:
    """Remember the frame's stage timings as the latest, and describe them for the status bar."""
    frame.timings["write_back"] = write_back_seconds
    last_timings.clear()
    last_timings.update(frame.timings)
    return " | ".join(f"{stage.replace('_', ' ')} {seconds * 1000:.1f} ms"
                      for stage, seconds in frame.timings.items())


def render_scene_into_image(depsgraph: Any) -> tuple[RenderedFrame, str]:
    """Render the depsgraph's scene into the add-on's image datablock, without Blender's render pipeline.
    Returns the frame and a summary of its timings."""
    frames = render_depsgraph(depsgraph)
    assert frames is not None  # nothing cancels an operator's render
    frame = frames[0]
    start = time.perf_counter()
    write_image(depsgraph.scene.hybrid_shearwarp.image_name, frame.output_image)
    return frame, record_timings(frame, time.perf_counter() - start)
