"""Host-side geometry: URDF roll-pitch-yaw, MJCF sizes and covering spheres."""

from __future__ import annotations

import numpy as np
import pytest

from modarm_jax.kinematics import covering_spheres, mjcf_size, rpy_from_matrix


def _rpy_matrix(r, p, y):
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return Rz @ Ry @ Rx


@pytest.mark.parametrize("pitch", [0.3, np.pi / 2, -np.pi / 2])
def test_rpy_from_matrix_reproduces_the_rotation(pitch):
    R = _rpy_matrix(0.7, pitch, -1.1)
    np.testing.assert_allclose(_rpy_matrix(*rpy_from_matrix(R)), R, atol=1e-12)


def test_mjcf_size_halves_extents_and_lengths():
    assert mjcf_size("box", (0.2, 0.4, 0.6)) == (0.1, 0.2, 0.3)
    assert mjcf_size("cylinder", (0.05, 0.3)) == (0.05, 0.15)
    assert mjcf_size("sphere", (0.04,)) == (0.04,)


def test_covering_spheres_cover_box_and_cylinder():
    rng = np.random.default_rng(0)
    half = np.array([0.05, 0.2, 0.1])
    pts = rng.uniform(-half, half, (2000, 3))
    cyl = rng.uniform([-1, -1, -0.25], [1, 1, 0.25], (4000, 3))
    cyl = cyl[np.hypot(cyl[:, 0], cyl[:, 1]) <= 1] * [0.04, 0.04, 1]
    for kind, size, p in [("box", tuple(half), pts), ("cylinder", (0.04, 0.25), cyl)]:
        spheres = covering_spheres(kind, size)
        c = np.stack([s[0] for s in spheres])
        r = np.array([s[1] for s in spheres])
        d = np.linalg.norm(p[:, None] - c[None], axis=-1)
        assert np.all(np.any(d <= r[None] + 1e-12, axis=1))
