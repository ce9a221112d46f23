"""The self-collision check's sphere pairs: the rule that picks them by module and frame, and
for one shared chain the list of the picked pairs that can touch at all, built on the host, so
that the solver tests only those instead of every pair of the padded sphere arrays (a 6-joint
design of the bundled library on 128 padded spheres: 897 listed pairs instead of 8128).

Which pairs cannot touch is proved, not sampled: with the joint limits ignored, the distance of
two spheres is bounded below through the joints between their frames (kinematics at q = 0):
- no joint between them: they are rigidly fixed to each other (apart at q = 0, or exempt);
- one joint: the exact distance of a point to the circle the other sweeps about the axis;
- more: sphere b stays in a shell about the origin of the second joint after a (its radii
  bounded joint by joint, exactly for the nearest joint, by the triangle inequality beyond),
  and that origin sweeps a circle about the first joint: the distance of a to that swept shell;
  and the same from b's side; the larger bound holds.
A pair is left out when the bound exceeds r_a + r_b + margin + PRUNE_SLACK, and when the two
overlap in the zero pose by more than PRUNE_SLACK (they touch by construction: the solver's
zero-pose rule, ik.feasibility)."""

from __future__ import annotations

import collections
import hashlib

import numpy as np

from modarm_jax.kinematics.chain import Chain

__all__ = ["PAIR_BUCKETS", "PRUNE_SLACK", "pair_rule", "with_self_pairs"]

# pair-list lengths the solver's programs are compiled for: 1024 holds the listed pairs of 93%
# of random designs of the bundled library (the demo design: 806), 4096 the rest seen, 32768
# every pair of 256 spheres; a chain with more keeps the all-pairs check. A loop over only the
# blocks in use (a data-dependent trip count) measured 2x slower: it keeps XLA from fusing the
# sphere centres into the pair tests
PAIR_BUCKETS = (1024, 4096, 32768)
PRUNE_SLACK = 1e-4  # [m]: a pair is left out only when provably this much farther apart (or
# overlapping this much at q = 0)


def pair_rule(mod_a, mod_b, slot_a, slot_b, rad_a, rad_b):
    """Whether spheres a and b are a checked pair by their modules and frames (numpy or jax
    arrays): both in use (radius > 0), covering modules two or more positions apart, on
    different frames. The solver adds the zero-pose rule (ik.feasibility)."""
    return (rad_a > 0) & (rad_b > 0) & (abs(mod_a - mod_b) >= 2) & (slot_a != slot_b)


def with_self_pairs(chain: Chain, margin: float = 0.0) -> Chain:
    """One shared host chain (sphere arrays [P]) with sphere_pairs set: the pairs (a < b) that
    pair_rule picks and that can come closer than r_a + r_b + margin [m] (module docstring),
    padded with (0, 0) to the first of PAIR_BUCKETS that holds them. Unchanged but for
    sphere_pairs None (the solver tests every pair) when they are more."""
    if np.ndim(chain.sphere_radius) != 1:
        raise ValueError(f"with_self_pairs takes one chain, got {np.shape(chain.sphere_radius)}")
    key = _chain_digest(chain, margin)
    if key not in _PAIRS:
        _PAIRS[key] = _listed_pairs(chain, margin)
        if len(_PAIRS) > _PAIRS_MAX:
            _PAIRS.popitem(last=False)
    _PAIRS.move_to_end(key)
    return chain.replace(sphere_pairs=_PAIRS[key])


_PAIRS: collections.OrderedDict = collections.OrderedDict()  # LRU: chain digest -> pair list
_PAIRS_MAX = 256


def _chain_digest(chain: Chain, margin: float) -> str:
    """A digest of what the pair list depends on (listing costs ~5 ms, hashing ~20 us)."""
    h = hashlib.sha1(repr((float(margin), PAIR_BUCKETS)).encode())
    for name in ("rot", "pos", "active", "sphere_pos", "sphere_radius", "sphere_slot"):
        a = np.ascontiguousarray(getattr(chain, name))
        h.update(f"{name}{a.dtype}{a.shape}".encode())
        h.update(a.tobytes())
    h.update(np.ascontiguousarray(chain.sphere_module).tobytes())
    return h.hexdigest()


def _listed_pairs(chain: Chain, margin: float) -> np.ndarray | None:
    """with_self_pairs's list [K, 2] (None: more pairs than the largest bucket)."""
    rad = np.asarray(chain.sphere_radius, np.float64)
    mod, slot = np.asarray(chain.sphere_module), np.asarray(chain.sphere_slot)
    a, b = np.triu_indices(rad.shape[0], 1)
    keep = pair_rule(mod[a], mod[b], slot[a], slot[b], rad[a], rad[b])
    a, b = a[keep], b[keep]
    swap = slot[a] > slot[b]  # a on the frame nearer the base
    a, b = np.where(swap, b, a), np.where(swap, a, b)
    reach = rad[a] + rad[b] + float(margin)
    x0 = _zero_pose(chain)[0]
    apart0 = np.linalg.norm(x0[a] - x0[b], axis=-1) >= reach - PRUNE_SLACK  # the zero-pose rule
    near = _distance_bound(chain, a, b) <= reach + PRUNE_SLACK
    a, b = a[near & apart0], b[near & apart0]
    K = next((k for k in PAIR_BUCKETS if k >= a.size), None)
    if K is None:
        return None
    pairs = np.zeros((K, 2), np.int32)
    pairs[: a.size, 0], pairs[: a.size, 1] = a, b
    pairs.setflags(write=False)  # shared by the chains of every call with this digest
    return pairs


def _distance_bound(chain: Chain, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A lower bound [m] on the distance of sphere centres a and b (slot[a] < slot[b]) at any
    joint values (see the module docstring)."""
    x, o, u, n = _zero_pose(chain)
    na, nb = n[a], n[b]  # joints a, b move with; joints na .. nb-1 lie between
    g = nb - na
    bound = np.zeros(a.shape)
    one = g == 1
    bound[one] = _circle_range(x[a[one]], x[b[one]], o[na[one]], u[na[one]])[0]
    many = g >= 2
    if many.any():
        A, B, f, l = a[many], b[many], na[many], nb[many] - 1
        lo_b, hi_b = _shell(x, o, u, n, side="b")
        lo_a, hi_a = _shell(x, o, u, n, side="a")
        cmin, cmax = _circle_range(x[A], o[f + 1], o[f], u[f])
        from_a = np.maximum(cmin - hi_b[B, f + 1], lo_b[B, f + 1] - cmax)
        cmin, cmax = _circle_range(x[B], o[l - 1], o[l], u[l])
        from_b = np.maximum(cmin - hi_a[A, l - 1], lo_a[A, l - 1] - cmax)
        bound[many] = np.maximum(from_a, from_b)
    rigid = g == 0  # fixed to each other: apart at q = 0 whatever q, or exempt
    bound[rigid] = np.inf
    return np.maximum(np.nan_to_num(bound, nan=0.0, posinf=np.inf), 0.0)  # NaN: no bound


def _zero_pose(chain: Chain):
    """At q = 0: sphere centres x [P,3], the active joints' origins o [J,3] and axes u [J,3],
    and n [P]: how many of those joints move each sphere (world frame, float64)."""
    rot, pos = np.asarray(chain.rot, np.float64), np.asarray(chain.pos, np.float64)
    R, p = [np.eye(3)], [np.zeros(3)]
    for k in range(rot.shape[0]):
        p.append(p[-1] + R[-1] @ pos[k])
        R.append(R[-1] @ rot[k])
    Rf, pf = np.stack(R), np.stack(p)
    slot = np.asarray(chain.sphere_slot)
    x = np.einsum("pij,pj->pi", Rf[slot], np.asarray(chain.sphere_pos, np.float64)) + pf[slot]
    active = np.flatnonzero(np.asarray(chain.active)) + 1  # frames of the active joints
    count = np.concatenate([[0], np.cumsum(np.asarray(chain.active, np.int64))])
    return x, pf[active], Rf[active][:, :, 2], count[slot]


def _circle_range(x, c, o, u):
    """Smallest and largest distance [m] from points x to the circles that points c sweep
    about the axes (o, u) (rows pair up; exact)."""

    def height_radius(y):
        v = y - o
        h = np.sum(v * u, axis=-1)
        return h, np.sqrt(np.maximum(np.sum(v * v, axis=-1) - h * h, 0.0))

    hx, rx = height_radius(x)
    hc, rc = height_radius(c)
    return np.hypot(hx - hc, rx - rc), np.hypot(hx - hc, rx + rc)


def _shell(x, o, u, n, side: str):
    """Bounds lo, hi [P, J] [m] on |x_p - o_k| at any joint values: side "b", for the joints k
    the sphere moves with (k < n_p; the joints k+1 .. n_p - 1 change it); side "a", for the
    joints after it (k >= n_p; the joints n_p .. k-1 change it). Exact for the nearest joint
    (fixed) and the next (a circle), then the triangle inequality joint by joint; NaN where
    undefined."""
    P, J = x.shape[0], o.shape[0]
    lo, hi = np.full((P, J), np.nan), np.full((P, J), np.nan)
    rows = np.arange(P)
    for step in range(J):
        k = n - 1 - step if side == "b" else n + step  # the joint this step bounds for
        ok = (k >= 0) & (k < J)
        r, k = rows[ok], k[ok]
        if step == 0:  # the nearest joint's origin is rigidly fixed to the sphere
            lo[r, k] = hi[r, k] = np.linalg.norm(x[r] - o[k], axis=-1)
            continue
        m = k + 1 if side == "b" else k - 1  # the joint moved over since the previous step
        if step == 1:
            lo[r, k], hi[r, k] = _circle_range(o[k], x[r], o[m], u[m])
            continue
        d = np.linalg.norm(o[m] - o[k], axis=-1)
        plo, phi = lo[r, m], hi[r, m]
        lo[r, k] = np.maximum.reduce([np.zeros_like(d), plo - d, d - phi])
        hi[r, k] = phi + d
    return lo, hi
