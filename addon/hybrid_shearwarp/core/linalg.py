"""3x3 determinants and inverse transposes without LAPACK.

``np.linalg.inv`` goes through LAPACK's ``dgesv``, which the OpenBLAS bundled with numpy runs on its thread pool
even for a 3x3 matrix; the pool's threads then spin (``sched_yield``) for about a tenth of a second and take the
cores from the render that follows. Measured in the Blender engine: renders 1.5x slower. The scene's few small
matrices are therefore handled here, in closed form.
"""

from __future__ import annotations

import numpy as np


def _cofactors_and_determinant(linear: np.ndarray) -> tuple[np.ndarray, float]:
    # In plain floats: np.cross on 3-vectors costs some 60 us a call (axis handling), and the add-on takes one
    # normal matrix per object instance (5k instances of a scatter: 1.0 s of a 2.6 s export).
    (a, b, c), (d, e, f), (g, h, i) = np.asarray(linear, dtype=np.float64)[:3, :3].tolist()
    cofactors = np.array([[e * i - f * h, f * g - d * i, d * h - e * g],
                          [h * c - i * b, i * a - g * c, g * b - h * a],
                          [b * f - c * e, c * d - a * f, a * e - b * d]])
    return cofactors, a * cofactors[0, 0] + b * cofactors[0, 1] + c * cofactors[0, 2]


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
