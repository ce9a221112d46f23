"""Hyperparameter sweeps (`modarm sweep GRID.toml`): every point of a TOML grid trained, with
the hyperparameters that keep shapes vmapped together with the seeds into one compiled program
per compile group, resumable point by point, locally or as Ray tasks, into one results table,
reward curves and a success heatmap. The grid format is documented in `load_sweep`.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import dataclasses
import hashlib
import itertools
import json
import math
import os
import re
import sys
import time
import tomllib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from modarm_jax.errors import ModarmError
from modarm_jax.host import atomic_write, format_table, to_jsonable
from modarm_jax.ik import IKConfig
from modarm_jax.library import Library, load_library
from modarm_jax.reach import make_reach_fn
from modarm_jax.rl import (
    Env,
    EnvParams,
    HParams,
    TrainConfig,
    compiler_options,
    design_stats,
    greedy_design,
    jitted,
    make_train_fns,
)
from modarm_jax.rl import dqn as dqn
from modarm_jax.tasks import Tasks, load_tasks, sample_tasks, tasks_occupancy

__all__ = [
    "SweepError",
    "EvalSpec",
    "Sweep",
    "Point",
    "BlockJob",
    "load_sweep",
    "expand",
    "unique_points",
    "compile_groups",
    "block_size",
    "make_blocks",
    "stack_hparams",
    "train_points",
    "evaluate_points",
    "run_block",
    "run_sweep",
    "write_report",
    "add_parser",
    "cmd_sweep",
    "main",
]

RESULTS_ROOT = Path("experiments/results/sweeps")


def default_compile_cache() -> Path:
    """$XDG_CACHE_HOME/modarm_jax/xla (default ~/.cache/modarm_jax/xla)."""
    root = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(root) / "modarm_jax" / "xla"


PER_ONLY = ("alpha", "beta", "priority_eps")  # no effect without prioritized replay
_CONFIG = {f.name: f for f in dataclasses.fields(TrainConfig)}
_HP = {f.name for f in dataclasses.fields(HParams)} - {"env"}
_ENV = {f.name for f in dataclasses.fields(EnvParams)}
_INT_CONFIG = {n for n in _CONFIG if n not in ("algo", "max_grad_norm")}
_VEC_ENV = {"target_low", "target_high"}
_TOP_KEYS = {"name", "preset", "library", "seeds", "block", "ik_restarts", "train_tasks",
             "config", "hparams", "grid", "eval", "plot"}  # fmt: skip
_EVAL_KEYS = {"tasks", "seed", "p_o", "eps_p", "eps_n", "restarts", "final_rounds"}
_PLOT_KEYS = {"heatmap"}


class SweepError(ModarmError):
    """A malformed grid file (names the file, the field and the value) or sweep folder."""


@dataclasses.dataclass(frozen=True)
class EvalSpec:
    """Held-out evaluation: `tasks` random tasks (sample_tasks with `seed`, p_o, eps_p [m],
    eps_n) or the tasks of a task file (a path); the greedy design of every point on every task
    is scored with the batched IK (`restarts` starts). final_rounds: the last rounds whose
    episodes give the final average reward and training success."""

    tasks: int | str = 32
    seed: int = 1000
    p_o: float = 0.005
    eps_p: float = 0.1
    eps_n: float = 0.1
    restarts: int = 8
    final_rounds: int = 10


@dataclasses.dataclass(frozen=True)
class Sweep:
    """A parsed grid file. grids: sub-grids, each a tuple of (axis, values); config / hparams:
    the preset with the file's [config] / [hparams] applied (the base of every point)."""

    path: Path
    name: str
    preset: str
    library: Path | None
    seeds: tuple[int, ...]
    block: int
    ik_restarts: int
    train_tasks: Path | None
    config: TrainConfig
    hparams: HParams
    grids: tuple[tuple[tuple[str, tuple], ...], ...]
    eval: EvalSpec
    heatmap: tuple[str, str] | None

    @property
    def axes(self) -> list[str]:
        """Every axis name, in order of first appearance."""
        return list(dict.fromkeys(a for g in self.grids for a, _ in g))


@dataclasses.dataclass(frozen=True)
class Point:
    """One training run: static config, hyperparameters, seed and its grid coordinates (the
    values the grid gave it; duplicates of one id differ only here)."""

    id: str
    config: TrainConfig
    hparams: HParams
    seed: int
    coords: tuple[tuple[str, Any], ...]


# ------------------------------------------------------------------------------ grid files


def _kind(name: str) -> str | None:
    if name in _CONFIG:
        return "config"
    if name in _HP:
        return "hp"
    if name in _ENV:
        return "env"
    return None


def _is_num(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _value(file: Path, where: str, name: str, v):
    """Check one value of field `name` (ints for shape fields, an algo name, finite numbers);
    returns it normalised (floats for hyperparameters, tuples for vectors)."""

    def bad(why: str) -> SweepError:
        return SweepError(f"{file}: {where} {name} = {v!r}: {why}")

    if name == "algo":
        if v not in dqn.ALGOS:
            raise bad(f"unknown algo; choose from {list(dqn.ALGOS)}")
        return v
    if name in _INT_CONFIG:
        if not isinstance(v, int) or isinstance(v, bool):
            raise bad("expected an integer")
        low = 0 if name == "learning_starts" else 1
        if v < low:
            raise bad(f"must be >= {low}")
        return v
    if name in _VEC_ENV:
        if not (isinstance(v, list) and len(v) == 3 and all(_is_num(x) for x in v)):
            raise bad("expected a list of 3 numbers [m]")
        return tuple(float(x) for x in v)
    if not _is_num(v):
        raise bad("expected a finite number")
    if name == "max_grad_norm" and v <= 0:
        raise bad("must be > 0")
    return float(v)


def _table(file: Path, data: dict, key: str) -> dict:
    t = data.get(key, {})
    if not isinstance(t, dict):
        raise SweepError(f"{file}: {key} must be a table ([{key}]), got {t!r}")
    return t


def _known(file: Path, where: str, table: dict, keys: set[str]) -> None:
    for k, v in table.items():
        if k not in keys:
            raise SweepError(f"{file}: {where}unknown key {k!r} (= {v!r}); known: {sorted(keys)}")


def _apply(config: TrainConfig, hp: HParams, values: dict) -> tuple[TrainConfig, HParams]:
    """config / hp with already validated field values set."""
    c = {k: v for k, v in values.items() if _kind(k) == "config"}
    h = {k: v for k, v in values.items() if _kind(k) == "hp"}
    e = {k: v for k, v in values.items() if _kind(k) == "env"}
    return dataclasses.replace(config, **c), hp.replace(**h, env=hp.env.replace(**e))


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a grid file (TOML, stdlib tomllib). Every error is a SweepError naming
    the file, the field and the value, raised before anything is compiled. Format::

        name = "paper"          # results folder name (default: the file's stem)
        preset = "paper"        # base TrainConfig + HParams: paper | paper16 | tiny
        library = "../../library"  # module library folder, relative to this file (default: the
                                # bundled library; `modarm --library DIR` overrides both)
        seeds = 4               # n (seeds 0..n-1) or a list of seeds; PRNGKey(seed) as
                                # `modarm train --seed`
        block = 16              # most points per compiled call (what a Ctrl-C can lose)
        ik_restarts = 4         # IK starts of the reach test during training
        train_tasks = "t.json"  # optional task file to train on (default: random tasks)

        [config]                # TrainConfig fields for every point (static: set shapes)
        replay_capacity = 15000
        [hparams]               # HParams or EnvParams fields for every point (vmappable)
        gamma = 0.95
        [grid]                  # axes: field = [values]; every combination x every seed
        algo = ["dqn", "ddqn_per"]
        learning_rate = [1e-4, 2.5e-4]
        w_m = [0.05, 0.1]       # EnvParams fields by name (or "env.w_m")

        [eval]                  # held-out tasks the greedy designs are scored on
        tasks = 32              # count of random tasks, or a task file (relative to this file)
        seed = 1000             # their PRNG seed; p_o, eps_p [m], eps_n as sample_tasks
        restarts = 8            # IK starts when scoring
        final_rounds = 10       # rounds averaged for the final reward / training success
        [plot]
        heatmap = ["learning_rate", "w_m"]  # success over these two axes (x, y)

    Instead of one [grid], several [[grid]] tables give sub-grids whose points are united.
    Axes that are TrainConfig fields (algo, hidden, batch_size, num_envs, replay_capacity, ...)
    split the points into compile groups; HParams / EnvParams axes are vmapped. alpha, beta and
    priority_eps have no effect without prioritized replay: for dqn / ddqn they are reset to
    the base value, so the duplicates are trained once."""
    from modarm_jax.rl import PRESETS

    file = Path(path)
    try:
        data = tomllib.loads(file.read_text())
    except OSError as e:
        raise SweepError(f"{file}: cannot read the grid file ({e})") from None
    except tomllib.TOMLDecodeError as e:
        raise SweepError(f"{file}: not valid TOML ({e})") from None
    _known(file, "", data, _TOP_KEYS)
    here = file.resolve().parent

    name = data.get("name", file.stem)
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_.-]+", name):
        raise SweepError(f"{file}: name = {name!r}: expected letters, digits, '_', '.' or '-'")
    preset = data.get("preset", "paper")
    if preset not in PRESETS:
        raise SweepError(f"{file}: preset = {preset!r}: choose from {sorted(PRESETS)}")
    config, hp = PRESETS[preset]

    seeds = data.get("seeds", 1)
    if isinstance(seeds, int) and not isinstance(seeds, bool) and seeds >= 1:
        seeds = list(range(seeds))
    if not (
        isinstance(seeds, list)
        and seeds
        and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds)
        and len(set(seeds)) == len(seeds)
    ):
        raise SweepError(
            f"{file}: seeds = {data.get('seeds')!r}: expected a count >= 1 or a list of distinct "
            "integers >= 0"
        )
    ints = {}
    for key, default in (("block", 16), ("ik_restarts", 4)):
        v = data.get(key, default)
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise SweepError(f"{file}: {key} = {v!r}: expected an integer >= 1")
        ints[key] = v
    paths = {}
    for key in ("library", "train_tasks"):
        v = data.get(key)
        if v is not None and not isinstance(v, str):
            raise SweepError(f"{file}: {key} = {v!r}: expected a path (string)")
        paths[key] = None if v is None else (here / v)
    if paths["train_tasks"] is not None:
        from modarm_jax.rl import hparams_for_tasks

        try:
            train_tasks = load_tasks(paths["train_tasks"])
        except ModarmError as e:
            raise SweepError(f"{file}: train_tasks = {data['train_tasks']!r}: {e}") from None
        hp = hparams_for_tasks(hp, train_tasks)  # as `modarm train --tasks`; overridable

    fixed: dict[str, Any] = {}
    for section, kinds in (("config", ("config",)), ("hparams", ("hp", "env"))):
        for k, v in _table(file, data, section).items():
            field = k.removeprefix("env.")
            if _kind(field) not in kinds:
                raise SweepError(f"{file}: [{section}] unknown field {k!r} (value {v!r})")
            fixed[field] = _value(file, f"[{section}]", field, v)
    try:
        config, hp = _apply(config, hp, fixed)
    except ValueError as e:
        raise SweepError(f"{file}: [config]: {e}") from None

    raw = data.get("grid")
    if raw is None:
        raise SweepError(f"{file}: no [grid] table (the axes to sweep)")
    raw_grids = raw if isinstance(raw, list) else [raw]
    grids = []
    for i, g in enumerate(raw_grids):
        where = "[grid]" if not isinstance(raw, list) else f"[[grid]] #{i + 1}"
        if not isinstance(g, dict):
            raise SweepError(f"{file}: {where} must be a table, got {g!r}")
        if not g:
            raise SweepError(f"{file}: {where} has no axes")
        axes = []
        for k, vals in g.items():
            field = k.removeprefix("env.")
            if _kind(field) is None:
                hint = " (use seeds = ...)" if field == "seed" else ""
                raise SweepError(f"{file}: {where} unknown field {k!r} (value {vals!r}){hint}")
            if field in fixed:
                raise SweepError(f"{file}: {where} {k} is also fixed in [config]/[hparams]")
            if not isinstance(vals, list):
                raise SweepError(f"{file}: {where} {k} = {vals!r}: expected a list of values")
            if not vals:
                raise SweepError(f"{file}: {where} {k} = []: empty axis")
            norm = tuple(_value(file, where, field, v) for v in vals)
            if len(set(norm)) != len(norm):
                raise SweepError(f"{file}: {where} {k} = {vals!r}: repeated value")
            axes.append((field, norm))
        grids.append(tuple(axes))
        static = [(a, v) for a, v in axes if _kind(a) == "config"]
        for values in itertools.product(*(v for _, v in static)):  # e.g. replay < num_envs
            setting = dict(zip((a for a, _ in static), values, strict=True))
            try:
                dataclasses.replace(config, **setting)
            except ValueError as err:
                raise SweepError(f"{file}: {where}: {err} (at {setting})") from None

    ev = _table(file, data, "eval")
    _known(file, "[eval] ", ev, _EVAL_KEYS)
    kw: dict[str, Any] = {}
    for k, v in ev.items():
        if k == "tasks":
            if isinstance(v, str):
                try:
                    load_tasks(here / v)
                except ModarmError as err:
                    raise SweepError(f"{file}: [eval] tasks = {v!r}: {err}") from None
                kw[k] = str(here / v)
                continue
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise SweepError(f"{file}: [eval] tasks = {v!r}: expected a count >= 1 or a path")
            kw[k] = v
        elif k in ("seed", "restarts", "final_rounds"):
            low = 0 if k == "seed" else 1
            if not isinstance(v, int) or isinstance(v, bool) or v < low:
                raise SweepError(f"{file}: [eval] {k} = {v!r}: expected an integer >= {low}")
            kw[k] = v
        else:
            if not _is_num(v) or v < 0:
                raise SweepError(f"{file}: [eval] {k} = {v!r}: expected a number >= 0")
            kw[k] = float(v)
    espec = EvalSpec(**kw)

    plot = _table(file, data, "plot")
    _known(file, "[plot] ", plot, _PLOT_KEYS)
    all_axes = list(dict.fromkeys(a for g in grids for a, _ in g))
    heatmap = plot.get("heatmap")
    if heatmap is not None:
        if not (isinstance(heatmap, list) and len(heatmap) == 2 and heatmap[0] != heatmap[1]):
            raise SweepError(f"{file}: [plot] heatmap = {heatmap!r}: expected two axis names")
        heatmap = tuple(str(h).removeprefix("env.") for h in heatmap)
        for h in heatmap:
            if h not in all_axes:
                raise SweepError(
                    f"{file}: [plot] heatmap = {plot['heatmap']!r}: {h!r} is not a grid axis "
                    f"({all_axes})"
                )
    else:
        rest = [a for a in all_axes if a != "algo"]
        heatmap = tuple(rest[:2]) if len(rest) >= 2 else None

    return Sweep(
        path=file, name=name, preset=preset, library=paths["library"], seeds=tuple(seeds),
        block=ints["block"], ik_restarts=ints["ik_restarts"], train_tasks=paths["train_tasks"],
        config=config, hparams=hp, grids=tuple(grids), eval=espec, heatmap=heatmap,
    )  # fmt: skip


# ------------------------------------------------------------------------ points and groups


def _digest(*parts) -> str:
    h = hashlib.sha256()
    for p in parts:
        if isinstance(p, bytes):
            h.update(p)
        elif isinstance(p, np.ndarray | jax.Array):
            a = np.ascontiguousarray(np.asarray(p))
            h.update(str((a.dtype, a.shape)).encode() + a.tobytes())
        else:
            h.update(json.dumps(p, sort_keys=True).encode())
    return h.hexdigest()[:16]


def point_id(config: TrainConfig, hp: HParams, seed: int, context: str = "") -> str:
    """Stable hash of everything that sets a point's training: the static config (chunk_size
    aside: chunking does not change results), the hyperparameters, the seed and `context`
    (library, training tasks and IK starts; see `train_context`)."""
    cfg = dataclasses.asdict(config)
    cfg.pop("chunk_size")
    return _digest({"config": cfg, "hparams": to_jsonable(hp), "seed": seed, "ctx": context})


def train_context(library: Library, sweep: Sweep) -> str:
    """Fingerprint of the library's module tables, the training tasks and the IK starts."""
    from modarm_jax.kinematics import module_tables

    leaves = jax.tree.leaves(module_tables(library))
    follow = getattr(library, "follow_matrix", None)
    parts: list[Any] = [list(library.names), *leaves, sweep.ik_restarts]
    if follow is not None:
        parts.append(np.asarray(follow))
    if sweep.train_tasks is not None:
        t = load_tasks(sweep.train_tasks)
        parts += [t.position, t.direction, t.eps_p, t.eps_n, tasks_occupancy(t)]
    return _digest(*parts)


def expand(sweep: Sweep, context: str = "") -> list[Point]:
    """Every grid coordinate x every seed, in grid order (sub-grid, axes, seeds last). Points
    whose only difference is a parameter without effect (alpha/beta/priority_eps without PER)
    share one id; see `unique_points`."""
    out = []
    for grid in sweep.grids:
        names = [a for a, _ in grid]
        for values in itertools.product(*(v for _, v in grid)):
            coords = tuple(zip(names, values, strict=True))
            config, hp = _apply(sweep.config, sweep.hparams, dict(coords))
            if not dqn.algo_flags(config.algo)[1]:
                hp = hp.replace(**{k: getattr(sweep.hparams, k) for k in PER_ONLY})
            for s in sweep.seeds:
                out.append(Point(point_id(config, hp, s, context), config, hp, s, coords))
    return out


def unique_points(points: Sequence[Point]) -> list[Point]:
    """The first point of every id, in order."""
    seen: dict[str, Point] = {}
    for p in points:
        seen.setdefault(p.id, p)
    return list(seen.values())


def compile_groups(points: Sequence[Point]) -> dict[TrainConfig, list[Point]]:
    """Unique points grouped by static TrainConfig (one compiled program per group)."""
    groups: dict[TrainConfig, list[Point]] = {}
    for p in unique_points(points):
        groups.setdefault(p.config, []).append(p)
    return groups


def block_size(n: int, block: int) -> int:
    """Points per block for a group of n points: ceil(n / block) blocks of equal size (at most
    `block`), i.e. as little padding as possible."""
    return -(-n // -(-n // block))


def make_blocks(points: Sequence[Point], size: int) -> list[tuple[list[Point], int]]:
    """Blocks of `size` points: (points, number of real points). A short last block repeats
    its last point, so every block of a group runs the same compiled program (the padding's
    results are dropped). The driver sizes the blocks of a group by all its points
    (`block_size`), finished or not, so a resumed sweep reuses the same program."""
    out = []
    for i in range(0, len(points), size):
        chunk = list(points[i : i + size])
        out.append((chunk + [chunk[-1]] * (size - len(chunk)), len(chunk)))
    return out


def group_label(config: TrainConfig, base: TrainConfig) -> str:
    """algo plus every static field that differs from the sweep's base config."""
    diff = [
        f"{f.name}={getattr(config, f.name)}"
        for f in dataclasses.fields(TrainConfig)
        if f.name not in ("algo", "chunk_size") and getattr(config, f.name) != getattr(base, f.name)
    ]
    return " ".join([config.algo, *diff])


def replay_bytes(config: TrainConfig, num_slots: int = 15, grid_shape=(8, 8, 4)) -> int:
    """Replay memory of one point [bytes] (storage + sum tree), from shapes only."""
    from modarm_jax.rl import replay as replay

    ex = replay.transition_example(num_slots, grid_shape)
    prioritized = dqn.algo_flags(config.algo)[1]
    st = jax.eval_shape(lambda: replay.init(config.replay_capacity, ex, prioritized=prioritized))
    return int(sum(math.prod(x.shape) * np.dtype(x.dtype).itemsize for x in jax.tree.leaves(st)))


# ------------------------------------------------------------------------------- training


def stack_hparams(hparams: Sequence[HParams]) -> HParams:
    """[P] HParams -> one HParams whose every leaf is a float32 array [P] (vmappable)."""
    return jax.tree.map(lambda *xs: np.asarray(xs, np.float32), *hparams)


@dataclasses.dataclass(eq=False)
class _Programs:
    fns: Any
    run: Callable
    compiled: dict


_PROGRAMS: dict = {}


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


def _round_sums(metrics: dict[str, np.ndarray], config: TrainConfig) -> dict[str, list]:
    """Per-round sums / means of one point's per-iteration metrics (rounds of
    actions_per_round iterations): episodes, return_sum, successes, loss, max_q."""
    R, A = config.num_rounds, config.actions_per_round
    r = {k: np.asarray(v).reshape(R, A) for k, v in metrics.items()}
    learned = r["learned"].astype(bool)
    n_learn = learned.sum(1)
    loss = np.where(n_learn > 0, (r["loss"] * learned).sum(1) / np.maximum(n_learn, 1), np.nan)
    return {
        "episodes": r["episodes"].sum(1).astype(int).tolist(),
        "return_sum": [float(x) for x in r["return_sum"].sum(1)],
        "successes": r["successes"].sum(1).astype(int).tolist(),
        "loss": [_num(x) for x in loss],
        "max_q": [float(x) for x in r["max_q"].mean(1)],
    }


def _num(x) -> float | None:
    """JSON-safe float (None for NaN)."""
    x = float(x)
    return None if math.isnan(x) else x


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


def _design_env(library: Library, ik_restarts: int, train_tasks: Tasks | None):
    from modarm_jax.rl import ENV_IK_CONFIG, make_design_env

    key = (_digest(list(library.names), str(library.path)), ik_restarts,
           None if train_tasks is None else _digest(*jax.tree.leaves(train_tasks)))  # fmt: skip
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
        env, tables = _design_env(job.library, job.ik_restarts, job.train_tasks)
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
        p_i = jax.tree.map(lambda x, i=i: x[i], params)
        out.append(
            {
                "id": job.ids[i],
                "rounds": _round_sums({k: v[i] for k, v in metrics.items()}, job.config),
                "eval": _eval_record({k: v[i] for k, v in ev.items()}, names, job.eval_fingerprint),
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


def _eval_record(ev: dict[str, np.ndarray], names: list[str], fingerprint: str) -> dict:
    return {
        "fingerprint": fingerprint,
        "success": ev["success"].astype(bool).tolist(),
        "designs": [[names[int(m)] for m in d if m >= 0] for d in ev["design"]],
        "mass": [float(x) for x in ev["mass"]],
        "modules": ev["modules"].astype(int).tolist(),
        "joints": ev["joints"].astype(int).tolist(),
    }


# -------------------------------------------------------------------------------- backends


def _import_ray():
    try:
        import ray
    except ImportError:
        raise SweepError(
            "--backend ray needs Ray: pip install 'modarm_jax[ray]' (or: pip install ray==2.58.0)"
        ) from None
    return ray


def _run_local(jobs: list[BlockJob], on_result, bar) -> None:
    for job in jobs:
        n = len(job.ids)

        def progress(fraction: float, n: int = n) -> None:
            bar.update(fraction * n)

        on_result(job, run_block(job, on_progress=progress))


def _run_ray(
    jobs: list[BlockJob], on_result, address: str | None, num_cpus: int | None,
    cpus_per_task: float, gpus_per_task: float,
) -> None:  # fmt: skip
    """Every block a Ray task; results handled as they arrive. Starts a local Ray (num_cpus,
    no dashboard, 100 MB object store) unless `address` names a cluster or Ray is running."""
    import logging

    ray = _import_ray()
    started = False
    if not ray.is_initialized():
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        kw: dict[str, Any] = dict(
            include_dashboard=False, logging_level=logging.WARNING, log_to_driver=True
        )
        if address is None:
            kw.update(num_cpus=num_cpus or os.cpu_count(), object_store_memory=100 * 2**20)
        try:
            ray.init(address=address, **kw)
        except ConnectionError as e:
            raise SweepError(
                f"--address {address}: cannot connect to a Ray cluster ({e})"
            ) from None
        started = True
    remote = ray.remote(num_cpus=cpus_per_task, num_gpus=gpus_per_task, max_retries=0)(run_block)
    pending = {remote.remote(job): job for job in jobs}
    try:
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                on_result(pending.pop(ref), ray.get(ref))
    finally:
        for ref in pending:  # Ctrl-C or a failed block: stop the rest
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()


# ------------------------------------------------------------------------------ the driver


def _machine() -> dict:
    cpu = ""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    dev = jax.devices()[0]
    return {"cpu": cpu, "cores": os.cpu_count(), "device": f"{dev.platform} {dev.device_kind}",
            "jax": jax.__version__}  # fmt: skip


def _eval_tasks(spec: EvalSpec) -> Tasks:
    if isinstance(spec.tasks, str):
        tasks = load_tasks(spec.tasks)
    else:
        tasks = sample_tasks(
            jax.random.PRNGKey(spec.seed), spec.tasks, p_o=spec.p_o, eps_p=spec.eps_p,
            eps_n=spec.eps_n,
        )  # fmt: skip
    return jax.tree.map(np.asarray, tasks)


def _eval_fingerprint(tasks: Tasks, spec: EvalSpec) -> str:
    return _digest(
        np.asarray(tasks.position, np.float32), np.asarray(tasks.direction, np.float32),
        np.asarray(tasks.eps_p, np.float32), np.asarray(tasks.eps_n, np.float32),
        tasks_occupancy(tasks), spec.restarts, spec.seed,
    )  # fmt: skip


def _read_point(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None  # a torn or missing file: the point is trained again


@dataclasses.dataclass
class SweepResult:
    """What run_sweep did: output folder, points (unique), trained / skipped / rescored counts,
    wall time [s] and the report files."""

    out: Path
    points: list[Point]
    trained: int
    skipped: int
    rescored: int
    wall_s: float
    files: list[Path]


def run_sweep(
    sweep: Sweep,
    out: str | Path | None = None,
    backend: str = "local",
    library: Library | str | Path | None = None,
    address: str | None = None,
    num_cpus: int | None = None,
    cpus_per_task: float = 1.0,
    gpus_per_task: float = 0.0,
    block: int | None = None,
    compile_cache: str | Path | None = None,
    progress: bool = True,
    dry_run: bool = False,
    report_only: bool = False,
    log: Callable[[str], None] = print,
) -> SweepResult:
    """Train every point of `sweep` not yet finished in `out` (default
    experiments/results/sweeps/NAME), then write the report (`write_report`). Each finished
    point is written atomically to out/points/<id>.json (+ <id>.msgpack, its Q-network) as
    soon as its block returns, so a rerun skips it and Ctrl-C loses at most the blocks in
    flight. Points whose held-out evaluation changed (other [eval] tasks or restarts) are
    rescored from their saved network without training. backend: "local" (blocks one after
    another in this process) or "ray" (blocks as Ray tasks; see `_run_ray`)."""
    from tqdm.auto import tqdm

    from modarm_jax.library import default_library_path

    if backend not in ("local", "ray"):
        raise SweepError(f"unknown backend {backend!r}; choose local or ray")
    if backend == "ray" and not dry_run and not report_only:
        _import_ray()
    t_start = time.perf_counter()
    out = Path(out) if out is not None else RESULTS_ROOT / sweep.name
    if library is None or isinstance(library, str | Path):
        library = load_library(library or sweep.library or default_library_path())
    context = train_context(library, sweep)
    points = expand(sweep, context)
    uniq = unique_points(points)
    groups = compile_groups(points)
    eval_tasks = _eval_tasks(sweep.eval)
    fingerprint = _eval_fingerprint(eval_tasks, sweep.eval)
    pdir = out / "points"

    done, stale = {}, []
    for p in uniq:
        rec = _read_point(pdir / f"{p.id}.json")
        if rec is None:
            continue
        if rec.get("eval", {}).get("fingerprint") == fingerprint:
            done[p.id] = rec
        elif (pdir / f"{p.id}.msgpack").exists():
            stale.append(p)
    stale_ids = {p.id for p in stale}
    todo = [p for p in uniq if p.id not in done and p.id not in stale_ids]
    size = block or sweep.block
    n_dup = len(points) - len(uniq)
    log(
        f"sweep {sweep.name}: {len(uniq)} points ({len(points) // len(sweep.seeds)} grid points x "
        f"{len(sweep.seeds)} seeds" + (f", {n_dup} duplicates without effect" if n_dup else "")
        + f"), {len(done)} finished, {len(stale)} to rescore, {len(todo)} to train; "
        f"{len(groups)} compile group(s) -> {out}"
    )  # fmt: skip
    todo_ids = {p.id for p in todo}
    train_tasks = None
    if sweep.train_tasks is not None:
        train_tasks = jax.tree.map(np.asarray, load_tasks(sweep.train_tasks))
    jobs: list[BlockJob] = []
    for config, members in groups.items():
        left = [p for p in members if p.id in todo_ids]
        blocks = make_blocks(left, block_size(len(members), size)) if left else []
        transitions = config.num_iterations * config.num_envs
        note = "" if config.replay_capacity >= transitions else (
            f"; replay {config.replay_capacity} < {transitions} transitions: the buffer wraps"
        )  # fmt: skip
        plan = f"{len(left)} to train in {len(blocks)} block(s) of {len(blocks[0][0])}" if blocks else "all finished"  # fmt: skip
        log(
            f"  {group_label(config, sweep.config)}: {len(members)} points, {plan}, replay "
            f"{replay_bytes(config) / 2**20:.1f} MiB/point{note}"
        )
        for pts, n_real in blocks:
            jobs.append(
                BlockJob(
                    library=library,
                    ik_restarts=sweep.ik_restarts,
                    train_tasks=train_tasks,
                    config=config,
                    hparams=tuple(p.hparams for p in pts),
                    seeds=tuple(p.seed for p in pts),
                    ids=tuple(p.id for p in pts[:n_real]),
                    eval_tasks=eval_tasks,
                    eval=sweep.eval,
                    eval_fingerprint=fingerprint,
                    compile_cache=None if compile_cache is None else str(compile_cache),
                )  # fmt: skip
            )
    if dry_run:
        return SweepResult(out, uniq, 0, len(done), 0, time.perf_counter() - t_start, [])
    pdir.mkdir(parents=True, exist_ok=True)
    if sweep.path.exists():
        atomic_write(out / "grid.toml", sweep.path.read_bytes())
    by_id = {p.id: p for p in uniq}
    n_rescored = 0 if report_only else _rescore(stale, library, sweep, eval_tasks, fingerprint,
                                                 pdir, done)  # fmt: skip
    trained = 0
    if todo and not report_only:
        bar = tqdm(
            total=len(todo), unit="pt", disable=not progress, dynamic_ncols=True,
            bar_format="{l_bar}{bar}| {n:.1f}/{total} points [{elapsed}<{remaining}]",
        )  # fmt: skip

        def on_result(job: BlockJob, results: list[dict]) -> None:
            nonlocal trained
            for r in results:
                rec = _point_record(by_id[r["id"]], r, sweep, backend)
                atomic_write(pdir / f"{r['id']}.msgpack", r["params"])
                text = json.dumps(rec, indent=1) + "\n"
                atomic_write(pdir / f"{r['id']}.json", text.encode())
                done[r["id"]] = rec
            trained += len(results)
            bar.n = trained
            bar.refresh()

        try:
            if backend == "local":
                _run_local(jobs, on_result, bar)
            else:
                _run_ray(jobs, on_result, address, num_cpus, cpus_per_task, gpus_per_task)
        finally:
            bar.close()
    wall = time.perf_counter() - t_start
    files = write_report(sweep, points, done, out, wall_s=wall, backend=backend)
    return SweepResult(
        out, uniq, trained, len(uniq) - len(todo) - len(stale), n_rescored, wall, files
    )


def _point_record(p: Point, r: dict, sweep: Sweep, backend: str) -> dict:
    return {
        "id": p.id,
        "sweep": sweep.name,
        "algo": p.config.algo,
        "seed": p.seed,
        "config": dataclasses.asdict(p.config),
        "hparams": to_jsonable(p.hparams),
        "rounds": r["rounds"],
        "eval": r["eval"],
        "timing": {**r["timing"], "backend": backend},
        "jax": jax.__version__,
    }


def _rescore(stale, library, sweep, eval_tasks, fingerprint, pdir, done) -> int:
    """Re-evaluate points with a saved network whose evaluation is out of date (no training)."""
    if not stale:
        return 0
    groups: dict[TrainConfig, list[Point]] = {}
    for p in stale:
        groups.setdefault(p.config, []).append(p)
    env, tables = _design_env(library, sweep.ik_restarts, None)
    names = list(library.names)
    for config, members in groups.items():
        network = make_train_fns(config, env).network
        for pts, n_real in make_blocks(members, block_size(len(members), sweep.block)):
            trees = [serialization.msgpack_restore((pdir / f"{p.id}.msgpack").read_bytes())
                     for p in pts]  # fmt: skip
            params = jax.tree.map(lambda *xs: np.stack(xs), *trees)
            ev, _ = evaluate_points(env, tables, network, params, eval_tasks, sweep.eval)
            for i, p in enumerate(pts[:n_real]):
                rec = json.loads((pdir / f"{p.id}.json").read_text())
                rec["eval"] = _eval_record({k: v[i] for k, v in ev.items()}, names, fingerprint)
                atomic_write(pdir / f"{p.id}.json", (json.dumps(rec, indent=1) + "\n").encode())
                done[p.id] = rec
    return len(stale)


# -------------------------------------------------------------------------------- reports


def point_metrics(rec: dict, final_rounds: int) -> dict[str, float]:
    """final_reward / train_success (episodes of the last final_rounds rounds pooled), held-out
    success rate, mean mass [kg], modules and joints of the successful designs, wall_s (the
    point's share of its block's time, training and evaluation, compilation excluded)."""
    r, ev = rec["rounds"], rec["eval"]
    k = min(final_rounds, len(r["episodes"]))
    eps = sum(r["episodes"][-k:])
    ok = np.asarray(ev["success"], bool)
    nan = float("nan")
    return {
        "final_reward": sum(r["return_sum"][-k:]) / eps if eps else nan,
        "train_success": sum(r["successes"][-k:]) / eps if eps else nan,
        "success": float(ok.mean()),
        "mass_kg": float(np.mean(np.asarray(ev["mass"])[ok])) if ok.any() else nan,
        "modules": float(np.mean(np.asarray(ev["modules"])[ok])) if ok.any() else nan,
        "joints": float(np.mean(np.asarray(ev["joints"])[ok])) if ok.any() else nan,
        "wall_s": float(rec["timing"]["wall_s"]),
    }


METRICS = ("success", "final_reward", "train_success", "mass_kg", "modules", "joints", "wall_s")
_HEAD = {"success": "success (held-out)", "final_reward": "final reward",
         "train_success": "train success", "mass_kg": "mass [kg]", "modules": "modules",
         "joints": "joints", "wall_s": "wall/point [s]"}  # fmt: skip


def _fmt(x: float, digits: int = 3) -> str:
    return "nan" if x is None or not math.isfinite(x) else f"{x:.{digits}g}"


def _axis_value(p: Point, axis: str) -> Any:
    """The point's (canonical) value of an axis; None where it has no effect."""
    if axis in PER_ONLY and not dqn.algo_flags(p.config.algo)[1]:
        return None
    if _kind(axis) == "config":
        return getattr(p.config, axis)
    if _kind(axis) == "hp":
        return getattr(p.hparams, axis)
    return getattr(p.hparams.env, axis)


def write_report(
    sweep: Sweep, points: Sequence[Point], records: dict[str, dict], out: Path,
    wall_s: float | None = None, backend: str = "local",
) -> list[Path]:  # fmt: skip
    """results.csv (one row per finished point), summary.csv and results.md (mean / std over
    seeds per hyperparameter combination, best held-out success first), curves.csv (per-round
    training reward of every point), sweep.json, and with matplotlib reward_curves.png and
    heatmap.png (success over [plot] heatmap, one panel per algorithm / static group)."""
    out.mkdir(parents=True, exist_ok=True)
    uniq = [p for p in unique_points(points) if p.id in records]
    axes = [a for a in sweep.axes if a != "algo"]
    fr = sweep.eval.final_rounds
    met = {p.id: point_metrics(records[p.id], fr) for p in uniq}
    files = []

    head = ["id", "algo", *axes, "seed", *METRICS]
    rows = [[p.id, p.config.algo, *(_axis_value(p, a) for a in axes), p.seed,
             *(met[p.id][m] for m in METRICS)] for p in uniq]  # fmt: skip
    files.append(_write_csv(out / "results.csv", head, rows))

    combos: dict[tuple, list[Point]] = {}
    for p in uniq:
        combos.setdefault((p.config.algo, *(_axis_value(p, a) for a in axes)), []).append(p)
    summary = []
    for key, ps in combos.items():
        vals = {m: np.array([met[p.id][m] for p in ps], float) for m in METRICS}
        mean = {m: float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")
                for m, v in vals.items()}  # fmt: skip
        std = {m: float(np.nanstd(v)) if np.isfinite(v).sum() > 1 else float("nan")
               for m, v in vals.items()}  # fmt: skip
        summary.append((key, len(ps), mean, std))
    summary.sort(key=lambda s: (-np.nan_to_num(s[2]["success"], nan=-1),
                                -np.nan_to_num(s[2]["final_reward"], nan=-1e9)))  # fmt: skip
    files.append(_write_csv(
        out / "summary.csv",
        ["algo", *axes, "seeds", *(f"{m}_{s}" for m in METRICS for s in ("mean", "std"))],
        [[*k, n, *(x for m in METRICS for x in (mu[m], sd[m]))] for k, n, mu, sd in summary],
    ))  # fmt: skip

    md_rows: list[list] = [["rank", "algo", *axes, "seeds", *(_HEAD[m] for m in METRICS)]]
    for i, (k, n, mu, sd) in enumerate(summary):
        cells = [
            _fmt(mu[m])
            + ("" if not math.isfinite(sd[m]) or m == "wall_s" else f" ± {_fmt(sd[m], 2)}")
            for m in METRICS
        ]
        md_rows.append([i + 1, *("-" if v is None else v for v in k), n, *cells])
    n_total = len(unique_points(points))
    tasks_desc = (
        f"the tasks of {sweep.eval.tasks}" if isinstance(sweep.eval.tasks, str) else
        f"{sweep.eval.tasks} random tasks (seed {sweep.eval.seed}, p_o {sweep.eval.p_o}, "
        f"eps_p {sweep.eval.eps_p} m, eps_n {sweep.eval.eps_n})"
    )  # fmt: skip
    c = sweep.config
    lines = [
        f"# Sweep `{sweep.name}`",
        "",
        f"Grid `{sweep.path}`; preset `{sweep.preset}` ({c.num_envs} env(s) x "
        f"{c.num_iterations} iterations, replay {c.replay_capacity}); {len(uniq)} of {n_total} "
        f"points finished; seeds {list(sweep.seeds)}. Held-out success: the greedy design on "
        f"each of {tasks_desc}, scored with the batched IK ({sweep.eval.restarts} starts); mass, "
        "modules and joints: means over the successful designs. Final reward / train success: "
        f"training episodes of the last {fr} rounds. Mean ± std over seeds; '-': no effect "
        "(alpha / beta without PER).",
        "",
        format_table(md_rows, md=True),
        "",
    ]
    compile_s = {}
    for p in uniq:  # one compile per block that compiled (first block of a group per process)
        t = records[p.id]["timing"]
        compile_s[(t.get("host"), t["block_wall_s"])] = t["compile_s"]
    lines.append(
        f"wall/point: training + evaluation time per point, compilation excluded (compilation: "
        f"{sum(compile_s.values()):.0f} s in all)."
        + ("" if wall_s is None else f" Wall time of the last run: {wall_s:.0f} s ({backend}).")
    )
    files.append(out / "results.md")
    atomic_write(files[-1], ("\n".join(lines) + "\n").encode())

    curve_rows = []
    for p in uniq:
        r = records[p.id]["rounds"]
        for i, e in enumerate(r["episodes"]):
            reward = r["return_sum"][i] / e if e else float("nan")
            success = r["successes"][i] / e if e else float("nan")
            curve_rows.append([p.id, i + 1, reward, success, r["loss"][i]])
    head = ["id", "round", "reward", "success", "loss"]
    files.append(_write_csv(out / "curves.csv", head, curve_rows))
    groups = compile_groups(points)
    meta = {
        "name": sweep.name, "grid": str(sweep.path), "preset": sweep.preset,
        "points": n_total, "finished": len(uniq), "seeds": list(sweep.seeds),
        "groups": {group_label(cfg, sweep.config): len(ps) for cfg, ps in groups.items()},
        "eval": dataclasses.asdict(sweep.eval), "heatmap": sweep.heatmap,
        "wall_s_last_run": wall_s, "backend": backend, "machine": _machine(),
    }  # fmt: skip
    files.append(out / "sweep.json")
    atomic_write(files[-1], (json.dumps(meta, indent=2) + "\n").encode())
    try:
        files += _plots(sweep, points, records, met, out)
    except ImportError:
        print("modarm: matplotlib not installed, no plots (pip install 'modarm_jax[plot]')",
              file=sys.stderr)  # fmt: skip
    return files


def _write_csv(path: Path, head: list, rows: list) -> Path:
    import io

    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(head)
    for r in rows:
        w.writerow(["" if v is None else (f"{v:.6g}" if isinstance(v, float) else v) for v in r])
    atomic_write(path, buf.getvalue().encode())
    return path


def _plots(sweep, points, records, met, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    uniq = [p for p in unique_points(points) if p.id in records]
    if not uniq:
        return []
    heat = sweep.heatmap or ()
    statics = [a for a in sweep.axes if _kind(a) == "config" and a not in heat]

    def panel_of(p: Point) -> str:
        return " ".join(f"{getattr(p.config, a)}" if a == "algo" else f"{a}={getattr(p.config, a)}"
                        for a in statics) or sweep.name  # fmt: skip

    panels = list(dict.fromkeys(panel_of(p) for p in uniq))
    files = []
    fig, axs = plt.subplots(1, len(panels), figsize=(5 * len(panels), 3.6), squeeze=False)

    def combo(p: Point) -> tuple:  # the point's vmapped axes
        return tuple((a, _axis_value(p, a)) for a in sweep.axes if _kind(a) != "config")

    combo_keys = list(dict.fromkeys(combo(p) for p in uniq))
    cmap = plt.get_cmap("tab20" if len(combo_keys) > 10 else "tab10")
    for ax, panel in zip(axs[0], panels, strict=True):
        labelled = set()
        for p in uniq:
            if panel_of(p) != panel:
                continue
            r = records[p.id]["rounds"]
            e = np.asarray(r["episodes"], float)
            y = np.where(e > 0, np.asarray(r["return_sum"]) / np.maximum(e, 1), np.nan)
            ck = combo(p)
            j = combo_keys.index(ck)
            label = ", ".join(f"{a}={v}" for a, v in ck if v is not None) or None
            show = label if (label not in labelled and len(combo_keys) <= 12) else None
            labelled.add(label)
            ax.plot(np.arange(1, len(y) + 1), y, color=cmap(j % cmap.N), lw=0.9, alpha=0.7,
                    label=show)  # fmt: skip
        ax.set_title(panel)
        ax.set_xlabel(f"round ({sweep.config.actions_per_round} iterations)")
        ax.set_ylabel("average episode reward")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=6)
    fig.tight_layout()
    files.append(out / "reward_curves.png")
    fig.savefig(files[-1], dpi=120)
    plt.close(fig)

    if not heat:
        return files
    xa, ya = heat
    xs = sorted({v for p in points for a, v in p.coords if a == xa}, key=_sort_key)
    ys = sorted({v for p in points for a, v in p.coords if a == ya}, key=_sort_key)
    size = (len(panels) * (1.4 + 0.9 * len(xs)) + 1.0, 1.4 + 0.6 * len(ys))
    fig, axs = plt.subplots(1, len(panels), figsize=size, squeeze=False, layout="constrained")
    for ax, panel in zip(axs[0], panels, strict=True):
        cells: dict[tuple, list[float]] = {}
        for p in points:  # every grid coordinate, duplicates included
            c = dict(p.coords)
            if p.id in met and panel_of(p) == panel and xa in c and ya in c:
                cells.setdefault((c[xa], c[ya]), []).append(met[p.id]["success"])
        grid = np.full((len(ys), len(xs)), np.nan)
        for (x, y), v in cells.items():
            grid[ys.index(y), xs.index(x)] = np.mean(v)
        im = ax.imshow(grid, vmin=0, vmax=1, cmap="viridis", origin="lower", aspect="auto")
        for i, j in itertools.product(range(len(ys)), range(len(xs))):
            if np.isfinite(grid[i, j]):
                ax.text(j, i, f"{grid[i, j]:.2f}", ha="center", va="center", fontsize=7,
                        color="white" if grid[i, j] < 0.5 else "black")  # fmt: skip
        ax.set_xticks(range(len(xs)), [str(v) for v in xs], fontsize=7)
        ax.set_yticks(range(len(ys)), [str(v) for v in ys], fontsize=7)
        ax.set_xlabel(xa)
        ax.set_ylabel(ya)
        ax.set_title(f"{panel}: held-out success", fontsize=9)
    fig.colorbar(im, ax=axs[0].tolist(), fraction=0.04, label="success")
    files.append(out / "heatmap.png")
    fig.savefig(files[-1], dpi=120)
    plt.close(fig)
    return files


def _sort_key(v):
    return (0, v, "") if isinstance(v, int | float) else (1, 0, str(v))


# ------------------------------------------------------------------------------------ CLI


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add `sweep` to an argparse subparsers object (sets func=cmd_sweep)."""
    s = subparsers.add_parser(
        "sweep", help="train every point of a hyperparameter grid (TOML) into one table",
        description="Train every point of a TOML grid (format: experiments/sweeps/README.md), "
        "resumably, into OUT/points/ and write results.csv, results.md, summary.csv, "
        "curves.csv, reward_curves.png and heatmap.png.",
    )  # fmt: skip
    s.add_argument("grid", help="grid file (TOML), e.g. experiments/sweeps/paper.toml")
    s.add_argument("--out", help="results folder (default: experiments/results/sweeps/NAME)")
    s.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="local: blocks one after another here; ray: Ray tasks")  # fmt: skip
    s.add_argument("--address", help="ray: address of a running cluster (e.g. auto or "
                   "ray://host:10001; default: start a local Ray)")  # fmt: skip
    s.add_argument("--num-cpus", type=int, help="ray: CPUs of the local Ray (default: all)")
    s.add_argument("--cpus-per-task", type=float, default=1.0, help="ray: CPUs per block task")
    s.add_argument("--gpus-per-task", type=float, default=0.0, help="ray: GPUs per block task")
    s.add_argument("--block", type=int, help="points per compiled call (default: the grid's)")
    s.add_argument("--compile-cache", metavar="DIR", help="persistent XLA compilation cache, "
                   "so reruns and local Ray workers skip compiling (default: "
                   "~/.cache/modarm_jax/xla without --address; 'none': off)")  # fmt: skip
    s.add_argument("--dry-run", action="store_true", help="print the plan, train nothing")
    s.add_argument("--report-only", action="store_true",
                   help="write the report of the finished points, train nothing")  # fmt: skip
    s.add_argument("--no-progress", dest="progress", action="store_false",
                   help="no progress bar on stderr")  # fmt: skip
    s.add_argument("--library", default=argparse.SUPPRESS,
                   help="module library folder (overrides the grid's library)")  # fmt: skip
    s.set_defaults(func=cmd_sweep)
    return s


def cmd_sweep(args) -> int:
    """`modarm sweep`: 0 on success, 130 after Ctrl-C (finished points kept)."""
    if args.block is not None and args.block < 1:
        raise SweepError(f"sweep: --block must be >= 1, got {args.block}")
    sweep = load_sweep(args.grid)
    out = Path(args.out) if args.out else RESULTS_ROOT / sweep.name
    cache = args.compile_cache
    if cache is None:
        cache = None if args.address else str(default_compile_cache())
    elif cache.lower() == "none":
        cache = None
    try:
        res = run_sweep(
            sweep, out, backend=args.backend, library=getattr(args, "library", None),
            address=args.address, num_cpus=args.num_cpus, cpus_per_task=args.cpus_per_task,
            gpus_per_task=args.gpus_per_task, block=args.block, compile_cache=cache,
            progress=args.progress, dry_run=args.dry_run, report_only=args.report_only,
        )  # fmt: skip
    except KeyboardInterrupt:
        n = len(list((out / "points").glob("*.json"))) if (out / "points").exists() else 0
        print(f"\nmodarm: interrupted; {n} finished points kept in {out / 'points'}; rerun the "
              "same command to resume", file=sys.stderr)  # fmt: skip
        return 130
    if args.dry_run:
        return 0
    names = ", ".join(p.name for p in res.files)
    print(f"trained {res.trained}, skipped {res.skipped} finished, rescored {res.rescored} "
          f"points in {res.wall_s:.1f} s; wrote {names} to {res.out}")  # fmt: skip
    return 0


def main(argv: list[str] | None = None) -> int:
    """`python -m modarm_jax.sweep GRID ...` (the same as `modarm sweep`)."""
    p = argparse.ArgumentParser(prog="modarm-sweep")
    sub = p.add_subparsers(dest="command")
    add_parser(sub)
    args = p.parse_args(["sweep", *(sys.argv[1:] if argv is None else argv)])
    try:
        return cmd_sweep(args)
    except ModarmError as e:
        print(f"modarm: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
