"""The add-on's settings: ``scene.hybrid_shearwarp`` (render settings) and ``object.hybrid_shearwarp``
(volume and cutting-plane settings). The only user data the add-on writes, besides its image datablock."""

from __future__ import annotations

import bpy
from bpy.props import (
    BoolProperty,
    CollectionProperty,
    EnumProperty,
    FloatProperty,
    FloatVectorProperty,
    IntProperty,
    PointerProperty,
    StringProperty,
)

from ..core.render import DEFAULT_SETTINGS, MAX_ANTIALIASING

DEFAULT_IMAGE_NAME = "Hybrid Shear-Warp"
DEFAULT_GRID_NAME = "density"

TRANSFER_PRESETS = [
    ("FIT", "Fit to Range", "A warm ramp fitted to the grid's value range: any volume renders visibly"),
    ("CT_BONE", "CT Bone", "Bone from a CT scan in Hounsfield units"),
    ("CT_SOFT_TISSUE", "CT Soft Tissue", "Soft tissue from a CT scan in Hounsfield units"),
    ("CT_SKIN", "CT Skin", "The skin surface from a CT scan in Hounsfield units"),
    ("MR", "MR", "A ramp over the grid's value range, for MR and other unit-less intensities"),
    ("VOLPACK_BRAIN", "VolPack Brain", "VolPack's example classification (8-bit density times gradient)"),
    ("WINDOW_LEVEL", "CT Window/Level", "A grey ramp over a CT display window"),
    ("MATERIAL", "From Material", "The object's volume material as EEVEE and Cycles render it: its Principled Volume,"
     " Volume Scatter or Volume Absorption, driven by the grid through Attribute, Color Ramp, Map Range and Math"
     " nodes"),
    ("CUSTOM", "Custom Points", "The editable colour and opacity points below"),
]


class HybridShearWarpTransferPoint(bpy.types.PropertyGroup):
    value: FloatProperty(name="Value", description="Grid value of this point")
    color: FloatVectorProperty(
        name="Color", subtype="COLOR", size=3, min=0.0, soft_max=1.0, default=(1.0, 1.0, 1.0),
        description="Straight (not premultiplied) colour at this value",
    )
    alpha: FloatProperty(
        name="Opacity", min=0.0, max=1.0, default=0.5,
        description="Opacity of a segment one voxel long at this value",
    )


class HybridShearWarpVolumeSettings(bpy.types.PropertyGroup):
    grid_name: StringProperty(
        name="Grid", default=DEFAULT_GRID_NAME,
        description="Scalar grid to render; when 'density' does not exist the first float grid is used",
    )
    transfer_preset: EnumProperty(
        name="Transfer Function", items=TRANSFER_PRESETS, default="FIT",
        description="How grid values map to colour and opacity",
    )
    opacity_scale: FloatProperty(
        name="Opacity Scale", min=0.0, soft_max=4.0, default=1.0,
        description="Multiplies the opacity of every transfer-function point",
    )
    window_width: FloatProperty(name="Window", min=1e-6, default=400.0, description="CT window width")
    window_level: FloatProperty(name="Level", default=40.0, description="CT window centre")
    points: CollectionProperty(type=HybridShearWarpTransferPoint, name="Points")
    active_point_index: IntProperty(name="Active Point", min=0)
    use_gradient_opacity: BoolProperty(
        name="Gradient Opacity", default=False,
        description="Multiply opacity by a ramp over the gradient magnitude, showing boundaries only",
    )
    gradient_low: FloatProperty(
        name="Gradient Low", min=0.0, default=0.0,
        description="Gradient magnitude (value units per voxel) where the ramp starts from 0",
    )
    gradient_high: FloatProperty(
        name="Gradient High", min=0.0, default=1.0,
        description="Gradient magnitude (value units per voxel) where the ramp reaches 1",
    )
    shading: BoolProperty(
        name="Shading", default=True,
        description="Light the volume by its gradient; off renders emission and absorption only",
    )


class HybridShearWarpObjectSettings(bpy.types.PropertyGroup):
    volume: PointerProperty(type=HybridShearWarpVolumeSettings)
    is_cutting_plane: BoolProperty(
        name="Cutting Plane", default=False,
        description="Use this object as a plane (through its origin, normal along its local Z axis) that"
        " cuts the volume away on the side the normal points to; the object itself is not drawn",
    )
    flip_cutting_plane: BoolProperty(name="Flip", default=False, description="Cut the other side away")
    show_cutting_plane: BoolProperty(
        name="Show Section", default=False, description="Draw the plane's section through the volume box",
    )


# Renders from Blender are anti-aliased by default, as Cycles' and EEVEE's are (2 x 2 samples: about four
# times the work of one).
DEFAULT_ANTIALIASING = 2


class HybridShearWarpSceneSettings(bpy.types.PropertyGroup):
    image_name: StringProperty(
        name="Image", default=DEFAULT_IMAGE_NAME,
        description="Image datablock that receives every render's float pixels",
    )
    max_ray_opacity: FloatProperty(
        name="Max Ray Opacity", min=0.01, max=1.0, default=DEFAULT_SETTINGS["max_ray_opacity"],
        description="Early ray termination: a pixel stops compositing once it is this opaque (1 = exact)",
    )
    zlist_opacity_threshold: FloatProperty(
        name="Zlist Threshold", min=0.01, max=1.0, default=DEFAULT_SETTINGS["zlist_opacity_threshold"],
        description="A pixel's list of polygon fragments stops growing once it is this opaque (1 = keep all)",
    )
    auto_sampling_rate: BoolProperty(
        name="Match Output Resolution", default=True,
        description="Sample the intermediate image at the output resolution so meshes stay sharp",
    )
    sampling_rate: FloatProperty(
        name="Sampling Rate", min=0.05, max=64.0, default=1.0,
        description="Intermediate-image pixels per voxel (1 = classic shear-warp)",
    )
    antialiasing: IntProperty(
        name="Anti-Aliasing", min=1, max=MAX_ANTIALIASING, default=DEFAULT_ANTIALIASING,
        description="Samples per pixel along each axis: each pixel averages N x N of them, so that the edges of "
                    "meshes and cutting planes are smooth. A render costs about N x N times as much (2 x 2: 4-6 "
                    "times); 1 = one sample per pixel",
    )
    threads: IntProperty(
        name="Threads", min=0, max=1024, default=0,
        description="Worker threads; 0 follows Blender's render threads (Performance > Threads)",
    )


CLASSES = (
    HybridShearWarpTransferPoint,
    HybridShearWarpVolumeSettings,
    HybridShearWarpObjectSettings,
    HybridShearWarpSceneSettings,
)

# (owner type, attribute, settings class): the pointers that registration adds and removes.
POINTERS = (
    (bpy.types.Scene, "hybrid_shearwarp", HybridShearWarpSceneSettings),
    (bpy.types.Object, "hybrid_shearwarp", HybridShearWarpObjectSettings),
)
