"""Operators: render into the image datablock, and edit a volume's transfer-function points."""

from __future__ import annotations

from typing import Any

import bpy

from ..blender import transfer
from ..blender.errors import SceneError
from ..blender.pipeline import render_scene_into_image


class HYBRID_SHEARWARP_OT_render_image(bpy.types.Operator):
    """Render the scene into the Hybrid Shear-Warp image datablock, without the render pipeline"""

    bl_idname = "hybrid_shearwarp.render_image"
    bl_label = "Render to Image"
    bl_options = {"REGISTER"}

    def execute(self, context: Any) -> set[str]:
        try:
            frame, timings = render_scene_into_image(context.evaluated_depsgraph_get())
        except SceneError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        for warning in frame.exported.warnings:
            self.report({"WARNING"}, warning)
        self.report({"INFO"}, f"Rendered into image '{context.scene.hybrid_shearwarp.image_name}': {timings}")
        return {"FINISHED"}


class _VolumeSettingsOperator:
    """Operators on the active object's volume settings; linked objects are read-only."""

    @classmethod
    def poll(cls, context: Any) -> bool:
        obj = context.object
        return obj is not None and obj.library is None and hasattr(obj, "hybrid_shearwarp")


class HYBRID_SHEARWARP_OT_transfer_point_add(_VolumeSettingsOperator, bpy.types.Operator):
    """Add a transfer-function point after the active one"""

    bl_idname = "hybrid_shearwarp.transfer_point_add"
    bl_label = "Add Point"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context: Any) -> set[str]:
        transfer.add_point(context.object.hybrid_shearwarp.volume)
        return {"FINISHED"}


class HYBRID_SHEARWARP_OT_transfer_point_remove(_VolumeSettingsOperator, bpy.types.Operator):
    """Remove the active transfer-function point"""

    bl_idname = "hybrid_shearwarp.transfer_point_remove"
    bl_label = "Remove Point"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context: Any) -> set[str]:
        transfer.remove_point(context.object.hybrid_shearwarp.volume)
        return {"FINISHED"}


class HYBRID_SHEARWARP_OT_transfer_points_from_preset(_VolumeSettingsOperator, bpy.types.Operator):
    """Copy the current preset (fitted to the grid's value range) into editable points"""

    bl_idname = "hybrid_shearwarp.transfer_points_from_preset"
    bl_label = "Edit Preset as Points"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context: Any) -> set[str]:
        try:
            transfer.copy_object_preset_to_points(context.evaluated_depsgraph_get(), context.object)
        except SceneError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        return {"FINISHED"}


CLASSES = (
    HYBRID_SHEARWARP_OT_render_image,
    HYBRID_SHEARWARP_OT_transfer_point_add,
    HYBRID_SHEARWARP_OT_transfer_point_remove,
    HYBRID_SHEARWARP_OT_transfer_points_from_preset,
)
