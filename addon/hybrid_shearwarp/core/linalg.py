"""3x3 determinants and inverse transposes without LAPACK.

``np.linalg.inv`` goes through LAPACK's ``dgesv``, which the OpenBLAS bundled with numpy runs on its thread pool
even for a 3x3 matrix; the pool's threads then spin (``sched_yield``) for about a tenth of a second and take the
cores from the render that follows. Measured in the Blender engine: renders 1.5x slower. The scene's few small
matrices are therefore handled here, in closed form.
"""

from __future__ import annotations

import numpy as np


def _cofactors_and_determinant(linear: np.ndarray) -> tuple[np.ndarray, float]:
    rows = np.asarray(linear, dtype=np.float64)[:3, :3]
    cofactors = np.array([np.cross(rows[1], rows[2]), np.cross(rows[2], rows[0]), np.cross(rows[0], rows[1])])
    return cofactors, float((rows[0] * cofactors[0]).sum())


def determinant3(linear: np.ndarray) -> float:
    """The determinant of the upper-left 3x3 block."""
    return _cofactors_and_determinant(linear)[1]


def inverse_transpose3(linear: np.ndarray) -> np.ndarray:
    """``inv(linear).T`` of the upper-left 3x3 block (how normals transform). Raises ``ValueError`` when the
    block is singular."""
    cofactors, det = _cofactors_and_determinant(linear)
    if det == 0 or not np.isfinite(det):
        raise ValueError("singular 3x3 matrix")
    return cofactors / det
