"""Q-networks for the beam search: network_q_fn of fresh parameters drives it; the network
bundled with the library (library/networks/ddqn_per) matches the bundled modules, and its
greedy designs reach a good share of random targets of the environment's distribution (it was
trained on them; an untrained network reaches almost none)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import MAXM

from modarm_jax.design_search import beam_search, network_q_fn
from modarm_jax.kinematics import module_tables
from modarm_jax.reach import evaluate
from modarm_jax.rl import load_params
from modarm_jax.tasks import make_tasks

N = 16


@pytest.mark.slow  # 16 designs x 16 tasks on the bundled library (~15-45 s)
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
    # the network was trained under the paper's acceptance: its designs are judged by it
    ev = evaluate(library, designs, tasks, key=jax.random.PRNGKey(0), constraints="paper")
    reached = int(np.trace(ev.reached))
    assert reached >= N // 3, f"greedy designs reached only {reached}/{N} random targets"


def test_network_q_fn_drives_the_beam_search(tiny_library, tasks):
    import jax

    from modarm_jax.design_search import network_q_fn
    from modarm_jax.kinematics import module_tables
    from modarm_jax.rl import QNetwork

    M = len(tiny_library.modules)
    net = QNetwork(num_modules=M, hidden=16, embed=8)
    params = net.init(jax.random.PRNGKey(0), jnp.full((15,), -1, jnp.int32), jnp.zeros(6),
                      jnp.zeros((8, 8, 4), bool))  # fmt: skip
    res = beam_search(network_q_fn(params), module_tables(tiny_library), tasks, beam_width=4,
                      max_modules=MAXM)  # fmt: skip
    assert len(res.modules) > 0 and np.all(np.diff(res.value) <= 0)
    for row in res.modules:
        d = tiny_library.design([tiny_library.names[i] for i in row if i >= 0])
        assert len(d) <= MAXM
