"""A cache of parsed modules: load_module keeps each module it parses as a pickle in the
compilation cache folder (`<cache>/modules/`, see compile_cache.py), keyed by the URDF's bytes,
the joint limit and the parser's own source, so a later process loads a library without
importing the URDF parser (yourdfpy, trimesh, scipy: ~1.3 s) or parsing again. Off when the
compilation cache is off; any unreadable entry is parsed again."""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import pickle
from pathlib import Path

from modarm_jax.host import atomic_write
from modarm_jax.library.modules import Module

__all__: list[str] = []


@functools.lru_cache(maxsize=1)
def _parser_hash() -> str:
    """A hash of the parser's source (a change to it makes every entry stale)."""
    here = Path(__file__).parent
    h = hashlib.sha256()
    for name in ("urdf.py", "modules.py", "parse_cache.py"):
        h.update((here / name).read_bytes())
    return h.hexdigest()[:16]


def _entry(data: bytes, max_joints: int) -> Path | None:
    from modarm_jax.compile_cache import cache_dir

    root = cache_dir()
    if root is None:
        return None
    key = hashlib.sha256(data + f"|{max_joints}|{_parser_hash()}".encode()).hexdigest()
    return root / "modules" / f"{key}.pickle"


def cached_module(data: bytes, max_joints: int, path: Path) -> Module | None:
    """The module parsed earlier from these URDF bytes, at `path`; None when not cached."""
    entry = _entry(data, max_joints)
    if entry is None or not entry.is_file():
        return None
    try:
        module = pickle.loads(entry.read_bytes())
    except Exception:  # a torn or foreign entry: parse again
        return None
    return dataclasses.replace(module, path=path) if isinstance(module, Module) else None


def keep_module(data: bytes, max_joints: int, module: Module) -> None:
    """Cache a parsed module (silently nothing when the folder cannot be written)."""
    entry = _entry(data, max_joints)
    if entry is None:
        return
    try:
        entry.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(entry, pickle.dumps(module, protocol=pickle.HIGHEST_PROTOCOL))
    except OSError:
        pass
