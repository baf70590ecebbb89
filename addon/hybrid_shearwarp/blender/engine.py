"""The ``HYBRID_SHEARWARP`` render engine: F12, animations, ``bpy.ops.render.render`` and ``blender -b -f``.

Blender segfaults saving EXR or 16-bit PNG output when ``render()`` leaves no result, so the result is begun
before anything can fail and always ended; problems are reported with ``report({'ERROR'}, ...)``, which makes
the render operator fail with the message instead of saving a silent black image.
"""

from __future__ import annotations

import time
import traceback
from typing import Any

import bpy
import numpy as np

from .errors import SceneError
from .export import FrameLayout
from .image import write_image_from_any_thread
from .pipeline import RenderedFrame, record_timings, render_depsgraph

ENGINE_ID = "HYBRID_SHEARWARP"


class HybridShearWarpRenderEngine(bpy.types.RenderEngine):
    bl_idname = ENGINE_ID
    bl_label = "Hybrid Shear-Warp"
    bl_use_preview = False
    # The export reads Cycles/EEVEE shader nodes (Principled BSDF...): keep them in the node editor, and let
    # Material Preview shading use EEVEE.
    bl_use_shading_nodes_custom = False
    bl_use_eevee_viewport = True

    def render(self, depsgraph: Any) -> None:
        try:
            layout = FrameLayout.from_render_settings(depsgraph.scene.render)
            width, height = layout.width, layout.height
        except SceneError:
            width, height = self.resolution_x, self.resolution_y  # the error is reported by the export below
        result = self.begin_result(0, 0, width, height, layer=depsgraph.view_layer.name)
        try:
            self._render_into(result, depsgraph)
        except SceneError as exc:
            self.report({"ERROR"}, str(exc))
        except Exception as exc:  # a bug in the add-on must fail the render loudly, never crash or go unseen
            traceback.print_exc()
            self.report({"ERROR"}, f"Hybrid Shear-Warp failed: {type(exc).__name__}: {exc}")
        finally:
            self.end_result(result)

    def _render_into(self, result: Any, depsgraph: Any) -> None:
        if depsgraph.scene.render.use_multiview:  # each view would need its own eye: refuse, not one view twice
            raise SceneError("stereoscopy and multi-view are not supported (Output Properties > Stereoscopy): turn "
                             "it off, or render each eye with a camera of its own")
        self.update_stats("", "Hybrid Shear-Warp | exporting")
        frame = render_depsgraph(depsgraph, self.camera_override, progress=self.update_progress,
                                 cancelled=self.test_break)
        if frame is None:
            return
        for warning in frame.exported.warnings:
            self.report({"WARNING"}, warning)
        start = time.perf_counter()
        self._fill_combined(result, frame)
        if _shown_in_saved_image(depsgraph):
            write_image_from_any_thread(depsgraph.scene.hybrid_shearwarp.image_name, frame.output_image)
        self.update_stats("", f"Hybrid Shear-Warp | {record_timings(frame, time.perf_counter() - start)}")
        self.update_progress(1.0)

    @staticmethod
    def _fill_combined(result: Any, frame: RenderedFrame) -> None:
        rect = result.layers[0].passes["Combined"].rect
        height, width = frame.region.shape[:2]
        if len(rect) != width * height:
            raise RuntimeError(f"the render result holds {len(rect)} pixels, the render {width}x{height}")
        # The result is stored bottom row first.
        rect.foreach_set(np.ascontiguousarray(frame.region[::-1]).ravel())


def _shown_in_saved_image(depsgraph: Any) -> bool:
    """Whether this view layer is the one a single-layer output file shows (Blender calls ``render()`` once per
    view layer; the file shows the first that renders), so that the add-on's image holds the same."""
    scene = depsgraph.scene
    if scene.render.use_single_layer:
        return True
    rendered = [layer.name for layer in scene.view_layers if layer.use]
    return not rendered or rendered[0] == depsgraph.view_layer.name
