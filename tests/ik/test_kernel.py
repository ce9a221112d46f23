"""The DLS kernel: one step lowers the task error, batching does not change it, and the compiled
iteration stays one vectorized fusion under modarm_jax's XLA:CPU settings."""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from modarm_jax.ik import IKParams, SoATargets, as_f32_chain, dls_step, soa_chain
from modarm_jax.kinematics import reference_6dof


def _lanes(x):  # [n, ...] -> SoA tuple of [1, n] lane arrays
    return tuple(jnp.asarray(x[:, k])[None, :] for k in range(x.shape[1]))


@pytest.fixture(scope="module")
def step6():
    chain = as_f32_chain(reference_6dof(6))

    def run(q, tp, tn, prm):
        c = soa_chain(chain)
        t = SoATargets(tuple(tp[:, i] for i in range(3)), tuple(tn[:, i] for i in range(3)))
        return dls_step(q, c, t, prm)

    return chain, run, jax.jit(run)


def test_error_decreases_on_reachable_target(step6, fk_targets, task_err):
    chain, _, step = step6
    p, n, q_true = fk_targets(chain, 16, seed=1)
    rng = np.random.default_rng(2)
    q0 = np.clip(q_true + rng.normal(0, 0.3, q_true.shape), chain.lower, chain.upper)
    q = _lanes(q0)
    e0, _ = task_err(chain, q0, p, n)
    for _ in range(20):
        q = step(q, jnp.asarray(p), jnp.asarray(n), IKParams())
    qf = np.stack([np.asarray(x[0]) for x in q], 1)
    e1, d1 = task_err(chain, qf, p, n)
    assert np.all(e1 < e0) and np.median(e1) < 1e-4 and np.median(d1) < 1e-5


def test_step_batched_equals_one_by_one(step6, fk_targets):
    chain, _, step = step6
    p, n, q_true = fk_targets(chain, 4, seed=9)
    q0 = np.random.default_rng(10).uniform(chain.lower, chain.upper, q_true.shape)
    prm = IKParams()
    batched = np.stack([np.asarray(x[0]) for x in step(_lanes(q0), p, n, prm)], 1)
    for i in range(4):
        one = step(_lanes(q0[i : i + 1]), p[i : i + 1], n[i : i + 1], prm)
        np.testing.assert_allclose(np.stack([x[0, 0] for x in one]), batched[i], atol=1e-5)


# ---------------------------------------------------------------------------------------------
# the compiled iteration stays one fusion (deterministic guard of the fast path)


@pytest.mark.perf
@pytest.mark.parametrize("slots", [6, 15])
def test_one_iteration_is_one_fusion(slots):
    chain = as_f32_chain(reference_6dof(slots))
    n = 256

    def run(chain, q, tp, tn):
        c = soa_chain(chain)
        t = SoATargets(tuple(tp[:, i] for i in range(3)), tuple(tn[:, i] for i in range(3)))
        return dls_step(q, c, t, IKParams())

    q = tuple(jnp.zeros((1, n)) for _ in range(slots))
    hlo = jax.jit(run).lower(chain, q, jnp.ones((n, 3)), jnp.ones((n, 3))).compile().as_text()
    entry = hlo[hlo.index("ENTRY") :]
    lane_fusions = re.findall(rf"= \(?f32\[1,{n}\].* fusion\(", entry)
    assert len(lane_fusions) == 1, "the DLS iteration split into several lane-sized kernels"
    for op in (" sine(", " cosine(", " rsqrt(", " divide(", " sqrt(", " while("):
        assert op not in hlo, f"slow op {op!r} in the compiled iteration"


_VECTORIZED_SCRIPT = """
import jax, jax.numpy as jnp, numpy as np
import modarm_jax
from modarm_jax import ik
from modarm_jax.kinematics import reference_6dof
B = 1024  # big enough for the vectorizer to find the loop worth its alias checks
ch = ik.as_f32_chain(reference_6dof(15))
chb = jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x), (B,) + np.shape(x)) + 0, ch)
cfg = ik.IKConfig(iterations=6, restarts=1, floor=False)
ik.solve(chb, jnp.ones((B, 3)) * 0.3, jnp.ones((B, 3)), jax.random.key(0), config=cfg).q.block_until_ready()
"""


@pytest.mark.perf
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
    irs = list(tmp_path.glob("*jit_*solve*fusion*ir-with-opt.ll"))  # jit__solve: solve's body
    assert irs, "no LLVM IR dumped"
    biggest = max(irs, key=lambda p: p.stat().st_size).read_text()
    assert len(re.findall(r"<\d+ x float>", biggest)) > 100, "the DLS loop was not vectorized"
