"""3x3 determinants and inverse transposes without LAPACK.

``np.linalg.inv`` goes through LAPACK's ``dgesv``, which the OpenBLAS bundled with numpy runs on its thread pool
even for a 3x3 matrix; the pool's threads then spin (``sched_yield``) for about a tenth of a second and take the
cores from the render that follows. Measured in the Blender engine: renders 1.5x slower. The scene's few small
matrices are therefore handled here, in closed form.
"""

from __future__ import annotations

import numpy as np


def _cofactors_and_determinants(linear: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The cofactor matrices and determinants of the upper-left 3x3 blocks of ``linear`` (..., >= 3, >= 3),
    entry by entry across the stack: np.cross and LAPACK cost more than the arithmetic for such small matrices,
    and a scatter's thousands of instances go through here at once."""
    m = np.asarray(linear, dtype=np.float64)[..., :3, :3]
    (a, b, c), (d, e, f), (g, h, i) = (np.moveaxis(row, -1, 0) for row in np.moveaxis(m, -2, 0))
    cofactors = np.stack([e * i - f * h, f * g - d * i, d * h - e * g,
                          h * c - i * b, i * a - g * c, g * b - h * a,
                          b * f - c * e, c * d - a * f, a * e - b * d], axis=-1).reshape(m.shape)
    return cofactors, a * cofactors[..., 0, 0] + b * cofactors[..., 0, 1] + c * cofactors[..., 0, 2]


def determinant3(linear: np.ndarray) -> float:
    """The determinant of the upper-left 3x3 block."""
    return float(_cofactors_and_determinants(linear)[1])


def inverse_transpose3(linear: np.ndarray) -> np.ndarray:
    """``inv(linear).T`` of the upper-left 3x3 block (how normals transform). Raises ``ValueError`` when the
    block is singular."""
    cofactors, det = _cofactors_and_determinants(linear)
    if det == 0 or not np.isfinite(det):
        raise ValueError("singular 3x3 matrix")
    return cofactors / det


def normal_matrices(linear: np.ndarray) -> np.ndarray:
    """How normals transform under each of a stack of (K, 3, 3) matrices: the inverse transpose, or where a matrix
    is singular (a zero scale) the matrix itself, which keeps the directions it can."""
    cofactors, det = _cofactors_and_determinants(linear)
    regular = (det != 0) & np.isfinite(det)
    out = np.array(linear, dtype=np.float64)[..., :3, :3]
    out[regular] = cofactors[regular] / det[regular, None, None]
    return out
