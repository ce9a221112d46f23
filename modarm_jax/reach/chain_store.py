"""Compiled chains kept on disk: compiler.compile_chain of a design, saved in `<cache>/chains/`
(see compile_cache.py) and keyed by the content of the design's modules, the joint slots, the
compiler's source and MuJoCo's version, so that a later process checks a known design without
importing MuJoCo or compiling its MJCF (~0.3 s). Off when the compilation cache is off; an
unreadable entry is compiled again."""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import pickle
from importlib import metadata
from pathlib import Path

from modarm_jax.host import files_hash, read_pickle, write_pickle
from modarm_jax.kinematics import Chain
from modarm_jax.library import Design

__all__ = ["stored_chain"]


@functools.lru_cache(maxsize=1)
def _compiler_hash() -> str:
    """The chain compiler's source (compiler/, kinematics/chain.py and geometry.py: the sphere
    covers) and MuJoCo's version."""
    root = Path(__file__).resolve().parents[1]
    kin = [root / "kinematics" / n for n in ("chain.py", "geometry.py")]
    paths = sorted((root / "compiler").glob("*.py")) + kin
    return files_hash(root, paths, metadata.version("mujoco"))


def _entry(design: Design, num_slots: int) -> Path | None:
    from modarm_jax.compile_cache import cache_dir

    root = cache_dir()
    if root is None:
        return None
    content = [dataclasses.replace(m, path=Path()) for m in design.modules]
    h = hashlib.sha256(pickle.dumps(content, protocol=pickle.HIGHEST_PROTOCOL))
    h.update(f"|{num_slots}|{_compiler_hash()}".encode())
    return root / "chains" / f"{h.hexdigest()[:32]}.pickle"


def stored_chain(design: Design, num_slots: int) -> Chain:
    """compiler.compile_chain(design, num_slots=num_slots), from the store when it holds the
    design's chain, else compiled and stored."""
    entry = _entry(design, num_slots)
    chain = read_pickle(entry, Chain)
    if chain is None:
        from modarm_jax.compiler import compile_chain  # MuJoCo's compiler loads on first use

        chain = compile_chain(design, num_slots=num_slots)
        write_pickle(entry, chain)
    return chain
