"""Volume rendering: hybrid shear-warp against the brute-force reference ray caster, and invariants."""

from __future__ import annotations

import numpy as np
import pytest

import hybrid_shearwarp as hsw
from hybrid_shearwarp.core.phantom import head_phantom
from render_support import brainsmall_volume, orbit_camera, psnr, view_directions

VIEWS = 52  # per data set and projection


def _centre(volume: hsw.Volume) -> np.ndarray:
    nx, ny, nz = volume.shape
    return (volume.index_to_world @ np.array([(nx - 1) / 2, (ny - 1) / 2, (nz - 1) / 2, 1.0]))[:3]


def _compare(volume, transfer, perspective, size, seed):
    nx, ny, nz = volume.shape
    extent = float(np.linalg.norm(volume.spacing * np.array([nx, ny, nz])))
    centre = _centre(volume)
    scene = hsw.Scene(volume=volume, transfer=transfer, lights=[hsw.Light((0.3, 0.3, 1.0))])
    values = []
    for d in view_directions(seed, VIEWS):
        camera = orbit_camera(centre, 2.2 * extent, d, perspective, size, 1.05 * extent)
        image = hsw.render(scene, camera, max_ray_opacity=1.0)
        reference = hsw.render_reference(scene, camera)
        values.append(psnr(image, reference))
    return np.array(values)


# Measured on 2026-12-13 (96x96 phantom, 256x256 brainsmall, i.e. about one output pixel per voxel or finer; at
# coarser outputs both renderers alias, differently): the minimum and mean PSNR in dB over the views are recorded
# next to each case; the bound is the 35 dB.
@pytest.mark.parametrize(
    "perspective, measured",
    [(False, "min 36.2, mean 40.4"), (True, "min 38.6, mean 42.7")],
)
def test_phantom_matches_reference(perspective, measured):
    volume = head_phantom((48, 52, 40), spacing=(4.0, 3.6, 4.5))
    values = _compare(volume, hsw.TransferFunction.ct_skin(0.4), perspective, 96, seed=7)
    print(f"phantom perspective={perspective}: min {values.min():.1f} mean {values.mean():.1f} ({measured})")
    assert values.min() >= 35.0, values


@pytest.mark.parametrize(
    "perspective, measured",
    [(False, "min 37.8, mean 40.7"), (True, "min 38.5, mean 43.0")],
)
def test_brainsmall_matches_reference(perspective, measured):
    volume = brainsmall_volume()
    values = _compare(volume, hsw.TransferFunction.volpack_brain(), perspective, 256, seed=11)
    print(f"brainsmall perspective={perspective}: min {values.min():.1f} mean {values.mean():.1f} ({measured})")
    assert values.min() >= 35.0, values


def test_anisotropic_rotated_ct_matches_reference():
    # CT-like spacing 0.5 x 0.5 x 2.5 with a rotation and translation: the same model in any affine frame.
    # With slices 5x thicker than the in-plane spacing, shear-warp samples each slice at its own point of the ray
    # rather than trilinearly between slices, which costs accuracy for views down the thick axis: measured
    # 36.8 dB (orthographic) and 34.1 dB (perspective) for the top view, 41-50 dB for the others; bound 33 dB.
    data = head_phantom((60, 60, 16), spacing=(1, 1, 1)).data
    angle = np.radians(25)
    rot = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    matrix = np.eye(4)
    matrix[:3, :3] = rot @ np.diag([0.5, 0.5, 2.5])
    matrix[:3, 3] = (10.0, -4.0, 7.0)
    volume = hsw.Volume(data, matrix)
    scene = hsw.Scene(volume=volume, transfer=hsw.TransferFunction.ct_skin(0.5), lights=[hsw.Light((1, 0.2, 1))])
    centre = _centre(volume)
    for d in ((0.3, -1, 0.4), (1, 0.1, -0.2), (0.1, 0.2, 1)):
        for perspective in (False, True):
            camera = orbit_camera(centre, 90.0, d, perspective, 128, 50.0)
            value = psnr(hsw.render(scene, camera, max_ray_opacity=1.0), hsw.render_reference(scene, camera))
            assert value >= 33.0, (d, perspective, value)


def test_threads_do_not_change_the_image():
    volume = head_phantom((40, 44, 36))
    scene = hsw.Scene(volume=volume, transfer=hsw.TransferFunction.ct_bone())
    for perspective in (False, True):
        camera = orbit_camera(_centre(volume), 400.0, (0.4, -1.0, 0.5), perspective, 120, 220.0)
        one = hsw.render(scene, camera, threads=1)
        for threads in (0, 2, 3):
            assert np.array_equal(one, hsw.render(scene, camera, threads=threads))


def _classify_numpy(data: np.ndarray, transfer: hsw.TransferFunction) -> np.ndarray:
    points = np.array(transfer.points)
    rgba = np.stack([np.interp(data, points[:, 0], points[:, c]) for c in range(1, 5)], axis=-1)
    return rgba.astype(np.float32)


def test_rgba_volume_equals_scalar_with_transfer_function():
    scalar = head_phantom((40, 40, 32), spacing=(3, 3, 3))
    transfer = hsw.TransferFunction.ct_skin(0.5)
    rgba = hsw.Volume(_classify_numpy(scalar.data.astype(np.float32), transfer), scalar.index_to_world)
    camera = orbit_camera(_centre(scalar), 400.0, (1.0, -0.6, 0.3), True, 96, 150.0)
    for shading in (False, True):
        a = hsw.render(hsw.Scene(volume=scalar, transfer=transfer, shading=shading), camera)
        b = hsw.render(hsw.Scene(volume=rgba, shading=shading), camera)
        if not shading:
            np.testing.assert_allclose(a, b, atol=2e-6)
        else:
            # Normals differ by construction (value gradient vs alpha gradient) where the ramp clamps.
            assert psnr(a, b) > 30.0


def test_emission_absorption_is_independent_of_lights():
    volume = head_phantom((32, 32, 28))
    camera = orbit_camera(_centre(volume), 400.0, (0.2, -1.0, 0.1), False, 64, 220.0)
    images = [hsw.render(hsw.Scene(volume=volume, shading=False, lights=[hsw.Light(d)]), camera)
              for d in ((1, 0, 0), (0, 0, 1))]
    assert images[0].max() > 0.1
    assert np.array_equal(images[0], images[1])


def test_early_ray_termination_changes_little_and_opaque_pixels_stay_opaque():
    volume = head_phantom((48, 48, 40))
    scene = hsw.Scene(volume=volume, transfer=hsw.TransferFunction.ct_bone())
    camera = orbit_camera(_centre(volume), 450.0, (0.5, -1.0, 0.2), False, 96, 230.0)
    exact = hsw.render(scene, camera, max_ray_opacity=1.0)
    early = hsw.render(scene, camera, max_ray_opacity=0.95)
    assert exact[..., 3].max() > 0.95
    assert np.abs(exact - early).max() < 0.06  # what is skipped is at most 5 % of the light, times colour <= 1.2


def test_camera_inside_or_behind_volume_renders_what_is_in_front():
    volume = head_phantom((40, 40, 36), spacing=(5, 5, 5))
    scene = hsw.Scene(volume=volume, transfer=hsw.TransferFunction.ct_skin(0.2))
    inside = hsw.Camera.look_at((0, 0, 0), (0, 1, 0), width=64, height=64, fov_degrees=70, near=1.0)
    image = hsw.render(scene, inside, max_ray_opacity=1.0)
    assert np.isfinite(image).all() and image[..., 3].max() > 0.05
    assert psnr(image, hsw.render_reference(scene, inside)) > 30.0
    behind = hsw.Camera.look_at((0, 600, 0), (0, 900, 0), width=32, height=32, fov_degrees=40)
    assert np.count_nonzero(hsw.render(scene, behind)) == 0


@pytest.mark.parametrize("perspective", [False, True])
def test_far_plane_through_the_volume_removes_what_lies_beyond(perspective):
    # The far plane through the volume's centre, 400 from the eye, removes what a cutting plane there would.
    volume = head_phantom((40, 40, 32), spacing=(4, 4, 4.5))
    centre = _centre(volume)
    scene = hsw.Scene(volume=volume, transfer=hsw.TransferFunction.ct_skin(0.4))
    d = np.array((0.4, -1.0, 0.3)) / np.linalg.norm((0.4, -1.0, 0.3))
    view = {"fov_degrees": 2 * np.degrees(np.arctan(110 / 400))} if perspective else {"ortho_scale": 220}
    clipped = hsw.Camera.look_at(centre + 400 * d, centre, width=96, height=96, far=400.0, **view)
    image = hsw.render(scene, clipped, max_ray_opacity=1.0)
    # Measured 48.2 dB (orthographic) and 47.4 dB (perspective); the unclipped render is 31.1 and 40.9 dB from it.
    assert psnr(image, hsw.render_reference(scene, clipped)) > 44.0
    unclipped = hsw.Camera.look_at(centre + 400 * d, centre, width=96, height=96, **view)
    halved = hsw.Scene(volume=volume, transfer=scene.transfer, cutting_planes=[hsw.CuttingPlane(centre, -d)])
    # The same plane, taken from the projection rather than given: measured to differ by 1.2e-7 at most.
    np.testing.assert_allclose(image, hsw.render(halved, unclipped, max_ray_opacity=1.0), atol=1e-5)


def test_an_oblique_view_from_inside_keeps_the_intermediate_image_bounded():
    """Inside the head, looking obliquely to the principal axis: the base plane is strongly foreshortened, and an
    automatic sampling rate must not follow it to an intermediate image hundreds of times the output."""
    volume = head_phantom((32, 32, 28), spacing=(2, 2, 2))
    scene = hsw.Scene(volume=volume, transfer=hsw.TransferFunction.ct_skin(0.4))
    direction = np.array([-0.45, -0.64, 0.62])
    camera = hsw.Camera.look_at(8 * direction, -40 * direction, width=96, height=96, fov_degrees=60.0)
    stats: dict = {}
    image = hsw.render(scene, camera, stats=stats, max_ray_opacity=1.0)
    # Without the bound: 6070 x 3755 pixels (2470 times the output), 0.8 s. With it 469 x 293.
    assert stats["intermediate_width"] * stats["intermediate_height"] <= 16 * 96 * 96
    assert stats["rays_lost"] == 0
    # Measured 33.3 dB (33.2 dB with the unbounded image).
    assert psnr(image, hsw.render_reference(scene, camera)) > 32.0
    # Wider, along the volume's diagonal, some rays leave the principal axis by more than 90 degrees: reported.
    wide = hsw.Camera.look_at(np.full(3, 4.6), np.full(3, -23.0), width=64, height=64, fov_degrees=80.0)
    hsw.render(scene, wide, stats=stats)
    assert stats["rays_lost"] == 1


def test_sampling_rate_one_is_classic_shear_warp():
    volume = head_phantom((40, 44, 36))
    scene = hsw.Scene(volume=volume)
    camera = orbit_camera(_centre(volume), 400.0, (0.3, -1.0, 0.2), False, 200, 220.0)
    stats: dict = {}
    hsw.render(scene, camera, sampling_rate=1.0, stats=stats)
    assert stats["sampling_rate_i"] == 1.0 and stats["intermediate_width"] < 80
    hsw.render(scene, camera, stats=stats)
    assert stats["sampling_rate_i"] > 1.5  # matches the 200-pixel output, not the 40-voxel volume


def test_concurrent_renders_from_python_threads_agree():
    # Each Python thread keeps its own buffers and worker pool; a shared volume's classification cache is
    # built once under its lock. Renders running at the same time must give the images of renders one by one.
    from concurrent.futures import ThreadPoolExecutor

    volume = head_phantom((40, 44, 36))
    scene = hsw.Scene(volume=volume, transfer=hsw.TransferFunction.ct_bone())
    cameras = [orbit_camera(_centre(volume), 400.0, (0.4, -1.0, 0.2 * n), n % 2 == 0, 96, 220.0) for n in range(6)]
    alone = [hsw.render(scene, camera, threads=2) for camera in cameras]
    with ThreadPoolExecutor(max_workers=3) as pool:
        together = list(pool.map(lambda camera: hsw.render(scene, camera, threads=2), cameras))
    for a, b in zip(alone, together, strict=True):
        assert np.array_equal(a, b)


def test_render_buffers_serve_one_render_at_a_time():
    from concurrent.futures import ThreadPoolExecutor

    from hybrid_shearwarp import _core
    from hybrid_shearwarp.core.render import _native_scene, _settings

    volume = head_phantom((96, 96, 96))
    scene = hsw.Scene(volume=volume, transfer=hsw.TransferFunction.ct_skin())
    camera = orbit_camera(_centre(volume), 400.0, (0.4, -1.0, 0.5), True, 512, 220.0)
    native, settings = _native_scene(scene, camera), _settings({"threads": 1})
    shared = _core.RenderBuffers()
    expected, _, _ = _core.render(native, settings, shared)  # classification done: what follows only renders
    # Renders on three threads with the same buffers, started together: each takes tens of milliseconds, so
    # they overlap. Those that find the buffers busy are refused with a clear message; none runs on top of
    # another (which would corrupt both images).

    def attempt(_: int) -> str:
        try:
            image, _, _ = _core.render(native, settings, shared)
        except ValueError as exc:
            assert "in use by a render running on another thread" in str(exc)
            return "refused"
        assert np.array_equal(image, expected)
        return "rendered"

    with ThreadPoolExecutor(max_workers=3) as pool:
        outcomes = list(pool.map(attempt, range(12)))
    assert "rendered" in outcomes and "refused" in outcomes
