"""The Python API's arguments: a wrong type, NaN / inf, a negative or out-of-range value is a
ModarmError naming the argument, raised on the host before anything compiles; an int seed
works wherever a PRNG key does and gives the key's answers."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from helpers import KNOWN

import modarm_jax as M
from modarm_jax import program_cache
from modarm_jax.reach import workspace_map
from modarm_jax.tasks import make_tasks, sample_tasks


@pytest.fixture
def no_compile(monkeypatch):
    """Every public call under test must fail before a jitted function runs."""

    def boom(*a, **k):
        raise AssertionError("compiled before the argument was checked")

    for name in ("evaluate", "search", "forward_kinematics"):  # import them (decorators jit)
        getattr(M, name)

    monkeypatch.setattr(program_cache, "call", boom)
    monkeypatch.setattr(jax, "jit", boom)


def _tasks():
    return make_tasks([[0.3, 0.0, 0.5]], [[0.0, 0.0, 1.0]], eps_p=0.05, eps_n=0.2)


CASES = {
    "evaluate key text": (lambda lib: M.evaluate(lib, KNOWN, _tasks(), key="abc"), "key: "),
    "evaluate key float": (lambda lib: M.evaluate(lib, KNOWN, _tasks(), key=1.5), "key: "),
    "evaluate key bool": (lambda lib: M.evaluate(lib, KNOWN, _tasks(), key=True), "key: "),
    "evaluate key 65 bits": (lambda lib: M.evaluate(lib, KNOWN, _tasks(), key=2**64), "key: "),
    # a key holds 32 bits of seed: 2**32 and -1 would repeat the keys of seeds 0 and 2**32 - 1
    "evaluate seed 2**32": (
        lambda lib: M.evaluate(lib, KNOWN, _tasks(), key=2**32),
        "key: an int seed must be in 0..4294967295, got 4294967296",
    ),
    "evaluate seed -1": (
        lambda lib: M.evaluate(lib, KNOWN, _tasks(), key=-1),
        "key: an int seed must be in 0..4294967295, got -1",
    ),
    "evaluate tasks None": (lambda lib: M.evaluate(lib, KNOWN, None), "tasks: expected Tasks"),
    "evaluate design None": (lambda lib: M.evaluate(lib, [None], _tasks()), "design"),
    "evaluate design entry": (
        lambda lib: M.evaluate(lib, [["base", 3, "gripper"]], _tasks()),
        "modules[1]: expected a module name",
    ),  # fmt: skip
    "search key text": (
        lambda lib: M.search(_tasks(), lib, "random", budget=8, key="x", progress=False),
        "key: ",
    ),
    "sample_tasks n": (lambda lib: sample_tasks(0, -1), "n: must be an integer >= 1"),
    "sample_tasks p_o": (lambda lib: sample_tasks(0, 3, p_o=1.5), "p_o: must be a finite number"),
    "sample_tasks key": (lambda lib: sample_tasks("k", 3), "key: "),
    "fk nan": (
        lambda lib: M.forward_kinematics(lib, KNOWN, [[np.nan] * 4]),
        "q: NaN or infinite value",
    ),
    "fk text": (lambda lib: M.forward_kinematics(lib, KNOWN, "zero"), "q: expected joint angles"),
}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.bad_input
def test_bad_argument_is_a_modarm_error_before_compiling(tiny_library, no_compile, case):
    call, message = CASES[case]
    with pytest.raises(M.ModarmError) as info:
        call(tiny_library)
    assert message in str(info.value)


@pytest.mark.bad_input
def test_export_onto_a_folder_is_refused(tiny_library, tmp_path):
    for export in (M.export_mjcf, M.export_urdf):
        with pytest.raises(M.ModarmError, match="is a folder; give a file path"):
            export(tiny_library, KNOWN, tmp_path)


def test_int_seed_gives_the_keys_answers():
    a = sample_tasks(7, 4, p_o=0.2)
    b = sample_tasks(jax.random.PRNGKey(7), 4, p_o=0.2)
    np.testing.assert_array_equal(np.asarray(a.position), np.asarray(b.position))
    np.testing.assert_array_equal(np.asarray(a.box_mask), np.asarray(b.box_mask))


@pytest.mark.bad_input
def test_requests_beyond_the_memory_are_refused_up_front(tiny_library, no_compile, monkeypatch):
    """With 64 MiB free: a 10-million-target map, an evaluate of 2 designs x 100,000 tasks and
    a search budget of a million designs are refused with their estimates."""
    from modarm_jax import host

    monkeypatch.setattr(host, "available_memory", lambda: 64 * 2**20)
    with pytest.raises(M.ModarmError, match=r"targets: a workspace map of 10,000,000 targets "
                       r"needs about 2.4 GiB"):  # fmt: skip
        workspace_map(tiny_library, KNOWN, 10_000_000, np.zeros(2, np.uint32), progress=False)
    many = make_tasks(np.tile([[0.3, 0.0, 0.5]], (100_000, 1)), np.tile([[0.0, 0.0, 1.0]],
                      (100_000, 1)))  # fmt: skip
    with pytest.raises(M.ModarmError, match=r"evaluate: 2 designs x 100,000 tasks needs about"):
        M.evaluate(tiny_library, [KNOWN, KNOWN], many)
    with pytest.raises(M.ModarmError, match=r"search: budget: scoring 1,000,000 designs"):
        M.search(_tasks(), tiny_library, "random", budget=10**6, progress=False)
