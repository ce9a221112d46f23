"""A cache of parsed modules: load_module keeps each module it parses as a pickle in the
compilation cache folder (`<cache>/modules/`, see compile_cache.py), keyed by the URDF's bytes,
the joint limit and the parser's own source, so a later process loads a library without
importing the URDF parser (yourdfpy, trimesh, scipy: ~1.3 s) or parsing again. Off when the
compilation cache is off; any unreadable entry is parsed again."""

from __future__ import annotations

import dataclasses
import functools
import hashlib
from pathlib import Path

from modarm_jax.host import files_hash, read_pickle, write_pickle
from modarm_jax.library.modules import Module

__all__: list[str] = []


@functools.lru_cache(maxsize=1)
def _parser_hash() -> str:
    """A hash of the parser's source (a change to it makes every entry stale)."""
    here = Path(__file__).parent
    names = ("urdf.py", "urdf_checks.py", "modules.py", "parse_cache.py")
    return files_hash(here, [here / n for n in names])


def _entry(data: bytes, max_joints: int) -> Path | None:
    from modarm_jax.compile_cache import cache_dir

    root = cache_dir()
    if root is None:
        return None
    key = hashlib.sha256(data + f"|{max_joints}|{_parser_hash()}".encode()).hexdigest()
    return root / "modules" / f"{key}.pickle"


def cached_module(data: bytes, max_joints: int, path: Path) -> Module | None:
    """The module parsed earlier from these URDF bytes, at `path`; None when not cached."""
    module = read_pickle(_entry(data, max_joints), Module)
    return None if module is None else dataclasses.replace(module, path=path)


def keep_module(data: bytes, max_joints: int, module: Module) -> None:
    """Cache a parsed module (silently nothing when the folder cannot be written)."""
    write_pickle(_entry(data, max_joints), module)
