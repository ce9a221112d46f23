"""Prioritized (proportional, Schaul et al. 2016) and uniform replay over a SumTree.

The buffer stores any pytree of fixed-shape items ([capacity, ...] per leaf, a ring buffer).
For the design environment, `encode_transition` / `decode_transition` give a compact item:
config int8 [Nmax], task float32 [6], occupancy bit-packed uint8 [ceil(cells / 8)], action int8,
reward float32, done bool (77 bytes for Nmax = 15 and an 8x8x4 grid). The next observation is
not stored: within an episode the next configuration is config with `action` appended, the task
and grid are unchanged, and the next mask is recomputed from the next configuration; at a
terminal transition the next observation is ignored by the TD target.

Priorities: p_i = (|delta_i| + eps)^alpha, P(i) = p_i / sum_k p_k; new items enter at the running
maximum priority (float32). Importance weights w_i = (N P(i))^-beta / max_batch w (N = items
stored), i.e. normalised by their maximum over the sampled batch.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from modarm_jax.rl import sumtree as sumtree

__all__ = [
    "ReplayState",
    "init",
    "add",
    "sample",
    "sample_slots",
    "items",
    "update_priorities",
    "priority",
    "importance_weights",
    "bytes_per_transition",
    "total_bytes",
    "encode_transition",
    "decode_transition",
    "transition_example",
]


@struct.dataclass
class ReplayState:
    """storage: pytree of [capacity, ...] arrays; tree: SumTree over stored items;
    max_priority: running maximum p_i (float32, starts at 1).
    capacity, prioritized: static."""

    storage: Any
    tree: sumtree.SumTreeState
    max_priority: jax.Array
    capacity: int = struct.field(pytree_node=False)
    prioritized: bool = struct.field(pytree_node=False, default=True)

    @property
    def size(self) -> jax.Array:
        return self.tree.size


def init(capacity: int, example: Any, prioritized: bool = True) -> ReplayState:
    """Empty buffer of `capacity` items shaped like `example` (a pytree of arrays, one item)."""
    storage = jax.tree.map(
        lambda x: jnp.zeros((capacity, *jnp.shape(x)), jnp.asarray(x).dtype), example
    )
    return ReplayState(
        storage=storage,
        tree=sumtree.init(capacity),
        max_priority=jnp.ones((), jnp.float32),
        capacity=capacity,
        prioritized=prioritized,
    )


def add(state: ReplayState, batch: Any) -> ReplayState:
    """Append a batch of B items (leading axis B on every leaf) at the current max priority."""
    b = jax.tree.leaves(batch)[0].shape[0]
    tree, idx = sumtree.add(state.tree, jnp.full((b,), state.max_priority, jnp.float32))
    storage = jax.tree.map(lambda s, x: s.at[idx].set(x.astype(s.dtype)), state.storage, batch)
    return state.replace(storage=storage, tree=tree)


def importance_weights(probs: jax.Array, size: jax.Array, beta: jax.Array | float) -> jax.Array:
    """w_i = (N P(i))^-beta / max_i w_i over the batch; 0 where P(i) == 0 (never NaN/inf)."""
    valid = probs > 0
    logw = -beta * jnp.log(jnp.where(valid, probs * size, 1.0))
    logw = jnp.where(valid, logw, -jnp.inf)
    m = jnp.max(logw)
    w = jnp.exp(logw - jnp.where(jnp.isfinite(m), m, 0.0))
    return jnp.where(valid, w, 0.0)


def sample_slots(
    state: ReplayState, key: jax.Array, batch_size: int, beta: jax.Array | float = 0.0
) -> tuple[jax.Array, jax.Array]:
    """The slots of a `sample` and their importance weights, without reading the items
    (read them with `items`). Returns (slots [B] int32, weights [B])."""
    if state.prioritized:
        idx, p, tot = sumtree.sample_with_total(state.tree, key, batch_size)
        probs = jnp.where(tot > 0, p / jnp.where(tot > 0, tot, 1.0), 0.0)
        weights = importance_weights(probs, state.size.astype(jnp.float32), beta)
    else:
        idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(state.size, 1))
        weights = jnp.where(state.size > 0, 1.0, 0.0) * jnp.ones((batch_size,), jnp.float32)
    return idx.astype(jnp.int32), weights


def items(state: ReplayState, slots: jax.Array) -> Any:
    """The stored items at `slots` [B] (a pytree of [B, ...] arrays)."""
    return jax.tree.map(lambda s: s[slots], state.storage)


def sample(
    state: ReplayState, key: jax.Array, batch_size: int, beta: jax.Array | float = 0.0
) -> tuple[Any, jax.Array, jax.Array]:
    """Sample `batch_size` items. Returns (items, slots [B] int32, importance weights [B]).

    Prioritized: stratified proportional sampling. Uniform: uniform over stored items, weights 1.
    Requires size >= 1 (callers guard); with an empty buffer the weights are all 0."""
    idx, weights = sample_slots(state, key, batch_size, beta)
    return items(state, idx), idx, weights


def priority(td_error: jax.Array, alpha: jax.Array | float, eps: jax.Array | float) -> jax.Array:
    """p = (|delta| + eps)^alpha (float32)."""
    return jnp.power(jnp.abs(td_error).astype(jnp.float32) + eps, alpha)


def update_priorities(
    state: ReplayState,
    indices: jax.Array,
    td_errors: jax.Array,
    alpha: jax.Array | float,
    eps: jax.Array | float = 1e-6,
    where: jax.Array | bool = True,
) -> ReplayState:
    """Set p_i = (|delta_i| + eps)^alpha for sampled slots; raise the running max priority.
    No-op for uniform replay. Duplicate slots: the last one wins. `where` (a bool scalar,
    may be traced): when False the tree and the max are left as they are (the slots get their
    own priority back), so that a learner can run unconditionally instead of inside a
    lax.cond, which copies the whole tree on CPU."""
    if not state.prioritized:
        return state
    p = priority(td_errors, alpha, eps)
    p = jnp.where(where, p, sumtree.get(state.tree, indices))
    tree = sumtree.update(state.tree, indices, p)
    new_max = jnp.where(where, jnp.maximum(state.max_priority, jnp.max(p)), state.max_priority)
    return state.replace(tree=tree, max_priority=new_max)


def total_bytes(state: ReplayState) -> int:
    """Device bytes held by the buffer (storage + tree + scalars); works on eval_shape output."""
    return int(sum(math.prod(x.shape) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(state)))


def bytes_per_transition(state: ReplayState) -> float:
    """Storage bytes per item plus the tree's share (~4.3 bytes: 1.07 float32 nodes per slot)."""
    return total_bytes(state) / state.capacity


# --- compact design transitions ------------------------------------------------------------


def encode_transition(obs: Any, action: jax.Array, reward: jax.Array, done: jax.Array) -> dict:
    """One (unbatched) transition -> compact dict; vmap for batches. `obs` is an env.Obs."""
    return {
        "config": obs.config.astype(jnp.int8),
        "task": obs.task.astype(jnp.float32),
        "occupancy": jnp.packbits(obs.occupancy.reshape(-1).astype(jnp.bool_)),
        "action": jnp.asarray(action).astype(jnp.int8),
        "reward": jnp.asarray(reward, jnp.float32),
        "done": jnp.asarray(done, jnp.bool_),
    }


def decode_transition(
    item: dict, grid_shape: tuple[int, ...], mask_fn: Callable[[jax.Array], jax.Array]
) -> tuple[Any, jax.Array, jax.Array, jax.Array, Any]:
    """Compact dict (one transition; vmap for batches) -> (obs, action, reward, done, next_obs).

    mask_fn(config [Nmax] int32) -> [M] bool valid actions (env.action_mask). next_obs.config is
    config with the action written in the first free slot (unchanged if the design was full)."""
    from modarm_jax.rl.env import Obs  # local import: env imports nothing from here

    cells = math.prod(grid_shape)
    config = item["config"].astype(jnp.int32)
    occ = jnp.unpackbits(item["occupancy"])[:cells].astype(jnp.bool_).reshape(grid_shape)
    action = item["action"].astype(jnp.int32)
    n = jnp.sum(config >= 0)
    next_config = jnp.where(jnp.arange(config.shape[0]) == n, action, config)
    obs = Obs(config=config, task=item["task"], occupancy=occ, mask=mask_fn(config))
    next_obs = Obs(config=next_config, task=item["task"], occupancy=occ, mask=mask_fn(next_config))
    return obs, action, item["reward"], item["done"], next_obs


def transition_example(num_slots: int, grid_shape: tuple[int, ...]) -> dict:
    """A zero compact transition (shapes/dtypes for `init`)."""
    cells = math.prod(grid_shape)
    return {
        "config": jnp.zeros((num_slots,), jnp.int8),
        "task": jnp.zeros((6,), jnp.float32),
        "occupancy": jnp.zeros(((cells + 7) // 8,), jnp.uint8),
        "action": jnp.zeros((), jnp.int8),
        "reward": jnp.zeros((), jnp.float32),
        "done": jnp.zeros((), jnp.bool_),
    }
