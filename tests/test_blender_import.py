"""File > Import > CT/MRI Volume, with the real headless ``bpy``: the Volume object's grid holds exactly the
reader's voxels at exactly the reader's positions (as the engine's own export and Blender see them), a
preset from the data, files written beside the .blend and never overwritten, clear errors, a visible render."""

from __future__ import annotations

import math
from pathlib import Path

import bpy
import nibabel as nib
import numpy as np
import pytest
from mathutils import Vector

import hybrid_shearwarp as hsw
from addon_helpers import file_pixels, render_still
from hybrid_shearwarp.blender import importer
from hybrid_shearwarp.blender.export import export_scene
from hybrid_shearwarp.blender.transfer import transfer_from_settings
from hybrid_shearwarp.blender.volumes import VolumeFacts
from hybrid_shearwarp.core.io import read_volume_arrays
from hybrid_shearwarp.core.phantom import head_phantom_array
from hybrid_shearwarp.ui.panels import draw_import_menu
from io_fixtures import rotation, write_den, write_dicom_series, write_image_pages

MM = importer.MILLIMETRES_TO_METRES


def _import(path: Path, out: Path | None = None, **options):
    """The operator, as File > Import runs it; returns the new (active) object."""
    before = set(bpy.data.objects)
    if out is not None:
        options["output_folder"] = str(out)
    assert bpy.ops.hybrid_shearwarp.import_volume(filepath=str(path), **options) == {"FINISHED"}
    (obj,) = set(bpy.data.objects) - before
    assert bpy.context.view_layer.objects.active == obj and obj.select_get()
    return obj


def _exported_volume():
    """The volume as the engine exports it for rendering (through a camera the export needs)."""
    if bpy.context.scene.camera is None:
        camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
        bpy.context.scene.collection.objects.link(camera)
        bpy.context.scene.camera = camera
    return export_scene(bpy.context.evaluated_depsgraph_get()).scene.volume


def _assert_round_trip(obj, data: np.ndarray, matrix: np.ndarray) -> None:
    """Exact values and RAS positions, through the engine's export and through Blender's own grid matrix."""
    volume = _exported_volume()
    assert volume.data.shape == data.shape
    np.testing.assert_array_equal(volume.data, data.astype(np.float32))
    np.testing.assert_allclose(volume.index_to_world, matrix, rtol=0, atol=1e-15)
    grid = obj.evaluated_get(bpy.context.evaluated_depsgraph_get()).data.grids["density"]
    nz, ny, nx = data.shape
    for ijk in [(0, 0, 0), (nx - 1, ny - 1, nz - 1), (nx // 2, ny // 3, nz - 1), (nx - 1, 0, nz // 2)]:
        blender_world = obj.matrix_world @ grid.matrix_object @ Vector(ijk)
        np.testing.assert_allclose(blender_world, (matrix @ (*ijk, 1.0))[:3], rtol=0, atol=1e-7)  # float32


def _ct_values(shape: tuple[int, int, int], seed: int) -> np.ndarray:
    """HU-like int16 voxels (nz, ny, nx) with a shell of zeros: the default VDB background would crop it."""
    values = np.random.default_rng(seed).integers(-1000, 1600, shape).astype(np.int16)
    values[[0, -1]], values[:, [0, -1]], values[:, :, [0, -1]] = 0, 0, 0
    return values


def test_nifti_ct_lands_at_its_ras_positions_exactly(empty_blender, tmp_path):
    values = _ct_values((9, 11, 13), seed=1)
    affine = np.eye(4)
    affine[:3, :3] = rotation(10.0, -25.0, 40.0) @ np.diag([0.7, 0.9, 2.5])
    affine[:3, 3] = (-120.5, 33.25, -410.0)
    nib.save(nib.Nifti1Image(values.transpose(2, 1, 0), affine), tmp_path / "chest.nii.gz")
    obj = _import(tmp_path / "chest.nii.gz", tmp_path / "out")
    assert obj.name == "chest" and obj.matrix_world == obj.matrix_world.Identity(4)
    assert Path(bpy.path.abspath(obj.data.filepath)) == tmp_path / "out" / "chest.vdb"
    settings = obj.hybrid_shearwarp.volume
    assert settings.transfer_preset == "CT_BONE" and settings.grid_name == "density"
    data, matrix = read_volume_arrays(tmp_path / "chest.nii.gz", scale=0.001)
    _assert_round_trip(obj, data, matrix)
    np.testing.assert_allclose(matrix, np.diag([MM, MM, MM, 1.0]) @ affine, rtol=1e-6)  # a float32 header


def test_dicom_series_in_hounsfield_units_and_a_chosen_series(empty_blender, tmp_path):
    axes = rotation(0.0, 15.0, -30.0)
    stored = (_ct_values((6, 8, 7), seed=2) + 1024).astype(np.uint16)
    write_dicom_series(tmp_path / "study", stored, origin=(-80.0, 40.0, 120.0), axes=axes,
                       pixel_spacing=(0.6, 0.75), slice_step=1.5, series_uid="1.2.3.7", intercept=-1024.0)
    write_dicom_series(tmp_path / "study", stored[:3, :4, :5], origin=(0.0, 0.0, 0.0), axes=np.eye(3),
                       pixel_spacing=(1.0, 1.0), slice_step=1.0, series_uid="1.2.3.9", prefix="scout")
    obj = _import(tmp_path / "study", tmp_path / "out")  # the folder: its largest series
    assert obj.name == "study" and obj.hybrid_shearwarp.volume.transfer_preset == "CT_BONE"
    with pytest.warns(UserWarning, match="2 DICOM series"):
        data, matrix = read_volume_arrays(tmp_path / "study", scale=0.001)
    np.testing.assert_array_equal(data, stored.astype(np.int32) - 1024)
    _assert_round_trip(obj, data, matrix)

    bpy.data.objects.remove(obj)
    imported = importer.import_volume(tmp_path / "study", series_uid="1.2.3.9", directory=str(tmp_path / "out"))
    assert imported.shape == (5, 4, 3) and imported.vdb_path.name == "study.001.vdb"
    assert any("the others: 1.2.3.7" in warning for warning in imported.warnings)


@pytest.mark.parametrize("fmt", ["den", "raw", "tiff"])
def test_files_without_spacing_take_the_given_one_and_a_fitted_preset(empty_blender, tmp_path, fmt):
    values = (np.arange(5 * 6 * 7).reshape(5, 6, 7) % 251).astype(np.uint8)  # (nz, ny, nx), not HU
    options, read_options = {"spacing": (0.5, 0.75, 2.0)}, {}
    if fmt == "den":
        path = write_den(tmp_path / "brain.den", values)
    elif fmt == "raw":
        path = tmp_path / "brain.raw"
        path.write_bytes(b"h" * 16 + (values.astype(np.uint16) * 200).astype(">u2").tobytes())
        options.update(raw_shape=(7, 6, 5), raw_dtype="uint16", raw_byteorder=">", raw_offset=16)
        read_options = {"shape": (7, 6, 5), "dtype": "uint16", "byteorder": ">", "offset": 16}
    else:
        path = write_image_pages(tmp_path / "brain.tif", values)
    obj = _import(path, tmp_path, **options)
    assert obj.name == "brain" and obj.hybrid_shearwarp.volume.transfer_preset == "FIT"
    data, matrix = read_volume_arrays(path, scale=0.001, spacing=(0.5, 0.75, 2.0), **read_options)
    _assert_round_trip(obj, data, matrix)
    np.testing.assert_allclose(np.abs(matrix[:3, :3]), np.diag([0.5 * MM, 0.75 * MM, 2.0 * MM]), rtol=1e-15)
    assert data.max() == values.max() * (200 if fmt == "raw" else 1)


def test_existing_files_are_never_overwritten_unless_asked(empty_blender, tmp_path):
    path = write_den(tmp_path / "head.den", np.full((3, 4, 5), 7, np.uint8))
    out = tmp_path / "out"
    out.mkdir()
    (out / "head.vdb").write_bytes(b"someone's file")
    first, second = _import(path, out), _import(path, out)
    assert (out / "head.vdb").read_bytes() == b"someone's file"
    assert [bpy.path.basename(o.data.filepath) for o in (first, second)] == ["head.001.vdb", "head.002.vdb"]
    replaced = _import(path, out, overwrite=True)
    assert bpy.path.basename(replaced.data.filepath) == "head.vdb" and replaced.data.grids.load()
    assert sorted(p.name for p in out.iterdir()) == ["head.001.vdb", "head.002.vdb", "head.vdb"]  # no leftovers


def test_vdb_goes_beside_the_saved_blend_or_to_a_temporary_folder(empty_blender, tmp_path, monkeypatch):
    path = write_den(tmp_path / "head.den", np.arange(60, dtype=np.uint8).reshape(3, 4, 5))
    monkeypatch.setattr(importer, "UNSAVED_FOLDER", tmp_path / "unsaved")
    imported = importer.import_volume(path)
    assert imported.vdb_path == tmp_path / "unsaved" / "head.vdb"
    assert "not saved yet" in imported.warnings[0] and str(tmp_path / "unsaved") in imported.warnings[0]
    (tmp_path / "project").mkdir()
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "project" / "scene.blend"))
    obj = _import(path)
    assert obj.data.filepath == "//head.vdb" and (tmp_path / "project" / "head.vdb").is_file()
    _assert_round_trip(obj, *read_volume_arrays(path, scale=0.001))


def test_bad_files_fail_with_their_name_and_leave_nothing(empty_blender, tmp_path):
    nib.save(nib.Nifti1Image(np.zeros((20, 20, 20), np.int16), np.eye(4)), tmp_path / "cut.nii")
    data = (tmp_path / "cut.nii").read_bytes()
    (tmp_path / "cut.nii").write_bytes(data[: len(data) // 2])
    (tmp_path / "bad.den").write_bytes(b"\x02\x00" + bytes(100))
    (tmp_path / "notes.xyz").write_text("not a volume")
    for name, match in [("cut.nii", r"cut\.nii: truncated"), ("bad.den", r"bad\.den: not a VolPack \.den"),
                        ("notes.xyz", r"notes\.xyz: unknown volume format"), ("gone.nrrd", r"gone\.nrrd: no such")]:
        with pytest.raises(RuntimeError, match=match):
            bpy.ops.hybrid_shearwarp.import_volume(filepath=str(tmp_path / name), output_folder=str(tmp_path))
    good = write_den(tmp_path / "good.den", np.ones((2, 2, 2), np.uint8))
    with pytest.raises(RuntimeError, match=r"cannot write volume files into '.*good\.den'.*choose another folder"):
        bpy.ops.hybrid_shearwarp.import_volume(filepath=str(good), output_folder=str(good))
    assert not list(bpy.data.objects) and not list(bpy.data.volumes)
    assert not list(tmp_path.glob("*.vdb")) and not list(tmp_path.glob(".*"))


def test_volumes_over_the_limit_suggest_downsampling(empty_blender, tmp_path):
    huge = tmp_path / "stack.raw"
    with open(huge, "wb") as f:
        f.truncate(2048 * 1216 * 409)  # sparse: 1 GB of voxels that take no disk space
    with pytest.raises(RuntimeError, match=r"stack\.raw: 2048x1216x409 voxels .* downsample=2 \(1024x608x204"):
        bpy.ops.hybrid_shearwarp.import_volume(filepath=str(huge), file_format="RAW", raw_shape=(2048, 1216, 409),
                                               raw_dtype="uint8")
    path = write_den(tmp_path / "big.den", np.arange(16**3).reshape(16, 16, 16).astype(np.uint8))
    with pytest.raises(RuntimeError, match=r"big\.den: 16x16x16 voxels .* with downsample=2 \(8x8x8"):
        bpy.ops.hybrid_shearwarp.import_volume(filepath=str(path), max_voxels=1000)
    obj = _import(path, tmp_path, max_voxels=1000, downsample=2)
    _assert_round_trip(obj, *read_volume_arrays(path, scale=0.001, downsample=2))


def test_imported_phantom_renders_visibly_through_the_engine(empty_blender, tmp_path):
    affine = np.diag([2.0, 2.0, 2.5, 1.0])
    affine[:3, 3] = (-60.0, -60.0, -50.0)  # the head is centred near the origin
    nib.save(nib.Nifti1Image(head_phantom_array((48, 48, 40)).transpose(2, 1, 0), affine), tmp_path / "head.nii")
    obj = _import(tmp_path / "head.nii", tmp_path)
    assert obj.hybrid_shearwarp.volume.transfer_preset == "CT_BONE"
    scene = empty_blender
    scene.render.engine = "HYBRID_SHEARWARP"
    scene.render.resolution_x = scene.render.resolution_y = 32
    scene.render.film_transparent = True
    camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    camera.location = (0.0, -0.6, 0.0)
    camera.rotation_euler = (math.pi / 2, 0.0, 0.0)  # looking along +y at the face
    scene.collection.objects.link(camera)
    scene.camera = camera
    pixels = file_pixels(render_still(scene, tmp_path / "head.exr"))
    assert pixels[16, 16, 3] > 0.9 and pixels[0, 0, 3] == 0.0
    assert pixels[16, 16, :3].min() > 0.2  # lit bone


def test_arrays_made_in_code_take_a_preset_or_custom_points(empty_blender, tmp_path):
    data = np.arange(24, dtype=np.float32).reshape(2, 3, 4)
    custom = hsw.TransferFunction([(0.0, 1.0, 0.5, 0.0, 0.0), (23.0, 0.2, 0.4, 1.0, 0.8)])
    for transfer, preset in [(custom, "CUSTOM"), (hsw.TransferFunction.volpack_brain(), "VOLPACK_BRAIN"),
                             ("MR", "MR"), (None, "FIT")]:
        imported = importer.create_volume_object(data, np.eye(4), "made", directory=str(tmp_path),
                                                 transfer=transfer)
        assert imported.transfer_preset == preset
    obj = bpy.data.objects["made"]
    settings = obj.hybrid_shearwarp.volume
    rendered = transfer_from_settings(settings, VolumeFacts((0.0, 23.0)), obj.name)
    np.testing.assert_allclose(rendered.points, custom.points, rtol=1e-7)  # Blender keeps float32
    with pytest.raises(ValueError, match="only the add-on's presets carry a gradient-opacity table"):
        importer.set_transfer(settings, hsw.TransferFunction(custom.points, gradient_opacity=[(0, 0), (5, 1)]))


def test_import_entry_in_the_file_import_menu(addon):
    def entries():
        return bpy.types.TOPBAR_MT_file_import._dyn_ui_initialize()

    assert entries().count(draw_import_menu) == 1
    addon.unregister()
    try:
        assert draw_import_menu not in entries()
    finally:
        addon.register()
    assert entries().count(draw_import_menu) == 1
