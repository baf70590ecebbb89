"""Seeded random scenes, cameras and settings: every render returns a finite image of the requested size or
raises ValueError, never anything else (a crash in the native module would take Blender down with it)."""

from __future__ import annotations

import functools

import numpy as np
import pytest

import hybrid_shearwarp as hsw
from hybrid_shearwarp.core import shapes


def _random_render(rng: np.random.Generator) -> None:
    dims = tuple(int(x) for x in rng.integers(1, 24, 3))
    matrix = np.eye(4)
    matrix[:3, :3] = rng.normal(size=(3, 3)) * rng.uniform(0.1, 3)
    if abs(np.linalg.det(matrix[:3, :3])) < 1e-3:
        return
    matrix[:3, 3] = rng.normal(size=3) * 10
    volume = hsw.Volume(rng.integers(0, 255, dims[::-1]).astype(np.uint8), matrix)
    meshes = [shapes.uv_sphere(rng.normal(size=3) * 20, rng.uniform(0.1, 20), (1, 0, 0, rng.uniform(0.1, 1)),
                               segments=8, rings=4)]
    if rng.random() < 0.5:
        meshes.append(shapes.quad(rng.normal(size=3) * 20, rng.normal(size=3) * 50, rng.normal(size=3) * 50,
                                  (0, 1, 0, 0.5)))
    planes = ([hsw.CuttingPlane(rng.normal(size=3) * 5, rng.normal(size=3), show=bool(rng.random() < 0.5))]
              if rng.random() < 0.4 else [])
    scene = hsw.Scene(volume=volume if rng.random() < 0.9 else None, meshes=meshes if rng.random() < 0.7 else [],
                      cutting_planes=planes)
    eye, target = rng.normal(size=3) * rng.choice([0.5, 5, 30, 200]), rng.normal(size=3) * 5
    width, height = int(rng.integers(1, 64)), int(rng.integers(1, 64))
    settings = {}
    if rng.random() < 0.3:
        settings["sampling_rate"] = float(rng.uniform(0.05, 4))
    if rng.random() < 0.3:
        settings["depth_samples"] = int(rng.integers(1, 5))
    try:
        if rng.random() < 0.5:
            camera = hsw.Camera.look_at(eye, target, width=width, height=height,
                                        fov_degrees=float(rng.uniform(1, 170)),
                                        near=float(rng.choice([1e-4, 0.01, 1, 10])))
        else:
            camera = hsw.Camera.look_at(eye, target, width=width, height=height,
                                        ortho_scale=float(rng.uniform(0.1, 200)),
                                        near=float(rng.choice([-100, 0.01, 5])))
        image = hsw.render(scene, camera, **settings)
    except ValueError:
        return
    assert image.shape == (height, width, 4) and image.dtype == np.float32
    assert np.isfinite(image).all()


@pytest.mark.parametrize("seed", range(4))
def test_random_scenes_render_or_raise_value_error(seed):
    rng = np.random.default_rng(1000 + seed)
    for _ in range(60):
        _random_render(rng)


@functools.cache
def _extreme_cases() -> dict[str, tuple[hsw.Scene, hsw.Camera]]:
    """Valid scenes and cameras at the edges of what the renderer takes (each first rendered in a process of its
    own, watching for crashes and hangs)."""
    rng = np.random.default_rng(7)
    volume = hsw.Volume(rng.integers(0, 255, (20, 21, 22)).astype(np.uint8), np.eye(4))
    transfer = hsw.TransferFunction([(0, 1, 1, 1, 0), (255, 1, 0.5, 0.2, 0.8)])
    sphere = shapes.uv_sphere((10, 10, 10), 3, (1, 0, 0, 0.5))
    huge = hsw.Mesh([(-1e20, -1e20, 0), (1e20, -1e20, 0), (0, 1e20, 0)], [(0, 1, 2)], (1, 0, 0, 0.5))
    degenerate = hsw.Mesh([(0, 0, 0), (0, 0, 0), (0, 0, 0), (1, 1, 1)], [(0, 1, 2), (0, 0, 0), (0, 1, 3)],
                          (1, 0, 0, 0.5))
    eye, target = (60.0, -60.0, 40.0), (10.0, 10.0, 10.0)
    through_eye = hsw.Mesh([(59, -60, 39), (61, -60, 39), (60, -60, 42)], [(0, 1, 2)], (1, 0, 0, 0.5))
    planes = [hsw.CuttingPlane((10, 10, 10), (np.cos(a), np.sin(a), 0.3), show=True) for a in np.linspace(0, 6, 100)]
    slab = hsw.Volume(np.ones((1, 30, 30), np.float32), np.eye(4))

    def camera(**kw: float) -> hsw.Camera:
        return hsw.Camera.look_at(kw.pop("eye", eye), kw.pop("target", target), width=64, height=48, **kw)

    def scene(**kw: object) -> hsw.Scene:
        return hsw.Scene(**{"volume": volume, "transfer": transfer, **kw})

    return {
        "field of view 179.9": (scene(), camera(fov_degrees=179.9)),
        "field of view 1e-6": (scene(), camera(fov_degrees=1e-6)),
        "ortho scale 1e-9": (scene(), camera(ortho_scale=1e-9)),
        "ortho scale 1e12": (scene(), camera(ortho_scale=1e12)),
        "eye inside the volume": (scene(meshes=[sphere]), camera(eye=(10, 10, 10), target=(0, 0, 0), fov_degrees=90)),
        "eye on a mesh vertex": (hsw.Scene(meshes=[sphere]),
                                 camera(eye=tuple(sphere.vertices[3]), target=(10, 10, 10), fov_degrees=60)),
        "one-slice volume": (hsw.Scene(volume=slab, transfer=transfer), camera(ortho_scale=40)),
        "1e20-sized triangle, perspective": (scene(meshes=[huge]), camera(fov_degrees=40)),
        "1e20-sized triangle, orthographic": (scene(meshes=[huge]), camera(ortho_scale=40)),
        "triangle around the eye": (scene(meshes=[through_eye]), camera(fov_degrees=40)),
        "degenerate triangles": (hsw.Scene(meshes=[degenerate]), camera(fov_degrees=40)),
        "100 cutting planes, shown": (scene(cutting_planes=planes), camera(fov_degrees=40)),
    }


@pytest.mark.parametrize("case", sorted(_extreme_cases()))
def test_extreme_but_valid_scenes_render(case):
    scene, camera = _extreme_cases()[case]
    image = hsw.render(scene, camera)
    assert image.shape == (48, 64, 4) and np.isfinite(image).all()
