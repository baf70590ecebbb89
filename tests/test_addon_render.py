"""The render engine and the render-image operator on the demo scene, with the real headless ``bpy``."""

from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np
import OpenImageIO as oiio
import pytest

import hybrid_shearwarp as hsw
from addon_helpers import file_pixels, image_pixels, render_still
from hybrid_shearwarp.blender.export import export_scene
from hybrid_shearwarp.blender.pipeline import render_depsgraph
from hybrid_shearwarp.core import render as render_module


def _pixel(demo, blender_scene, point):
    return blender_scene.pixel_of(demo.scene, demo.camera, point)


def test_engine_renders_sphere_over_translucent_plane_and_volume(demo, blender_scene, tmp_path):
    saved = render_still(demo.scene, tmp_path / "still.exr")
    image = image_pixels()
    assert image.shape == (48, 64, 4)

    x, y = _pixel(demo, blender_scene, blender_scene.SPHERE_CENTRE)
    red, green, blue, alpha = image[y, x]
    assert alpha == pytest.approx(1.0, abs=1e-3)
    assert red > 0.3 and red > 4 * green and red > 4 * blue  # the opaque red sphere hides what is behind

    # Beyond the blob's footprint only the plane covers the pixel: blue-tinted, as translucent as its alpha.
    x, y = _pixel(demo, blender_scene, (1.6, 0.0, 1.5))
    red, green, blue, alpha = image[y, x]
    assert alpha == pytest.approx(blender_scene.PLANE_ALPHA, abs=0.02)
    assert blue > 2 * red and blue > green > 0

    # The volume adds opacity to the plane where both cover the pixel.
    x, y = _pixel(demo, blender_scene, (-0.4, 0.0, -0.3))
    assert image[y, x, 3] > blender_scene.PLANE_ALPHA + 0.2

    # The saved EXR is the same linear image, oriented the same way (the result buffer is bottom-up).
    np.testing.assert_allclose(file_pixels(saved), image, atol=1e-3)


def test_image_datablock_equals_native_render_of_exported_scene(demo):
    bpy.ops.render.render()
    exported = export_scene(bpy.context.evaluated_depsgraph_get())
    expected = exported.composite(hsw.render(exported.scene, exported.camera, **exported.settings))
    np.testing.assert_array_equal(image_pixels(), expected)
    image = bpy.data.images["Hybrid Shear-Warp"]
    assert image.alpha_mode == "PREMUL" and image.use_fake_user and image.is_float


def _exr_layers(path: Path) -> dict[str, np.ndarray]:
    """A multilayer EXR's parts by their channels' names (``ViewLayer.Depth.Z``...), row 0 = top."""
    source = oiio.ImageInput.open(str(path))
    layers, index = {}, 0
    while source.seek_subimage(index, 0):
        layers[", ".join(source.spec().channelnames)] = source.read_image(oiio.FLOAT)
        index += 1
    source.close()
    return layers


def test_the_z_pass_holds_the_depth_where_the_view_layer_asks_for_it(demo, tmp_path):
    """View Layer > Passes > Z gives the render a Depth pass: render_with_depth's depth of the exported scene
    (distance along the view axis to where the pixel is half opaque; 1e10 where it never is), saved in a multilayer
    EXR as Blender's renderers save theirs. Without it there is no such pass."""
    scene = demo.scene
    scene.render.image_settings.media_type = "MULTI_LAYER_IMAGE"
    render_still(scene, tmp_path / "plain.exr", "OPEN_EXR_MULTILAYER")
    assert not any("Depth" in name for name in _exr_layers(tmp_path / "plain.exr"))
    scene.view_layers[0].use_pass_z = True
    render_still(scene, tmp_path / "depth.exr", "OPEN_EXR_MULTILAYER")
    layers = _exr_layers(tmp_path / "depth.exr")
    exported = export_scene(bpy.context.evaluated_depsgraph_get())
    image, depth = hsw.render_with_depth(exported.scene, exported.camera, **exported.settings)
    np.testing.assert_array_equal(layers["ViewLayer.Depth.Z"][..., 0], depth)
    np.testing.assert_allclose(layers["ViewLayer.Combined.R, ViewLayer.Combined.G, ViewLayer.Combined.B, "
                                      "ViewLayer.Combined.A"], exported.composite(image), atol=1e-6)
    covered = image[..., 3] >= 0.5
    assert 0.05 < covered.mean() < 0.95 and np.all(depth[~covered & (image[..., 3] == 0)] == hsw.DEPTH_NONE)
    # The demo's camera is about 10 m from its props: depths are its distances to them.
    assert 3.0 < depth[covered].min() < depth[covered].max() < 20.0


def test_a_tiled_render_reports_its_tiles_and_stops_between_them_when_cancelled(demo, monkeypatch):
    """The engine hands Blender's progress bar and Esc (test_break, which headless Blender never sets) to the
    pipeline: an anti-aliased render in tiles moves the bar tile by tile and gives up the frame between tiles."""
    monkeypatch.setattr(render_module, "_SAMPLES_PER_TILE", 2000)  # the 64x48 demo at 2 x 2 in several tiles
    depsgraph = bpy.context.evaluated_depsgraph_get()
    fractions: list[float] = []
    frames = render_depsgraph(depsgraph, progress=fractions.append)
    assert frames is not None and len(fractions) > 4 and fractions == sorted(fractions)
    assert fractions[0] == 0.2 and fractions[-1] == pytest.approx(0.9)  # export, then the tiles
    asked: list[int] = []
    assert render_depsgraph(depsgraph, cancelled=lambda: asked.append(1) or len(asked) > 3) is None
    assert len(asked) == 4  # once before the eye, then before each tile until the third


def test_render_image_operator_matches_engine_without_render_pipeline(demo):
    bpy.ops.render.render()
    from_engine = image_pixels()
    bpy.data.images.remove(bpy.data.images["Hybrid Shear-Warp"])
    assert bpy.ops.hybrid_shearwarp.render_image() == {"FINISHED"}
    np.testing.assert_array_equal(image_pixels(), from_engine)
    bpy.ops.hybrid_shearwarp.render_image()
    assert [i.name for i in bpy.data.images if i.name.startswith("Hybrid")] == ["Hybrid Shear-Warp"]


def test_image_name_setting_renames_the_datablock(demo):
    demo.scene.hybrid_shearwarp.image_name = "My Render"
    bpy.ops.hybrid_shearwarp.render_image()
    assert "My Render" in bpy.data.images and "Hybrid Shear-Warp" not in bpy.data.images


@pytest.mark.parametrize("name", ["", "x" * 300])
def test_an_image_name_blender_would_change_fails_and_leaves_no_image(demo, name):
    demo.scene.hybrid_shearwarp.image_name = name  # before: a new image with a fake user on every render
    images = set(bpy.data.images.keys())
    for _ in range(2):
        with pytest.raises(RuntimeError, match="cannot name a Blender image"):
            bpy.ops.hybrid_shearwarp.render_image()
    assert set(bpy.data.images.keys()) == images


def test_with_several_view_layers_the_image_shows_the_first_as_the_saved_file_does(demo, blender_scene, tmp_path):
    scene = demo.scene
    hidden = bpy.data.collections.new("Sphere only")
    scene.collection.children.link(hidden)
    scene.collection.objects.unlink(demo.sphere)
    hidden.objects.link(demo.sphere)
    second = scene.view_layers.new("Second")
    second.layer_collection.children["Sphere only"].exclude = True
    path = render_still(scene, tmp_path / "layers.png", "PNG")
    x, y = _pixel(demo, blender_scene, blender_scene.SPHERE_CENTRE)
    # The red sphere, the first layer's (AgX desaturates the file's: 0.87, 0.55, 0.50; the second layer shows the
    # volume there: 0.75, 0.73, 0.71 in the file, 0.88, 0.74, 0.65 in the image).
    saved, image = file_pixels(path)[y, x], image_pixels()[y, x]
    assert saved[0] > saved[1] + 0.2, saved
    assert image[0] > 4 * image[1], image


def test_image_loaded_from_a_file_is_never_overwritten(demo, tmp_path):
    path = render_still(demo.scene, tmp_path / "first.exr")
    bpy.data.images.remove(bpy.data.images["Hybrid Shear-Warp"])
    user_image = bpy.data.images.load(str(path))
    user_image.name = "Hybrid Shear-Warp"
    with pytest.raises(RuntimeError, match="is not the add-on's to overwrite"):
        bpy.ops.hybrid_shearwarp.render_image()


def test_animation_of_three_frames_writes_three_files(demo, tmp_path):
    scene = demo.scene
    scene.frame_start, scene.frame_end = 1, 3
    sphere = demo.sphere
    for frame, x in ((1, -0.5), (3, 0.5)):
        sphere.location.x = x
        sphere.keyframe_insert("location", frame=frame)
    scene.render.image_settings.file_format = "PNG"
    scene.render.filepath = str(tmp_path / "frame_")
    bpy.ops.render.render(animation=True)
    written = sorted(p.name for p in tmp_path.glob("frame_*.png"))
    assert written == ["frame_0001.png", "frame_0002.png", "frame_0003.png"]
    first, last = (file_pixels(tmp_path / name) for name in (written[0], written[-1]))
    assert np.abs(first - last).max() > 0.1  # the sphere moved


def test_world_colour_is_the_background_unless_film_is_transparent(demo):
    world = bpy.data.worlds.new("World")
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.2, 0.4, 0.1, 1.0)
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.5
    demo.scene.world = world
    demo.scene.render.film_transparent = False
    bpy.ops.hybrid_shearwarp.render_image()
    corner = image_pixels()[0, 0]
    np.testing.assert_allclose(corner, (0.1, 0.2, 0.05, 1.0), atol=1e-6)
    assert np.all(image_pixels()[..., 3] == 1.0)
    # Everywhere: the render over the world colour ("over" with premultiplied colour).
    exported = export_scene(bpy.context.evaluated_depsgraph_get())
    rendered = hsw.render(exported.scene, exported.camera, **exported.settings)
    expected = rendered[..., :3] + (1.0 - rendered[..., 3:]) * np.float32((0.1, 0.2, 0.05))
    assert (rendered[..., 3] > 0.5).any() and (rendered[..., 3] < 0.01).any()  # covered and uncovered pixels
    np.testing.assert_allclose(image_pixels()[..., :3], expected, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("crop", [True, False])
def test_render_border_renders_the_same_pixels_as_the_full_frame(demo, tmp_path, crop):
    render = demo.scene.render
    bpy.ops.hybrid_shearwarp.render_image()
    full = image_pixels()
    render.use_border, render.use_crop_to_border = True, crop
    render.border_min_x, render.border_max_x, render.border_min_y, render.border_max_y = 0.25, 0.8, 0.1, 0.6
    saved = render_still(demo.scene, tmp_path / "border.exr")
    # Blender truncates the border to whole pixels: x 16..51, y (from the bottom) 4..28 -> rows 20..43.
    columns, rows = slice(16, 51), slice(48 - 28, 48 - 4)
    image = image_pixels()
    if crop:
        assert image.shape == (24, 35, 4)
        region = image
    else:
        assert image.shape == (48, 64, 4)
        region = image[rows, columns]
        outside = image.copy()
        outside[rows, columns] = 0
        assert not outside.any()
    np.testing.assert_allclose(file_pixels(saved), image, atol=1e-3)
    # The same rays on the same intermediate lattice: only the rounding of the region's own projection and warp
    # differs (2.9e-6 measured; 0.38 at the props' edges when a border took its own sampling rate).
    np.testing.assert_allclose(region, full[rows, columns], rtol=0, atol=1e-5)


def test_exported_camera_projects_like_blender(demo, blender_scene):
    """Sensor fit, shift, pixel aspect, resolution percentage and the camera object's scale (which Blender's
    renderers ignore), against bpy_extras' own projection."""
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    scene, camera = demo.scene, demo.camera
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = 90, 120, 50
    scene.render.pixel_aspect_x = 1.5
    camera.data.sensor_fit, camera.data.shift_x, camera.data.shift_y = "VERTICAL", 0.1, -0.05
    camera.scale = (1.0, 2.5, 0.4)
    for camera_type in ("PERSP", "ORTHO"):
        camera.data.type = camera_type
        exported = export_scene(bpy.context.evaluated_depsgraph_get())
        assert (exported.camera.width, exported.camera.height) == (45, 60)
        for point in ((0.3, -0.2, 0.4), blender_scene.SPHERE_CENTRE, (-1.0, 0.5, -0.5)):
            clip = exported.camera.projection @ exported.camera.world_to_camera @ np.array((*point, 1.0))
            ndc = clip[:2] / clip[3]
            expected = np.array(world_to_camera_view(scene, camera, Vector(point))[:2]) * 2 - 1
            np.testing.assert_allclose(ndc, expected, atol=1e-5)


@pytest.mark.parametrize("camera_type", ["PERSP", "ORTHO"])
def test_clip_end_removes_what_lies_beyond(demo, blender_scene, camera_type):
    demo.camera.data.type = camera_type
    # Between the sphere (at most 4.80 from the camera along its axis) and the blob's box (4.95 on) and plane.
    demo.camera.data.clip_end = 4.87
    bpy.ops.hybrid_shearwarp.render_image()
    image = image_pixels()
    x, y = _pixel(demo, blender_scene, blender_scene.SPHERE_CENTRE)
    assert image[y, x, 3] == pytest.approx(1.0, abs=1e-3) and image[y, x, 0] > 4 * image[y, x, 1]
    for point in ((1.6, 0.0, 1.5), (-0.4, 0.0, -0.3)):  # the plane alone, the plane and the blob (see above)
        x, y = _pixel(demo, blender_scene, point)
        assert not image[y, x].any()


def test_file_saved_to_disk_and_reopened_renders_the_same(demo, tmp_path):
    bpy.ops.hybrid_shearwarp.render_image()
    before = image_pixels()
    path = tmp_path / "saved.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path), relative_remap=True)
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=str(path))
    bpy.ops.hybrid_shearwarp.render_image()
    np.testing.assert_array_equal(image_pixels(), before)


def test_linked_library_with_relative_vdb_path_renders(demo, blender_scene, tmp_path):
    """Objects linked from a library whose VDB path is relative to the library, not to the open file."""
    bpy.ops.hybrid_shearwarp.render_image()
    before = image_pixels()
    library_folder, main_folder = tmp_path / "library", tmp_path / "shots" / "deep"
    library_folder.mkdir()
    main_folder.mkdir(parents=True)
    vdb = library_folder / "blob.vdb"
    Path(demo.vdb_path).rename(vdb)
    demo.volume.data.filepath = str(vdb)
    library = library_folder / "assets.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(library), relative_remap=True)
    assert bpy.data.volumes["Blob"].filepath == "//blob.vdb"

    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.ops.wm.save_as_mainfile(filepath=str(main_folder / "shot.blend"))
    names = ["Blob", "Plane", "Sphere", "Sun", "Camera"]
    with bpy.data.libraries.load(str(library), link=True, relative=True) as (_, target):
        target.objects = names
    scene = bpy.context.scene
    for obj in target.objects:
        assert obj.library is not None
        scene.collection.objects.link(obj)
    scene.camera = bpy.data.objects["Camera"]
    scene.render.engine = "HYBRID_SHEARWARP"
    scene.render.resolution_x, scene.render.resolution_y = 64, 48
    scene.render.film_transparent = True
    bpy.ops.hybrid_shearwarp.render_image()
    np.testing.assert_array_equal(image_pixels(), before)


def test_the_add_on_touches_only_its_settings_and_image(demo):
    collections = ("objects", "meshes", "materials", "volumes", "lights", "cameras", "worlds", "node_groups")
    before = {name: sorted(getattr(bpy.data, name).keys()) for name in collections}
    images_before = set(bpy.data.images.keys())
    bpy.ops.render.render()
    bpy.ops.hybrid_shearwarp.render_image()
    assert {name: sorted(getattr(bpy.data, name).keys()) for name in collections} == before
    # 'Render Result' is Blender's own, made by every render whatever the engine.
    assert set(bpy.data.images.keys()) - images_before == {"Hybrid Shear-Warp", "Render Result"}


def test_renders_from_a_job_thread_write_the_image_on_the_main_thread(demo):
    """F12 in the UI renders in a job thread, where bpy.data must not be touched: the write waits for a
    main-thread timer (which only Blender's event loop runs, so the test calls it)."""
    import threading

    from hybrid_shearwarp.blender import image

    pixels = np.random.default_rng(1).random((6, 5, 4), dtype=np.float32)
    worker = threading.Thread(target=image.write_image_from_any_thread, args=("From Thread", pixels))
    worker.start()
    worker.join()
    assert "From Thread" not in bpy.data.images
    assert bpy.app.timers.is_registered(image._write_pending)
    bpy.app.timers.unregister(image._write_pending)
    image._write_pending()
    np.testing.assert_array_equal(image_pixels("From Thread"), pixels)


def test_a_view_too_wide_from_inside_the_volume_is_reported(demo):
    """Shear-warp cannot follow rays more than 90 degrees from the volume's principal axis: a wide lens inside the
    blob, looking along its diagonal, gets a warning saying what to change."""
    from mathutils import Vector

    from hybrid_shearwarp.blender.pipeline import render_depsgraph

    camera = bpy.context.scene.camera
    camera.location = (0.1, 0.1, 0.1)
    camera.rotation_euler = Vector((-1.0, -1.0, -1.0)).to_track_quat("-Z", "Y").to_euler()
    camera.data.lens_unit = "FOV"
    camera.data.angle = np.radians(40.0)
    [narrow] = render_depsgraph(bpy.context.evaluated_depsgraph_get())
    assert not any("too wide" in warning for warning in narrow.exported.warnings)
    camera.data.angle = np.radians(110.0)
    [wide] = render_depsgraph(bpy.context.evaluated_depsgraph_get())
    assert any("too wide" in warning for warning in wide.exported.warnings), wide.exported.warnings


def _eye_camera(camera, name: str, offset: float, shift: float):
    """A camera of its own where a stereoscopic view's eye is: ``offset`` along the camera's X axis, its lens shifted
    by ``shift`` more."""
    from mathutils import Matrix

    eye = bpy.data.objects.new(name, camera.data.copy())
    bpy.context.scene.collection.objects.link(eye)
    eye.matrix_world = camera.matrix_world @ Matrix.Translation((offset, 0.0, 0.0))
    eye.data.shift_x = camera.data.shift_x + shift
    return eye


def _mono_render(scene, camera, path: Path) -> np.ndarray:
    scene.render.use_multiview = False
    scene.camera = camera
    return file_pixels(render_still(scene, path))


def _stereo_render(scene, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """The left and right views, each saved as a file of its own."""
    scene.render.use_multiview = True
    scene.render.image_settings.views_format = "INDIVIDUAL"
    render_still(scene, path)
    return file_pixels(path.with_name(path.stem + "_L.exr")), file_pixels(path.with_name(path.stem + "_R.exr"))


@pytest.mark.parametrize("mode, pivot, projection", [("OFFAXIS", "CENTER", "PERSP"), ("PARALLEL", "LEFT", "PERSP"),
                                                     ("OFFAXIS", "RIGHT", "ORTHO")])
def test_stereo_3d_renders_each_eye_where_blender_puts_it(demo, tmp_path, mode, pivot, projection):
    """Each view of a Stereo 3D render equals a plain render through a camera placed as Blender's manual describes
    the view: moved along the camera's X axis by its share of the interocular distance (none at the pivot) and,
    converging off-axis, its lens shifted by interocular / sensor width * focal length / convergence distance, half
    of it either way about a centre pivot. Before, such renders failed with an error."""
    scene, camera = demo.scene, demo.camera
    # One sample per pixel: the eye and the camera placed here differ by rounding, which can move a sample lying on
    # an edge across it (with 2 x 2 samples one did, by 1.1e-3).
    scene.hybrid_shearwarp.antialiasing = 1
    camera.data.type = projection
    camera.data.ortho_scale = 5.0
    stereo = camera.data.stereo
    stereo.convergence_mode, stereo.pivot = mode, pivot
    stereo.interocular_distance, stereo.convergence_distance = 0.4, 5.0
    left, right = _stereo_render(scene, tmp_path / "stereo.exr")
    assert not np.allclose(left, right, atol=0.05)  # the views differ: the eyes are 0.4 apart
    np.testing.assert_array_equal(image_pixels(), left)  # the add-on's image holds the left eye

    fraction = {"CENTER": (-0.5, 0.5), "LEFT": (0.0, 1.0), "RIGHT": (-1.0, 0.0)}[pivot]
    shift = 0.4 / camera.data.sensor_width * camera.data.lens / 5.0 if mode == "OFFAXIS" else 0.0
    for view, share, name in ((left, fraction[0], "left"), (right, fraction[1], "right")):
        # At the pivot the eye is the camera itself (a copy set by matrix_world would be rounded through its
        # location and rotation, which moves a few edge pixels of this scene by up to 1.4e-3).
        eye = _eye_camera(camera, f"{name} eye", share * 0.4, -share * shift) if share else camera
        # Measured: at most 4.9e-6 apart (the view's shift added to the projection here, set on the lens there).
        np.testing.assert_allclose(view, _mono_render(scene, eye, tmp_path / f"{name}.exr"), atol=1e-5,
                                   err_msg=name)


def test_multi_view_renders_each_view_through_its_suffixed_camera(demo, tmp_path):
    """Multi-View looks through the camera whose name carries the view's suffix (Camera_L, Camera_R), as Blender
    picks it: each view equals a plain render through that camera."""
    scene, camera = demo.scene, demo.camera
    camera.name = "Camera_L"
    right = _eye_camera(camera, "Camera_R", 0.8, 0.05)
    scene.render.views_format = "MULTIVIEW"
    left_view, right_view = _stereo_render(scene, tmp_path / "views.exr")
    np.testing.assert_array_equal(left_view, _mono_render(scene, camera, tmp_path / "left.exr"))
    np.testing.assert_array_equal(right_view, _mono_render(scene, right, tmp_path / "right.exr"))
    assert not np.allclose(left_view, right_view, atol=0.05)


def test_stereo_3d_toe_in_turns_the_eyes(demo, tmp_path):
    """Toe-in turns each eye towards the convergence point (Blender's view matrices, used as they are): its views
    differ from the parallel eyes' at the same places."""
    stereo = demo.camera.data.stereo
    stereo.pivot, stereo.interocular_distance, stereo.convergence_distance = "CENTER", 0.4, 5.0
    stereo.convergence_mode = "PARALLEL"
    parallel = _stereo_render(demo.scene, tmp_path / "parallel.exr")
    stereo.convergence_mode = "TOE"
    toe_in = _stereo_render(demo.scene, tmp_path / "toe.exr")
    for turned, straight in zip(toe_in, parallel, strict=True):
        assert np.abs(turned - straight).max() > 0.05


def test_stereo_3d_with_a_render_border_renders_each_eye_s_region(demo, tmp_path):
    """A cropped border of an off-axis stereo render holds the same pixels of each eye as the whole frame: the eye's
    lens shift is applied to the frame before the border is cut out of it."""
    scene = demo.scene
    stereo = demo.camera.data.stereo
    stereo.pivot, stereo.interocular_distance, stereo.convergence_distance = "CENTER", 0.4, 5.0
    whole = _stereo_render(scene, tmp_path / "whole.exr")
    render = scene.render
    render.use_border, render.use_crop_to_border = True, True
    render.border_min_x, render.border_max_x, render.border_min_y, render.border_max_y = 0.25, 0.75, 0.25, 0.75
    for eye, region in zip(whole, _stereo_render(scene, tmp_path / "border.exr"), strict=True):
        # Measured: at most 3.8e-6 apart (the region's own projection and warp, rounded).
        np.testing.assert_allclose(region, eye[12:36, 16:48], atol=1e-5)


def _holdout_material():
    material = bpy.data.materials.new("Matte")
    tree = material.node_tree
    tree.nodes.remove(tree.nodes["Principled BSDF"])
    holdout = tree.nodes.new("ShaderNodeHoldout")
    tree.links.new(holdout.outputs[0], tree.get_output_node("ALL").inputs["Surface"])
    return material


@pytest.mark.parametrize("how", ["object", "collection", "material"])
def test_holdout_objects_leave_a_transparent_hole_even_over_the_world(demo, blender_scene, how):
    """As Cycles does: the red sphere in front of everything, held out, leaves its pixels at zero alpha and
    colour, with Film > Transparent and without (then the world colour shows everywhere else)."""
    if how == "object":
        demo.sphere.is_holdout = True
    elif how == "collection":
        collection = bpy.data.collections.new("Mattes")
        demo.scene.collection.children.link(collection)
        demo.scene.collection.objects.unlink(demo.sphere)
        collection.objects.link(demo.sphere)
        bpy.context.view_layer.layer_collection.children["Mattes"].holdout = True
    else:
        demo.sphere.data.materials.clear()
        demo.sphere.data.materials.append(_holdout_material())
    exported = export_scene(bpy.context.evaluated_depsgraph_get())
    assert [m.holdout for m in exported.scene.meshes].count(True) == 1 and exported.warnings == []
    x, y = _pixel(demo, blender_scene, blender_scene.SPHERE_CENTRE)
    plane_only = _pixel(demo, blender_scene, (1.6, 0.0, 1.5))
    bpy.ops.hybrid_shearwarp.render_image()
    transparent = image_pixels()
    np.testing.assert_allclose(transparent[y, x], 0.0, atol=1e-6)
    assert transparent[plane_only[1], plane_only[0], 3] == pytest.approx(blender_scene.PLANE_ALPHA, abs=0.02)

    world = bpy.data.worlds.new("World")
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.2, 0.4, 0.1, 1.0)
    demo.scene.world, demo.scene.render.film_transparent = world, False
    bpy.ops.hybrid_shearwarp.render_image()
    over_world = image_pixels()
    np.testing.assert_allclose(over_world[y, x], 0.0, atol=1e-6)
    np.testing.assert_allclose(over_world[0, 0], (0.2, 0.4, 0.1, 1.0), atol=1e-6)
    # Where the sphere covers part of a pixel, the world fills only the rest: alpha is 1 less its coverage.
    passes = hsw.render_passes(exported.scene, exported.camera, **exported.settings)
    np.testing.assert_allclose(over_world[..., 3], 1.0 - passes.holdout, atol=1e-6)


def test_a_held_out_volume_hides_what_lies_behind_it_and_adds_nothing(demo, blender_scene):
    demo.volume.is_holdout = True
    exported = export_scene(bpy.context.evaluated_depsgraph_get())
    assert exported.scene.volume_holdout
    bpy.ops.hybrid_shearwarp.render_image()
    held = image_pixels()
    demo.volume.is_holdout = False
    bpy.ops.hybrid_shearwarp.render_image()
    whole = image_pixels()
    x, y = _pixel(demo, blender_scene, (-0.4, 0.0, -0.3))  # the plane inside the blob
    # The plane's colour in front of the blob's back half stays, its alpha too; the blob's own is gone.
    assert held[y, x, 3] < whole[y, x, 3] - 0.2
    x, y = _pixel(demo, blender_scene, blender_scene.SPHERE_CENTRE)  # the sphere, in front of it all
    np.testing.assert_allclose(held[y, x], whole[y, x], atol=1e-6)


def test_instances_are_held_out_by_their_instancer_and_keep_their_materials_opacity(demo, blender_scene):
    """As in Cycles: a collection instance is held out when its instancer is, and a held-out object holds out as
    much as its material is opaque."""
    collection = bpy.data.collections.new("Props")
    demo.scene.collection.objects.unlink(demo.sphere)
    collection.objects.link(demo.sphere)
    instancer = bpy.data.objects.new("Instancer", None)
    instancer.instance_type, instancer.instance_collection = "COLLECTION", collection
    demo.scene.collection.objects.link(instancer)
    instancer.is_holdout = True
    exported = export_scene(bpy.context.evaluated_depsgraph_get())
    assert [m.holdout for m in exported.scene.meshes].count(True) == 1
    x, y = _pixel(demo, blender_scene, blender_scene.SPHERE_CENTRE)
    bpy.ops.hybrid_shearwarp.render_image()
    np.testing.assert_allclose(image_pixels()[y, x], 0.0, atol=1e-6)

    instancer.is_holdout = False
    demo.sphere.is_holdout = True  # the instanced object's own setting does not hold its instances out
    assert not any(m.holdout for m in export_scene(bpy.context.evaluated_depsgraph_get()).scene.meshes)

    bpy.data.objects.remove(instancer)
    demo.scene.collection.objects.link(demo.sphere)
    demo.sphere.active_material.node_tree.nodes["Principled BSDF"].inputs["Alpha"].default_value = 0.5
    bpy.ops.hybrid_shearwarp.render_image()
    half = image_pixels()[y, x]
    demo.sphere.is_holdout = False
    bpy.ops.hybrid_shearwarp.render_image()
    shown = image_pixels()[y, x]
    # Held out at opacity 0.5, it leaves what lies behind it at half its strength and adds no colour of its own.
    assert 0.2 < half[3] < shown[3] - 0.2 and half[0] < shown[0]


def test_view_layers_with_holdout_collections_split_the_volume_from_the_props(demo, tmp_path):
    """The compositing set-up Cycles users make: one view layer with the props' collection held out (the volume
    alone, with holes where props hide it), one with the volume held out (the props alone). Linear compositing
    makes the two layers add up to the whole render, which a third layer holds."""
    scene = demo.scene
    props = bpy.data.collections.new("Props")
    scene.collection.children.link(props)
    for obj in (demo.plane, demo.sphere):
        scene.collection.objects.unlink(obj)
        props.objects.link(obj)
    scene.view_layers[0].name = "Whole"
    volume_layer = scene.view_layers.new("Volume")
    volume_layer.layer_collection.children["Props"].holdout = True
    props_layer = scene.view_layers.new("Props")
    volumes = bpy.data.collections.new("Volumes")
    scene.collection.children.link(volumes)
    scene.collection.objects.unlink(demo.volume)
    volumes.objects.link(demo.volume)
    props_layer.layer_collection.children["Volumes"].holdout = True
    scene.render.image_settings.media_type = "MULTI_LAYER_IMAGE"
    layers = _exr_layers(render_still(scene, tmp_path / "split.exr", "OPEN_EXR_MULTILAYER"))

    def combined(layer: str) -> np.ndarray:
        return layers[", ".join(f"{layer}.Combined.{c}" for c in "RGBA")]

    whole, volume_share, props_share = combined("Whole"), combined("Volume"), combined("Props")
    assert volume_share[..., 3].max() > 0.3 and props_share[..., 3].max() > 0.3
    np.testing.assert_allclose(volume_share + props_share, whole, atol=1e-5)
