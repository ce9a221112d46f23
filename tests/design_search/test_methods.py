"""The search methods on the tiny library: exhaustive = brute-force optimum, the GA finds it,
random sampling returns a valid design."""

from __future__ import annotations

import json

import pytest
from helpers import BATCH, KNOWN, MAXM

from modarm_jax.design_search import FINAL_IK, count_designs, enumerate_designs, search
from modarm_jax.reach import evaluate


def test_exhaustive_is_the_brute_force_optimum(tiny_library, tasks, exhaustive):
    designs = list(enumerate_designs(tiny_library, MAXM))
    assert len(designs) == count_designs(tiny_library, MAXM) == 156 == exhaustive.num_evaluated
    assert len(set(designs)) == len(designs)
    ev = evaluate(tiny_library, designs, tasks, ik_config=FINAL_IK, chunk=64)
    best = float(ev.total_score.max())
    assert exhaustive.feasible and exhaustive.failures == ()
    assert exhaustive.score == pytest.approx(best, abs=1e-6)
    # hand reasoning: the 2-joint arm the targets were made with is the cheapest that reaches
    assert exhaustive.design == KNOWN
    d = tiny_library.design(KNOWN)
    assert exhaustive.score == pytest.approx(2 * 10 - 2 * (0.1 * d.num_joints + 0.1 * d.mass))
    assert exhaustive.mass == pytest.approx(d.mass) and exhaustive.num_joints == 2
    assert len(exhaustive.runners_up) == 5
    assert all(c.score <= exhaustive.score for c in exhaustive.runners_up)
    text = str(exhaustive)
    assert "base -> roll -> pitch -> link_300 -> gripper" in text and "feasible: yes" in text
    js = json.loads(json.dumps(exhaustive.to_json()))
    assert js["feasible"] and js["design"] == list(KNOWN) and len(js["tasks"]) == 2


def test_ga_finds_the_exhaustive_optimum(ga, exhaustive, tiny_library):
    assert ga.method == "ga" and ga.num_evaluated <= 120
    assert ga.feasible
    assert ga.score == pytest.approx(exhaustive.score, abs=1e-6)
    tiny_library.design(ga.design)


def test_random_returns_a_valid_design(tiny_library, tasks):
    r = search(tasks, tiny_library, "random", max_modules=MAXM, budget=64, batch_sizes=BATCH, key=1)
    d = tiny_library.design(r.design)
    assert len(d) <= MAXM and r.num_evaluated == 64 and r.method == "random"
    assert r.q.shape == (2, d.num_joints)
