"""Properties-editor panels: render settings (Render tab) and volume / cutting-plane settings (Object tab); the
File > Import menu entry."""

from __future__ import annotations

from typing import Any

import bpy

from ..blender.engine import ENGINE_ID
from ..blender.volumes import volume_material
from .operators import IMPORT_LABEL, HYBRID_SHEARWARP_OT_import_volume


class _EnginePanel:
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    COMPAT_ENGINES = {ENGINE_ID}

    @classmethod
    def poll(cls, context: Any) -> bool:
        return context.engine in cls.COMPAT_ENGINES


class RENDER_PT_hybrid_shearwarp(_EnginePanel, bpy.types.Panel):
    bl_label = "Hybrid Shear-Warp"
    bl_context = "render"

    def draw(self, context: Any) -> None:
        layout = self.layout
        layout.use_property_split = True
        settings = context.scene.hybrid_shearwarp
        layout.prop(context.scene.render, "film_transparent", text="Transparent Background")
        layout.prop(settings, "max_ray_opacity")
        layout.prop(settings, "zlist_opacity_threshold")
        layout.prop(settings, "auto_sampling_rate")
        row = layout.row()
        row.active = not settings.auto_sampling_rate
        row.prop(settings, "sampling_rate")
        layout.prop(settings, "antialiasing")
        layout.prop(settings, "threads")
        layout.prop(settings, "image_name")
        layout.operator("hybrid_shearwarp.render_image", icon="RENDER_STILL")


def _makes_volume(obj: Any) -> bool:
    return obj.type == "VOLUME" or any(m.type == "NODES" for m in obj.modifiers)


class OBJECT_PT_hybrid_shearwarp_volume(_EnginePanel, bpy.types.Panel):
    bl_label = "Hybrid Shear-Warp Volume"
    bl_context = "object"

    @classmethod
    def poll(cls, context: Any) -> bool:
        return super().poll(context) and context.object is not None and _makes_volume(context.object)

    def draw(self, context: Any) -> None:
        layout = self.layout
        layout.use_property_split = True
        obj = context.object
        settings = obj.hybrid_shearwarp.volume
        if obj.type == "VOLUME":
            layout.prop_search(settings, "grid_name", obj.data, "grids")
        else:
            layout.prop(settings, "grid_name")
        layout.prop(settings, "shading")
        layout.prop(settings, "transfer_preset")
        if settings.transfer_preset == "WINDOW_LEVEL":
            layout.prop(settings, "window_width")
            layout.prop(settings, "window_level")
        elif settings.transfer_preset == "MATERIAL":
            material = volume_material(obj)
            layout.label(text=f"Material: {material.name}" if material else "No material: Blender's default volume",
                         icon="MATERIAL")
        layout.prop(settings, "opacity_scale")
        layout.prop(settings, "use_gradient_opacity")
        column = layout.column(align=True)
        column.active = settings.use_gradient_opacity
        column.prop(settings, "gradient_low", text="Gradient Low")
        column.prop(settings, "gradient_high", text="High")


class HYBRID_SHEARWARP_UL_transfer_points(bpy.types.UIList):
    def draw_item(self, context: Any, layout: Any, data: Any, item: Any, icon: int, active_data: Any,
                  active_property: str, index: int = 0, flt_flag: int = 0) -> None:
        row = layout.row(align=True)
        row.prop(item, "value", text="", emboss=False)
        row.prop(item, "color", text="")
        row.prop(item, "alpha", text="")


class OBJECT_PT_hybrid_shearwarp_transfer_points(_EnginePanel, bpy.types.Panel):
    bl_label = "Transfer Function Points"
    bl_context = "object"
    bl_parent_id = "OBJECT_PT_hybrid_shearwarp_volume"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context: Any) -> None:
        layout = self.layout
        settings = context.object.hybrid_shearwarp.volume
        layout.active = settings.transfer_preset == "CUSTOM"
        row = layout.row()
        row.template_list("HYBRID_SHEARWARP_UL_transfer_points", "", settings, "points", settings,
                          "active_point_index", rows=4)
        column = row.column(align=True)
        column.operator("hybrid_shearwarp.transfer_point_add", icon="ADD", text="")
        column.operator("hybrid_shearwarp.transfer_point_remove", icon="REMOVE", text="")
        layout.operator("hybrid_shearwarp.transfer_points_from_preset", icon="PRESET")


class OBJECT_PT_hybrid_shearwarp_cutting_plane(_EnginePanel, bpy.types.Panel):
    bl_label = "Hybrid Shear-Warp Cutting Plane"
    bl_context = "object"
    bl_options = {"DEFAULT_CLOSED"}

    @classmethod
    def poll(cls, context: Any) -> bool:
        return super().poll(context) and context.object is not None and context.object.type != "VOLUME"

    def draw_header(self, context: Any) -> None:
        self.layout.prop(context.object.hybrid_shearwarp, "is_cutting_plane", text="")

    def draw(self, context: Any) -> None:
        layout = self.layout
        layout.use_property_split = True
        settings = context.object.hybrid_shearwarp
        layout.active = settings.is_cutting_plane
        layout.prop(settings, "flip_cutting_plane")
        layout.prop(settings, "show_cutting_plane")


CLASSES = (
    RENDER_PT_hybrid_shearwarp,
    OBJECT_PT_hybrid_shearwarp_volume,
    HYBRID_SHEARWARP_UL_transfer_points,
    OBJECT_PT_hybrid_shearwarp_transfer_points,
    OBJECT_PT_hybrid_shearwarp_cutting_plane,
)


def draw_import_menu(self: Any, context: Any) -> None:
    self.layout.operator(HYBRID_SHEARWARP_OT_import_volume.bl_idname, text=IMPORT_LABEL)


# (menu, draw function): the entries that registration appends to Blender's menus and removes.
MENUS = ((bpy.types.TOPBAR_MT_file_import, draw_import_menu),)
