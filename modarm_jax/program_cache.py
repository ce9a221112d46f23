"""Compiled programs kept on disk, so that a later process neither traces, lowers nor compiles.

JAX's persistent compilation cache (compile_cache.py) saves the compile, but every process still
traces the Python function and lowers it before it can look the compiled program up: ~1-2 s for
the IK solver or the search's reach program on a 2-core CPU. `call(name, fn, args, static)`
compiles `fn` at the arguments' shapes once, keeps the executable in `<cache>/programs/`
(jax.experimental.serialize_executable) and, in later processes, loads it (~0.3 s for the IK
solver). An entry is keyed on the name, `static` (everything `fn` closes over
that changes the program), the arguments' tree, shapes and dtypes, modarm_jax's source, JAX's
version, the devices, the CPU and XLA_FLAGS, so any change makes a new entry. Off when the
compilation cache is off (then jax.jit(fn)); an unreadable entry is compiled again. Like the
persistent cache, the folder holds executable code: keep it private to its user.
"""

from __future__ import annotations

import functools
import hashlib
import os
from collections.abc import Callable, Hashable
from pathlib import Path
from typing import Any

from modarm_jax.host import files_hash, read_pickle, write_pickle

__all__ = ["call", "clear_memory", "prng_key", "split", "fold_in"]

_PROGRAMS: dict[tuple, tuple[Callable, Any]] = {}  # this process's programs by call signature
_JITTED: dict[tuple, Callable] = {}  # jax.jit(fn) by (name, static, options) without a cache


def clear_memory() -> None:
    """Forget this process's programs (the files stay)."""
    _PROGRAMS.clear()
    _JITTED.clear()


@functools.lru_cache(maxsize=1)
def _source_hash() -> str:
    """A hash of modarm_jax's source: any change to the package makes every entry stale."""
    root = Path(__file__).parent
    return files_hash(root, sorted(root.rglob("*.py")))


@functools.lru_cache(maxsize=1)
def _cpu() -> str:
    """The CPU's model and feature flags (an executable is machine code for them)."""
    try:
        with open("/proc/cpuinfo") as f:
            lines = [ln for ln in f if ln.startswith(("model name", "flags"))]
    except OSError:
        import platform

        lines = [platform.processor(), platform.machine()]
    return hashlib.sha256("".join(sorted(set(lines))).encode()).hexdigest()[:16]


@functools.lru_cache(maxsize=1)
def _environment() -> str:
    """JAX's version, the devices, the CPU and the XLA settings (fixed once JAX has a backend)."""
    import jax
    import jaxlib

    device = jax.devices()[0]
    return "|".join(
        (
            jax.__version__,
            jaxlib.__version__,
            device.platform,
            device.device_kind,
            device.client.platform_version,
            str(jax.device_count()),
            _cpu(),
            os.environ.get("XLA_FLAGS", ""),
            str(jax.config.jax_enable_x64),
        )
    )


def _aval(x) -> tuple | None:
    """(shape, dtype, weak type) of a leaf; None for an extended dtype (typed PRNG keys), which
    takes the plain jit path."""
    import jax

    a = jax.typeof(x)
    if jax.dtypes.issubdtype(a.dtype, jax.dtypes.extended):
        return None
    return (tuple(a.shape), str(a.dtype), bool(a.weak_type))


def call(name: str, fn: Callable, args: tuple, static: Hashable = None, options=()):
    """fn(*args) through a program compiled once per signature and kept on disk.

    fn: a function of array pytrees (traceable; arrays it needs go in args, not in its
    closure); static: a hashable value that, with name, identifies everything else fn depends
    on (its static configuration): calls with the same name and static must pass the same fn.
    options: XLA compiler options ((name, value) pairs) of the program. Returns what
    jax.jit(fn)(*args) returns."""
    import jax

    from modarm_jax.compile_cache import cache_dir

    leaves, in_tree = jax.tree.flatten(args)
    avals = tuple(_aval(x) for x in leaves)
    root = cache_dir()
    options = tuple(options)
    if root is None or None in avals:  # no cache folder, or typed keys: jit as usual
        jitted = _JITTED.get((name, static, options))
        if jitted is None:
            jitted = jax.jit(fn, compiler_options=dict(options) or None)
            _JITTED[(name, static, options)] = jitted
        return jitted(*args)
    signature = (name, static, in_tree, avals, options)
    program = _PROGRAMS.get(signature)
    if program is None:
        program = _load_or_compile(root / "programs", signature, fn)
        _PROGRAMS[signature] = program
    run, out_tree = program
    return jax.tree.unflatten(out_tree, run(*leaves))


def _load_or_compile(folder: Path, signature: tuple, fn: Callable) -> tuple[Callable, Any]:
    """(the program of a signature, its output tree): the executable from its file when there is
    a readable one (guarded: should its first run fail, it is compiled again), else compiled now
    and written."""
    text = repr(signature) + "|" + _environment() + "|" + _source_hash()
    digest = hashlib.sha256(text.encode()).hexdigest()[:32]
    entry = folder / f"{signature[0]}-{digest}.bin"
    loaded = _load(entry)
    if loaded is None:
        return _compile(entry, signature, fn, digest)
    compiled, out_tree = loaded

    def first_run(*leaves):
        import jax

        try:
            out = compiled(*leaves)
        except jax.errors.JaxRuntimeError:  # an executable this runtime cannot run
            entry.unlink(missing_ok=True)
            program = _compile(entry, signature, fn, digest)
            _PROGRAMS[signature] = program
            return program[0](*leaves)
        _PROGRAMS[signature] = (compiled, out_tree)
        return out

    return first_run, out_tree


def _load(entry: Path) -> tuple[Callable, Any] | None:
    """The executable and output tree kept in entry; None when missing or unreadable."""
    from jax.experimental import serialize_executable

    data = read_pickle(entry, dict)
    try:
        return serialize_executable.deserialize_and_load(*data["executable"]), data["out_tree"]
    except Exception:  # no entry yet (data None), or a foreign one
        return None


def _compile(entry: Path, signature: tuple, fn: Callable, digest: str) -> tuple[Callable, Any]:
    """Compile the program of a signature and write its executable to entry (when it can)."""
    import jax
    from jax.experimental import serialize_executable

    name, _, in_tree, avals, options = signature
    box: dict[str, Any] = {}

    def flat(*leaves):
        out_leaves, box["out_tree"] = jax.tree.flatten(fn(*jax.tree.unflatten(in_tree, leaves)))
        return out_leaves

    # a name of its own, so XLA compiles it afresh: an executable that came from the persistent
    # cache does not serialize whole (a reload misses functions)
    flat.__name__ = flat.__qualname__ = f"{name}_{digest[:12]}"
    specs = [jax.ShapeDtypeStruct(s, d, weak_type=w) for s, d, w in avals]
    compiled = jax.jit(flat).lower(*specs).compile(dict(options) or None)
    try:
        executable = serialize_executable.serialize(compiled)
    except (ValueError, NotImplementedError):  # not serializable: this process only
        return compiled, box["out_tree"]
    write_pickle(entry, {"executable": executable, "out_tree": box["out_tree"]})
    return compiled, box["out_tree"]


def split(key, num: int = 2):
    """jax.random.split(key, num) through a kept program (an eager split costs a compile or a
    cache lookup in every process)."""
    import jax

    return call("random_split", lambda k: tuple(jax.random.split(k, num)), (key,), static=num)


def fold_in(key, data: int):
    """jax.random.fold_in(key, data) through a kept program; data: 0 <= data < 2**32."""
    import jax
    import numpy as np

    return call("random_fold_in", jax.random.fold_in, (key, np.uint32(data)))


# seeds users give: a key holds 32 bits of seed (JAX without x64), so a larger or negative
# seed would give the key of another seed in this range
SEED_MAX = 2**32 - 1


def as_key(key, field: str = "key"):
    """A PRNG key from what the public functions accept: None (seed 0), an int seed (not a
    bool, 0..SEED_MAX), a typed key (jax.random.key) or a raw key (jax.random.PRNGKey: uint32
    [2]); anything else is a ModarmError naming `field` and the value, before any jit."""
    import numpy as np

    from modarm_jax.errors import ModarmError

    if key is None:
        return prng_key(0)
    if isinstance(key, int | np.integer) and not isinstance(key, bool | np.bool_):
        if not 0 <= int(key) <= SEED_MAX:
            raise ModarmError(f"{field}: an int seed must be in 0..{SEED_MAX}, got {key}")
        return prng_key(int(key))
    dtype, shape = getattr(key, "dtype", None), getattr(key, "shape", None)
    if dtype is not None:
        import jax

        if jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key) and shape == ():
            return key
        if np.dtype(dtype) == np.uint32 and tuple(shape) == (2,):
            return key
    raise ModarmError(
        f"{field}: expected a PRNG key (jax.random.key(seed) or jax.random.PRNGKey(seed)) or an "
        f"int seed, got {type(key).__name__} {key!r}"
    )


def prng_key(seed: int):
    """jax.random.PRNGKey(seed) through a kept program (seeds of 32 bits; others directly)."""
    import jax
    import numpy as np

    if not -(2**31) <= int(seed) < 2**31:
        return jax.random.PRNGKey(seed)
    return call("random_prng_key", jax.random.PRNGKey, (np.int32(seed),))
