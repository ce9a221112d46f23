"""The Q-network bundled with the library (library/networks/ddqn_per): it matches the bundled
modules, and its greedy designs reach a good share of random targets of the environment's
distribution (it was trained on them; an untrained network reaches almost none)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from modarm_jax.design_search import beam_search, network_q_fn
from modarm_jax.kinematics import module_tables
from modarm_jax.reach import evaluate
from modarm_jax.rl import load_params
from modarm_jax.tasks import make_tasks

N = 16


def test_bundled_network_builds_designs_that_reach_random_targets(library):
    params, ck = load_params(library.path / "networks" / "ddqn_per", library)
    assert ck.module_names == list(library.names)
    rng = np.random.default_rng(1)
    pos = rng.uniform([-0.5, -0.5, 0.0], [0.5, 0.5, 1.0], size=(N, 3))
    d = rng.normal(size=(N, 3))
    tasks = make_tasks(pos, d / np.linalg.norm(d, axis=1, keepdims=True))  # paper's tolerances
    q_fn = network_q_fn(jax.tree.map(jnp.asarray, params))
    tables = module_tables(library)
    designs = []
    for i in range(N):  # the greedy design for each target alone
        one = make_tasks(pos[i : i + 1], tasks.direction[i : i + 1])
        res = beam_search(q_fn, tables, one, beam_width=1, max_candidates=1)
        designs.append([library.names[k] for k in res.modules[0] if k >= 0])
    ev = evaluate(library, designs, tasks, key=jax.random.PRNGKey(0))  # one batched, exact check
    reached = int(np.trace(ev.reached))
    assert reached >= N // 3, f"greedy designs reached only {reached}/{N} random targets"
