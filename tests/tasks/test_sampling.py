"""sample_tasks: bounds, the base and target cells kept free, determinism per key."""

from __future__ import annotations

import jax
import numpy as np

from modarm_jax.tasks import BASE_KEEPOUT, sample_tasks


def test_sample_tasks_respects_bounds_base_and_target_cells():
    t = sample_tasks(jax.random.PRNGKey(0), 200, p_o=0.3)
    pos = np.asarray(t.position)
    assert np.all(pos[:, :2] >= -0.5) and np.all(pos[:, :2] <= 0.5)
    assert np.all(pos[:, 2] >= 0) and np.all(pos[:, 2] <= 1)
    np.testing.assert_allclose(np.linalg.norm(t.direction, axis=1), 1, atol=1e-6)
    assert t.box_mask.sum() > 200  # p_o = 0.3 fills many cells
    for k in range(len(t)):
        b = t.boxes(k)
        inside = np.all((pos[k] >= b[:, 0]) & (pos[k] <= b[:, 1]), axis=1)
        assert not inside.any()
        lo, hi = BASE_KEEPOUT
        assert not np.any(np.all(b[:, 0] < hi, axis=1) & np.all(b[:, 1] > lo, axis=1))
    # same key, same tasks
    t2 = sample_tasks(jax.random.PRNGKey(0), 200, p_o=0.3)
    np.testing.assert_array_equal(t2.box_mask, t.box_mask)
    np.testing.assert_array_equal(t2.position, t.position)
