"""Array-based SumTree in one flat float32 array, for proportional prioritized replay.

Layout: a complete binary tree of any capacity n >= 1 stored heap-style in `nodes` [2n - 1];
node i has children 2i+1, 2i+2; leaves are nodes n-1 .. 2n-2 (leaf of slot s is node n-1+s).
For n not a power of two the leaves sit on two depths; every routine runs a fixed number of
levels (`depth`) and simply stays put once it reaches a leaf / the root.

Pitfalls designed out:
* float32 drift: internal nodes are never updated by adding deltas; every write recomputes the
  affected ancestors from their children, so every parent is exactly fl(left + right) at all
  times, and a subtree sum is 0 iff all its leaves are 0 (priorities are clipped to >= 0).
* empty slots: the descent never enters a child whose sum is 0, so a zero-priority (or
  never-written) slot is never returned while `total > 0`.
* zero total: `sample` returns slot 0 with priority 0; callers must guard on `total > 0`
  (the learner does not update before `learning_starts` and a full batch is stored).
* duplicate indices in one batched `update`: the last write wins, parents stay consistent.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from flax import struct

__all__ = [
    "SumTreeState",
    "init",
    "add",
    "update",
    "sample",
    "sample_with_total",
    "total",
    "get",
    "depth",
]


@struct.dataclass
class SumTreeState:
    """nodes [2 * capacity - 1] float32 (leaf priorities and their subtree sums);
    cursor: next slot written by `add` (int32); size: number of slots written (int32, <= capacity).
    """

    nodes: jax.Array
    cursor: jax.Array
    size: jax.Array
    capacity: int = struct.field(pytree_node=False)


def depth(capacity: int) -> int:
    """Number of levels below the root of the deepest leaf (0 for capacity 1)."""
    return (2 * capacity - 1).bit_length() - 1


def init(capacity: int) -> SumTreeState:
    """An empty tree (all priorities 0) with `capacity` slots (any integer >= 1)."""
    if capacity < 1:
        raise ValueError(f"capacity must be >= 1, got {capacity}")
    return SumTreeState(
        nodes=jnp.zeros((2 * capacity - 1,), jnp.float32),
        cursor=jnp.zeros((), jnp.int32),
        size=jnp.zeros((), jnp.int32),
        capacity=capacity,
    )


def total(state: SumTreeState) -> jax.Array:
    """Sum of all priorities (the root)."""
    return state.nodes[0]


def get(state: SumTreeState, indices: jax.Array) -> jax.Array:
    """Priorities of slots `indices` (any shape)."""
    return state.nodes[indices + state.capacity - 1]


def _last_write_mask(indices: jax.Array) -> jax.Array:
    """[B] bool: True where no later entry of `indices` has the same value (O(B^2))."""
    b = indices.shape[0]
    same = indices[:, None] == indices[None, :]
    later = jnp.arange(b)[None, :] > jnp.arange(b)[:, None]
    return ~jnp.any(same & later, axis=1)


def update(state: SumTreeState, indices: jax.Array, priorities: jax.Array) -> SumTreeState:
    """Set the priorities of slots `indices` [B] to `priorities` [B] (>= 0; negatives and NaN
    become 0). Duplicate indices: the last one wins. Does not change cursor/size."""
    n = state.capacity
    indices = jnp.asarray(indices, jnp.int32).reshape(-1)
    priorities = jnp.asarray(priorities, jnp.float32).reshape(-1)
    priorities = jnp.where(priorities > 0, priorities, 0.0)  # also maps NaN to 0
    keep = _last_write_mask(indices)
    leaf = indices + (n - 1)
    nodes = state.nodes.at[jnp.where(keep, leaf, 2 * n)].set(priorities, mode="drop")

    def level(_, carry):
        nodes, node = carry
        parent = jnp.maximum((node - 1) // 2, 0)  # the root stays the root
        value = nodes[2 * parent + 1] + nodes[2 * parent + 2]
        # all duplicates of a parent write the same value, so scatter order is irrelevant
        return nodes.at[parent].set(value), parent

    if n > 1:
        nodes, _ = jax.lax.fori_loop(0, depth(n), level, (nodes, leaf))
    return state.replace(nodes=nodes)


def add(state: SumTreeState, priorities: jax.Array) -> tuple[SumTreeState, jax.Array]:
    """Write `priorities` [B] (B <= capacity) into the next B slots (ring buffer order).
    Returns the new state and the slots written [B] int32."""
    priorities = jnp.asarray(priorities, jnp.float32).reshape(-1)
    b = priorities.shape[0]
    if b > state.capacity:
        raise ValueError(f"cannot add {b} items to a tree of capacity {state.capacity}")
    indices = (state.cursor + jnp.arange(b, dtype=jnp.int32)) % state.capacity
    state = update(state, indices, priorities)
    return (
        state.replace(
            cursor=(state.cursor + b) % state.capacity,
            size=jnp.minimum(state.size + b, state.capacity),
        ),
        indices,
    )


def _descend(nodes: jax.Array, capacity: int, values: jax.Array, total: jax.Array | None = None):
    """(leaf nodes [B] reached by prefix-sum values [B], their priorities [B], the total);
    never enters a zero-sum subtree. `total` (default: the root) seeds the descent; the total
    returned is recomputed inside the loop (root = fl(left + right) exactly). Everything the
    caller needs from the tree comes out of this one loop: a separate read of `nodes` that no
    later write depends on makes XLA:CPU copy the whole tree before the next priority update
    (and XLA forwards a loop-invariant value to the loop's input, hence the recomputation)."""
    n = capacity
    as_f32 = functools.partial(jax.lax.bitcast_convert_type, new_dtype=jnp.float32)
    as_i32 = functools.partial(jax.lax.bitcast_convert_type, new_dtype=jnp.int32)

    def level(i, carry):
        # the carry is one [4, B] float32 array (node bits, v, s, tot): a loop body of a few
        # kernels runs sequentially on XLA:CPU; ~10 (a copy per carried array) ran as a task
        # graph, ~5x slower per level
        node, v, s, tot = as_i32(carry[0]), carry[1], carry[2], carry[3]
        internal = node < n - 1
        left = jnp.where(internal, 2 * node + 1, node)
        right = jnp.where(internal, 2 * node + 2, node)
        ls, rs = nodes[left], nodes[right]
        # at level 0 every lane is at the root, and the root is exactly fl(left + right)
        tot = jnp.where(i == 0, ls + rs, tot)
        go_right = internal & (rs > 0) & ((v >= ls) | (ls <= 0))
        child_sum = jnp.where(go_right, rs, ls)
        v = jnp.where(go_right, v - ls, v)
        v = jnp.where(internal, jnp.clip(v, 0.0, child_sum), v)
        node = jnp.where(internal, jnp.where(go_right, right, left), node)
        s = jnp.where(internal, child_sum, s)
        return jnp.stack([as_f32(node), v, s, tot])

    start = jnp.broadcast_to(nodes[0] if total is None else total, values.shape)
    carry = jnp.stack([as_f32(jnp.zeros(values.shape, jnp.int32)), values, start, start])
    out = jax.lax.fori_loop(0, depth(n), level, carry)
    return as_i32(out[0]), out[2], out[3, 0]


def sample_with_total(
    state: SumTreeState, key: jax.Array, batch_size: int
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """`sample` plus the total priority at sampling time: (slots [B], priorities [B], total)."""
    u = jax.random.uniform(key, (batch_size,), jnp.float32)
    tot = total(state)
    values = (jnp.arange(batch_size, dtype=jnp.float32) + u) / batch_size * tot
    node, p, tot = _descend(state.nodes, state.capacity, values, tot)
    return node - (state.capacity - 1), p, tot


def sample(state: SumTreeState, key: jax.Array, batch_size: int) -> tuple[jax.Array, jax.Array]:
    """Stratified proportional sampling: draw one prefix sum uniformly in each of `batch_size`
    equal strata of [0, total). Returns (slots [B] int32, their priorities [B] float32).
    Every returned slot has priority > 0 whenever total > 0; if total == 0 all slots are 0 and
    priorities are 0 (guard on `total(state) > 0`)."""
    slots, p, _ = sample_with_total(state, key, batch_size)
    return slots, p
