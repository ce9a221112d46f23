"""Chains, targets and helpers shared by the IK tests."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from modarm_jax.kinematics import fk, reference_6dof

_batched_fk = jax.jit(jax.vmap(fk, in_axes=(None, 0)))


def _fk_targets(chain, n, seed):
    rng = np.random.default_rng(seed)
    q = rng.uniform(chain.lower, chain.upper, size=(n, chain.lower.shape[0]))
    p, R = _batched_fk(chain, jnp.asarray(q, jnp.float32))
    return np.asarray(p), np.asarray(R[:, :, 2]), q


def _task_err(chain, q, p, n):
    pe, Re = _batched_fk(chain, jnp.asarray(q, jnp.float32))
    return np.linalg.norm(np.asarray(pe) - p, axis=1), 1 - np.sum(np.asarray(Re[:, :, 2]) * n, 1)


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


@pytest.fixture(scope="session")
def fk_targets():
    """fk_targets(chain, n, seed) -> target positions [n,3], tool z-axes [n,3], joint values
    [n,S]: the FK of random in-limit joint values."""
    return _fk_targets


@pytest.fixture(scope="session")
def task_err():
    """task_err(chain, q, p, n) -> position error [m] and direction error of q [N,S]."""
    return _task_err


@pytest.fixture(scope="session")
def chain6_spheres():
    ch = _with_tool_sphere(reference_6dof(6))
    return ch, *_fk_targets(ch, 64, seed=11)[:2]
