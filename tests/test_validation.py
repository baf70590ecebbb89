"""Bad input gets a ValueError naming the problem, never a crash or a silent black image."""

from __future__ import annotations

import numpy as np
import pytest

import hybrid_shearwarp as hsw

EYE4 = np.eye(4)


def _camera(width: int = 32, height: int = 32) -> hsw.Camera:
    return hsw.Camera.look_at((0, -50, 0), (0, 0, 0), width=width, height=height, fov_degrees=40)


@pytest.mark.parametrize(
    "data, message",
    [
        (np.zeros((4, 4, 4), np.float64), "dtype"),
        (np.zeros((4, 4, 4), np.int32), "dtype"),
        (np.zeros((4, 4, 4), bool), "dtype"),
        (np.zeros((4, 4), np.uint8), "shape"),
        (np.zeros((4, 4, 4, 3), np.float32), "RGBA"),
        (np.zeros((4, 4, 4, 4), np.uint8), "RGBA"),
        (np.zeros((0, 4, 4), np.uint8), "zero-size"),
        (np.array([[[0.0, np.nan]]], np.float32), "NaN"),
        (np.array([[[0.0, np.inf]]], np.float32), "NaN or infinite"),
        (np.full((2, 2, 2, 4), np.nan, np.float32), "NaN"),
        ([[[1, 2]]], "numpy array"),
    ],
)
def test_bad_volume_data(data, message):
    with pytest.raises(ValueError, match=message):
        hsw.Volume(data, EYE4)


@pytest.mark.parametrize(
    "matrix, message",
    [
        (np.diag([1.0, 1.0, 0.0, 1.0]), "singular"),
        (np.full((4, 4), np.nan), "NaN"),
        (np.eye(3), "4x4"),
        (np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0.5, 0, 0, 1]]), "affine"),
        ("not a matrix", "4x4"),
    ],
)
def test_bad_index_to_world(matrix, message):
    with pytest.raises(ValueError, match=message):
        hsw.Volume(np.zeros((2, 2, 2), np.uint8), matrix)


def test_non_contiguous_and_byte_swapped_data_are_accepted():
    base = np.arange(4 * 6 * 8, dtype=np.uint16).reshape(4, 6, 8)
    strided = hsw.Volume(base[:, ::2, ::2], EYE4)
    assert strided.data.shape == (4, 3, 4) and strided.data.flags.c_contiguous
    swapped = hsw.Volume(base.astype(">u2"), EYE4)
    assert np.array_equal(swapped.data, base)
    assert not swapped.data.flags.writeable


@pytest.mark.parametrize("size", [(0, 10), (10, -1), (100_000, 10), (16384, 16384)])
def test_absurd_image_sizes(size):
    with pytest.raises(ValueError, match="size"):
        _camera(*size)


def test_bad_camera_matrices():
    with pytest.raises(ValueError, match="singular"):
        hsw.Camera(np.zeros((4, 4)), EYE4, 8, 8)
    with pytest.raises(ValueError, match="NaN"):
        hsw.Camera(EYE4, np.full((4, 4), np.inf), 8, 8)


@pytest.mark.parametrize(("frame", "message"), [
    ((0, 0, 31, 32), "must lie inside its frame"),
    ((-1, 0, 64, 64), "must lie inside its frame"),
    ((40, 0, 64, 64), "must lie inside its frame"),
    ((0, 0, 1 << 25, 64), "must lie inside its frame"),
    ((0, 0, 64), "must be 4 integers"),
    ((0, 0, 64.0, 64), "must be 4 integers"),
    ("frame", "must be 4 integers"),
])
def test_bad_camera_frames(frame, message):
    camera = _camera()
    with pytest.raises(ValueError, match=message):
        hsw.Camera(camera.world_to_camera, camera.projection, 32, 32, frame=frame)


@pytest.mark.parametrize("region", [(0, 0, 33, 8), (-1, 0, 8, 8), (30, 30, 4, 1), (0, 0, 0, 8), (0, 0, 8.5, 8)])
def test_regions_outside_the_image(region):
    with pytest.raises(ValueError, match="Camera.region"):
        _camera().region(*region)


def test_the_renderer_checks_frames_itself():
    # The native module, used directly, refuses a frame its image does not fit in (the Python API checks first).
    from hybrid_shearwarp import _core
    from hybrid_shearwarp.core.render import _native_scene, _settings

    data = _native_scene(hsw.Scene(volume=hsw.Volume(np.ones((4, 4, 4), np.uint8), EYE4)), _camera())
    data.frame_x, data.frame_y, data.frame_width, data.frame_height = 10, 0, 32, 32
    with pytest.raises(ValueError, match=r"does not lie inside its frame \(32x32\)"):
        _core.render(data, _settings({}), _core.RenderBuffers())


@pytest.mark.parametrize(("options", "message"), [
    ({"near": 5, "far": 5}, "less than far"),
    ({"near": 20, "far": 10}, "less than far"),
    ({"near": 0}, "near distance must be > 0"),
    ({"near": -1}, "near distance must be > 0"),
    ({"near": float("nan")}, "near must be finite"),
    ({"far": float("inf")}, "far must be finite"),
    ({"fov_degrees": 180}, "between 0 and 180"),
    ({"fov_degrees": -20}, "between 0 and 180"),
    ({"fov_degrees": "wide"}, "must be a number"),
    ({"near": 10**400}, "must be a number"),
    ({"fov_degrees": None}, "needs fov_degrees"),
    ({"ortho_scale": 0}, "ortho_scale .* must be > 0"),
    ({"ortho_scale": -5}, "ortho_scale .* must be > 0"),
    ({"ortho_scale": 10, "near": 5, "far": 5}, "less than far"),
])
def test_bad_look_at_cameras(options, message):
    # Each of these divided by zero, made a mirrored or degenerate camera, or raised TypeError before.
    with pytest.raises(ValueError, match=message):
        hsw.Camera.look_at((0, -50, 0), (0, 0, 0), width=32, height=32, **options)
    # An orthographic camera may see behind its position (Blender's clip start may be negative there).
    assert not hsw.Camera.look_at((0, -50, 0), (0, 0, 0), ortho_scale=10, near=-100, far=10).is_perspective


def test_bad_settings():
    scene = hsw.Scene(volume=hsw.Volume(np.ones((4, 4, 4), np.uint8), EYE4))
    camera = _camera()
    with pytest.raises(TypeError, match="unknown render setting"):
        hsw.render(scene, camera, max_opacity=0.5)
    for name, value in (("max_ray_opacity", 0.0), ("max_ray_opacity", 1.5), ("zlist_opacity_threshold", -1),
                        ("sampling_rate", 0.0), ("sampling_rate", np.nan), ("threads", -1), ("threads", 1.5),
                        ("depth_samples", 0), ("min_voxel_opacity", 2.0)):
        with pytest.raises(ValueError, match=name):
            hsw.render(scene, camera, **{name: value})
    with pytest.raises(ValueError, match="Scene"):
        hsw.render("scene", camera)


def test_reference_step_too_fine_to_end():
    # A step this small does not move a ray's parameter (t + step == t): the ray caster would never finish.
    scene = hsw.Scene(volume=hsw.Volume(np.ones((4, 4, 4), np.uint8), EYE4))
    for step in (1e-300, 1e-4):  # 1e-4 < 1/1024 of the unit spacing
        with pytest.raises(ValueError, match="too fine"):
            hsw.render_reference(scene, _camera(8, 8), step=step)
    assert hsw.render_reference(scene, _camera(8, 8), step=1 / 1000).shape == (8, 8, 4)


def test_sampling_rate_that_needs_an_absurd_intermediate_image():
    volume = hsw.Volume(np.ones((128, 128, 128), np.uint8), EYE4)
    camera = hsw.Camera.look_at((400, -600, 200), (64, 64, 64), width=64, height=64, ortho_scale=240)
    with pytest.raises(ValueError, match="sampling_rate"):
        hsw.render(hsw.Scene(volume=volume), camera, sampling_rate=64)


def test_bad_transfer_functions():
    with pytest.raises(ValueError, match="increasing"):
        hsw.TransferFunction([(10, 1, 1, 1, 1), (0, 1, 1, 1, 1)])
    with pytest.raises(ValueError, match="NaN"):
        hsw.TransferFunction([(np.nan, 1, 1, 1, 1)])
    with pytest.raises(ValueError, match="alpha"):
        hsw.TransferFunction([(0, 1, 1, 1, 1.5)])
    with pytest.raises(ValueError, match="gradient_opacity"):
        hsw.TransferFunction([(0, 1, 1, 1, 1)], gradient_opacity=[(0, -1)])
    with pytest.raises(ValueError, match="unknown transfer function preset"):
        hsw.TransferFunction.preset("nonsense")


def test_volume_too_large_for_memory(tmp_path):
    # A sparse 100 GB file mapped as a 4000 x 5000 x 5000 uint8 volume: nothing is read or allocated up front.
    path = tmp_path / "huge.raw"
    with open(path, "wb") as f:
        f.truncate(4000 * 5000 * 5000)
    data = np.memmap(path, dtype=np.uint8, mode="r", shape=(4000, 5000, 5000))
    volume = hsw.Volume(data, EYE4)
    camera = hsw.Camera.look_at((2500, -9000, 2000), (2500, 2500, 2000), width=16, height=16, fov_degrees=40)
    with pytest.raises(ValueError, match="too large"):
        hsw.render(hsw.Scene(volume=volume, transfer=hsw.TransferFunction([(0, 1, 1, 1, 0.5)])), camera)
    del volume, data


def test_scalar_volume_without_transfer_function_renders_visibly():
    data = np.zeros((16, 16, 16), np.int16)
    data[4:12, 4:12, 4:12] = 1200
    camera = hsw.Camera.look_at((7.5, -40, 7.5), (7.5, 7.5, 7.5), width=32, height=32, fov_degrees=40)
    image = hsw.render(hsw.Scene(volume=hsw.Volume(data, EYE4)), camera)
    assert image[16, 16, 3] > 0.3
