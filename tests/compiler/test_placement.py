"""A design placed in frames: every joint in chain order and every link once."""

from __future__ import annotations

import numpy as np
from helpers import random_designs

from modarm_jax.compiler import assemble


def test_assemble_places_every_joint_and_link(library):
    for d in random_designs(library, np.random.default_rng(0), 5):
        placed = assemble(d)
        assert placed.num_joints == d.num_joints
        assert len(placed.links) == sum(len(m.links) for m in d.modules)
        assert [j.lower for j in placed.joints] == [j.lower for m in d.modules for j in m.joints]
        assert all(0 <= pl.frame <= placed.num_joints for pl in placed.links)
        assert placed.mass == d.mass
