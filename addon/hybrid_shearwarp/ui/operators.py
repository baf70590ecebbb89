"""Operators: render into the image datablock, edit a volume's transfer-function points, import CT/MRI files."""

from __future__ import annotations

from typing import Any

import bpy
from bpy.props import (
    BoolProperty,
    EnumProperty,
    FloatProperty,
    FloatVectorProperty,
    IntProperty,
    IntVectorProperty,
    StringProperty,
)
from bpy_extras.io_utils import ImportHelper

from ..blender import importer, transfer
from ..blender.errors import SceneError
from ..blender.pipeline import render_scene_into_image
from ..core.io import DEFAULT_MAX_VOXELS, VolumeReadError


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


IMPORT_LABEL = "CT/MRI Volume (DICOM, NIfTI, NRRD, TIFF, raw, .den)"
_FORMATS = [
    ("AUTO", "Automatic", "From the file's extension and content"),
    ("DICOM", "DICOM Series", "A folder of DICOM slices, or any file of the series"),
    ("NIFTI", "NIfTI", ".nii, .nii.gz, .hdr/.img"),
    ("NRRD", "NRRD", ".nrrd, .nhdr"),
    ("IMAGES", "Image Stack", "A multi-page TIFF, or a folder of TIFF/PNG/JPEG slices"),
    ("RAW", "Raw", "Headerless voxels, x fastest, laid out as given below"),
    ("DEN", "VolPack .den", "VolPack's 8-bit volumes"),
]
_RAW_DTYPES = [(name, name, "") for name in
               ("uint8", "int8", "uint16", "int16", "uint32", "int32", "float32", "float64")]


def _typed(value: float) -> float:
    """The decimal the user typed: Blender keeps float properties as float32 (0.001 reads 0.0010000000475),
    which would put every voxel of a big volume a little off its patient position."""
    return float(f"{value:.7g}")


class HYBRID_SHEARWARP_OT_import_volume(bpy.types.Operator, ImportHelper):
    """Import a CT or MRI volume as a Volume object at its patient coordinates, written to a VDB file"""

    bl_idname = "hybrid_shearwarp.import_volume"
    bl_label = "Import CT/MRI Volume"
    bl_options = {"REGISTER", "UNDO", "PRESET"}

    filter_glob: StringProperty(
        default="*.dcm;*.ima;DICOMDIR;*.nii;*.nii.gz;*.hdr;*.img;*.nrrd;*.nhdr;*.tif;*.tiff;*.png;*.jpg;*.jpeg;"
        "*.bmp;*.raw;*.den",
        options={"HIDDEN"},
    )
    file_format: EnumProperty(name="Format", items=_FORMATS, default="AUTO")
    series_uid: StringProperty(
        name="Series UID", description="SeriesInstanceUID of the DICOM series to read (empty: the selected"
        " file's series, or the folder's largest; the others are listed in a warning)",
    )
    spacing: FloatVectorProperty(
        name="Spacing (mm)", size=3, min=1e-6, default=(1.0, 1.0, 1.0),
        description="Voxel size in millimetres for files that store none (image stacks, raw, .den)",
    )
    raw_shape: IntVectorProperty(name="Shape", size=3, min=1, default=(256, 256, 256),
                                 description="Voxels along x, y, z of a raw file")
    raw_dtype: EnumProperty(name="Type", items=_RAW_DTYPES, default="int16", description="Voxel type of a raw file")
    raw_byteorder: EnumProperty(
        name="Byte Order", default="<", description="Byte order of a raw file's voxels",
        items=[("<", "Little-Endian", "Least significant byte first (PCs)"),
               (">", "Big-Endian", "Most significant byte first")],
    )
    raw_offset: IntProperty(name="Header Bytes", min=0, default=0, description="Bytes to skip before the voxels")
    downsample: IntProperty(
        name="Downsample", min=1, max=64, default=1,
        description="Average blocks of this many voxels per axis: for volumes over the voxel limit or memory",
    )
    scale: FloatProperty(
        name="Scale", min=1e-9, default=importer.MILLIMETRES_TO_METRES, precision=4,
        description="Blender units per millimetre (0.001: one Blender unit is a metre)",
    )
    max_voxels: IntProperty(
        name="Voxel Limit", min=1, default=DEFAULT_MAX_VOXELS,
        description="Refuse volumes with more voxels than this (after downsampling) instead of running out of"
        " memory",
    )
    output_folder: StringProperty(
        name="VDB Folder", subtype="DIR_PATH",
        description="Where the VDB file goes (empty: next to the .blend file, or a temporary folder before the"
        " .blend is saved)",
    )
    overwrite: BoolProperty(
        name="Overwrite", default=False,
        description="Replace an existing VDB file of the same name (otherwise a new name is chosen)",
    )

    def draw(self, context: Any) -> None:
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        layout.prop(self, "file_format")
        layout.prop(self, "series_uid")
        layout.prop(self, "spacing")
        raw = layout.column(heading="Raw")
        raw.active = self.file_format in ("AUTO", "RAW")
        for name in ("raw_shape", "raw_dtype", "raw_byteorder", "raw_offset"):
            raw.prop(self, name)
        layout.prop(self, "downsample")
        layout.prop(self, "scale")
        layout.prop(self, "max_voxels")
        layout.prop(self, "output_folder")
        layout.prop(self, "overwrite")

    def execute(self, context: Any) -> set[str]:
        try:
            imported = importer.import_volume(
                self.filepath, context.collection,
                file_format=None if self.file_format == "AUTO" else self.file_format.lower(),
                series_uid=self.series_uid.strip() or None, spacing=tuple(map(_typed, self.spacing)),
                raw_shape=tuple(self.raw_shape), raw_dtype=self.raw_dtype, raw_byteorder=self.raw_byteorder,
                raw_offset=self.raw_offset, downsample=self.downsample, scale=_typed(self.scale),
                max_voxels=self.max_voxels, directory=self.output_folder or None, overwrite=self.overwrite,
            )
        except (VolumeReadError, SceneError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        for warning in imported.warnings:
            self.report({"WARNING"}, warning)
        self.report({"INFO"}, f"Imported {imported.summary()}")
        return {"FINISHED"}


CLASSES = (
    HYBRID_SHEARWARP_OT_import_volume,
    HYBRID_SHEARWARP_OT_render_image,
    HYBRID_SHEARWARP_OT_transfer_point_add,
    HYBRID_SHEARWARP_OT_transfer_point_remove,
    HYBRID_SHEARWARP_OT_transfer_points_from_preset,
)
