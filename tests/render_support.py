"""Shared helpers for the renderer tests: data sets, seeded views, image metrics."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import hybrid_shearwarp as hsw
from hybrid_shearwarp.core import shapes

BRAINSMALL = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "brainsmall.den"
BRAINSMALL_SHAPE = (84, 128, 128)  # (nz, ny, nx)


def brainsmall_volume() -> hsw.Volume:
    """The paper's MRI head, read straight from the .den file (independently of the package's readers)."""
    if not BRAINSMALL.exists():
        pytest.skip(f"brainsmall.den not found at {BRAINSMALL} (shared data is not checked in)")
    raw = np.frombuffer(BRAINSMALL.read_bytes(), dtype=np.uint8)
    data = raw[-int(np.prod(BRAINSMALL_SHAPE)):].reshape(BRAINSMALL_SHAPE)
    return hsw.Volume(np.ascontiguousarray(data), np.diag([1.0, 1.0, 1.0, 1.0]))


def psnr(image: np.ndarray, reference: np.ndarray) -> float:
    """Peak signal-to-noise ratio in dB over all four channels, peak 1.0."""
    mse = float(np.mean((image.astype(np.float64) - reference) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(1.0 / mse)


def orbit_camera(
    centre: np.ndarray, radius: float, direction: np.ndarray, perspective: bool, size: int, extent: float,
    up: tuple[float, float, float] = (0.0, 0.0, 1.0),
) -> hsw.Camera:
    """A camera on a sphere around ``centre`` looking at it along ``-direction``; ``extent`` is the world size
    the view must show."""
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    eye = centre + radius * d
    if abs(np.dot(d, up)) > 0.99:
        up = (0.0, 1.0, 0.0)
    if perspective:
        fov = np.degrees(2 * np.arctan(0.5 * extent / radius))
        return hsw.Camera.look_at(eye, centre, up, width=size, height=size, fov_degrees=fov)
    return hsw.Camera.look_at(eye, centre, up, width=size, height=size, ortho_scale=extent)


def view_directions(seed: int, count: int) -> list[np.ndarray]:
    """Axis-aligned, exact 45-degree, either side of a principal-axis switch, then seeded random views."""
    views = [np.array(v, float) for v in
             [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1),
              (1, 1, 0), (0, 1, -1), (-1, 0, 1), (1, 1, 1)]]
    for a in (44.5, 45.5):  # the x/y principal axis switches at 45 degrees
        t = np.radians(a)
        views.append(np.array([np.cos(t), np.sin(t), 0.3]))
    rng = np.random.default_rng(seed)
    while len(views) < count:
        v = rng.normal(size=3)
        views.append(v / np.linalg.norm(v))
    return views


def box_centre_size(volume: hsw.Volume) -> tuple[np.ndarray, np.ndarray]:
    """The centre and size of the box between a volume's outer voxel centres, in world units."""
    nx, ny, nz = volume.shape
    lo = (volume.index_to_world @ np.array([0, 0, 0, 1.0]))[:3]
    hi = (volume.index_to_world @ np.array([nx - 1, ny - 1, nz - 1, 1.0]))[:3]
    return (lo + hi) / 2, np.abs(hi - lo)


def figure4_props(volume: hsw.Volume) -> list[hsw.Mesh]:
    """The paper's Fig. 4 (two perpendicular translucent planes and an opaque sphere inside the head), plus a
    translucent box sticking out of the volume."""
    c, size = box_centre_size(volume)
    r = 0.5 * size
    return [
        shapes.quad(c, (0.8 * r[0], 0, 0), (0, 0, 0.8 * r[2]), (0.2, 0.5, 1.0, 0.4), name="plane xz"),
        shapes.quad(c, (0, 0.8 * r[1], 0), (0, 0, 0.8 * r[2]), (1.0, 0.6, 0.2, 0.4), name="plane yz"),
        shapes.uv_sphere(c + 0.3 * r * (1, -1, 0.5), 0.25 * r.min(), (0.9, 0.1, 0.1, 1.0), segments=16, rings=8),
        shapes.box(c + r * (0.5, 0.3, -0.4), c + r * (1.4, 0.9, 0.1), (0.2, 1.0, 0.3, 0.3), name="box"),
    ]
