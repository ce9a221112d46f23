"""Physical feasibility of the solver's lanes: self-collision of the arm's collision spheres and
the static joint torques under gravity and a payload, for joint values q_lanes [C, B, S] of a
packed chain (shared, or one per target b). Lanes stay the last axis of every array.

Self-collision rule: two of the collision spheres (the obstacle check's covers) are checked
when they cover modules at least two positions apart in the design (a module is never checked
against itself or its neighbours: they touch at their interfaces by construction), hang on
different frames (spheres on one rigid body keep their distance whatever q), and are apart in
the design's zero pose (q = 0, as assembled: a pair that overlaps there, such as a base and the
module above a short joint module, touches by construction). Spheres closer than
r_a + r_b + margin [m] collide.

Static torques: joint k holds every mass on frames F_k .. F_S plus the payload at the tool
point against gravity (g = 9.81 m/s^2 along -z); tau_k = g (z_k x V_k)_z with V_k the moment
of those masses about the joint's origin, i.e. MuJoCo's qfrc_bias at zero velocity.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from modarm_jax.host import tree_take
from modarm_jax.ik.collision import (
    lanes_centres,
    lanes_floor_free,
    lanes_frames,
    lanes_last,
    lanes_points,
)
from modarm_jax.kinematics import Chain, pair_rule

__all__ = [
    "GRAVITY",
    "lanes_self_free",
    "lanes_self_free_where",
    "lanes_feasible_where",
    "lanes_holding_torques",
    "lanes_torque_ratio",
]

GRAVITY = 9.81  # [m/s^2], along -z


def lanes_self_free(
    chain: Chain,
    P: jax.Array,
    q_lanes: jax.Array,
    margin,
    Fr: jax.Array | None = None,
    X: jax.Array | None = None,
) -> jax.Array:
    """[C, B] flags: no checked pair of spheres (see the module docstring) closer than
    r_a + r_b + margin [m]. Fr: the lanes' frames, and for a shared chain X: its sphere
    centres (lanes_centres), when the caller has them. A chain with a pair list
    (kinematics.with_self_pairs; shared [K, 2] or one per target [B, K, 2]) tests its pairs;
    otherwise all pairs (a, a + s mod P) for s = 1 .. P/2, one shift per loop step. Either way
    the program stays small whatever P."""
    C, B = q_lanes.shape[:2]
    slot = chain.sphere_slot
    Fr = lanes_frames(P, q_lanes) if Fr is None and X is None else Fr
    zero = jnp.zeros((1, B if slot.ndim == 2 else 1, q_lanes.shape[-1]), q_lanes.dtype)
    x0, y0, z0 = lanes_points(chain.sphere_pos, slot, lanes_frames(P, zero))  # zero pose
    r = lanes_last(chain.sphere_radius, 1)  # [P, 1, B|1]
    rad = r + 0.5 * margin
    if slot.ndim == 1:
        X = lanes_centres(chain, Fr) if X is None else X
        if chain.sphere_pairs is not None:
            return ~_listed_hits(chain.sphere_pairs, X, (x0, y0, z0), rad)
        x, y, z = X[0], X[1], X[2]
    else:
        x, y, z = lanes_points(chain.sphere_pos, slot, Fr)  # [P, C, B]
        if chain.sphere_pairs is not None:
            return ~_lane_listed_hits(chain.sphere_pairs, (x, y, z), rad)
    mod = lanes_last(chain.sphere_module, 1)
    slot = lanes_last(slot, 1)
    n = x.shape[0]
    doubled = tuple(jnp.concatenate([f, f]) for f in (x, y, z, x0, y0, z0, r, rad, mod, slot))

    def shift(s, hit):
        xs, ys, zs, xs0, ys0, zs0, r_s, rs, ms, ss = (
            jax.lax.dynamic_slice_in_dim(f, s, n, 0) for f in doubled
        )
        reach2 = (rad + rs) ** 2
        apart0 = (x0 - xs0) ** 2 + (y0 - ys0) ** 2 + (z0 - zs0) ** 2 >= reach2
        checked = pair_rule(mod, ms, slot, ss, r, r_s) & apart0
        d2 = (x - xs) ** 2 + (y - ys) ** 2 + (z - zs) ** 2
        return hit | jnp.any(checked & (d2 < reach2), axis=0)

    return ~jax.lax.fori_loop(1, n // 2 + 1, shift, jnp.zeros((C, B), bool))


def lanes_self_free_where(
    chain: Chain, P: jax.Array, q_lanes: jax.Array, need: jax.Array, margin, Fr=None
) -> jax.Array:
    """lanes_self_free of only the lanes where need [C, B] (True elsewhere): those lanes,
    gathered a tile at a time, through a loop that stops after the last of them (the search's
    scorer checks the few of its lanes that meet the tolerances)."""
    C, B = need.shape
    L, S = C * B, q_lanes.shape[-1]
    Fr = (lanes_frames(P, q_lanes) if Fr is None else Fr).reshape(S + 1, 12, L)
    q_flat = q_lanes.reshape(L, S)

    def tile_free(sel):
        ch, P_t = _tile_chain(chain, P, sel % B)
        return lanes_self_free(ch, P_t, q_flat[sel][None], margin, Fr[:, :, sel][:, :, None])[0]

    return _where_tiles(need, _tile_size(chain), tile_free, jnp.ones(L, bool))


def lanes_feasible_where(
    chain: Chain, P: jax.Array, q_lanes: jax.Array, need: jax.Array, payload, margin,
    self_collision: bool = True, torques: bool = True, floor: bool = False,
) -> tuple[jax.Array, jax.Array, jax.Array]:  # fmt: skip
    """(self_collision_free, floor_free, torque_ratio) [C, B] at q_lanes [C, B, S] (margin
    [m]; payload [kg], scalar or [B]; as lanes_self_free, collision.lanes_floor_free and
    lanes_torque_ratio) of only the lanes where need ((True, True, 0) elsewhere, and for a
    check left out): frames, centres, torques and pairs computed for those lanes alone, a tile
    at a time. The solver's in-loop checks, where the re-seed rounds check the few lanes that
    are new."""
    C, B = need.shape
    L, S = C * B, q_lanes.shape[-1]
    q_flat = q_lanes.reshape(L, S)
    pay = jnp.asarray(payload, jnp.float32)

    def tile_checks(sel):
        ch, P_t = _tile_chain(chain, P, sel % B)
        q_t = q_flat[sel][None]
        Fr = lanes_frames(P_t, q_t)
        free, ground = jnp.ones(sel.shape, bool), jnp.ones(sel.shape, bool)
        ratio = jnp.zeros(sel.shape, jnp.float32)
        # a shared chain's sphere centres, once for its pair and floor tests
        X = lanes_centres(ch, Fr) if self_collision and ch.sphere_radius.ndim == 1 else None
        if torques:
            pay_t = pay if pay.ndim == 0 else pay[sel % B]
            ratio = lanes_torque_ratio(ch, P_t, q_t, pay_t, Fr)[0]
        if self_collision:
            free = lanes_self_free(ch, P_t, q_t, margin, Fr, X)[0]
        if floor:
            ground = lanes_floor_free(ch, P_t, q_t, X, Fr)[0]
        return free, ground, ratio

    init = (jnp.ones(L, bool), jnp.ones(L, bool), jnp.zeros(L, jnp.float32))
    return _where_tiles(need, _tile_size(chain), tile_checks, init)


def _tile_size(chain: Chain) -> int:
    """Lanes per step of a `_where` check: _LANE_TILE for a shared chain (its pair list is
    tested over whole tiles), _NEED_TILE for one chain per target (gathered per lane)."""
    return _NEED_TILE if chain.sphere_radius.ndim == 2 else _LANE_TILE


def _tile_chain(chain: Chain, P: jax.Array, b: jax.Array) -> tuple[Chain, jax.Array]:
    """The chain and packed chain of the tile's lanes (targets b): shared ones as they are."""
    if chain.sphere_radius.ndim == 2:
        return tree_take(chain, b), P[:, b]
    return chain, P


def _where_tiles(need: jax.Array, tile: int, tile_fn, init):
    """tile_fn(sel) (arrays [tile], flat lane indices sel padded with lane 0) of the lanes need
    [C, B], gathered `tile` at a time through a loop that stops after the last, scattered into
    init (arrays [C * B]; elsewhere they keep its values); returned as [C, B]."""
    L = need.size
    tile = min(tile, L)
    count = jnp.sum(need)
    order = jnp.nonzero(need.reshape(L), size=-(-L // tile) * tile, fill_value=0)[0]

    def block(i, out):
        sel = jax.lax.dynamic_slice_in_dim(order, i * tile, tile)
        at = jnp.where(i * tile + jnp.arange(tile) < count, sel, L)
        return jax.tree.map(lambda o, v: o.at[at].set(v, mode="drop"), out, tile_fn(sel))

    out = jax.lax.fori_loop(0, -(-count // tile), block, init)
    return jax.tree.map(lambda o: o.reshape(need.shape), out)


_NEED_TILE = 64  # lanes per step of a `_where` check with one chain per target
_PAIR_CHUNK = 512  # listed pairs tested per loop step of one pair list per target
# lanes per step of a shared chain's `_where` checks: for the lanes the solver's re-seed rounds
# check (3698, 1173, 520 and 492 of 4096) 256-lane tiles take 2.46 ms against 2.87 for 512
# (192: 2.44; 1024: 3.60; experiments/bench_feasibility.py --parts tiles)
_LANE_TILE = 256


def _listed_hits(pairs: jax.Array, X: jax.Array, at_zero: tuple, rad: jax.Array) -> jax.Array:
    """[C, B]: any listed pair (a, b) (pairs [K, 2]; (0, 0) pads) of one shared chain's spheres
    (centres X [3, P, C, B], lanes_centres; at_zero: three [P, 1, 1]; radii rad [P, 1, 1])
    apart in the zero pose and closer than their radii at the lanes' joint values. Every pair
    of every lane is tested in one reduction (pairs x lanes, lanes contiguous) that XLA splits
    over the CPU's threads: ~1.5x faster on 2 cores than a loop over tiles of 512 lanes and
    chunks of 512 pairs, which ran on one thread."""
    C, B = X.shape[2:]
    X = X.reshape(3, X.shape[1], C * B)
    pairs = jnp.asarray(pairs, jnp.int32)
    a, b = pairs[:, 0], pairs[:, 1]
    reach2 = (rad[a] + rad[b]).reshape(-1) ** 2  # [K]
    d0 = sum((f[a] - f[b]) ** 2 for f in at_zero).reshape(-1)
    r2 = jnp.where((a != b) & (d0 >= reach2), reach2, -1.0)  # pads, touching at q = 0: never
    d2 = sum((X[i][a] - X[i][b]) ** 2 for i in range(3))  # [K, C * B]
    return jnp.any(d2 < r2[:, None], axis=0).reshape(C, B)


def _lane_listed_hits(pairs: jax.Array, at_q: tuple, rad: jax.Array) -> jax.Array:
    """[C, B]: any listed pair of one pair list per target (pairs [B, K, 2], the pairs first,
    (0, 0) pads; the zero-pose rule applied on the host: with_self_pairs) closer than their
    radii rad [P, 1, B] at the centres at_q (three [P, C, B]). Each lane's spheres are made
    contiguous ([B, C, P]) for its gathers, and the loop stops after the longest list's last
    chunk (a multi-design check pads its lists to one length)."""
    C, B = at_q[0].shape[1:]
    chunk = min(_PAIR_CHUNK, pairs.shape[1])
    pairs = jnp.asarray(pairs, jnp.int32)
    xyz = tuple(jnp.transpose(f, (2, 1, 0)) for f in at_q)  # [B, C, P]
    r = jnp.transpose(rad, (2, 1, 0))  # [B, 1, P]
    used = jnp.max(jnp.sum(pairs[..., 0] != pairs[..., 1], axis=1))

    def block(i, hit):
        ab = jax.lax.dynamic_slice_in_dim(pairs, i * chunk, chunk, 1)  # [B, chunk, 2]
        a, b = ab[:, None, :, 0], ab[:, None, :, 1]  # [B, 1, chunk]

        def at(f, idx):  # f [B, c, P] at each lane's own sphere indices
            return jnp.take_along_axis(f, jnp.broadcast_to(idx, (B, f.shape[1], chunk)), axis=2)

        reach2 = jnp.where(a != b, (at(r, a) + at(r, b)) ** 2, -1.0)  # [B, 1, chunk]
        d2 = sum((at(f, a) - at(f, b)) ** 2 for f in xyz)  # [B, C, chunk]
        return hit | jnp.any(d2 < reach2, axis=2).T

    return jax.lax.fori_loop(0, -(-used // chunk), block, jnp.zeros((C, B), bool))


def lanes_holding_torques(
    chain: Chain, P: jax.Array, q_lanes: jax.Array, payload=0.0, Fr: jax.Array | None = None
) -> jax.Array:
    """Static torques [S, C, B] [N m] each joint must apply to hold the arm and a payload [kg]
    (scalar or [B]) at the tool point still at q_lanes [C, B, S] (MuJoCo's qfrc_bias at zero
    velocity; 0 for empty slots)."""
    Fr = lanes_frames(P, q_lanes) if Fr is None else Fr  # [S+1, 12, C, B]
    m = lanes_last(chain.slot_mass, 1)  # [S+1, 1, B|1]
    s = lanes_last(chain.slot_moment, 2)  # [S+1, 3, 1, B|1]
    # world moments of each frame's masses (x and y only: gravity is along z)
    w = [
        Fr[:, i] * s[:, 0] + Fr[:, 3 + i] * s[:, 1] + Fr[:, 6 + i] * s[:, 2] + m * Fr[:, 9 + i]
        for i in range(2)
    ]
    tool = lanes_last(chain.tool_pos, 1)  # [3, 1, B|1]
    last = Fr[-1]
    pay = jnp.asarray(payload, jnp.float32)
    pay = pay if pay.ndim == 0 else pay[None, :]
    tool_w = [
        pay * (last[i] * tool[0] + last[3 + i] * tool[1] + last[6 + i] * tool[2] + last[9 + i])
        for i in range(2)
    ]

    def suffix(a):  # sum over frames k .. S, for joints k = 1 .. S
        return jnp.cumsum(a[::-1], axis=0)[::-1][1:]

    M = suffix(m) + pay
    V = [suffix(w[i]) + tool_w[i] - M * Fr[1:, 9 + i] for i in range(2)]
    zx, zy = Fr[1:, 6], Fr[1:, 7]  # joint axes: z of F_k
    return GRAVITY * (zx * V[1] - zy * V[0])


def lanes_torque_ratio(
    chain: Chain, P: jax.Array, q_lanes: jax.Array, payload=0.0, Fr: jax.Array | None = None
) -> jax.Array:
    """[C, B]: the largest |holding torque| / effort over the joints (0 without efforts)."""
    tau = lanes_holding_torques(chain, P, q_lanes, payload, Fr)
    effort = lanes_last(chain.effort, 1)  # [S, 1, B|1]
    return jnp.max(jnp.abs(tau) / effort, axis=0, initial=0.0)
