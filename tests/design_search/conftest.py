"""Fixtures of the design-search tests: the tiny test library (156 designs of up to 5 modules)
and two tasks taken from the forward kinematics of a known design; one exhaustive search and one
GA search on them, shared by the test files.

Every search shares one scorer shape (64 designs x 2 tasks, 1 box) and one final-check shape, so
the device IK compiles twice for the whole package.
"""

from __future__ import annotations

import pytest
from design_search.search_cases import EPS_N, EPS_P
from helpers import BATCH, KNOWN, MAXM, mujoco_fk

from modarm_jax.design_search import GAConfig, search
from modarm_jax.tasks import make_tasks


@pytest.fixture(scope="session")
def tasks(tiny_library):
    poses = [mujoco_fk(tiny_library, KNOWN, q) for q in ([0.5, 0.8], [-1.0, -0.6])]
    return make_tasks([p for p, _ in poses], [n for _, n in poses], eps_p=EPS_P, eps_n=EPS_N)


@pytest.fixture(scope="session")
def exhaustive(tiny_library, tasks):
    return search(tasks, tiny_library, "exhaustive", max_modules=MAXM, budget=200,
                  batch_sizes=BATCH, key=0)  # fmt: skip


@pytest.fixture(scope="session")
def ga(tiny_library, tasks):
    return search(tasks, tiny_library, "ga", max_modules=MAXM, budget=120, batch_sizes=BATCH,
                  key=3, ga=GAConfig(population=24))  # fmt: skip
