"""The persistent compilation cache (on for every process, off with MODARM_CACHE_DIR=off) and
the bounded set of compiled programs: calls after the first of their kind compile nothing,
whatever the number of tasks (1-8 here), obstacles (0-8) or the design."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from helpers import KNOWN, MAXM, mujoco_fk

from modarm_jax import evaluate, search
from modarm_jax.compile_cache import cache_dir, count_compilations
from modarm_jax.tasks import make_tasks


def _tasks(lib, rng, n_tasks: int, n_cubes: int, far: bool):
    """n_tasks poses of the known design (tolerances generous), the first one out of reach
    when `far` (so that the second IK stage and the failure diagnosis run too), among n_cubes
    cubes in the corners of the task space (never on the base or a target of this arm)."""
    poses = [mujoco_fk(lib, KNOWN, rng.uniform(-1.0, 1.0, 2)) for _ in range(n_tasks)]
    if far:
        poses[0] = (np.array([0.7, -0.7, 0.9]), np.array([0.0, 0.0, 1.0]))
    corners = np.array([[x, y, 0.125 + 0.25 * k] for x in (-0.875, 0.875) for y in (-0.875, 0.875)
                        for k in range(2)])  # fmt: skip
    return make_tasks([p for p, _ in poses], [d for _, d in poses], corners[:n_cubes] if n_cubes else None,
                      eps_p=0.05, eps_n=0.2)  # fmt: skip


@pytest.fixture(scope="module")
def calls(tiny_library):
    """(kind, call) pairs, in order; every kind's first call may compile. The default solver
    settings and batch sizes, so the programs are those of the other search tests."""
    lib, rng = tiny_library, np.random.default_rng(0)
    designs = [KNOWN, ("base", "pitch", "gripper"), ("base", "roll", "link_300", "gripper")]
    out = []
    for i, (n_tasks, n_cubes) in enumerate([(2, 0), (1, 3), (8, 8), (5, 1), (3, 0)]):
        tasks = _tasks(lib, rng, n_tasks, n_cubes, far=i == 0)
        for method in ("ga", "random"):
            out.append((f"search {method}", lambda t=tasks, m=method, k=i: search(
                t, lib, m, budget=16, key=k, max_modules=MAXM, top_k=2, progress=False)))  # fmt: skip
        d = designs[i % len(designs)]
        out.append(("evaluate", lambda t=tasks, d=d: evaluate(lib, d, t)))
    return out


def test_calls_after_the_first_of_their_kind_compile_nothing(calls):
    seen: set[str] = set()
    for kind, call in calls:
        with count_compilations() as names:
            call()
        if kind in seen:
            assert names == [], f"{kind}: compiled {names} again"
        seen.add(kind)
    assert seen == {"search ga", "search random", "evaluate"}


def test_counter_sees_a_compilation():
    import jax
    import jax.numpy as jnp

    x = jnp.arange(7.0)
    with count_compilations() as names:
        jax.jit(lambda x: x * 3 + 1)(x).block_until_ready()
    assert len(names) == 1 and "lambda" in names[0]


def test_cache_is_on_for_library_users_and_can_be_turned_off(tmp_path, monkeypatch):
    for off in ("", "off", "0"):
        monkeypatch.setenv("MODARM_CACHE_DIR", off)
        assert cache_dir() is None
    monkeypatch.delenv("MODARM_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "modarm_jax" / "xla"
    # a library user's process (not only the CLI) writes the cache; "off" writes nothing
    code = (
        "import modarm_jax, jax, jax.numpy as jnp; "
        "jax.config.update('jax_persistent_cache_min_compile_time_secs', 0); "
        "jax.jit(lambda x: jnp.sin(x) @ x.T)(jnp.ones((64, 64))).block_until_ready(); "
        "print(jax.config.jax_compilation_cache_dir)"
    )
    for value in (str(tmp_path / "cache"), "off"):
        env = dict(os.environ, MODARM_CACHE_DIR=value)
        env.pop("JAX_COMPILATION_CACHE_DIR", None)
        p = subprocess.run([sys.executable, "-c", code], env=env, check=True, text=True,
                           capture_output=True, timeout=300)  # fmt: skip
        assert p.stdout.strip() == (value if value != "off" else "None")
    assert any(f.is_file() for f in (tmp_path / "cache").rglob("*")), "nothing was cached"
