"""Evaluated depsgraph -> ``hsw.Scene`` + ``hsw.Camera`` + render settings.

What is exported:
- every visible mesh-like object (meshes, curves, text, metaballs, surfaces, geometry-nodes output, collection
  and geometry-nodes instances, each with its instance matrix) as world-space triangles with per-triangle
  material colours and corner normals (see ``meshes`` and ``materials``);
- the first Volume object by name (Volume objects, and volumes made by geometry nodes), with its settings; the
  others are skipped with a warning until multi-volume rendering exists;
- objects flagged as cutting planes, as ``hsw.CuttingPlane`` through the origin with the local Z axis as
  normal; the flagged objects themselves are not drawn;
- lights as directional lights. A Sun shines from its +Z axis with intensity = Strength (irradiance, W/m^2).
  Point, Spot and Area lights are approximated by a directional light from the light's position towards the
  centre of the scene's bounding box, with the irradiance they give there: Power / (4 pi d^2) for point and
  spot lights, Power / (pi d^2) for area lights (on their axis). Without any light the renderer lights the
  scene from the camera;
- the scene camera through ``calc_matrix_camera`` (sensor fit, shift, ortho scale, clip start and end,
  resolution percentage, pixel aspect) cropped to the render border;
- the world colour as an opaque background, unless Film > Transparent.

In a viewport depsgraph (the render-image operator) objects hidden from renders are skipped as well, in instanced
collections too. The viewport's depsgraph is all that operator has: objects hidden in the viewport (the eye or the
monitor icon, on them or their collection) are missing from it, and modifiers take their viewport settings; F12
renders what renders.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from ..core.linalg import determinant3, inverse_transpose3
from ..core.scene import Camera, CuttingPlane, Light, Scene, TransferFunction, Volume, crop_projection
from .errors import SceneError
from .materials import is_holdout, world_color
from .meshes import MeshCollector, TriangleMesh, triangulate, with_attributes
from .transfer import transfer_from_settings
from .volumes import dense_grid_of, volume_facts


@dataclass(frozen=True)
class FrameLayout:
    """Where the rendered region (the render border, or the whole frame) sits in the output frame.

    ``x``/``y`` are the region's top-left pixel in the frame, rows counted from the top as in our images.
    """

    frame_width: int
    frame_height: int
    x: int
    y: int
    width: int
    height: int
    crop: bool

    @classmethod
    def from_render_settings(cls, render: Any) -> FrameLayout:
        frame_width = render.resolution_x * render.resolution_percentage // 100
        frame_height = render.resolution_y * render.resolution_percentage // 100
        if frame_width < 1 or frame_height < 1:
            raise SceneError(f"the render resolution is empty ({frame_width}x{frame_height} pixels)")
        if not render.use_border:
            return cls(frame_width, frame_height, 0, 0, frame_width, frame_height, False)
        # Blender truncates the border's fractions to pixels the same way.
        x0, x1 = int(render.border_min_x * frame_width), int(render.border_max_x * frame_width)
        y0, y1 = int(render.border_min_y * frame_height), int(render.border_max_y * frame_height)
        if x1 <= x0 or y1 <= y0:
            raise SceneError("the render border is empty: widen it or turn it off")
        return cls(frame_width, frame_height, x0, frame_height - y1, x1 - x0, y1 - y0,
                   render.use_crop_to_border)

    def output_image(self, region: np.ndarray) -> np.ndarray:
        """The region as the saved image would be: cropped, or pasted into a transparent full frame."""
        if self.crop or (self.width, self.height) == (self.frame_width, self.frame_height):
            return region
        frame = np.zeros((self.frame_height, self.frame_width, 4), np.float32)
        frame[self.y:self.y + self.height, self.x:self.x + self.width] = region
        return frame


@dataclass
class ExportedScene:
    scene: Scene
    camera: Camera
    settings: dict[str, Any]  # keyword settings of hsw.render
    layout: FrameLayout
    background: tuple[float, float, float] | None  # opaque colour composited under; None = transparent film
    volume_object: str | None = None
    warnings: list[str] = field(default_factory=list)

    def composite(self, image: np.ndarray, holdout: np.ndarray | None = None) -> np.ndarray:
        """The renderer's premultiplied image over the background, which does not show where holdouts are seen
        (``holdout``: their coverage, see ``render_passes``): there the image stays transparent, as in Cycles."""
        if self.background is None:
            return image
        # Channel by channel, each a single pass over the frame: broadcasting the (h, w, 1) uncovered part over the
        # channels ran numpy's inner loop once per pixel, 7-8 ms for 640x480 against 2.6 ms (the same values).
        pixels = image.reshape(-1, 4)
        uncovered = 1.0 - pixels[:, 3]
        if holdout is not None:
            uncovered = np.clip(uncovered - holdout.reshape(-1), 0.0, 1.0)
        out = np.empty_like(pixels)
        for channel, value in enumerate(np.asarray(self.background, np.float32)):
            np.multiply(uncovered, value, out=out[:, channel])
            out[:, channel] += pixels[:, channel]
        out[:, 3] = 1.0 if holdout is None else 1.0 - holdout.reshape(-1)
        return out.reshape(image.shape)


class Eye(NamedTuple):
    """One view of a stereoscopic or multi-view render, as Blender places it (``RenderEngine.camera_model_matrix``
    and ``camera_shift_x`` for the view): the camera object the view looks through, where that view's eye is,
    and its horizontal lens shift (the camera's own shift plus the view's convergence shift)."""

    camera_object: Any
    matrix_world: Any  # mathutils.Matrix, 4x4
    shift_x: float


def export_scene(depsgraph: Any, camera_object: Any = None) -> ExportedScene:
    """Export what ``depsgraph`` shows through ``camera_object`` (default: the scene camera).

    Raises ``SceneError`` with a message naming the object and the problem.
    """
    scene = depsgraph.scene
    render = scene.render
    camera_object = camera_object or depsgraph.scene_eval.camera
    if camera_object is None:
        raise SceneError(f"Scene '{scene.name}' has no camera")
    layout = FrameLayout.from_render_settings(render)
    camera = export_camera(depsgraph, camera_object, layout)
    hidden = _render_hidden_test(scene) if depsgraph.mode == "VIEWPORT" else (lambda instance: False)
    collector = MeshCollector()
    # Objects held out (Object Properties > Visibility > Holdout, a collection set to Holdout in the view layer, or
    # Holdout shaders for all of their materials): mattes, whose colours are not read.
    holdouts = MeshCollector()
    geometry: dict[int, TriangleMesh] = {}  # per mesh datablock
    triangulated: dict[tuple[int, tuple[str, ...], tuple[str, ...]], TriangleMesh] = {}  # and what is read of it
    # Per use of a triangulation (by an object, with its materials): the materials and the instances' matrices.
    uses: dict[tuple[Any, str, tuple[int, ...]], tuple[list[Any], list[np.ndarray]]] = {}
    volume_names: list[str] = []
    planes: dict[tuple[float, ...], CuttingPlane] = {}
    lights: list[_LightSource] = []
    for instance in _visible_instances(depsgraph, hidden):
        obj = instance.object
        # Settings and names come from the original object: for geometry-nodes output and instances, the
        # object that produced the geometry or is instanced.
        owner = obj.original
        role = _role(instance)
        matrix_world = np.array(instance.matrix_world)
        if role == "LIGHT":
            light = obj.data
            lights.append(_LightSource(owner.name, light.type, tuple(light.color), light.energy,
                                       matrix_world))
        elif role == "CUTTING_PLANE":
            # Curves and text reach the depsgraph twice (as themselves and as their mesh): one cut is enough.
            plane = _cutting_plane(owner.name, owner.hybrid_shearwarp, matrix_world)
            planes[plane.point + plane.normal] = plane
        elif role == "MESH":
            materials = _materials(obj)
            # Only the colour attributes and UV maps the object's materials read are read.
            key = (obj.data.as_pointer(), collector.color_attributes(materials), collector.uv_maps(materials))
            if key not in triangulated:
                if key[0] not in geometry:
                    geometry[key[0]] = triangulate(obj.data)
                triangulated[key] = with_attributes(obj.data, geometry[key[0]], key[1], key[2])
            # Held out by its settings (its opacity from its materials), or by Holdout shaders (wholly).
            held = "SHADERS" if materials and all(map(is_holdout, materials)) else (
                "OBJECT" if _held_out(instance, depsgraph) else "")
            # Instances of one mesh with one set of materials are filed together, after the walk.
            use = (key, owner.name, tuple(material.as_pointer() if material else 0 for material in materials), held)
            uses.setdefault(use, (materials, []))[1].append(matrix_world)
        elif role == "VOLUME":
            volume_names.append(owner.name)

    for (key, owner_name, _, held), (materials, matrices) in uses.items():
        target = holdouts if held else collector
        target.add(owner_name, triangulated[key], np.stack(matrices), [] if held == "SHADERS" else materials)
    warnings: list[str] = []
    volume = _export_volume(depsgraph, hidden, volume_names, warnings)
    bounds = _scene_bounds((collector, holdouts), volume.volume)
    # Lights at energy 0 stay (dark, as in Blender): the renderer's headlight is for scenes without light objects.
    directional = [light.directional(bounds, warnings) for light in lights]
    if volume.volume is None and collector.is_empty and holdouts.is_empty:
        warnings.append(f"Scene '{scene.name}': nothing to render (no visible meshes or volumes)")
    try:
        meshes = collector.meshes()
        for matte in holdouts.meshes():
            matte.holdout = True
            meshes.append(matte)
    except ValueError as exc:  # more triangles in all than a renderer mesh takes
        raise SceneError(f"Scene '{scene.name}': the visible meshes together: {exc}; hide some, or lower their "
                         "modifiers' render levels") from None
    warnings += collector.warnings
    return ExportedScene(
        scene=Scene(volume=volume.volume, transfer=volume.transfer, meshes=meshes, lights=directional,
                    cutting_planes=list(planes.values()), shading=volume.shading, volume_holdout=volume.holdout),
        camera=camera,
        settings=_render_settings(scene),
        layout=layout,
        background=None if render.film_transparent else world_color(scene.world),
        volume_object=volume.object_name,
        warnings=warnings,
    )


def export_camera(depsgraph: Any, camera_object: Any, layout: FrameLayout, eye: Eye | None = None) -> Camera:
    """The renderer's camera for ``camera_object`` (for one view of a stereoscopic render, ``eye.camera_object``,
    placed and shifted as ``eye`` says)."""
    camera = camera_object.evaluated_get(depsgraph)
    if camera.type == "CAMERA" and camera.data.type == "PANO":
        raise SceneError(f"Camera '{camera.name}': panoramic cameras are not supported")
    render = depsgraph.scene.render
    projection = np.array(camera.calc_matrix_camera(depsgraph, x=layout.frame_width, y=layout.frame_height,
                                                    scale_x=render.pixel_aspect_x, scale_y=render.pixel_aspect_y))
    if eye is not None and camera.type == "CAMERA":
        _shift_projection(projection, camera.data, eye.shift_x - camera.data.shift_x)
    try:
        # Blender's renderers ignore the camera object's scale (its axes are normalised first).
        world_to_camera = np.array((eye.matrix_world if eye else camera.matrix_world).normalized().inverted())
    except ValueError:  # "matrix does not have an inverse"
        raise SceneError(f"Camera '{camera.name}': its transform cannot be inverted (a scale of 0 on some axis, "
                         "on the camera or a parent); give it a non-zero scale") from None
    try:
        if (layout.width, layout.height) == (layout.frame_width, layout.frame_height):
            return Camera(world_to_camera, projection, layout.width, layout.height)
        # The border as a region of the frame (the full frame may be larger than the renderer takes).
        return Camera(world_to_camera, crop_projection(projection, layout.frame_width, layout.frame_height,
                                                       layout.x, layout.y, layout.width, layout.height),
                      layout.width, layout.height, frame=(layout.x, layout.y, layout.frame_width, layout.frame_height))
    except ValueError as exc:  # an image size beyond the renderer's
        raise SceneError(f"Scene '{depsgraph.scene.name}': {exc}; lower the resolution (or its %), or render the "
                         "frame in parts with the render border") from None


def _shift_projection(projection: np.ndarray, camera: Any, shift: float) -> None:
    """Adds ``shift`` to the horizontal lens shift that ``projection`` (from ``calc_matrix_camera``) was made with.

    Blender's view plane spans ``winx`` pixels horizontally, offset by ``shift * viewfac`` pixels, where ``viewfac``
    is the pixel count of the sensor's fitted side; the projection's first row then holds ``2 * viewfac / winx``
    times lens / sensor (perspective) or times 1 / ortho_scale (orthographic), and the offset enters it as
    ``2 * shift * viewfac / winx``: in the third column in perspective, negated in the fourth orthographically.
    """
    if camera.type == "ORTHO":
        projection[0, 3] -= shift * projection[0, 0] * camera.ortho_scale
    else:
        sensor = camera.sensor_height if camera.sensor_fit == "VERTICAL" else camera.sensor_width
        projection[0, 2] += shift * projection[0, 0] * sensor / camera.lens


def _render_settings(scene: Any) -> dict[str, Any]:
    settings = scene.hybrid_shearwarp
    return {
        # Blender's thread count honours its Auto/Fixed setting and the command line's --threads.
        "threads": settings.threads or scene.render.threads,
        "max_ray_opacity": settings.max_ray_opacity,
        "zlist_opacity_threshold": settings.zlist_opacity_threshold,
        "sampling_rate": None if settings.auto_sampling_rate else settings.sampling_rate,
        "antialiasing": settings.antialiasing,
    }


def _materials(obj: Any) -> list[Any]:
    """The material of each slot as the evaluated object renders it: the object's own for slots linked to the
    object, else the (evaluated) mesh's, which geometry nodes may have set."""
    mesh_materials = list(obj.data.materials)
    materials = []
    for index in range(max(len(obj.material_slots), len(mesh_materials))):
        slot = obj.material_slots[index] if index < len(obj.material_slots) else None
        if slot is not None and slot.link == "OBJECT":
            materials.append(slot.material)
        else:
            materials.append(mesh_materials[index] if index < len(mesh_materials) else None)
    return materials


def _role(instance: Any) -> str | None:
    """What a depsgraph object instance contributes: LIGHT, CUTTING_PLANE, MESH, VOLUME, or None."""
    obj = instance.object
    if obj.type == "LIGHT":
        return "LIGHT"
    settings = obj.original.hybrid_shearwarp
    if settings.is_cutting_plane and obj.original.type != "VOLUME":
        return "CUTTING_PLANE"
    # As in Cycles, an instancer's Camera visibility applies to what it instances.
    seen = obj.visible_camera and (not instance.is_instance or instance.parent.visible_camera)
    if obj.type in ("MESH", "VOLUME") and seen:
        return obj.type
    return None


def _held_out(instance: Any, depsgraph: Any) -> bool:
    """Whether an instance renders as a holdout by its object's settings or its collection's in the view layer: for
    an instance, its instancer's, as in Cycles."""
    source = instance.parent if instance.is_instance and instance.parent is not None else instance.object
    return bool(source.original.holdout_get(view_layer=depsgraph.view_layer))


def _visible_instances(depsgraph: Any, hidden: Callable[[Any], bool]) -> Iterator[Any]:
    """The depsgraph's object instances that render. Each is valid only until the iteration moves on."""
    for instance in depsgraph.object_instances:
        if (instance.is_instance or instance.show_self) and not hidden(instance):
            yield instance


class _ExportedVolume(NamedTuple):
    object_name: str | None = None
    volume: Volume | None = None
    transfer: TransferFunction | None = None
    shading: bool = True
    holdout: bool = False


def _export_volume(depsgraph: Any, hidden: Callable[[Any], bool], names: list[str],
                   warnings: list[str]) -> _ExportedVolume:
    """Read the first volume by name. Instances do not outlive the iteration that produced them, so the
    chosen one is found again by its rank among the volume instances."""
    if not names:
        return _ExportedVolume()
    name = min(names)
    if len(names) > 1:
        skipped = ", ".join(f"'{n}'" for n in sorted(names)[1:])
        warnings.append(f"only one volume is rendered: '{name}'; skipped {skipped}")
    rank = names.index(name)
    volume_instances = (i for i in _visible_instances(depsgraph, hidden) if _role(i) == "VOLUME")
    for index, instance in enumerate(volume_instances):
        if index == rank:
            exported = _read_volume(name, instance, warnings)
            return exported._replace(holdout=_held_out(instance, depsgraph))
    raise AssertionError("the depsgraph changed between two iterations")


def _read_volume(name: str, instance: Any, warnings: list[str]) -> _ExportedVolume:
    settings = instance.object.original.hybrid_shearwarp.volume
    grid_name, dense = dense_grid_of(instance.object, instance.is_instance, settings.grid_name, name)
    if dense is None:
        warnings.append(f"Volume object '{name}': grid '{grid_name}' is empty or absent at this frame;"
                        " rendered without it")
        return _ExportedVolume()
    matrix_world = np.array(instance.matrix_world)
    if not abs(determinant3(matrix_world)) > 1e-18:
        # Collapsed to a plane or a point (a scale keyed in from 0): nothing to see, as in Blender.
        warnings.append(f"Volume object '{name}': its scale is 0 along some axis (on it or a parent); rendered "
                        "without it")
        return _ExportedVolume()
    try:
        volume = dense.volume(matrix_world)
    except ValueError as exc:
        raise SceneError(f"Volume object '{name}': {exc}") from None
    flat = [axis for axis, n in zip("xyz", volume.shape, strict=True) if n == 1]
    if flat:
        warnings.append(f"Volume object '{name}': grid '{grid_name}' is one voxel thick along {' and '.join(flat)}"
                        " (its active voxels): a volume spans its voxel centres, so it has no depth there and"
                        " renders invisible")
    facts = volume_facts(instance.object, grid_name, dense, volume)
    return _ExportedVolume(name, volume, transfer_from_settings(settings, facts, name, warnings), settings.shading)


def _cutting_plane(name: str, settings: Any, matrix_world: np.ndarray) -> CuttingPlane:
    linear = matrix_world[:3, :3]
    # A zero scale leaves no normal; CuttingPlane rejects the zero vector with a message.
    normal = inverse_transpose3(linear)[:, 2] if abs(determinant3(linear)) > 1e-18 else np.zeros(3)
    if settings.flip_cutting_plane:
        normal = -normal
    try:
        return CuttingPlane(matrix_world[:3, 3], normal, show=settings.show_cutting_plane)
    except ValueError as exc:
        raise SceneError(f"Cutting plane '{name}': {exc} (is its scale zero?)") from None


def _scene_bounds(collectors: tuple[MeshCollector, ...], volume: Volume | None) -> tuple[np.ndarray, np.ndarray]:
    low = np.min([c.bounds_min for c in collectors], axis=0)
    high = np.max([c.bounds_max for c in collectors], axis=0)
    if volume is not None:
        nx, ny, nz = volume.shape
        corners = np.array([(i, j, k, 1.0) for i in (0, nx - 1) for j in (0, ny - 1) for k in (0, nz - 1)])
        world = corners @ volume.index_to_world.T
        low, high = np.minimum(low, world[:, :3].min(axis=0)), np.maximum(high, world[:, :3].max(axis=0))
    if not np.isfinite(low).all():
        low = high = np.zeros(3)
    return low, high


@dataclass(frozen=True)
class _LightSource:
    name: str
    kind: str
    color: tuple[float, float, float]
    energy: float
    matrix_world: np.ndarray

    def directional(self, bounds: tuple[np.ndarray, np.ndarray], warnings: list[str]) -> Light:
        axis = self.matrix_world[:3, 2]
        offset = self.matrix_world[:3, 3] - (bounds[0] + bounds[1]) / 2
        distance = float(np.linalg.norm(offset))
        energy = self.energy
        if energy < 0:
            warnings.append(f"Light '{self.name}': negative energy ({energy:g}) is not supported; rendered as 0")
            energy = 0.0
        try:
            if self.kind == "SUN" or distance < 1e-9:
                return Light(axis, self.color, energy)
            solid_angle = math.pi if self.kind == "AREA" else 4 * math.pi
            return Light(offset, self.color, energy / (solid_angle * distance * distance))
        except ValueError as exc:
            raise SceneError(f"Light '{self.name}': {exc}") from None


def _render_hidden_test(scene: Any) -> Callable[[Any], bool]:
    """A predicate for instances hidden from renders, for viewport depsgraphs that include them: an object
    with 'Disable in Renders', or in no collection that renders (hiding a collection hides its children), the
    collections an instancer instances included."""
    rendered: dict[int, set[int]] = {}  # per collection: the objects it renders

    def objects_rendered(collection: Any) -> set[int]:
        """The collection's objects, those of its children that render and of the collections its instancers
        instance."""
        key = collection.as_pointer()
        if key not in rendered:
            rendered[key] = found = set()
            pending, seen = [collection], {key}
            while pending:
                current = pending.pop()
                nested = [child for child in current.children if not child.hide_render]
                for obj in current.objects:
                    found.add(obj.as_pointer())
                    if obj.instance_type == "COLLECTION" and obj.instance_collection and not obj.hide_render:
                        nested.append(obj.instance_collection)
                for child in nested:
                    if child.as_pointer() not in seen:
                        seen.add(child.as_pointer())
                        pending.append(child)
        return rendered[key]

    def hidden(instance: Any) -> bool:
        obj = instance.object.original
        if obj.hide_render:
            return True
        top = instance.parent.original if instance.is_instance else obj
        if top.hide_render or top.as_pointer() not in objects_rendered(scene.collection):
            return True
        source = top.instance_collection if instance.is_instance and top.instance_type == "COLLECTION" else None
        return source is not None and (source.hide_render or obj.as_pointer() not in objects_rendered(source))

    return hidden
