"""JAX's persistent compilation cache, on by default, and a counter of compilations.

Every process that imports modarm_jax keeps the XLA programs it compiles in a cache folder
(`cache_dir()`: $MODARM_CACHE_DIR, else $XDG_CACHE_HOME/modarm_jax/xla or
~/.cache/modarm_jax/xla), so a later process with the same shapes loads them instead of compiling
(`modarm warmup` fills it with the standard programs). MODARM_CACHE_DIR=off (or empty) turns it
off; a cache folder the user configured in JAX (JAX_COMPILATION_CACHE_DIR) is left alone.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from contextlib import contextmanager
from functools import partial
from pathlib import Path

__all__ = ["cache_dir", "enable_compilation_cache", "cache_size", "count_compilations", "warm_up"]

MIN_COMPILE_SECS = 0.0  # every program: the eager key and conversion programs too
_ENV_DIR = "JAX_COMPILATION_CACHE_DIR"


def cache_dir() -> Path | None:
    """The cache folder: $MODARM_CACHE_DIR, else $XDG_CACHE_HOME/modarm_jax/xla or
    ~/.cache/modarm_jax/xla; None when MODARM_CACHE_DIR is "off", "0" or empty (no cache)."""
    env = os.environ.get("MODARM_CACHE_DIR")
    if env is not None:
        return None if env.strip().lower() in ("", "0", "off", "none") else Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "modarm_jax" / "xla"


_SETTINGS = {
    "jax_persistent_cache_min_compile_time_secs": MIN_COMPILE_SECS,
    "jax_persistent_cache_min_entry_size_bytes": 0,
}


def enable_compilation_cache() -> Path | None:
    """Point JAX's persistent compilation cache at cache_dir() unless JAX already has one or it
    is off; returns the folder in use (None: no cache, e.g. when the folder cannot be made).
    Before JAX is imported this sets JAX's environment variables (so that importing
    modarm_jax does not import JAX; child processes inherit them), after it JAX's config."""
    jax = sys.modules.get("jax")
    current = jax.config.jax_compilation_cache_dir if jax else os.environ.get(_ENV_DIR)
    if current:
        return Path(current)
    path = cache_dir()
    if path is None:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    if jax is None:
        os.environ[_ENV_DIR] = str(path)
        for name, value in _SETTINGS.items():
            os.environ.setdefault(name.upper(), str(value))
    else:
        jax.config.update("jax_compilation_cache_dir", str(path))
        for name, value in _SETTINGS.items():
            jax.config.update(name, value)
    return path


def cache_size(path: Path | None = None) -> tuple[int, int]:
    """(files, bytes) in the cache folder (default: the one in use or cache_dir())."""
    import jax

    path = path or Path(jax.config.jax_compilation_cache_dir or cache_dir() or ".")
    if not path.is_dir():
        return 0, 0
    files = [f for f in path.rglob("*") if f.is_file()]
    return len(files), sum(f.stat().st_size for f in files)


@contextmanager
def count_compilations():
    """A list that collects the name of every program XLA compiles (or loads from the
    persistent cache) inside the block: `with count_compilations() as names: ...`."""
    import jax

    names: list[str] = []
    event = "/jax/core/compile/backend_compile_duration"

    def listener(name: str, _secs: float, **kw) -> None:
        if name == event:
            names.append(str(kw.get("fun_name", "?")))

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        yield names
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)


def _warmup_tasks():
    """Eight tasks around the base (one of them out of reach, so the second IK stage and the
    failure diagnosis compile too) with one obstacle cube in a corner."""
    import numpy as np

    from modarm_jax.tasks import make_tasks

    a = np.linspace(0.0, 2 * np.pi, 8, endpoint=False)
    pos = np.stack([0.45 * np.cos(a), 0.45 * np.sin(a), np.full(8, 0.45)], axis=1)
    pos[0] = (0.95, 0.95, 0.95)
    dirs = np.tile([0.0, 0.0, -1.0], (8, 1))
    return make_tasks(pos, dirs, obstacles=np.array([[-0.875, -0.875, 0.125]]))


def _warmup_designs(library) -> dict[tuple[int, int], tuple[str, ...]]:
    """A design of the library per (joint slots, sphere bucket) the evaluate programs come in
    (8 / 15 slots, kinematics.SPHERE_BUCKETS below the full count), from random draws, each
    with its self-collision pairs in the first of kinematics.PAIR_BUCKETS (the one of most
    designs: a design with more pairs compiles its evaluate on first use)."""
    import numpy as np

    from modarm_jax.design_search import random_design
    from modarm_jax.kinematics import (
        NUM_SLOTS,
        PAIR_BUCKETS,
        SMALL_SLOTS,
        SPHERE_BUCKETS,
        trim_spheres,
        with_self_pairs,
    )
    from modarm_jax.reach import cached_chain

    rng = np.random.default_rng(0)
    found: dict[tuple[int, int], tuple[str, ...]] = {}
    wanted = len(SPHERE_BUCKETS) - 1  # per slot count: the buckets below the full count
    for _ in range(5000):
        names = random_design(rng, library, 15)
        nj = library.design(names).num_joints
        slots = SMALL_SLOTS if nj <= SMALL_SLOTS else NUM_SLOTS
        if not 1 <= nj <= NUM_SLOTS or sum(s == slots for s, _ in found) >= wanted:
            continue
        chain = cached_chain(library.design(names), slots)
        used = int((np.asarray(chain.sphere_radius) > 0).sum())
        bucket = next((b for b in SPHERE_BUCKETS if b >= used), SPHERE_BUCKETS[-1])
        if (slots, bucket) in found:
            continue
        pairs = with_self_pairs(trim_spheres([chain])[0]).sphere_pairs
        if pairs is not None and len(pairs) == PAIR_BUCKETS[0]:
            found[(slots, bucket)] = names
    return found


def warm_up(library=None, progress: bool = True) -> dict:
    """Compile, into the persistent cache, the programs a `modarm search` (ga and, when the
    library ships networks/ddqn_per, ddqn) and a `modarm check` / evaluate compile for up to 8
    tasks with up to 8 obstacle boxes, on designs of up to 8 and of 9-15 joints and each sphere
    bucket the library's designs reach (up to 256 spheres). Returns what
    it did: programs compiled, seconds, the cache folder and its size."""
    import time
    from pathlib import Path

    from modarm_jax.design_search import FINAL_IK, check_lanes, search
    from modarm_jax.library import Library, default_library_path, load_library
    from modarm_jax.reach import evaluate

    t0 = time.perf_counter()
    lib = (
        library if isinstance(library, Library) else load_library(library or default_library_path())
    )
    tasks = _warmup_tasks()
    steps: list[tuple[str, Callable[[], object]]] = [
        ("search ga", lambda: search(tasks, lib, "ga", budget=64, key=0, progress=False))
    ]
    if (Path(lib.path) / "networks" / "ddqn_per" / "config.json").exists():
        steps.append(("search ddqn", lambda: search(tasks, lib, "ddqn", budget=64, key=0,
                                                    progress=False)))  # fmt: skip
    designs = _warmup_designs(lib)
    for (slots, spheres), d in sorted(designs.items()):
        steps.append(
            (f"evaluate, {slots} slots, {spheres} spheres", partial(evaluate, lib, d, tasks))
        )
    for slots in sorted({s for s, _ in designs}):
        d = next(d for (s, _), d in sorted(designs.items()) if s == slots)
        steps.append((f"final check, {slots} slots", partial(
            evaluate, lib, [d], tasks, ik_config=FINAL_IK, chunk=check_lanes(len(tasks)),
            fixed_shapes=True)))  # fmt: skip
    done = []
    for label, step in steps:
        t = time.perf_counter()
        with count_compilations() as names:
            step()
        done.append({"step": label, "programs": len(names), "seconds": time.perf_counter() - t})
        if progress:
            print(f"  {label}: {len(names)} programs, {done[-1]['seconds']:.1f} s", flush=True)
    files, size = cache_size()
    import jax

    return {
        "steps": done,
        "seconds": time.perf_counter() - t0,
        "cache_dir": jax.config.jax_compilation_cache_dir,
        "cache_files": files,
        "cache_bytes": size,
    }
