"""Public conveniences over the library, compiler and kinematics (host-side wrappers)."""

from __future__ import annotations

import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from modarm_jax import compiler, kinematics
from modarm_jax.chain import NUM_SLOTS, Chain
from modarm_jax.errors import DesignError
from modarm_jax.library import Design, Library

__all__ = [
    "default_library_path",
    "as_design",
    "design_chain",
    "forward_kinematics",
    "export_mjcf",
    "export_urdf",
]


def default_library_path() -> Path:
    """$MODARM_LIBRARY, else the bundled library/ next to the package, else ./library."""
    env = os.environ.get("MODARM_LIBRARY")
    if env:
        return Path(env)
    bundled = Path(__file__).resolve().parent.parent / "library"
    return bundled if bundled.is_dir() else Path("library")


def as_design(library: Library, design) -> Design:
    return design if isinstance(design, Design) else library.design(design)


def design_chain(library: Library, design, num_slots: int = NUM_SLOTS) -> Chain:
    """The padded chain of a design (float32 JAX arrays)."""
    ch = compiler.compile_chain(as_design(library, design), num_slots=num_slots)
    return jax.tree.map(
        lambda x: jnp.asarray(x, jnp.float32 if np.asarray(x).dtype.kind == "f" else None), ch
    )


def forward_kinematics(library: Library, design, q) -> tuple[jax.Array, jax.Array]:
    """Tool position [m] and tool direction (z-axis) of a design at joint angles q [..., N_J]
    [rad] (N_J = design.num_joints, chain order), batched over the leading axes of q."""
    d = as_design(library, design)
    q = jnp.asarray(q, jnp.float32)
    if q.shape[-1:] != (d.num_joints,):
        raise DesignError(
            f"q has {q.shape[-1:] and q.shape[-1]} joint values, design {list(d.names)} has "
            f"{d.num_joints} actuated joints"
        )
    chain = design_chain(library, d)
    S = chain.num_slots
    qp = jnp.zeros((*q.shape[:-1], S), jnp.float32).at[..., : d.num_joints].set(q)
    flat = qp.reshape(-1, S)
    p, R = jax.vmap(kinematics.fk, in_axes=(None, 0))(chain, flat)
    return p.reshape(*q.shape[:-1], 3), R[..., :, 2].reshape(*q.shape[:-1], 3)


def export_mjcf(library: Library, design, path, obstacles=None) -> Path:
    """Write the assembled arm as MJCF: site `tool`, hinges in chain order (= order of q)."""
    return compiler.export_mjcf(as_design(library, design), path, obstacles=obstacles)


def export_urdf(library: Library, design, path) -> Path:
    """Write the assembled arm as one URDF ending in link `tool`; revolute joints in chain order."""
    return compiler.export_urdf(as_design(library, design), path)
