"""Connector rules of an imported Timor library: Library.design, the design generators, the beam
search and the env mask respect them, and the design search runs on imported libraries (one and
two joints per module). The fixture modules.json is described in conftest.py.
"""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from modarm_jax.design_search import (
    beam_search,
    count_designs,
    crossover,
    enumerate_designs,
    module_sets,
    mutate,
    random_design,
    task_features,
)
from modarm_jax.errors import DesignError
from modarm_jax.library import import_timor


def test_connector_rules_in_the_library(lib):
    assert lib.has_connector_rules
    assert not lib.can_follow("adapter_80_50", "gripper")
    assert lib.can_follow("adapter_80_50", "small_gripper")
    assert not lib.can_follow("revolute_joint", "small_gripper")
    assert lib.can_follow("pedestal_base", "powerball_pb")
    F = lib.follow_matrix
    assert F.shape == (7, 7) and F.dtype == bool and not F.flags.writeable
    for (i, a), (j, b) in itertools.product(enumerate(lib.names), repeat=2):
        assert F[i, j] == lib.can_follow(a, b)
    with pytest.raises(DesignError) as info:
        lib.design(["pedestal_base", "revolute_joint", "adapter_80_50", "gripper"])
    msg = str(info.value)
    assert "'gripper' at position 3 cannot follow 'adapter_80_50'" in msg
    assert "size [0.05]" in msg and "size [0.08]" in msg and "gender 'm'" in msg
    with pytest.raises(DesignError, match="'small_gripper' at position 2 cannot follow"):
        lib.design(["pedestal_base", "revolute_joint", "small_gripper"])
    lib.design(["pedestal_base", "revolute_joint", "adapter_80_50", "small_gripper"])


def _valid(lib, d) -> bool:
    try:
        lib.design(d)
        return True
    except DesignError:
        return False


def test_enumeration_and_counting_respect_the_rules(lib):
    kinds = module_sets(lib)
    for n in (2, 3, 4, 5):
        got = list(enumerate_designs(lib, n))
        brute = [
            (b, *mid, e)
            for k in range(n - 1)
            for b in kinds.bases
            for mid in itertools.product(kinds.middles, repeat=k)
            for e in kinds.ends
            if _valid(lib, (b, *mid, e))
        ]
        assert got == brute  # same designs, same order (shortest first)
        assert count_designs(lib, n) == len(got)
    assert (
        count_designs(lib, 3) == 5
    )  # base->gripper, and base->{joint, PB, link}->gripper, adapter->small


def test_random_mutation_and_crossover_respect_the_rules(lib):
    rng = np.random.default_rng(1)
    s = module_sets(lib)
    designs = [random_design(rng, lib, 6) for _ in range(300)]
    assert all(_valid(lib, d) and 2 <= len(d) <= 6 for d in designs)
    assert {len(d) for d in designs} == {2, 3, 4, 5, 6}
    assert any("small_gripper" in d for d in designs) and any("gripper" in d for d in designs)
    changed = 0
    for a, b in zip(designs[::2], designs[1::2], strict=True):
        m = mutate(rng, a, s, 6)
        c = crossover(rng, a, b, 6, s)
        assert _valid(lib, m) and _valid(lib, c) and len(m) <= 6 and len(c) <= 6
        changed += m != a
    assert changed > 100


def test_beam_search_and_env_mask_respect_the_rules(lib):
    import jax.numpy as jnp

    from modarm_jax.kinematics import module_tables
    from modarm_jax.rl import ActionTable, make_env
    from modarm_jax.tasks import make_tasks

    tables = module_tables(lib)
    M = len(lib.names)
    rng = np.random.default_rng(0)
    feats = task_features(make_tasks([[0.3, 0.0, 0.5]], [[0.0, 0.0, 1.0]]))

    def q_fn(partial, feats):  # random values: the masks alone decide validity
        return rng.normal(size=(partial.shape[0], M))

    res = beam_search(q_fn, tables, feats, beam_width=6, max_modules=5, follow=lib.follow_matrix)
    found = [[lib.names[i] for i in row if i >= 0] for row in res.modules]
    assert found and all(_valid(lib, d) for d in found)
    loose = beam_search(q_fn, tables, feats, beam_width=6, max_modules=5)
    assert not all(_valid(lib, [lib.names[i] for i in row if i >= 0]) for row in loose.modules)

    table = ActionTable(
        is_base=tables.is_base,
        is_end_effector=tables.is_end_effector,
        mass=tables.mass,
        num_joints=tables.num_joints,
        follow=jnp.asarray(lib.follow_matrix),
    )
    env = make_env(table, lambda *a: jnp.asarray(False))
    idx = {n: i for i, n in enumerate(lib.names)}

    def allowed(names):
        config = jnp.asarray([idx[n] for n in names] + [-1] * (15 - len(names)), jnp.int32)
        return {lib.names[i] for i in np.flatnonzero(np.asarray(env.action_mask(config)))}

    assert allowed([]) == {"pedestal_base"}
    assert allowed(["pedestal_base", "adapter_80_50"]) == {"small_gripper"}
    assert allowed(["pedestal_base", "powerball_pb"]) == set(lib.names) - {
        "pedestal_base", "small_gripper"
    }  # fmt: skip
    assert allowed(["pedestal_base", "powerball_pb", "gripper"]) == set()
    no_rules = make_env(table.replace(follow=None), lambda *a: jnp.asarray(False))
    config = jnp.asarray([idx["pedestal_base"], idx["adapter_80_50"]] + [-1] * 13, jnp.int32)
    assert int(np.sum(no_rules.action_mask(config))) == M - 1


# ------------------------------------------------------------------------------ search
# The device IK compiles per table shape: the default test uses a one-joint-per-module import
# (the shapes of tests/design_search/test_search.py); the two-joint library (twice the chain slots, several
# CPU minutes of compilation) runs with --runslow.


def _tasks_of(lib, names, qs, tool_pose):
    from modarm_jax.tasks import make_tasks

    poses = [tool_pose(lib, names, q) for q in qs]
    return make_tasks([T[:3, 3] for T in poses], [T[:3, 2] for T in poses], eps_p=0.05)


def test_search_runs_on_an_imported_library(tmp_path, timor_data, tool_pose):
    from modarm_jax.design_search import search

    data = {"modules": [m for m in timor_data["modules"] if m["header"]["ID"] != "300"]}
    src = tmp_path / "modules.json"
    src.write_text(json.dumps(data))
    lib = import_timor(src, tmp_path / "lib", skip_unsupported=True).library
    assert lib.max_joints_per_module == 1 and count_designs(lib, 4) == 10
    names = ("pedestal_base", "revolute_joint", "revolute_joint", "gripper")
    tasks = _tasks_of(lib, names, ([0.4, 0.9], [-1.2, 0.5]), tool_pose)
    r = search(tasks, lib, "exhaustive", max_modules=4, budget=10, batch_sizes=(64,), top_k=1,
               key=0, progress=False)  # fmt: skip
    assert r.num_evaluated == 10 and _valid(lib, r.design)
    assert r.feasible and r.design == names


@pytest.mark.slow
def test_search_with_two_joint_modules(lib, tool_pose):
    from modarm_jax.design_search import GAConfig, search

    names = ("pedestal_base", "powerball_pb", "gripper")
    tasks = _tasks_of(lib, names, ([0.4, 0.9], [-1.2, 0.5]), tool_pose)
    ex = search(tasks, lib, "exhaustive", max_modules=3, budget=5, batch_sizes=(64,), top_k=1,
                key=0, progress=False)  # fmt: skip
    assert ex.num_evaluated == 5 and _valid(lib, ex.design)
    assert ex.feasible and ex.design == names
    ga = search(tasks, lib, "ga", max_modules=4, budget=12, batch_sizes=(64,), top_k=1, key=1,
                ga=GAConfig(population=6), progress=False)  # fmt: skip
    assert _valid(lib, ga.design) and ga.num_evaluated <= 12
