"""Seeded random scenes, cameras and settings: every render returns a finite image of the requested size or
raises ValueError, never anything else (a crash in the native module would take Blender down with it)."""

from __future__ import annotations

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
