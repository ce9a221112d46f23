"""Blocks: the points of one block trained in one vmapped compiled program and their greedy
designs scored on the held-out tasks, one `BlockJob` at a time (in the driver or a Ray
worker), with an optional persistent XLA compilation cache."""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from modarm_jax.host import tree_take
from modarm_jax.ik import IKConfig
from modarm_jax.library import Library
from modarm_jax.reach import make_reach_fn
from modarm_jax.rl import (
    ENV_IK_CONFIG,
    Env,
    EnvParams,
    HParams,
    TrainConfig,
    compiler_options,
    design_stats,
    greedy_design,
    jitted,
    make_design_env,
    make_train_fns,
)
from modarm_jax.sweep.grid import EvalSpec
from modarm_jax.sweep.plan import stack_hparams
from modarm_jax.sweep.points import digest
from modarm_jax.tasks import Tasks, tasks_occupancy

__all__ = [
    "BlockJob",
    "train_points",
    "evaluate_points",
    "run_block",
    "default_compile_cache",
    "clear_programs",
]


def default_compile_cache() -> Path:
    """$XDG_CACHE_HOME/modarm_jax/xla (default ~/.cache/modarm_jax/xla)."""
    root = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(root) / "modarm_jax" / "xla"


# ------------------------------------------------------------------------------- training


@dataclasses.dataclass(eq=False)
class _Programs:
    fns: Any
    run: Callable
    compiled: dict


_PROGRAMS: dict = {}  # (config, env) -> the training programs compiled in this process


def clear_programs() -> None:
    """Forget the training programs compiled in this process (the next block compiles anew)."""
    _PROGRAMS.clear()


def _programs(config: TrainConfig, env: Env) -> _Programs:
    key = (config, env)
    if key not in _PROGRAMS:
        fns = make_train_fns(config, env)
        run = jax.jit(
            jax.vmap(fns.run, in_axes=(0, 0, None)),
            static_argnums=2,
            donate_argnums=0,
            compiler_options=compiler_options(),
        )
        _PROGRAMS[key] = _Programs(fns, run, {})
    return _PROGRAMS[key]


def train_points(
    env: Env,
    config: TrainConfig,
    hparams: Sequence[HParams],
    seeds: Sequence[int],
    on_progress: Callable[[float], None] | None = None,
) -> tuple[Any, dict[str, np.ndarray], float]:
    """Train P points (hparams[i], PRNGKey(seeds[i])) in one vmapped program: the initial
    states (jitted init per point) stacked, then jit(vmap(run)) over chunks of
    config.chunk_size iterations, the chunks of `run_training`, so point i equals
    `run_training(config, hparams[i], PRNGKey(seeds[i]))` up to float rounding (which long
    runs amplify: vmapped matrix products round differently). Returns
    (params with leading axis [P] (numpy), per-iteration metrics {name: [P, num_iterations]},
    seconds spent compiling). on_progress(fraction of the block) after every chunk."""
    P, N = len(hparams), config.num_iterations
    prog = _programs(config, env)
    hps = stack_hparams(hparams)
    compile_s = 0.0
    # init point by point with run_training's own jitted init (a vmapped init compiles 3x
    # slower on CPU), then stack: the same initial state as `modarm train --seed s`
    init, _ = jitted(config, env)
    t0 = time.perf_counter()
    states = [init(jax.random.PRNGKey(int(s)), hp) for s, hp in zip(seeds, hparams, strict=True)]
    if not prog.compiled.get("init"):
        compile_s += time.perf_counter() - t0  # the first call compiles (its run is negligible)
        prog.compiled["init"] = True
    state = jax.tree.map(lambda *xs: jnp.stack(xs), *states)
    del states
    chunks, done = [], 0
    while done < N:
        length = min(config.chunk_size, N - done)
        if (P, length) not in prog.compiled:
            t0 = time.perf_counter()
            prog.compiled[(P, length)] = prog.run.lower(state, hps, length).compile()
            compile_s += time.perf_counter() - t0
        state, m = prog.compiled[(P, length)](state, hps)
        chunks.append(jax.device_get(m))
        done += length
        if on_progress is not None:
            on_progress(length / N)
    metrics = {k: np.concatenate([c[k] for c in chunks], axis=1) for k in chunks[0]}
    return jax.device_get(state.params), metrics, compile_s


def _round_sums(metrics: dict[str, np.ndarray], config: TrainConfig) -> dict[str, list]:
    """Per-round sums / means of one point's per-iteration metrics (rounds of
    actions_per_round iterations): episodes, return_sum, successes, loss (None for a round
    without a learning step), max_q."""
    R, A = config.num_rounds, config.actions_per_round
    r = {k: np.asarray(v).reshape(R, A) for k, v in metrics.items()}
    learned = r["learned"].astype(bool)
    n_learn = learned.sum(1)
    loss = np.where(n_learn > 0, (r["loss"] * learned).sum(1) / np.maximum(n_learn, 1), np.nan)
    return {
        "episodes": r["episodes"].sum(1).astype(int).tolist(),
        "return_sum": [float(x) for x in r["return_sum"].sum(1)],
        "successes": r["successes"].sum(1).astype(int).tolist(),
        "loss": [None if math.isnan(float(x)) else float(x) for x in loss],
        "max_q": [float(x) for x in r["max_q"].mean(1)],
    }


# ----------------------------------------------------------------------------- evaluation


_EVAL: dict = {}


def evaluate_points(
    env: Env, tables, network, params: Any, tasks: Tasks, spec: EvalSpec
) -> tuple[dict[str, np.ndarray], float]:
    """Greedy design of every point (params with leading axis [P]) on every held-out task,
    scored with the batched IK (spec.restarts starts, the tasks' tolerances, the occupancy
    grid of their obstacles, the same PRNG key for every point). A design without an
    end-effector fails. Returns ({design [P,T,Nmax], success [P,T], joints, mass [kg],
    modules [P,T]}, seconds spent compiling)."""
    P = jax.tree.leaves(params)[0].shape[0]
    T = len(tasks)
    task6 = np.concatenate([np.asarray(tasks.position), np.asarray(tasks.direction)], 1)
    args = (
        params,
        task6.astype(np.float32),
        tasks_occupancy(tasks),
        np.asarray(tasks.eps_p, np.float32),
        np.asarray(tasks.eps_n, np.float32),
        jax.random.split(jax.random.PRNGKey(spec.seed), T),
    )
    key = (env, network, spec.restarts, P, T)
    compile_s = 0.0
    if key not in _EVAL:
        reach = make_reach_fn(tables, IKConfig(restarts=spec.restarts))
        table = env.table
        m = table.num_modules

        def one(p, t6, occ, eps_p, eps_n, k) -> dict:
            design = greedy_design(p, table, t6, occ, network)
            n = jnp.sum(design >= 0)
            last = design[jnp.clip(n - 1, 0, design.shape[0] - 1)]
            has_ee = (n > 0) & table.is_end_effector[jnp.clip(last, 0, m - 1)]
            tol = EnvParams(eps_p=eps_p, eps_n=eps_n)
            ok = has_ee & reach(k, design, t6[:3], t6[3:], occ, tol)
            nj, mass = design_stats(table, design)
            return {"design": design, "success": ok, "joints": nj, "mass": mass, "modules": n}

        per_task = jax.vmap(one, in_axes=(None, 0, 0, 0, 0, 0))
        fn = jax.jit(jax.vmap(per_task, in_axes=(0, None, None, None, None, None)))
        t0 = time.perf_counter()
        _EVAL[key] = fn.lower(*args).compile()
        compile_s = time.perf_counter() - t0
    out = jax.device_get(_EVAL[key](*args))
    return {k: np.asarray(v) for k, v in out.items()}, compile_s


def eval_record(ev: dict[str, np.ndarray], names: list[str], fingerprint: str) -> dict:
    """One point's held-out evaluation (its row of `evaluate_points`) as a JSON-able record,
    designs as module names."""
    return {
        "fingerprint": fingerprint,
        "success": ev["success"].astype(bool).tolist(),
        "designs": [[names[int(m)] for m in d if m >= 0] for d in ev["design"]],
        "mass": [float(x) for x in ev["mass"]],
        "modules": ev["modules"].astype(int).tolist(),
        "joints": ev["joints"].astype(int).tolist(),
    }


# ---------------------------------------------------------------------------------- blocks


@dataclasses.dataclass(frozen=True)
class BlockJob:
    """One block of one compile group, everything a worker needs (picklable; a Ray task's
    argument): points hparams / seeds padded to the block size, ids of the n_real real ones."""

    library: Library
    ik_restarts: int
    train_tasks: Tasks | None
    config: TrainConfig
    hparams: tuple[HParams, ...]
    seeds: tuple[int, ...]
    ids: tuple[str, ...]
    eval_tasks: Tasks
    eval: EvalSpec
    eval_fingerprint: str
    compile_cache: str | None = None


@contextlib.contextmanager
def _compile_cache(path: str | None):
    """Use a persistent XLA compilation cache in `path` inside the block (restored after)."""
    prev = jax.config.jax_compilation_cache_dir
    if not path or prev == path:
        yield
        return
    from jax.experimental.compilation_cache import compilation_cache as cc

    jax.config.update("jax_compilation_cache_dir", str(path))
    cc.reset_cache()
    try:
        yield
    finally:
        jax.config.update("jax_compilation_cache_dir", prev)
        cc.reset_cache()


_ENVS: dict = {}


def cached_design_env(library: Library, ik_restarts: int, train_tasks: Tasks | None):
    """make_design_env(library, IK with ik_restarts starts, train_tasks), once per process."""
    key = (digest(list(library.names), str(library.path)), ik_restarts,
           None if train_tasks is None else digest(*jax.tree.leaves(train_tasks)))  # fmt: skip
    if key not in _ENVS:
        cfg = dataclasses.replace(ENV_IK_CONFIG, restarts=ik_restarts)
        _ENVS[key] = make_design_env(library, cfg, tasks=train_tasks)
    return _ENVS[key]


def run_block(job: BlockJob, on_progress: Callable[[float], None] | None = None) -> list[dict]:
    """Train and evaluate one block; the result of every real point (a JSON-able dict plus
    "params": the msgpack bytes of its Q-network). Runs in the driver (local backend) or in a
    Ray worker; programs compiled once per process and group are reused by later blocks."""
    with _compile_cache(job.compile_cache):
        t0 = time.perf_counter()
        env, tables = cached_design_env(job.library, job.ik_restarts, job.train_tasks)
        params, metrics, c_train = train_points(
            env, job.config, job.hparams, job.seeds, on_progress
        )
        network = _programs(job.config, env).fns.network
        ev, c_eval = evaluate_points(env, tables, network, params, job.eval_tasks, job.eval)
        wall = time.perf_counter() - t0
    n = len(job.ids)
    names = list(job.library.names)
    out = []
    for i in range(n):
        p_i = tree_take(params, i)
        out.append(
            {
                "id": job.ids[i],
                "rounds": _round_sums({k: v[i] for k, v in metrics.items()}, job.config),
                "eval": eval_record({k: v[i] for k, v in ev.items()}, names, job.eval_fingerprint),
                "timing": {
                    "wall_s": (wall - c_train - c_eval) / n,
                    "block_wall_s": wall,
                    "compile_s": c_train + c_eval,
                    "compile_train_s": c_train,
                    "compile_eval_s": c_eval,
                    "block_size": len(job.seeds),
                    "block_points": n,
                    "host": os.uname().nodename,
                },  # fmt: skip
                "params": serialization.msgpack_serialize(jax.tree.map(np.asarray, p_i)),
            }
        )
    return out
