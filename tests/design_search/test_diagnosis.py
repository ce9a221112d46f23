"""Why a task is missed: a target out of reach is diagnosed as such."""

from __future__ import annotations

import numpy as np
from design_search.search_cases import EPS_N, EPS_P
from helpers import BATCH, MAXM

from modarm_jax.design_search import search
from modarm_jax.tasks import make_tasks


def test_infeasible_corner_target_is_out_of_reach(tiny_library, tasks):
    pos = [np.asarray(tasks.position[0]), [0.55, 0.55, 0.55]]  # corner, 0.95 m from the base
    far = make_tasks(pos, [np.asarray(tasks.direction[0]), [0, 0, 1]], eps_p=EPS_P, eps_n=EPS_N)
    r = search(far, tiny_library, "random", max_modules=MAXM, budget=64, batch_sizes=BATCH, key=0)
    assert not r.feasible and not r.reached[1]
    (f,) = [f for f in r.failures if f.task == 1]
    assert f.reason == "out of reach" and "closest approach" in f.detail
    assert "out of reach" in str(r)
    assert r.to_json()["tasks"][1]["failure"]["reason"] == "out of reach"
