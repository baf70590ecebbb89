"""core.linalg: the closed-form 3x3 inverse transpose and determinant against numpy's LAPACK ones."""

from __future__ import annotations

import numpy as np
import pytest

from hybrid_shearwarp.core.linalg import determinant3, inverse_transpose3


def test_matches_lapack_on_random_and_affine_matrices() -> None:
    rng = np.random.default_rng(7)
    for _ in range(200):
        m = rng.normal(size=(4, 4)) * rng.uniform(1e-3, 1e3)
        block = m[:3, :3]
        # Relative tolerance: double rounding of cofactors vs LU, for condition numbers of random matrices.
        np.testing.assert_allclose(inverse_transpose3(m), np.linalg.inv(block).T, rtol=1e-9, atol=1e-12)
        assert determinant3(m) == pytest.approx(np.linalg.det(block), rel=1e-9)


def test_mirror_keeps_normals_outward_and_singular_raises() -> None:
    mirror = np.diag([-1.0, 2.0, 3.0])
    np.testing.assert_allclose(inverse_transpose3(mirror), np.diag([-1.0, 0.5, 1 / 3]))
    assert determinant3(mirror) == -6.0
    with pytest.raises(ValueError, match="singular"):
        inverse_transpose3(np.diag([1.0, 0.0, 1.0]))
