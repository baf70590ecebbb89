"""A procedural CT-like head phantom, so demos and tests run without any data file."""

from __future__ import annotations

import numpy as np

from .scene import Volume


def head_phantom_array(shape: tuple[int, int, int] = (96, 96, 80), smooth: bool = True) -> np.ndarray:
    """Hounsfield-unit int16 array ``(nz, ny, nx)``: air, skin and soft tissue, skull, brain, ventricles, eyes.

    ``shape`` is ``(nx, ny, nz)``. The head is an ellipsoid filling ~85 % of the box, facing -y (anterior is -y
    in index space so that, with a RAS matrix whose y axis is negated, the face looks along +y).
    """
    nx, ny, nz = shape
    z, y, x = np.meshgrid(
        np.linspace(-1, 1, nz, dtype=np.float32),
        np.linspace(-1, 1, ny, dtype=np.float32),
        np.linspace(-1, 1, nx, dtype=np.float32),
        indexing="ij",
    )

    def ellipsoid(cx: float, cy: float, cz: float, rx: float, ry: float, rz: float) -> np.ndarray:
        return ((x - cx) / rx) ** 2 + ((y - cy) / ry) ** 2 + ((z - cz) / rz) ** 2

    hu = np.full(x.shape, -1000.0, dtype=np.float32)
    head = ellipsoid(0, 0, 0, 0.78, 0.86, 0.88)
    hu[head <= 1.0] = 20.0  # skin and soft tissue
    skull_outer = ellipsoid(0, 0.02, 0.05, 0.72, 0.8, 0.8)
    hu[skull_outer <= 1.0] = 900.0  # bone
    brain = ellipsoid(0, 0.02, 0.07, 0.64, 0.72, 0.71)
    hu[brain <= 1.0] = 35.0
    for cx in (-0.12, 0.12):
        hu[ellipsoid(cx, 0.05, 0.15, 0.07, 0.25, 0.12) <= 1.0] = 5.0  # ventricles
        hu[ellipsoid(cx * 2.4, -0.72, -0.1, 0.12, 0.1, 0.11) <= 1.0] = 10.0  # eyes
    hu[ellipsoid(0, -0.86, -0.2, 0.08, 0.1, 0.18) <= 1.0] = 30.0  # nose
    hu[(ellipsoid(0, 0.0, -0.75, 0.3, 0.3, 0.2) <= 1.0) & (brain > 1.0)] = 700.0  # skull base
    if smooth:
        # Partial-volume blur as a scanner gives: two passes of a separable [1, 2, 1] filter.
        for _ in range(2):
            for axis in range(3):
                hu = 0.25 * np.roll(hu, -1, axis) + 0.5 * hu + 0.25 * np.roll(hu, 1, axis)
    return np.round(hu).astype(np.int16)


def head_phantom(
    shape: tuple[int, int, int] = (96, 96, 80), spacing: tuple[float, float, float] = (2.2, 2.2, 2.6),
    centre: tuple[float, float, float] = (0.0, 0.0, 0.0), smooth: bool = True,
) -> Volume:
    """The phantom as a Volume in RAS-like world coordinates: ``spacing`` per voxel (mm by default, or pass
    metres), centred at ``centre``, anterior towards +y, superior +z."""
    data = head_phantom_array(shape, smooth)
    nx, ny, nz = shape
    sx, sy, sz = spacing
    matrix = np.diag([sx, -sy, sz, 1.0])
    matrix[:3, 3] = np.asarray(centre) - np.array([sx * (nx - 1) / 2, -sy * (ny - 1) / 2, sz * (nz - 1) / 2])
    return Volume(data, matrix)
