"""Array-based SumTree in one flat float32 array, for proportional prioritized replay.

Layout: a 16-ary tree of any capacity n >= 1, stored level by level in `nodes`: the n leaf
priorities first (slot s at index s), then each level of parent sums up to the single root,
every level below the root zero-padded to a multiple of 16 so a node's 16 children are one
contiguous block (one cache line). Level L+1 node i is the sum of level L nodes 16i .. 16i+15,
added left to right. A 1e6 tree has 5 levels above its leaves (a binary one 20) and takes
1.07e6 floats: sampling and updating touch 4x fewer cache lines in 4x fewer steps, which on
CPU is most of their cost (`layout` gives the level sizes and offsets).

Pitfalls designed out:
* float32 drift: internal nodes are never updated by adding deltas; every write recomputes the
  affected ancestors from their children (in one fixed order), so every parent is exactly the
  float32 left-to-right sum of its children at all times, and a subtree sum is 0 iff all its
  leaves are 0 (priorities are clipped to >= 0).
* empty slots: the descent only enters a child whose prefix sum strictly increases (its sum is
  > 0), so a zero-priority (or never-written, or padding) slot is never returned while
  `total > 0`.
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
    "layout",
    "ARITY",
]

ARITY = 16  # children per node: 16 float32 = one 64-byte cache line
MAX_PRIORITY = 1e30  # update clips priorities (inf included) to this


@struct.dataclass
class SumTreeState:
    """nodes [layout(capacity)[1][-1] + 1] float32 (leaf priorities, then the levels of
    subtree sums up to the root);
    cursor: next slot written by `add` (int32); size: number of slots written (int32, <= capacity).
    """

    nodes: jax.Array
    cursor: jax.Array
    size: jax.Array
    capacity: int = struct.field(pytree_node=False)


@functools.cache
def layout(capacity: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """(sizes, offsets) of the levels, leaves first: level L holds sizes[L] nodes from
    nodes[offsets[L]]; the last level is the root (size 1). offsets[-1] + 1 = len(nodes)."""
    sizes, offsets, end = [capacity], [0], 0
    while sizes[-1] > 1:
        end += -(-sizes[-1] // ARITY) * ARITY  # padded to whole blocks of children
        sizes.append(-(-sizes[-1] // ARITY))
        offsets.append(end)
    return tuple(sizes), tuple(offsets)


def depth(capacity: int) -> int:
    """Number of levels above the leaves (0 for capacity 1)."""
    return len(layout(capacity)[0]) - 1


def init(capacity: int) -> SumTreeState:
    """An empty tree (all priorities 0) with `capacity` slots (any integer >= 1)."""
    if capacity < 1:
        raise ValueError(f"capacity must be >= 1, got {capacity}")
    _, offsets = layout(capacity)
    return SumTreeState(
        nodes=jnp.zeros((offsets[-1] + 1,), jnp.float32),
        cursor=jnp.zeros((), jnp.int32),
        size=jnp.zeros((), jnp.int32),
        capacity=capacity,
    )


def total(state: SumTreeState) -> jax.Array:
    """Sum of all priorities (the root)."""
    return state.nodes[layout(state.capacity)[1][-1]]


def get(state: SumTreeState, indices: jax.Array) -> jax.Array:
    """Priorities of slots `indices` (any shape)."""
    return state.nodes[indices]


def _last_write_mask(indices: jax.Array) -> jax.Array:
    """[B] bool: True where no later entry of `indices` has the same value (O(B^2))."""
    b = indices.shape[0]
    same = indices[:, None] == indices[None, :]
    later = jnp.arange(b)[None, :] > jnp.arange(b)[:, None]
    return ~jnp.any(same & later, axis=1)


def _children(nodes: jax.Array, offset: jax.Array, parent: jax.Array) -> list[jax.Array]:
    """The ARITY children sums [B] of level nodes `parent` [B] (children level at `offset`)."""
    block = nodes[(offset + parent * ARITY)[:, None] + jnp.arange(ARITY)]  # [B, ARITY]
    return [block[:, j] for j in range(ARITY)]


def _prefix_sums(c: list[jax.Array]) -> list[jax.Array]:
    """Inclusive left-to-right prefix sums; the last one is exactly the parent's stored sum."""
    out = [c[0]]
    for x in c[1:]:
        out.append(out[-1] + x)
    return out


def update(state: SumTreeState, indices: jax.Array, priorities: jax.Array) -> SumTreeState:
    """Set the priorities of slots `indices` [B] to `priorities` [B] (>= 0; negatives and NaN
    become 0). Duplicate indices: the last one wins. Does not change cursor/size."""
    n = state.capacity
    _, offsets = layout(n)
    indices = jnp.asarray(indices, jnp.int32).reshape(-1)
    priorities = jnp.asarray(priorities, jnp.float32).reshape(-1)
    # NaN and negatives become 0, inf a large finite value (a sum of 1e6 of them stays finite)
    priorities = jnp.where(priorities > 0, jnp.minimum(priorities, MAX_PRIORITY), 0.0)
    valid = (indices >= 0) & (indices < n)  # out-of-range slots are ignored
    keep = _last_write_mask(indices) & valid
    nodes = state.nodes.at[jnp.where(keep, indices, offsets[-1] + 1)].set(priorities, mode="drop")
    indices = jnp.where(valid, indices, 0)  # (recomputing slot 0's ancestors is harmless)
    offs = jnp.asarray(offsets, jnp.int32)

    # levels 1 .. depth in a loop, not unrolled: unrolled, XLA:CPU copied the whole tree twice
    def level(lvl, carry):
        nodes, node = carry
        node = node // ARITY
        value = _prefix_sums(_children(nodes, offs[lvl - 1], node))[-1]
        # all duplicates of a parent write the same value, so scatter order is irrelevant
        return nodes.at[offs[lvl] + node].set(value), node

    if len(offsets) > 1:
        nodes, _ = jax.lax.fori_loop(1, len(offsets), level, (nodes, indices))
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


def _descend(nodes: jax.Array, capacity: int, values: jax.Array):
    """(slots [B] reached by prefix-sum values [B], their priorities [B], the total); never
    enters a zero-sum subtree. The total is the root recomputed from its children in the
    descent's first step (exactly the stored root). Everything the caller needs from the tree
    comes out of the descent's own reads: a separate read of `nodes` that no later write
    depends on makes XLA:CPU copy the whole tree before the next priority update."""
    _, offsets = layout(capacity)
    B = values.shape[0]
    node = jnp.zeros((B,), jnp.int32)
    v = jnp.where(values > 0, values, 0.0)  # NaN and negatives: the first positive slot
    if len(offsets) == 1:  # a single slot: the root is the leaf
        p = nodes[node]
        return node, p, p[0]
    offs = jnp.asarray(offsets, jnp.int32)
    depth_ = len(offsets) - 1
    as_f32 = functools.partial(jax.lax.bitcast_convert_type, new_dtype=jnp.float32)
    as_i32 = functools.partial(jax.lax.bitcast_convert_type, new_dtype=jnp.int32)

    def level(i, carry):
        # the carry is one [4, B] float32 array (node bits, v, p, tot): a loop body of a few
        # kernels runs sequentially on XLA:CPU (one of ~10, a copy per carried array, ran as a
        # task graph, several times slower per level)
        node, v, tot = as_i32(carry[0]), carry[1], carry[3]
        c = _children(nodes, offs[depth_ - 1 - i], node)
        pre = _prefix_sums(c)
        tot = jnp.where(i == 0, pre[-1], tot)  # at the first level every lane is at the root
        # the first child whose inclusive prefix sum exceeds v (its sum is > 0); when v is
        # at or past the end (rounding), the last child with a positive sum
        below = sum((x <= v).astype(jnp.int32) for x in pre)
        last = jnp.max(jnp.stack([jnp.where(x > 0, j, 0) for j, x in enumerate(c)]), axis=0)
        j = jnp.where(below < ARITY, below, last)
        before = sum(jnp.where(j == k + 1, pre[k], 0.0) for k in range(ARITY - 1))
        p = sum(jnp.where(j == k, x, 0.0) for k, x in enumerate(c))
        v = jnp.clip(v - before, 0.0, p)
        return jnp.stack([as_f32(node * ARITY + j), v, p, tot])

    zero = jnp.zeros((B,), jnp.float32)
    carry = jnp.stack([as_f32(node), v, zero, zero])
    out = jax.lax.fori_loop(0, depth_, level, carry)
    return as_i32(out[0]), out[2], out[3, 0]


def sample_with_total(
    state: SumTreeState, key: jax.Array, batch_size: int
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """`sample` plus the total priority at sampling time: (slots [B], priorities [B], total)."""
    u = jax.random.uniform(key, (batch_size,), jnp.float32)
    tot = total(state)
    values = (jnp.arange(batch_size, dtype=jnp.float32) + u) / batch_size * tot
    return _descend(state.nodes, state.capacity, values)


def sample(state: SumTreeState, key: jax.Array, batch_size: int) -> tuple[jax.Array, jax.Array]:
    """Stratified proportional sampling: draw one prefix sum uniformly in each of `batch_size`
    equal strata of [0, total). Returns (slots [B] int32, their priorities [B] float32).
    Every returned slot has priority > 0 whenever total > 0; if total == 0 all slots are 0 and
    priorities are 0 (guard on `total(state) > 0`)."""
    slots, p, _ = sample_with_total(state, key, batch_size)
    return slots, p
