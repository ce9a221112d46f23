"""program_cache: compiled programs kept on disk give the results of jax.jit, a later process
(here: a cleared memory) loads them without tracing, and a bad entry is compiled again."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from modarm_jax import program_cache, struct


@struct.dataclass
class Pair:
    a: jax.Array
    b: jax.Array
    scale: float = struct.field(pytree_node=False, default=2.0)


TRACES: list[int] = []


def affine(p: Pair, x, w):
    TRACES.append(1)  # runs only when traced
    return {"y": p.scale * p.a @ x + p.b, "w": w * jnp.sum(x)}


def _args():
    p = Pair(np.arange(6, dtype=np.float32).reshape(2, 3), np.ones(2, np.float32))
    return p, np.linspace(0, 1, 3, dtype=np.float32), 0.5


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("MODARM_CACHE_DIR", str(tmp_path))
    program_cache.clear_memory()
    TRACES.clear()
    yield tmp_path / "programs"
    program_cache.clear_memory()


def _same(x, y):
    jax.tree.map(lambda u, v: np.testing.assert_array_equal(np.asarray(u), np.asarray(v)), x, y)


def test_call_equals_jit_and_a_new_process_loads_without_tracing(cache):
    args = _args()
    want = jax.jit(affine)(*args)
    got = program_cache.call("affine", affine, args)
    _same(got, want)
    assert len(list(cache.glob("affine-*.bin"))) == 1
    traced = len(TRACES)
    program_cache.clear_memory()  # as a new process: only the file is left
    _same(program_cache.call("affine", affine, args), want)
    _same(program_cache.call("affine", affine, args), want)
    assert len(TRACES) == traced  # loaded, not traced again


def test_static_and_shapes_make_their_own_entries(cache):
    p, x, w = _args()
    program_cache.call("affine", affine, (p, x, w))
    program_cache.call("affine", affine, (p.replace(scale=3.0), x, w), static=3.0)
    p4 = Pair(np.ones((4, 3), np.float32), np.zeros(4, np.float32))
    got = program_cache.call("affine", affine, (p4, x, w))
    _same(got, jax.jit(affine)(p4, x, w))
    assert len(list(cache.glob("affine-*.bin"))) == 3


@pytest.mark.bad_input
def test_torn_entry_is_compiled_again(cache):
    args = _args()
    want = program_cache.call("affine", affine, args)
    (entry,) = cache.glob("affine-*.bin")
    entry.write_bytes(entry.read_bytes()[:100])
    program_cache.clear_memory()
    _same(program_cache.call("affine", affine, args), want)
    assert entry.stat().st_size > 100


def test_an_executable_that_fails_to_run_is_compiled_again(cache, monkeypatch):
    args = _args()
    want = program_cache.call("affine", affine, args)
    program_cache.clear_memory()

    def broken(*_):
        raise jax.errors.JaxRuntimeError("NOT_FOUND: Function fusion not found")

    real_load = program_cache._load
    monkeypatch.setattr(program_cache, "_load", lambda e: (broken, real_load(e)[1]))
    _same(program_cache.call("affine", affine, args), want)
    _same(program_cache.call("affine", affine, args), want)


def test_cache_off_is_plain_jit(cache, monkeypatch):
    monkeypatch.setenv("MODARM_CACHE_DIR", "off")
    args = _args()
    _same(program_cache.call("affine", affine, args), jax.jit(affine)(*args))
    assert not cache.exists()


@pytest.mark.parametrize("seed", [0, 7, -3, 2**31 - 1])
def test_key_helpers_equal_jax_random(cache, seed):
    key = program_cache.prng_key(seed)
    _same(key, jax.random.PRNGKey(seed))
    _same(program_cache.split(key, 3), tuple(jax.random.split(key, 3)))
    _same(program_cache.fold_in(key, 12), jax.random.fold_in(key, 12))


def test_typed_keys_are_jitted_as_usual(cache):
    key = jax.random.key(1)
    k1, k2 = program_cache.split(key)
    assert jax.dtypes.issubdtype(k1.dtype, jax.dtypes.prng_key)
    _same(jax.random.key_data(k2), jax.random.key_data(jax.random.split(key)[1]))
    assert not cache.exists()


def test_struct_dataclass_is_a_frozen_pytree_with_static_fields():
    p = Pair(jnp.ones(2), jnp.zeros(2), scale=3.0)
    leaves, tree = jax.tree.flatten(p)
    assert len(leaves) == 2 and jax.tree.unflatten(tree, leaves).scale == 3.0
    assert jax.jit(lambda q: q.scale * q.a)(p).tolist() == [3.0, 3.0]
    assert p.replace(scale=1.0).scale == 1.0 and p.scale == 3.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.scale = 5.0  # type: ignore[misc]


def test_compiler_options_make_a_program_of_their_own(cache, monkeypatch):
    """A call with XLA options compiles (and keeps) its own program with those options, and
    gives the results of the plain one; so does the path without a cache folder."""
    seen = []
    real_lower = jax.stages.Lowered.compile

    def compile_(self, compiler_options=None):
        seen.append(compiler_options)
        return real_lower(self, compiler_options)

    monkeypatch.setattr(jax.stages.Lowered, "compile", compile_)
    args = _args()
    opts = (("xla_cpu_use_fusion_emitters", False),)
    plain = program_cache.call("affine", affine, args)
    legacy = program_cache.call("affine", affine, args, options=opts)
    _same(legacy, plain)
    assert len(list(cache.glob("affine-*.bin"))) == 2
    assert seen == [None, dict(opts)]
    monkeypatch.setenv("MODARM_CACHE_DIR", "off")
    _same(program_cache.call("affine", affine, args, options=opts), plain)
