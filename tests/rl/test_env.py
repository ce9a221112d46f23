"""Design environment: masks, rewards, obstacle grid, automatic reset, vmapping."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from modarm_jax.rl import EnvParams, cells_containing, make_env, make_toy_reach_fn, toy_module_table

# toy library: 0 base A, 1 base B, 2 joint, 3 link, 4 double joint, 5 short link, 6 end-effector
SLOTS = 4
PARAMS = EnvParams(w_j=0.2, w_m=1.0, target_low=(0.3, 0.0, 0.4), target_high=(0.3, 0.0, 0.4))


@pytest.fixture(scope="module")
def env():
    table, lengths = toy_module_table()
    e = make_env(table, make_toy_reach_fn(table, lengths), num_slots=SLOTS)
    step = jax.jit(e.step)
    reset = jax.jit(e.reset)
    mask = jax.jit(e.action_mask)
    return e, reset, step, mask


def rollout(env, actions, params=PARAMS, key=0):
    _, reset, step, _ = env
    obs, state = reset(jax.random.key(key), params)
    out = []
    for i, a in enumerate(actions):
        obs, state, r, d, info = step(jax.random.key(100 + i), state, jnp.int32(a), params)
        out.append((obs, state, float(r), bool(d), info))
    return out


def test_masks(env):
    _, _, _, mask = env
    empty = jnp.full((SLOTS,), -1, jnp.int32)
    np.testing.assert_array_equal(mask(empty), [1, 1, 0, 0, 0, 0, 0])  # base first
    np.testing.assert_array_equal(mask(jnp.array([0, -1, -1, -1])), [0, 0, 1, 1, 1, 1, 1])
    np.testing.assert_array_equal(mask(jnp.array([1, 2, 3, -1])), [0, 0, 1, 1, 1, 1, 1])
    assert not np.any(mask(jnp.array([0, 2, 6, -1])))  # nothing after an end-effector
    assert not np.any(mask(jnp.array([0, 2, 3, 2])))  # full


def test_reward_end_effector_is_design_score(env):
    # |target| = 0.5; [0, 2, 2, 6]: 2 joints, length 0.8 -> reached; mass 2.1
    steps = rollout(env, [0, 2, 2, 6])
    assert [s[3] for s in steps] == [False, False, False, True]
    assert [s[2] for s in steps[:3]] == [0.0, 0.0, 0.0]
    np.testing.assert_allclose(steps[-1][2], 10.0 - 0.2 * 2 - 1.0 * 2.1, rtol=1e-6)
    assert bool(steps[-1][4]["success"])
    np.testing.assert_array_equal(steps[-1][4]["final_config"], [0, 2, 2, 6])
    # [0, 3, 6]: no joints -> not reached -> F = -W_M * 1.5
    steps = rollout(env, [0, 3, 6])
    np.testing.assert_allclose(steps[-1][2], -1.5, rtol=1e-6)
    assert steps[-1][3] and not bool(steps[-1][4]["success"])


def test_reward_minus_one_at_nmax_without_end_effector(env):
    steps = rollout(env, [0, 2, 3, 2])
    assert [s[3] for s in steps] == [False, False, False, True]
    assert steps[-1][2] == -1.0
    # optional: charge the built design's cost on failure too (fail_cost = 1)
    steps = rollout(env, [0, 2, 3, 2], params=PARAMS.replace(fail_cost=1.0))
    nj, mass = 0 + 1 + 0 + 1, 1.0 + 0.5 + 0.4 + 0.5
    assert steps[-1][2] == pytest.approx(-1.0 - PARAMS.w_j * nj - PARAMS.w_m * mass)


def test_auto_reset(env):
    steps = rollout(env, [0, 2, 2, 6, 1])
    obs, state = steps[3][0], steps[3][1]  # after the terminal step: a fresh episode
    assert int(state.num_modules) == 0
    np.testing.assert_array_equal(obs.config, [-1] * SLOTS)
    np.testing.assert_array_equal(obs.mask, [1, 1, 0, 0, 0, 0, 0])
    assert int(steps[4][1].num_modules) == 1 and int(steps[4][0].config[0]) == 1


def test_invalid_action_ends_episode(env):
    steps = rollout(env, [2])  # not a base
    assert steps[0][3] and steps[0][2] == -1.0 and bool(steps[0][4]["invalid"])


def test_obstacles_never_in_base_or_target_cell(env):
    e, _, _, _ = env
    params = EnvParams(p_o=0.9)  # nearly full grid, random targets
    keys = jax.random.split(jax.random.key(0), 256)
    obs, state = jax.jit(jax.vmap(e.reset, in_axes=(0, None)))(keys, params)
    occ = np.asarray(state.occupancy)
    base = np.asarray(cells_containing(jnp.zeros(3)))
    assert base.sum() == 4 and base[3:5, 3:5, 0].all()  # the 4 floor cells around the origin
    assert not np.any(occ & base)
    target_cells = np.asarray(jax.vmap(cells_containing)(state.target_pos))
    assert np.all(target_cells.sum(axis=(1, 2, 3)) >= 1)
    assert not np.any(occ & target_cells)
    assert 0.8 < occ.mean() < 0.9  # the rest is drawn with p_o
    pos, d = np.asarray(state.target_pos), np.asarray(state.target_dir)
    assert np.all(pos >= [-0.5, -0.5, 0]) and np.all(pos <= [0.5, 0.5, 1])
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, rtol=1e-5)
    assert abs(d.mean(axis=0)).max() < 0.15  # roughly uniform on the sphere
    np.testing.assert_array_equal(obs.task[:, :3], pos)


def test_vmapped_step_over_envs_and_params(env):
    e, _, _, _ = env
    n = 3
    params = jax.tree.map(lambda x: jnp.stack([jnp.asarray(x)] * n), PARAMS)
    params = params.replace(w_m=jnp.array([0.0, 1.0, 2.0]))
    keys = jax.random.split(jax.random.key(0), n)
    step = jax.jit(jax.vmap(e.step))
    obs, state = jax.jit(jax.vmap(e.reset))(keys, params)
    for a in [0, 2, 2, 6]:
        obs, state, r, d, _ = step(keys, state, jnp.full((n,), a), params)
    np.testing.assert_allclose(r, 10.0 - 0.4 - 2.1 * np.array([0.0, 1.0, 2.0]), rtol=1e-6)
    assert np.all(np.asarray(d))


@pytest.mark.parametrize("E", [3, 10])
def test_step_batch_equals_vmapped_step(env, E):
    """The packed reach evaluation of step_batch gives exactly vmap(step)'s results, with one
    group (E = 3: a cond) and when more envs finish than one group holds (E = 10 -> groups
    of 4)."""
    e, _, _, _ = env
    keys = jax.random.split(jax.random.key(1), E)
    obs, state = jax.jit(jax.vmap(e.reset, in_axes=(0, None)))(keys, PARAMS)
    vstep = jax.jit(jax.vmap(e.step, in_axes=(0, 0, 0, None)))
    bstep = jax.jit(e.step_batch)
    rng = np.random.default_rng(0)
    s1 = s2 = state
    for t in range(12):
        k = jax.random.split(jax.random.key(50 + t), E)
        acts = jnp.asarray(rng.integers(0, 7, E), jnp.int32)
        out1 = vstep(k, s1, acts, PARAMS)
        out2 = bstep(k, s2, acts, PARAMS)
        for a, b in zip(jax.tree.leaves(out1), jax.tree.leaves(out2), strict=True):
            np.testing.assert_array_equal(a, b)
        s1, s2 = out1[1], out2[1]


def _hlo_paths_through(hlo: str, marker: str, op: str) -> list[bool]:
    """For each computation of the compiled HLO text holding an instruction whose metadata
    names `marker`: whether every call path from ENTRY to it passes an instruction `op`."""
    import re

    comps: dict[str, list[str]] = {}
    entry, cur = None, None
    for line in hlo.splitlines():
        m = re.match(r"^(ENTRY )?%?([\w.\-]+) \(.*\) -> .* \{$", line)
        if m:
            cur = m.group(2)
            comps[cur] = []
            entry = cur if m.group(1) else entry
        elif line.startswith("}"):
            cur = None
        elif cur is not None:
            comps[cur].append(line)
    callers: dict[str, list[tuple[str, bool]]] = {}
    for name, lines in comps.items():
        for line in lines:
            through = f" {op}(" in line
            for callee in re.findall(r"%([\w.\-]+)", line.split("metadata=")[0]):
                if callee in comps and callee != name:
                    callers.setdefault(callee, []).append((name, through))

    def all_through(c: str, seen: frozenset) -> bool:
        if c == entry:
            return False
        return all(t or (p not in seen and all_through(p, seen | {p})) for p, t in callers[c])

    return [
        all_through(c, frozenset({c})) for c, ls in comps.items() if any(marker in x for x in ls)
    ]


@pytest.mark.perf
@pytest.mark.parametrize("num_envs", [1, 3])
def test_step_batch_runs_reach_only_when_an_episode_ends(num_envs):
    """With one group of envs (E <= 4) the reach test sits in a conditional: in the group
    loop alone XLA hoisted it (its inputs do not depend on the loop index) and a 1-env step
    ran the IK on every step."""
    table, lengths = toy_module_table()
    toy = make_toy_reach_fn(table, lengths)

    def reach_fn(key, config, pos, d, occ, params):
        with jax.named_scope("reach_under_test"):  # a loop, as the IK: never "cheap"
            x = jax.lax.fori_loop(0, 20, lambda i, x: jnp.sin(x) + pos[0], pos[1])
            return toy(key, config, pos, d, occ, params) & (x < 10.0)

    e = make_env(table, reach_fn, num_slots=SLOTS)
    keys = jax.random.split(jax.random.key(0), num_envs)
    _, state = jax.jit(jax.vmap(e.reset, in_axes=(0, None)))(keys, PARAMS)
    acts = jnp.zeros((num_envs,), jnp.int32)
    hlo = jax.jit(e.step_batch).lower(keys, state, acts, PARAMS).compile().as_text()
    found = _hlo_paths_through(hlo, "reach_under_test", "conditional")
    assert found and all(found)
