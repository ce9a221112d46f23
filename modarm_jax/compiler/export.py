"""Public conveniences from a library and a design given by module names (or a Design): its
padded chain, forward kinematics, and MJCF / URDF files (host-side wrappers)."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from modarm_jax.compiler.mjcf import write_mjcf
from modarm_jax.compiler.template import compile_chain
from modarm_jax.compiler.urdf_export import write_urdf
from modarm_jax.errors import DesignError
from modarm_jax.host import check_int, check_numbers, check_output_file
from modarm_jax.kinematics import NUM_SLOTS, Chain, fk
from modarm_jax.library import Library, as_design

__all__ = [
    "design_chain",
    "forward_kinematics",
    "export_mjcf",
    "export_urdf",
]


def design_chain(library: Library, design, num_slots: int = NUM_SLOTS) -> Chain:
    """The padded chain of a design (float32 JAX arrays); num_slots: 1..NUM_SLOTS."""
    num_slots = check_int("num_slots", num_slots, 1, NUM_SLOTS, DesignError)
    ch = compile_chain(as_design(library, design), num_slots=num_slots)
    return jax.tree.map(
        lambda x: jnp.asarray(x, jnp.float32 if np.asarray(x).dtype.kind == "f" else None), ch
    )


def forward_kinematics(library: Library, design, q) -> tuple[jax.Array, jax.Array]:
    """Tool position [m] and tool direction (z-axis) of a design at joint angles q [..., N_J]
    [rad] (N_J = design.num_joints, chain order), batched over the leading axes of q."""
    d = as_design(library, design)
    if isinstance(q, str):
        raise DesignError(f"q: expected joint angles [rad] as numbers, got {q!r}")
    q = jnp.asarray(check_numbers("q", q, error=DesignError), jnp.float32)
    if q.shape[-1:] != (d.num_joints,):
        raise DesignError(
            f"q has {q.shape[-1:] and q.shape[-1]} joint values, design {list(d.names)} has "
            f"{d.num_joints} actuated joints"
        )
    chain = design_chain(library, d)
    S = chain.num_slots
    qp = jnp.zeros((*q.shape[:-1], S), jnp.float32).at[..., : d.num_joints].set(q)
    flat = qp.reshape(-1, S)
    p, R = jax.vmap(fk, in_axes=(None, 0))(chain, flat)
    return p.reshape(*q.shape[:-1], 3), R[..., :, 2].reshape(*q.shape[:-1], 3)


def export_mjcf(library: Library, design, path, obstacles=None) -> Path:
    """Write the assembled arm as MJCF: site `tool`, hinges in chain order (= order of q)."""
    check_output_file("path", path, DesignError)
    design = as_design(library, design)
    if obstacles is not None:
        obstacles = check_numbers("obstacles", obstacles, error=DesignError)
        if obstacles.size and (obstacles.ndim != 3 or obstacles.shape[1:] != (2, 3)):
            raise DesignError(f"obstacles: expected boxes [K, 2, 3] (lo, hi) [m], got shape "
                              f"{obstacles.shape}")  # fmt: skip
        if obstacles.size and np.any(obstacles[:, 0] >= obstacles[:, 1]):
            raise DesignError(f"obstacles: every box needs lo < hi, got {obstacles.tolist()}")
        obstacles = obstacles.reshape(-1, 2, 3)
    return write_mjcf(design, path, obstacles=obstacles)


def export_urdf(library: Library, design, path) -> Path:
    """Write the assembled arm as one URDF ending in link `tool`; revolute joints in chain order."""
    check_output_file("path", path, DesignError)
    return write_urdf(as_design(library, design), path)
