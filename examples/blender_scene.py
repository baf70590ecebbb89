"""A small Blender scene for the Hybrid Shear-Warp engine, built from Python (used by the add-on tests and the
Cycles benchmark): a VDB density blob written with OpenVDB, a translucent blue plane through it, an opaque red
sphere in front, a sun and a perspective camera.

    import bpy, blender_scene
    blender_scene.build_demo_scene("/tmp/demo", width=256, height=256)
    bpy.ops.render.render(write_still=True)

Needs the add-on registered (``hybrid_shearwarp.register()``) to select its engine.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any

import bpy
import numpy as np
from mathutils import Vector

VOLUME_SHAPE = (40, 32, 24)  # voxels along x, y, z
VOLUME_VOXEL_SIZE = 0.06
SPHERE_CENTRE = (0.35, -1.6, 0.25)
SPHERE_RADIUS = 0.3
PLANE_SIZE = 3.6  # the plane y = 0 spans +-1.8 in x and z, wider than the blob (+-1.2 x +-0.96 x +-0.72)
PLANE_COLOR = (0.1, 0.3, 1.0, 1.0)
PLANE_ALPHA = 0.5
SPHERE_COLOR = (1.0, 0.05, 0.02, 1.0)


@dataclass
class DemoScene:
    scene: Any
    volume: Any
    plane: Any
    sphere: Any
    sun: Any
    camera: Any
    vdb_path: str


def openvdb_module() -> Any:
    try:
        import openvdb
    except ImportError:
        bpy.utils.expose_bundled_modules()
        import openvdb
    return openvdb


def blob_density(shape: tuple[int, int, int] = VOLUME_SHAPE) -> np.ndarray:
    """A smooth density blob in [0, 1], as an OpenVDB-ordered array [x][y][z]."""
    axes = [np.linspace(-1.0, 1.0, n, dtype=np.float32) for n in shape]
    x, y, z = np.meshgrid(*axes, indexing="ij")
    radius = np.sqrt(x * x + y * y + z * z)
    return np.clip(1.2 - radius * 1.4, 0.0, 1.0).astype(np.float32)


def write_vdb(path: str, values_xyz: np.ndarray, voxel_size: float = VOLUME_VOXEL_SIZE,
              grid_name: str = "density", grid_class: str = "FloatGrid") -> None:
    """Write one grid centred on the origin: voxel (i, j, k) at ((i, j, k) - (shape - 1) / 2) * voxel_size."""
    vdb = openvdb_module()
    grid = getattr(vdb, grid_class)()
    grid.copyFromArray(values_xyz)
    grid.name = grid_name
    centre = (np.array(values_xyz.shape[:3]) - 1) / 2 * voxel_size
    transform = vdb.createLinearTransform(voxelSize=voxel_size)
    transform.postTranslate(tuple(-centre))
    grid.transform = transform
    vdb.write(path, grids=[grid])
    del grid


def _material(name: str, color: tuple[float, ...], alpha: float = 1.0) -> Any:
    material = bpy.data.materials.new(name)
    shader = material.node_tree.nodes["Principled BSDF"]
    shader.inputs["Base Color"].default_value = color
    shader.inputs["Alpha"].default_value = alpha
    material.diffuse_color = (*color[:3], alpha)
    return material


def _mesh_object(name: str, build: Any, material: Any, location: tuple[float, ...]) -> Any:
    import bmesh  # exists only once bpy is imported

    mesh = bpy.data.meshes.new(name)
    bm = bmesh.new()
    build(bm)
    bm.to_mesh(mesh)
    bm.free()
    for polygon in mesh.polygons:
        polygon.use_smooth = True
    mesh.materials.append(material)
    obj = bpy.data.objects.new(name, mesh)
    obj.location = location
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _look_at(obj: Any, target: tuple[float, float, float]) -> None:
    direction = Vector(target) - obj.location
    obj.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()


def build_demo_scene(folder: str, width: int = 64, height: int = 48,
                     engine: str = "HYBRID_SHEARWARP") -> DemoScene:
    """Reset Blender to an empty file and build the demo scene, its VDB written into ``folder``."""
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    scene.render.engine = engine
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = True

    vdb_path = os.path.join(folder, "blob.vdb")
    write_vdb(vdb_path, blob_density())
    volume_data = bpy.data.volumes.new("Blob")
    volume_data.filepath = vdb_path
    volume_material = bpy.data.materials.new("Blob Volume")  # Cycles'; ours reads it with From Material
    volume_material.node_tree.nodes.remove(volume_material.node_tree.nodes["Principled BSDF"])
    principled_volume = volume_material.node_tree.nodes.new("ShaderNodeVolumePrincipled")
    output = volume_material.node_tree.get_output_node("ALL")
    volume_material.node_tree.links.new(principled_volume.outputs[0], output.inputs["Volume"])
    volume_data.materials.append(volume_material)
    volume = bpy.data.objects.new("Blob", volume_data)
    scene.collection.objects.link(volume)

    import bmesh

    plane = _mesh_object(
        "Plane", lambda bm: bmesh.ops.create_grid(bm, x_segments=1, y_segments=1, size=PLANE_SIZE / 2),
        _material("Plane Glass", PLANE_COLOR, PLANE_ALPHA), (0.0, 0.0, 0.0))
    plane.rotation_euler = (math.pi / 2, 0.0, 0.0)  # the grid lies in XY; stand it up as the plane y = 0
    sphere = _mesh_object(
        "Sphere",
        lambda bm: bmesh.ops.create_uvsphere(bm, u_segments=32, v_segments=16, radius=SPHERE_RADIUS),
        _material("Sphere Red", SPHERE_COLOR), SPHERE_CENTRE)

    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.data.energy = 2.0
    sun.rotation_euler = (math.radians(50), 0.0, math.radians(-30))
    scene.collection.objects.link(sun)

    camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    camera.location = (0.6, -6.0, 1.2)
    camera.data.lens = 40.0
    _look_at(camera, (0.0, 0.0, 0.0))
    scene.collection.objects.link(camera)
    scene.camera = camera
    bpy.context.view_layer.update()  # world matrices, for pixel_of before any render
    return DemoScene(scene, volume, plane, sphere, sun, camera, vdb_path)


def pixel_of(scene: Any, camera: Any, point: tuple[float, float, float]) -> tuple[int, int]:
    """(column, row from the top) of the pixel that ``point`` projects to."""
    from bpy_extras.object_utils import world_to_camera_view

    ndc = world_to_camera_view(scene, camera, Vector(point))
    width = scene.render.resolution_x * scene.render.resolution_percentage // 100
    height = scene.render.resolution_y * scene.render.resolution_percentage // 100
    return int(ndc.x * width), int((1.0 - ndc.y) * height)
