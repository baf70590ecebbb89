"""Bad scenes fail with a message naming the object and the problem: from the engine (``render.render``
raises RuntimeError and writes no file, never a black image, never a crash) and from the operator."""

from __future__ import annotations

import bpy
import numpy as np
import pytest

from addon_helpers import render_still


def _both_fail(tmp_path, match: str) -> None:
    """The engine (saving EXR, the output that crashes Blender when a result is missing) and the operator."""
    scene = bpy.context.scene
    with pytest.raises(RuntimeError, match=match):
        render_still(scene, tmp_path / "failed.exr")
    assert not (tmp_path / "failed.exr").exists()
    with pytest.raises(RuntimeError, match=match):
        bpy.ops.hybrid_shearwarp.render_image()


def test_no_camera(demo, tmp_path):
    bpy.data.objects.remove(demo.camera)
    with pytest.raises(RuntimeError, match="no camera"):
        bpy.ops.render.render(write_still=True)  # Blender refuses before the engine runs
    with pytest.raises(RuntimeError, match="Scene 'Scene' has no camera"):
        bpy.ops.hybrid_shearwarp.render_image()


def test_volume_file_missing(demo, tmp_path):
    demo.volume.data.filepath = str(tmp_path / "missing.vdb")
    _both_fail(tmp_path, r"Volume object 'Blob': cannot load '.*missing\.vdb': .*not found")


def _new_vdb(demo, tmp_path) -> str:
    """A fresh file for the demo volume: Blender keeps the grid list of a file it has loaded."""
    path = str(tmp_path / "replaced.vdb")
    demo.volume.data.filepath = path
    return path


def _write_vector_grid(blender_scene, path: str) -> None:
    vdb = blender_scene.openvdb_module()
    grid = vdb.Vec3SGrid()
    grid.copyFromArray(np.ones((4, 4, 4, 3), np.float32))
    grid.name = "velocity"
    vdb.write(path, grids=[grid])
    del grid


def test_volume_with_only_a_vector_grid(demo, blender_scene, tmp_path):
    _write_vector_grid(blender_scene, _new_vdb(demo, tmp_path))
    _both_fail(tmp_path, r"'Blob' has no scalar grid to render \(grids: velocity \(vector_float\)\)")
    demo.volume.hybrid_shearwarp.volume.grid_name = "velocity"
    _both_fail(tmp_path, "Volume object 'Blob': grid 'velocity' holds vector_float values; only scalar grids")


def test_volume_grid_name_not_found(demo, tmp_path):
    demo.volume.hybrid_shearwarp.volume.grid_name = "temperature"
    _both_fail(tmp_path, r"Volume object 'Blob' has no grid 'temperature' \(grids: density \(float\)\)")


def test_volume_filled_with_nan(demo, blender_scene, tmp_path):
    vdb = blender_scene.openvdb_module()
    grid = vdb.FloatGrid()
    grid.name = "density"
    grid.fill((0, 0, 0), (5, 4, 3), float("nan"), active=True)  # copyFromArray would drop NaN voxels
    vdb.write(_new_vdb(demo, tmp_path), grids=[grid])
    del grid
    _both_fail(tmp_path, "Volume object 'Blob': grid 'density' contains NaN or infinite values")


def test_camera_with_zero_scale(demo, tmp_path):
    demo.camera.scale = (1.0, 1.0, 0.0)
    _both_fail(tmp_path, "Camera 'Camera': its transform cannot be inverted")


def test_empty_render_border(demo, tmp_path):
    render = demo.scene.render
    render.use_border = True
    render.border_min_x = render.border_max_x = 0.5
    with pytest.raises(RuntimeError, match="the render border is empty"):
        bpy.ops.hybrid_shearwarp.render_image()


def test_resolution_beyond_the_renderer(demo, tmp_path):
    demo.scene.render.resolution_x, demo.scene.render.resolution_percentage = 20000, 100
    _both_fail(tmp_path, r"Scene 'Scene': Camera image size must be .* got 20000x48; lower the resolution")


def test_more_triangles_than_the_renderer_takes(demo, tmp_path, monkeypatch):
    from hybrid_shearwarp.core.scene import Mesh

    monkeypatch.setattr(Mesh, "MAX_TRIANGLES", 100)  # the demo's sphere has more; the real limit is 50 million
    _both_fail(tmp_path, r"Scene 'Scene': the visible meshes together: Mesh 'lit surfaces': \d+ triangles exceeds the "
                         r"limit of 100; hide some")


def test_empty_grid_renders_the_rest_with_a_warning(demo, blender_scene, tmp_path):
    blender_scene.write_vdb(_new_vdb(demo, tmp_path), np.zeros((4, 4, 4), np.float32))
    assert bpy.ops.hybrid_shearwarp.render_image() == {"FINISHED"}
    render_still(demo.scene, tmp_path / "still.exr")
    assert (tmp_path / "still.exr").exists()


def test_gradient_ramp_with_equal_ends(demo, tmp_path):
    settings = demo.volume.hybrid_shearwarp.volume
    settings.use_gradient_opacity, settings.gradient_low, settings.gradient_high = True, 0.05, 0.05
    # The settings are float32: the message shows what was typed, not 0.05000000074505806.
    _both_fail(tmp_path, r"Volume object 'Blob': .*the gradient ramp needs low < high, got 0\.05 and 0\.05$")
