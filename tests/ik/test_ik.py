"""Property tests of the batched DLS solver and of the fast-math helpers it relies on."""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from modarm_jax import _xla
from modarm_jax.ik import fastmath as _fastmath
from modarm_jax.ik import solver as ik
from modarm_jax.kinematics import forward as kinematics
from modarm_jax.kinematics import reference_6dof, serial_chain

B = 1024  # one batch shape for the 15-slot solver tests, so they share one compilation
STRICT = ik.IKParams(eps_p=0.01, eps_n=0.01)


_batched_fk = jax.jit(jax.vmap(kinematics.fk, in_axes=(None, 0)))


def _fk_targets(chain, n, seed):
    rng = np.random.default_rng(seed)
    q = rng.uniform(chain.lower, chain.upper, size=(n, chain.lower.shape[0]))
    p, R = _batched_fk(chain, jnp.asarray(q, jnp.float32))
    return np.asarray(p), np.asarray(R[:, :, 2]), q


def _lanes(x):  # [n, ...] -> SoA tuple of [1, n] lane arrays
    return tuple(jnp.asarray(x[:, k])[None, :] for k in range(x.shape[1]))


@pytest.fixture(scope="module")
def chain15():
    return reference_6dof()


@pytest.fixture(scope="module")
def targets15(chain15):
    return _fk_targets(chain15, B, seed=0)


@pytest.fixture(scope="module")
def solved15(chain15, targets15):
    p, n, _ = targets15
    return ik.solve(chain15, p, n, jax.random.key(0))


@pytest.fixture(scope="module")
def step6():
    chain = ik._as_f32_chain(reference_6dof(6))

    def run(q, tp, tn, prm):
        c = ik._soa_chain(chain)
        t = ik._Targets(tuple(tp[:, i] for i in range(3)), tuple(tn[:, i] for i in range(3)))
        return ik.dls_step(q, c, t, prm)

    return chain, run, jax.jit(run)


def _task_err(chain, q, p, n):
    pe, Re = _batched_fk(chain, jnp.asarray(q, jnp.float32))
    return np.linalg.norm(np.asarray(pe) - p, axis=1), 1 - np.sum(np.asarray(Re[:, :, 2]) * n, 1)


# ---------------------------------------------------------------------------------------------
# fast math


def test_sincos_within_stated_error():
    x = np.linspace(-100, 100, 2_000_001, dtype=np.float32)
    s, c = jax.jit(_fastmath.sincos)(x)
    x64 = x.astype(np.float64)
    assert np.max(np.abs(np.asarray(s, np.float64) - np.sin(x64))) <= _fastmath.SINCOS_MAX_ERR
    assert np.max(np.abs(np.asarray(c, np.float64) - np.cos(x64))) <= _fastmath.SINCOS_MAX_ERR


def test_recip_rsqrt_wrap_and_fused_outputs():
    x = np.geomspace(1e-30, 1e30, 100_001).astype(np.float32)
    r = np.asarray(jax.jit(_fastmath.recip)(x), np.float64)
    assert np.max(np.abs(r * x - 1)) < 1e-6
    rs = np.asarray(jax.jit(_fastmath.rsqrt)(x), np.float64)
    assert np.max(np.abs(rs * np.sqrt(x.astype(np.float64)) - 1)) < 1e-6
    q = np.linspace(-20, 20, 10001, dtype=np.float32)
    w = np.asarray(_fastmath.wrap_angle(q, 0.5))
    assert np.all((w >= 0.5 - np.pi - 1e-5) & (w < 0.5 + np.pi + 1e-5))
    np.testing.assert_allclose(np.sin(w), np.sin(q), atol=1e-5)
    a, b = jnp.arange(5.0) - 2, -jnp.arange(5.0)
    fa, fb = jax.jit(_fastmath.fused_outputs)(a, b)
    assert np.array_equal(fa, a) and np.array_equal(fb, b)


# ---------------------------------------------------------------------------------------------
# the compiled iteration stays one fusion (deterministic guard of the fast path)


@pytest.mark.parametrize("slots", [6, 15])
def test_one_iteration_is_one_fusion(slots):
    chain = ik._as_f32_chain(reference_6dof(slots))
    n = 256

    def run(chain, q, tp, tn):
        c = ik._soa_chain(chain)
        t = ik._Targets(tuple(tp[:, i] for i in range(3)), tuple(tn[:, i] for i in range(3)))
        return ik.dls_step(q, c, t, ik.IKParams())

    q = tuple(jnp.zeros((1, n)) for _ in range(slots))
    hlo = jax.jit(run).lower(chain, q, jnp.ones((n, 3)), jnp.ones((n, 3))).compile().as_text()
    entry = hlo[hlo.index("ENTRY") :]
    lane_fusions = re.findall(rf"= \(?f32\[1,{n}\].* fusion\(", entry)
    assert len(lane_fusions) == 1, "the DLS iteration split into several lane-sized kernels"
    for op in (" sine(", " cosine(", " rsqrt(", " divide(", " sqrt(", " while("):
        assert op not in hlo, f"slow op {op!r} in the compiled iteration"


def test_xla_flags_merged_and_user_flags_win():
    opt = _xla.XLA_LLVM_OPTIONS[0]
    assert _xla.merged_xla_flags("", False) == f"--xla_backend_extra_options={opt}"
    got = _xla.merged_xla_flags("--xla_backend_extra_options=-foo=1 --bar", True).split()
    assert got == [
        f"--xla_backend_extra_options=-foo=1,{opt}",
        "--bar",
        "--xla_cpu_prefer_vector_width=512",
    ]
    user = f"--xla_backend_extra_options={opt.split('=')[0]}=7 --xla_cpu_prefer_vector_width=256"
    assert _xla.merged_xla_flags(user, True) == user
    import os

    if os.environ.get("MODARM_NO_XLA_FLAGS", "") in ("", "0"):  # set on import of modarm_jax
        assert opt in os.environ.get("XLA_FLAGS", "")


_VECTORIZED_SCRIPT = """
import jax, jax.numpy as jnp, numpy as np
import modarm_jax
from modarm_jax.ik import solver as ik
from modarm_jax.kinematics import reference_6dof
B = 1024  # big enough for the vectorizer to find the loop worth its alias checks
ch = ik._as_f32_chain(reference_6dof(15))
chb = jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x), (B,) + np.shape(x)) + 0, ch)
cfg = ik.IKConfig(iterations=6, restarts=1, floor=False)
ik.solve(chb, jnp.ones((B, 3)) * 0.3, jnp.ones((B, 3)), jax.random.key(0), config=cfg).q.block_until_ready()
"""


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="XLA:CPU code generation")
def test_per_lane_chain_iteration_is_vectorized(tmp_path):
    """With a chain per lane the fused DLS loop reads ~260 per-lane values; without the LLVM option in
    _xla.XLA_LLVM_OPTIONS the vectorizer gave up on it (0 vector ops, 4x slower)."""
    import os
    import subprocess
    import sys

    env = dict(os.environ)
    env.pop("MODARM_NO_XLA_FLAGS", None)
    env["XLA_FLAGS"] = f"--xla_dump_to={tmp_path}"
    subprocess.run([sys.executable, "-c", _VECTORIZED_SCRIPT], env=env, check=True, timeout=300)
    irs = list(tmp_path.glob("*jit_solve*fusion*ir-with-opt.ll"))
    assert irs, "no LLVM IR dumped"
    biggest = max(irs, key=lambda p: p.stat().st_size).read_text()
    assert len(re.findall(r"<\d+ x float>", biggest)) > 100, "the DLS loop was not vectorized"


# ---------------------------------------------------------------------------------------------
# solver behaviour


def test_error_decreases_on_reachable_target(step6):
    chain, _, step = step6
    p, n, q_true = _fk_targets(chain, 16, seed=1)
    rng = np.random.default_rng(2)
    q0 = np.clip(q_true + rng.normal(0, 0.3, q_true.shape), chain.lower, chain.upper)
    q = _lanes(q0)
    e0, _ = _task_err(chain, q0, p, n)
    for _ in range(20):
        q = step(q, jnp.asarray(p), jnp.asarray(n), ik.IKParams())
    qf = np.stack([np.asarray(x[0]) for x in q], 1)
    e1, d1 = _task_err(chain, qf, p, n)
    assert np.all(e1 < e0) and np.median(e1) < 1e-4 and np.median(d1) < 1e-5


def test_fk_targets_reached(chain15, targets15, solved15):
    p, n, _ = targets15
    r = solved15
    assert r.q.shape == (B, 15) and r.reached.shape == (B,)
    assert float(np.mean(r.reached)) >= 0.99
    assert np.all(np.asarray(r.q)[:, 6:] == 0.0)  # inactive slots stay exactly 0
    qq = np.asarray(r.q)
    within = np.all((qq >= chain15.lower - 1e-6) & (qq <= chain15.upper + 1e-6), axis=1)
    e, d = _task_err(chain15, qq, p, n)
    ok = within & (e <= 0.1 + 1e-5) & (d <= 0.1 + 1e-5)
    assert np.array_equal(ok[np.asarray(r.reached)], np.ones(int(np.sum(r.reached)), bool))
    strict = ik.solve(chain15, p, n, jax.random.key(1), params=STRICT)
    rate = float(np.mean(strict.reached))
    print(f"\nreference_6dof() FK targets reached at 1 cm / 0.01: {rate:.4f}")
    assert rate >= 0.98


def test_two_stage_fixes_first_stage_failures(chain6_spheres):
    ch, p, n = chain6_spheres
    cfg = ik.IKConfig(iterations=12, stage2_iterations=48, stage2_min_batch=64, floor=False)
    one = ik.solve(ch, p, n, jax.random.key(2), config=cfg, params=STRICT)
    two = ik.solve_two_stage(ch, p, n, jax.random.key(2), config=cfg, params=STRICT)
    assert np.mean(one.reached) < 0.95 and np.mean(two.reached) >= 0.98
    assert np.all(np.asarray(two.reached)[np.asarray(one.reached)])


def test_no_recompilation_on_second_call(chain15, targets15, solved15):
    p, n, _ = targets15
    before = ik.solve._cache_size()
    r = ik.solve(chain15, p + 0.01, n, jax.random.key(7), params=ik.IKParams(damping=3e-3))
    r.q.block_until_ready()
    assert ik.solve._cache_size() == before


def test_unreachable_never_reached(chain15):
    p = np.tile([3.0, 0.0, 0.5], (B, 1)) * np.linspace(1.0, 2.0, B)[:, None]
    n = np.tile([0.0, 0.0, 1.0], (B, 1))
    r = ik.solve(chain15, p, n, jax.random.key(3))
    assert not np.any(r.reached) and np.all(np.asarray(r.pos_err) > 1.0)
    assert np.all(np.isfinite(np.asarray(r.q)))


def test_singular_and_zero_joint_chains_never_nan(chain15):
    # straight-up stretched pose: the singular configuration q = 0
    p0, R0 = kinematics.fk(chain15, jnp.zeros(15))
    p = np.tile(np.asarray(p0), (B, 1))
    n = np.tile(np.asarray(R0[:, 2]), (B, 1))
    r = ik.solve(chain15, p, n, jax.random.key(4))
    assert np.all(np.isfinite(np.asarray(r.q))) and np.mean(r.reached) > 0.9
    # no joints at all: the tool is fixed, the result is the FK check
    fixed = serial_chain([], [], [], tool_offset=(0.1, 0.0, 0.5))
    p[: B // 2] = [0.1, 0.0, 0.5]
    p[B // 2 :] = [0.5, 0.0, 0.5]
    n[:] = [0.0, 0.0, 1.0]
    r = ik.solve(fixed, p, n, jax.random.key(5))
    assert np.all(np.asarray(r.q) == 0.0)
    assert np.all(np.asarray(r.reached)[: B // 2]) and not np.any(np.asarray(r.reached)[B // 2 :])
    assert np.all(np.isfinite(np.asarray(r.pos_err)))


def _with_tool_sphere(chain, radius=0.03):
    """A sphere at the tool point (attached to the last frame) and one on each joint frame."""
    S = chain.num_slots
    pos = np.zeros(chain.sphere_pos.shape)
    rad = np.zeros(chain.sphere_radius.shape)
    slot = np.zeros(chain.sphere_slot.shape, np.int32)
    pos[0] = np.asarray(chain.tool_pos)
    rad[0], slot[0] = radius, S
    for k in range(1, S + 1):
        rad[k], slot[k] = 0.02, k
    return chain.replace(sphere_pos=pos, sphere_radius=rad, sphere_slot=slot)


@pytest.fixture(scope="module")
def chain6_spheres():
    ch = _with_tool_sphere(reference_6dof(6))
    return ch, *_fk_targets(ch, 64, seed=11)[:2]


NOFLOOR = ik.IKConfig(floor=False)  # the synthetic chains have no floor


def _per_target(tree, m):
    return jax.tree.map(lambda x: np.broadcast_to(np.asarray(x), (m, *np.shape(x))), tree)


def test_collisions(chain6_spheres):
    ch, p, n = chain6_spheres
    m = len(p)
    # a box enclosing every target: every solution collides
    enclosing = ik.Boxes(
        lo=p[:, None, :] - 0.05, hi=p[:, None, :] + 0.05, mask=np.ones((m, 1), bool)
    )
    r = ik.solve(ch, p, n, jax.random.key(6), boxes=enclosing, config=NOFLOOR)
    assert not np.any(r.reached) and not np.any(r.collision_free)
    assert np.mean(np.asarray(r.pos_err) < 0.1) > 0.9  # it did converge, but into the box
    # a box around the whole workspace except the base (same shapes: no recompilation)
    big = ik.Boxes(
        lo=np.array([[-3.0, -3.0, 0.2]]), hi=np.array([[3.0, 3.0, 3.0]]), mask=np.ones(1, bool)
    )
    r = ik.solve(ch, p, n, jax.random.key(6), boxes=_per_target(big, m), config=NOFLOOR)
    assert not np.any(r.reached) and not np.any(r.collision_free)
    off = _per_target(big.replace(mask=np.zeros(1, bool)), m)
    r_off = ik.solve(ch, p, n, jax.random.key(6), boxes=off, config=NOFLOOR)
    r_none = ik.solve(ch, p, n, jax.random.key(6), config=NOFLOOR)
    assert np.array_equal(r_off.reached, r_none.reached) and np.all(r_off.collision_free)
    np.testing.assert_array_equal(r_off.q, r_none.q)
    # per-target chains give the same answers as the shared chain
    box = ik.Boxes(
        lo=np.array([[0.3, 0.3, 0.0]]), hi=np.array([[0.6, 0.6, 0.4]]), mask=np.ones(1, bool)
    )
    shared = ik.solve(ch, p, n, jax.random.key(8), boxes=_per_target(box, m))
    batched = ik.solve(_per_target(ch, m), p, n, jax.random.key(8), boxes=_per_target(box, m))
    np.testing.assert_allclose(shared.q, batched.q, atol=1e-4)
    assert np.array_equal(shared.reached, batched.reached)
    assert np.array_equal(shared.collision_free, batched.collision_free)
    assert 0 < np.sum(shared.reached) and np.sum(shared.collision_free) < m + 1


def test_step_batched_equals_one_by_one(step6):
    chain, _, step = step6
    p, n, q_true = _fk_targets(chain, 4, seed=9)
    q0 = np.random.default_rng(10).uniform(chain.lower, chain.upper, q_true.shape)
    prm = ik.IKParams()
    batched = np.stack([np.asarray(x[0]) for x in step(_lanes(q0), p, n, prm)], 1)
    for i in range(4):
        one = step(_lanes(q0[i : i + 1]), p[i : i + 1], n[i : i + 1], prm)
        np.testing.assert_allclose(np.stack([x[0, 0] for x in one]), batched[i], atol=1e-5)


def test_lane_sphere_centres_match_the_readable_kinematics(library):
    """The solver's sphere centres (packed chain, scan over the slots, polynomial sin/cos)
    equal kinematics.sphere_centres for a shared chain and for one chain per target."""
    from modarm_jax.compiler import compile_chain

    long = ["base_pedestal", "shoulder", "bend_90", "elbow", "link_350", "wrist", "gripper"]
    short = ["base_flange", "shoulder", "link_100", "gripper"]
    chains = [
        ik._as_f32_chain(compile_chain(library.design(n), num_slots=8)) for n in (long, short)
    ]
    rng = np.random.default_rng(0)
    q = jnp.asarray(rng.uniform(-3, 3, (2, 2, 8)), jnp.float32)  # [C, B, S]
    ref = jax.vmap(jax.vmap(kinematics.sphere_centres, (None, 0)), (None, 0))
    got = ik._lanes_sphere_centres(chains[0], ik._pack_chain(chains[0]), q)
    np.testing.assert_allclose(got, ref(chains[0], q), atol=2e-5)
    both = jax.tree.map(lambda *x: jnp.stack(x), *chains)  # per target
    got = ik._lanes_sphere_centres(both, ik._pack_chain(both), q)
    want = jax.vmap(jax.vmap(kinematics.sphere_centres, (0, 0)), (None, 0))(both, q)
    np.testing.assert_allclose(got, want, atol=2e-5)
