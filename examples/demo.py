"""The README demo: a procedural CT head phantom with props inside, built as a Blender scene in code and rendered
through the Hybrid Shear-Warp render engine.

    python examples/demo.py --output demo.png [--size 640 480] [--orthographic] [--blend demo.blend] [--antialiasing N]
    blender -b --python-exit-code 1 -P examples/demo.py -- --output demo.png [...]

The first runs on the ``bpy`` module (``pip install ".[blender]"``), the second in Blender with the extension
enabled. Two perpendicular translucent planes cross the head, an opaque implant sits behind the skull, a
translucent glass sphere floats half outside it and a probe pierces it: everything is composited at its exact
depth inside the volume. The phantom's VDB file goes beside the ``--blend`` file when one is saved, else into a
temporary folder for the run.

The scene is described with the package's API objects (``hsw.Volume``, ``hsw.Mesh``, ``hsw.Camera``...) in
millimetres and turned into Blender objects in metres by the helpers below, which ``blender_paper_figures.py``
shares.
"""

from __future__ import annotations

import argparse
import importlib
import math
import pkgutil
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType
from typing import Any

import bpy
import numpy as np
from mathutils import Matrix, Vector

ADDON = "hybrid_shearwarp"


def addon_package() -> ModuleType:
    """The add-on, registered and importable as ``hybrid_shearwarp``: the extension that Blender has enabled
    (``blender -b -P``), else the package installed in this Python (with the ``bpy`` module)."""
    enabled = [name for name in bpy.context.preferences.addons.keys() if name.rsplit(".", 1)[-1] == ADDON]
    if not enabled:
        try:
            import hybrid_shearwarp
        except ImportError:
            raise SystemExit(f"{ADDON} is neither installed in this Python nor enabled in Blender: "
                             "pip install '.[blender]', or install the extension (see the README)") from None
        hybrid_shearwarp.register()
        return hybrid_shearwarp
    package = importlib.import_module(enabled[0])
    if package.__name__ != ADDON:  # an extension, e.g. bl_ext.user_default.hybrid_shearwarp
        # Every module is loaded under the extension's name first, so that the alias never loads a second copy
        # of one (the compiled renderer cannot be loaded twice).
        for module in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
            importlib.import_module(module.name)
        for name, module in list(sys.modules.items()):
            if name == package.__name__ or name.startswith(package.__name__ + "."):
                sys.modules[ADDON + name[len(package.__name__):]] = module
    return package


hsw = addon_package()
from hybrid_shearwarp.blender.importer import create_volume_object  # noqa: E402
from hybrid_shearwarp.blender.pipeline import last_timings  # noqa: E402
from hybrid_shearwarp.core import shapes  # noqa: E402
from hybrid_shearwarp.core.phantom import head_phantom  # noqa: E402

MM = 0.001  # the scenes are described in millimetres; Blender units are metres, as the importer makes them
BACKGROUND = (0.02, 0.02, 0.025)
FILE_FORMATS = {".png": "PNG", ".exr": "OPEN_EXR", ".tif": "TIFF", ".tiff": "TIFF"}


def demo_scene() -> hsw.Scene:
    volume = head_phantom((128, 128, 112), spacing=(1.6, 1.6, 1.85))  # millimetres, centred at the origin
    transfer = hsw.TransferFunction(
        # Faint skin and soft tissue, a translucent ivory skull: the implant and the probe show through it.
        [(-500, 0.95, 0.6, 0.5, 0.0), (-300, 0.95, 0.65, 0.55, 0.006), (150, 0.95, 0.7, 0.6, 0.006),
         (350, 0.85, 0.78, 0.65, 0.06), (1500, 0.9, 0.85, 0.75, 0.3)]
    )
    props = [
        shapes.quad((0, 0, 0), (120, 0, 0), (0, 0, 110), (0.2, 0.55, 1.0, 0.35), name="coronal plane"),
        shapes.quad((0, 0, 0), (0, 120, 0), (0, 0, 110), (1.0, 0.55, 0.15, 0.35), name="sagittal plane"),
        shapes.uv_sphere((35, -30, 40), 22, (0.9, 0.15, 0.1, 1.0), segments=32, rings=16, name="implant"),
        shapes.uv_sphere((-60, -70, 45), 30, (0.6, 1.0, 0.7, 0.3), segments=32, rings=16, name="glass"),
        shapes.cylinder((90, -90, -60), (-70, 60, 70), 4, (0.8, 0.8, 0.85, 1.0), name="probe"),
    ]
    lights = [hsw.Light((0.5, -1.0, 0.8), intensity=0.9), hsw.Light((-1.0, 0.3, 0.2), intensity=0.3)]
    return hsw.Scene(volume=volume, transfer=transfer, meshes=props, lights=lights)


def demo_camera(width: int, height: int, orthographic: bool) -> hsw.Camera:
    eye, target = (330.0, -420.0, 170.0), (0.0, 0.0, 0.0)
    if orthographic:
        return hsw.Camera.look_at(eye, target, width=width, height=height, ortho_scale=330)
    return hsw.Camera.look_at(eye, target, width=width, height=height, fov_degrees=36)


# ------------------------------------------------------------------- Blender scenes from the API's objects


def script_arguments() -> list[str]:
    """The script's own arguments: those after '--' (``blender -b -P script.py -- ...``), else all of them
    (``python script.py ...``); none when the Blender binary runs the script without '--'."""
    if "--" in sys.argv:
        return sys.argv[sys.argv.index("--") + 1:]
    return [] if bpy.app.binary_path else sys.argv[1:]


def new_file(blend: Path | None, scratch: str) -> str:
    """Start an empty Blender file. Returns the folder for its VDB files: beside the .blend to be saved as
    ``blend``, else ``scratch``."""
    bpy.ops.wm.read_homefile(use_empty=True)
    return str(blend.resolve().parent) if blend is not None else scratch


def save_file(blend: Path) -> None:
    """Save the file as ``blend``, with the paths of its VDB files relative to it."""
    blend = blend.resolve()
    for volume in bpy.data.volumes:
        volume.filepath = bpy.path.relpath(volume.filepath, start=str(blend.parent))
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))


def new_scene(name: str, camera: hsw.Camera, background: tuple[float, float, float],
              scene: Any = None) -> Any:
    """A scene (new, or ``scene`` renamed) rendered by the engine through ``camera`` over an opaque world of
    colour ``background``, saved without a view transform (sRGB, as ``core.imageio.save_image`` does)."""
    scene = scene or bpy.data.scenes.new(name)
    scene.name = name
    render = scene.render
    render.engine = "HYBRID_SHEARWARP"
    render.resolution_x, render.resolution_y, render.resolution_percentage = camera.width, camera.height, 100
    render.film_transparent = False
    render.use_file_extension = False
    render.image_settings.color_mode = "RGBA"
    scene.view_settings.view_transform = "Standard"
    world = bpy.data.worlds.new(name)
    world.color = background
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (*background, 1.0)
    scene.world = world
    scene.camera = _camera_object(scene.collection, camera)
    return scene


def _camera_object(collection: Any, camera: hsw.Camera) -> Any:
    """A Blender camera with the view and projection of ``camera`` (built in millimetres)."""
    data = bpy.data.cameras.new("Camera")
    # Blender's field of view and ortho scale span the larger image side, as Camera.look_at's do.
    larger = camera.projection[0, 0] if camera.width >= camera.height else camera.projection[1, 1]
    if camera.is_perspective:
        data.type, data.angle = "PERSP", 2 * math.atan(1 / larger)
    else:
        data.type, data.ortho_scale = "ORTHO", 2 / larger * MM
    to_world = np.linalg.inv(camera.world_to_camera)
    to_world[:3, 3] *= MM
    distance = float(np.linalg.norm(to_world[:3, 3]))
    data.clip_start, data.clip_end = distance / 1000, distance * 10
    obj = bpy.data.objects.new("Camera", data)
    obj.matrix_world = Matrix(to_world.tolist())
    collection.objects.link(obj)
    return obj


def add_api_scene(scene: Any, api_scene: hsw.Scene, volume_name: str, directory: str,
                  volume_object: Any = None) -> Any:
    """Blender objects for an ``hsw.Scene`` (millimetres): its volume through the importer's VDB writer (or
    ``volume_object``, already made, linked in), lit meshes, suns, cutting-plane objects. Returns the volume's
    object."""
    collection = scene.collection
    if volume_object is None:
        volume_object = create_volume_object(
            np.asarray(api_scene.volume.data), np.diag([MM, MM, MM, 1.0]) @ api_scene.volume.index_to_world,
            volume_name, collection, directory=directory, overwrite=True, transfer=api_scene.transfer,
        ).object
        volume_object.hybrid_shearwarp.volume.shading = api_scene.shading
    else:
        collection.objects.link(volume_object)
    for mesh in api_scene.meshes:
        add_mesh(collection, mesh)
    for number, light in enumerate(api_scene.lights):
        add_sun(collection, light, f"Sun {number + 1}")
    for plane in api_scene.cutting_planes:
        add_cutting_plane(collection, plane, 1.1 * max(api_scene.volume.shape))
    return volume_object


def _material(rgba: tuple[float, ...]) -> Any:
    """A Principled material of this straight colour and alpha (the engine's flat colour), shared."""
    name = "Prop " + " ".join(f"{c:.3f}" for c in rgba)
    material = bpy.data.materials.get(name)
    if material is None:
        material = bpy.data.materials.new(name)
        shader = material.node_tree.nodes["Principled BSDF"]
        shader.inputs["Base Color"].default_value = (*rgba[:3], 1.0)
        shader.inputs["Alpha"].default_value = rgba[3]
        material.diffuse_color = rgba
    return material


def add_mesh(collection: Any, mesh: hsw.Mesh) -> Any:
    """A mesh object of a lit ``hsw.Mesh`` (millimetres): one material per distinct colour, smooth shading
    where the mesh has normals."""
    data = bpy.data.meshes.new(mesh.name)
    data.from_pydata((mesh.vertices * MM).tolist(), [], mesh.triangles.tolist())
    colors = mesh.colors[mesh.triangles].mean(axis=1) if mesh.per_vertex_colors else mesh.colors
    palette, index = np.unique(colors, axis=0, return_inverse=True)
    for rgba in palette:
        data.materials.append(_material(tuple(float(c) for c in rgba)))
    data.polygons.foreach_set("material_index", index.astype(np.int32).ravel())
    if mesh.normals is not None:
        data.shade_smooth()
    data.update()
    obj = bpy.data.objects.new(mesh.name, data)
    collection.objects.link(obj)
    return obj


def add_sun(collection: Any, light: hsw.Light, name: str) -> Any:
    """A Sun shining from ``light.to_light`` (its +Z axis) with Strength = intensity."""
    data = bpy.data.lights.new(name, "SUN")
    data.energy, data.color = light.intensity, light.color
    obj = bpy.data.objects.new(name, data)
    obj.rotation_euler = Vector(light.to_light).to_track_quat("Z", "Y").to_euler()
    collection.objects.link(obj)
    return obj


def add_cutting_plane(collection: Any, plane: hsw.CuttingPlane, size: float) -> Any:
    """A square plane object of side ``size`` (mm) flagged as the add-on's cutting plane (origin = point, local
    Z = normal), showing its section when ``plane.show``."""
    half = size / 2 * MM
    data = bpy.data.meshes.new("Cutting Plane")
    data.from_pydata([(-half, -half, 0), (half, -half, 0), (half, half, 0), (-half, half, 0)], [], [(0, 1, 2, 3)])
    obj = bpy.data.objects.new("Cutting Plane", data)
    obj.location = Vector(plane.point) * MM
    obj.rotation_euler = Vector(plane.normal).to_track_quat("Z", "Y").to_euler()
    settings = obj.hybrid_shearwarp
    settings.is_cutting_plane, settings.show_cutting_plane = True, plane.show
    collection.objects.link(obj)
    return obj


def render_still(scene: Any, path: Path) -> tuple[float, float]:
    """Render ``scene`` through the engine into ``path`` (.png, .exr or .tif). Returns the seconds end to end
    and of those in the native renderer."""
    path = path.resolve()
    if path.suffix.lower() not in FILE_FORMATS:
        raise SystemExit(f"{path}: choose an image file ending in {', '.join(FILE_FORMATS)}")
    path.parent.mkdir(parents=True, exist_ok=True)
    scene.render.image_settings.file_format = FILE_FORMATS[path.suffix.lower()]
    scene.render.filepath = str(path)
    start = time.perf_counter()
    bpy.ops.render.render(write_still=True, scene=scene.name)
    return time.perf_counter() - start, last_timings["render"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", type=Path, default=Path("demo.png"))
    parser.add_argument("--size", type=int, nargs=2, default=(640, 480), metavar=("WIDTH", "HEIGHT"))
    parser.add_argument("--orthographic", action="store_true")
    parser.add_argument("--blend", type=Path, help="also save the scene as this .blend file (the VDB beside it)")
    parser.add_argument("--antialiasing", type=int, help="samples per pixel along each axis (default: the add-on's)")
    args = parser.parse_args(script_arguments())
    width, height = args.size
    with tempfile.TemporaryDirectory(prefix="hybrid_shearwarp_demo_") as scratch:
        directory = new_file(args.blend, scratch)
        scene = new_scene("Demo", demo_camera(width, height, args.orthographic), BACKGROUND, bpy.context.scene)
        add_api_scene(scene, demo_scene(), "phantom", directory)
        if args.antialiasing is not None:
            scene.hybrid_shearwarp.antialiasing = args.antialiasing
        (first, first_native), (again, again_native) = (render_still(scene, args.output) for _ in range(2))
        if args.blend:
            save_file(args.blend)
    print(f"wrote {args.output} ({width}x{height}): first render {first * 1000:.0f} ms end to end (renderer "
          f"{first_native * 1000:.0f} ms, with classification), next {again * 1000:.0f} ms (renderer "
          f"{again_native * 1000:.0f} ms)")


if __name__ == "__main__":
    main()
