"""The ``HYBRID_SHEARWARP`` render engine: F12, animations, ``bpy.ops.render.render`` and ``blender -b -f``.

Blender segfaults saving EXR or 16-bit PNG output when ``render()`` leaves no result, so the results (one per
view of a stereoscopic render) are begun before anything can fail and always ended; problems are reported with
``report({'ERROR'}, ...)``, which makes the render operator fail with the message instead of saving a silent
black image.
"""

from __future__ import annotations

import time
import traceback
from typing import Any

import bpy
import numpy as np

from .errors import SceneError
from .export import Eye, FrameLayout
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

    def update_render_passes(self, scene: Any = None, renderlayer: Any = None) -> None:
        """The passes a view layer gets: Combined, and Depth (Blender's Z pass) where the layer asks for it."""
        self.register_pass(scene, renderlayer, "Combined", 4, "RGBA", "COLOR")
        if renderlayer.use_pass_z:
            self.register_pass(scene, renderlayer, "Depth", 1, "Z", "VALUE")

    def render(self, depsgraph: Any) -> None:
        try:
            layout = FrameLayout.from_render_settings(depsgraph.scene.render)
            width, height = layout.width, layout.height
        except SceneError:
            width, height = self.resolution_x, self.resolution_y  # the error is reported by the export below
        views = _view_names(depsgraph.scene)
        results = []
        try:
            results = [self.begin_result(0, 0, width, height, layer=depsgraph.view_layer.name, view=view)
                       for view in views]
            self._render_into(results, views, depsgraph)
        except SceneError as exc:
            self.report({"ERROR"}, str(exc))
        except Exception as exc:  # a bug in the add-on must fail the render loudly, never crash or go unseen
            traceback.print_exc()
            self.report({"ERROR"}, f"Hybrid Shear-Warp failed: {type(exc).__name__}: {exc}")
        finally:
            for result in results:
                self.end_result(result)

    def _render_into(self, results: list[Any], views: list[str], depsgraph: Any) -> None:
        self.update_stats("", "Hybrid Shear-Warp | exporting")
        camera_object = self.camera_override or depsgraph.scene.camera
        # Without a camera there is no eye: the export says so.
        eyes = [self._eye(depsgraph.scene, camera_object, view) if view and camera_object else None for view in views]
        frames = render_depsgraph(depsgraph, self.camera_override, eyes=eyes, progress=self.update_progress,
                                  cancelled=self.test_break, depth=depsgraph.view_layer.use_pass_z)
        if frames is None:
            return
        for warning in frames[0].exported.warnings:
            self.report({"WARNING"}, warning)
        start = time.perf_counter()
        for result, view, frame in zip(results, views, frames, strict=True):
            self._fill_combined(result, view, frame)
            if frame.depth is not None:
                self._fill_depth(result, view, frame.depth)
        if _shown_in_saved_image(depsgraph):  # a stereoscopic render's image holds its first view (the left eye)
            write_image_from_any_thread(depsgraph.scene.hybrid_shearwarp.image_name, frames[0].output_image)
        frames[0].timings["render"] = sum(frame.timings["render"] for frame in frames)
        self.update_stats("", f"Hybrid Shear-Warp | {record_timings(frames[0], time.perf_counter() - start)}")
        self.update_progress(1.0)

    def _eye(self, scene: Any, camera_object: Any, view: str) -> Eye:
        """Where Blender puts the eye of ``view``: Stereo 3D moves the camera by its interocular distance and
        shifts its lens to converge; Multi-View looks through the camera named with the view's suffix."""
        self.active_view_set(view)
        if scene.render.views_format == "STEREO_3D":
            return Eye(camera_object, self.camera_model_matrix(camera_object, use_spherical_stereo=False),
                       self.camera_shift_x(camera_object, use_spherical_stereo=False))
        camera = _multiview_camera(scene, camera_object, view)
        shift = camera.data.shift_x if camera.type == "CAMERA" else 0.0
        return Eye(camera, camera.matrix_world, shift)

    @staticmethod
    def _fill_combined(result: Any, view: str, frame: RenderedFrame) -> None:
        rect = result.layers[0].passes.find_by_name("Combined", view).rect
        height, width = frame.region.shape[:2]
        if len(rect) != width * height:
            raise RuntimeError(f"the render result holds {len(rect)} pixels, the render {width}x{height}")
        # The result is stored bottom row first.
        rect.foreach_set(np.ascontiguousarray(frame.region[::-1]).ravel())

    @staticmethod
    def _fill_depth(result: Any, view: str, depth: np.ndarray) -> None:
        rect = result.layers[0].passes.find_by_name("Depth", view).rect
        if len(rect) != depth.size:
            raise RuntimeError(f"the render result's Depth pass holds {len(rect)} pixels, the render {depth.size}")
        rect.foreach_set(np.ascontiguousarray(depth[::-1]).ravel())  # stored bottom row first


def _view_names(scene: Any) -> list[str]:
    """The views Blender renders (``[""]``: one, without stereoscopy), as it picks them: with Stereo 3D the left
    and right views if enabled, with Multi-View every enabled view."""
    render = scene.render
    if not render.use_multiview:
        return [""]
    stereo = render.views_format == "STEREO_3D"
    return [view.name for view in render.views if view.use and (not stereo or view.name in ("left", "right"))]


def _multiview_camera(scene: Any, camera_object: Any, view: str) -> Any:
    """The camera a Multi-View render looks through for ``view``, as Blender finds it: the camera's name with its
    longest matching view suffix replaced by ``view``'s suffix, where such an object exists; else the camera."""
    suffixes = {rendered.name: rendered.camera_suffix for rendered in scene.render.views}
    name = camera_object.name
    matching = [suffix for suffix in suffixes.values() if name.endswith(suffix)]
    if not matching:
        return camera_object
    base = name[:len(name) - len(max(matching, key=len))]
    return scene.objects.get(base + suffixes[view], camera_object)


def _shown_in_saved_image(depsgraph: Any) -> bool:
    """Whether this view layer is the one a single-layer output file shows (Blender calls ``render()`` once per
    view layer; the file shows the first that renders), so that the add-on's image holds the same."""
    scene = depsgraph.scene
    if scene.render.use_single_layer:
        return True
    rendered = [layer.name for layer in scene.view_layers if layer.use]
    return not rendered or rendered[0] == depsgraph.view_layer.name
