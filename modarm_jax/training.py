"""Training on a real module library: the design environment with the batched IK, presets,
checkpoints (atomic, resumable), per-iteration metrics and the paper's training figures.

Files in a run directory: `config.json` (TrainConfig, HParams, library, algo, seed),
`checkpoint.msgpack` (the whole TrainState: networks, optimiser, replay, environments, key),
`metrics.csv` (one row per iteration), `rounds.csv` (one row per chunk/round).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

from modarm_jax.assembly import ModuleTables, module_tables
from modarm_jax.env import Env, EnvParams, ModuleTable, TaskSet, make_env
from modarm_jax.errors import ModarmError
from modarm_jax.ik import IKConfig
from modarm_jax.library import Library, load_library
from modarm_jax.reach import make_reach_fn
from modarm_jax.train import HParams, TrainConfig, TrainState, _jitted, run_training

__all__ = [
    "PRESETS",
    "preset",
    "make_design_env",
    "train_design",
    "load_checkpoint",
    "Checkpoint",
    "plot_training",
    "METRIC_FIELDS",
]

# Paper Table 3: 100 rounds x 150 actions, replay 1e6, gamma 0.95, epsilon 1 -> 0.1 (1e-4 per
# action), lr 2.5e-4, batch 12, learning starts after 120 actions, target sync every 100.
PRESETS: dict[str, tuple[TrainConfig, HParams]] = {
    "paper": (TrainConfig(num_envs=1, chunk_size=150), HParams()),
    # Same number of environment steps (100 x 150 = 15,000 -> 16 envs x 940 iterations) with
    # the per-action schedules rescaled to iterations; one gradient step per iteration.
    "paper16": (
        TrainConfig(
            num_envs=16,
            num_rounds=94,
            actions_per_round=10,
            learning_starts=8,
            target_sync_period=7,
            chunk_size=94,
        ),
        HParams(eps_decay=1.6e-3),
    ),
    "tiny": (
        TrainConfig(
            num_envs=8, num_rounds=4, actions_per_round=25, replay_capacity=4096,
            learning_starts=5, target_sync_period=10, chunk_size=50, hidden=32, embed=16,
        ),  # fmt: skip
        HParams(eps_decay=1e-2),
    ),
}

METRIC_FIELDS = ["step", "loss", "max_q", "episodes", "return_sum", "successes", "epsilon"]


def preset(name: str, **overrides) -> tuple[TrainConfig, HParams]:
    """A named preset with TrainConfig fields overridden (e.g. algo="dqn")."""
    if name not in PRESETS:
        raise ModarmError(f"unknown preset {name!r}; choose from {sorted(PRESETS)}")
    config, hp = PRESETS[name]
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    bad = set(overrides) - fields
    if bad:
        raise ModarmError(f"unknown TrainConfig fields {sorted(bad)}")
    return dataclasses.replace(config, **overrides), hp


_ENV_CACHE: dict = {}


def make_design_env(
    library: Library,
    ik_config: IKConfig = IKConfig(restarts=4),  # noqa: B008
    tasks=None,
) -> tuple[Env, ModuleTables]:
    """The paper's design MDP on a module library, reach from the batched IK with obstacles.
    With `tasks` (a Tasks), episodes draw from those tasks (obstacle boxes become the grid
    cells they overlap) instead of random ones. Without tasks the env is cached per library
    folder, module list and IK config, so repeated runs reuse their compiled programs."""
    cache_key = (str(Path(library.path).resolve()), tuple(library.names), ik_config)
    if tasks is None and cache_key in _ENV_CACHE:
        return _ENV_CACHE[cache_key]
    tables = module_tables(library)
    table = ModuleTable(
        is_base=tables.is_base,
        is_end_effector=tables.is_end_effector,
        mass=tables.mass,
        num_joints=tables.num_joints,
    )
    task_set = None
    if tasks is not None:
        task_set = TaskSet(
            target_pos=jnp.asarray(tasks.position, jnp.float32),
            target_dir=jnp.asarray(tasks.direction, jnp.float32),
            occupancy=jnp.asarray(_tasks_occupancy(tasks)),
        )
    out = make_env(table, make_reach_fn(tables, ik_config), task_set=task_set), tables
    if tasks is None:
        _ENV_CACHE[cache_key] = out
    return out


# ---------------------------------------------------------------------------------- files


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _to_jsonable(x: Any) -> Any:
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {f.name: _to_jsonable(getattr(x, f.name)) for f in dataclasses.fields(x)}
    if isinstance(x, tuple | list):
        return [_to_jsonable(v) for v in x]
    if isinstance(x, np.ndarray | jax.Array):
        return np.asarray(x).tolist()
    if isinstance(x, np.generic):
        return x.item()
    return x


def _hparams_from_json(d: dict) -> HParams:
    env = EnvParams(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.pop("env").items()})
    return HParams(**d, env=env)


@dataclasses.dataclass
class Checkpoint:
    """A loaded run: config, hparams, library path, module names and the TrainState."""

    path: Path
    config: TrainConfig
    hparams: HParams
    library_path: Path
    module_names: list[str]
    seed: int
    state: TrainState | None


def _write_config(out: Path, config, hp, library: Library, seed: int) -> None:
    meta = {
        "config": dataclasses.asdict(config),
        "hparams": _to_jsonable(hp),
        "library": str(Path(library.path).resolve()),
        "modules": library.names,
        "seed": seed,
        "jax": jax.__version__,
    }
    _atomic_write(out / "config.json", (json.dumps(meta, indent=2) + "\n").encode())


def load_checkpoint(path: str | Path, with_state: bool = True, env: Env | None = None) -> Checkpoint:
    """Read a run directory written by train_design (raises ModarmError if incomplete)."""
    path = Path(path)
    cfg_file = path / "config.json"
    if not cfg_file.exists():
        raise ModarmError(f"{path}: not a training run directory (no config.json)")
    meta = json.loads(cfg_file.read_text())
    config = TrainConfig(**meta["config"])
    hp = _hparams_from_json(dict(meta["hparams"]))
    ck = Checkpoint(path, config, hp, Path(meta["library"]), meta["modules"], meta["seed"], None)
    if with_state:
        blob = path / "checkpoint.msgpack"
        if not blob.exists():
            raise ModarmError(f"{path}: no checkpoint.msgpack yet")
        if env is None:
            env, _ = make_design_env(load_library(ck.library_path))
        init, _ = _jitted(config, env)
        template = jax.eval_shape(init, jax.random.PRNGKey(0), hp)
        template = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), template)
        ck.state = serialization.from_bytes(template, blob.read_bytes())
    return ck


def _append_metrics(path: Path, metrics: dict, first_step: int) -> None:
    new = not path.exists()
    n = len(np.asarray(metrics["loss"]))
    with open(path, "a", newline="") as f:
        w = csv.writer(f)
        if new:
            w.writerow(METRIC_FIELDS)
        for i in range(n):
            w.writerow(
                [first_step + i + 1]
                + [f"{float(np.asarray(metrics[k])[i]):.6g}" for k in METRIC_FIELDS[1:]]
            )
        f.flush()
        os.fsync(f.fileno())


def _truncate_csv(path: Path, max_step: int) -> None:
    """Drop rows written after the checkpoint (a run interrupted between metrics and state)."""
    if not path.exists():
        return
    rows = list(csv.reader(path.read_text().splitlines()))
    keep = [rows[0]] + [r for r in rows[1:] if r and int(float(r[0])) <= max_step]
    _atomic_write(path, ("\n".join(",".join(r) for r in keep) + "\n").encode())


# ------------------------------------------------------------------------------- training


def train_design(
    out: str | Path,
    library: Library | str | Path | None = None,
    config: TrainConfig | None = None,
    hparams: HParams | None = None,
    seed: int = 0,
    resume: bool = True,
    progress: bool = True,
    checkpoint_every_s: float = 10.0,
    ik_config: IKConfig = IKConfig(restarts=4),  # noqa: B008
    tasks=None,
) -> Checkpoint:
    """Train a Q-network on a library; write checkpoint, metrics and config into `out`.

    With resume=True and a checkpoint in `out`, training continues from it (same config).
    Ctrl-C stops cleanly: the last checkpoint (at most `checkpoint_every_s` old, and always one
    per finished run) and the metrics up to it stay intact. `tasks`: train on these tasks
    instead of random ones."""
    from modarm_jax.api import default_library_path

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if library is None or isinstance(library, str | Path):
        library = load_library(library or default_library_path())
    env, _ = make_design_env(library, ik_config, tasks=tasks)
    state = None
    if resume and (out / "checkpoint.msgpack").exists():
        ck = load_checkpoint(out, env=env)
        if config is not None and config != ck.config:
            raise ModarmError(f"{out}: holds a run with a different config; use another --out")
        if ck.module_names != library.names:
            raise ModarmError(f"{out}: the checkpoint was trained on another library ({ck.library_path})")
        config, hparams, seed, state = ck.config, ck.hparams, ck.seed, ck.state
        _truncate_csv(out / "metrics.csv", int(np.asarray(state.step)))
    else:
        for f in ("metrics.csv", "rounds.csv", "checkpoint.msgpack"):
            (out / f).unlink(missing_ok=True)
    config = config or PRESETS["paper"][0]
    hparams = hparams or PRESETS["paper"][1]
    _write_config(out, config, hparams, library, seed)

    last_save = [time.perf_counter()]
    _pending = [False]  # a finished chunk not yet checkpointed
    step_before = [0 if state is None else int(np.asarray(state.step))]

    def save(state) -> None:
        host = jax.device_get(state)
        _atomic_write(out / "checkpoint.msgpack", serialization.to_bytes(host))
        last_save[0] = time.perf_counter()

    def callback(chunk: int, state, summary: dict, metrics: dict) -> None:
        first = step_before[0]
        step_before[0] = int(summary["steps"])
        _append_metrics(out / "metrics.csv", metrics, first)
        rounds = out / "rounds.csv"
        new = not rounds.exists()
        with open(rounds, "a", newline="") as f:
            w = csv.writer(f)
            keys = ["steps", "loss", "max_q", "episode_reward", "success", "episodes", "epsilon", "steps_per_s"]
            if new:
                w.writerow(keys)
            w.writerow([summary[k] for k in keys])
        final = step_before[0] >= config.num_iterations
        _pending[0] = not (final or time.perf_counter() - last_save[0] >= checkpoint_every_s)
        if not _pending[0]:
            save(state)

    key = jax.random.PRNGKey(seed)
    try:
        state, _ = run_training(
            config, hparams, key, callback=callback, env=env, state=state, progress=progress
        )
    except KeyboardInterrupt:
        if progress:
            print(f"\ninterrupted; last checkpoint kept in {out}")
        # metrics past the checkpoint are dropped so that a resume continues seamlessly
        if (out / "checkpoint.msgpack").exists():
            ck = load_checkpoint(out, env=env)
            _truncate_csv(out / "metrics.csv", int(np.asarray(ck.state.step)))
        raise
    if _pending[0]:
        save(state)
    return load_checkpoint(out, with_state=False)


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    rows = list(csv.reader(path.read_text().splitlines()))
    head, data = rows[0], np.array([[float(x) for x in r] for r in rows[1:] if r])
    return {h: data[:, i] for i, h in enumerate(head)}


def plot_training(runs: dict[str, str | Path], out_dir: str | Path, round_len: int = 150) -> list[Path]:
    """The paper's Figures 14-16 for several runs side by side: loss, max Q and average reward
    per round of `round_len` environment steps. runs: label -> run directory."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    data = {}
    for label, d in runs.items():
        m = _read_csv(Path(d) / "metrics.csv")
        cfg = json.loads((Path(d) / "config.json").read_text())["config"]
        m["env_steps"] = m["step"] * cfg["num_envs"]
        data[label] = m
    paths = []
    for name, ylabel in (("loss", "loss"), ("max_q", "max Q"), ("reward", "average reward per round")):
        fig, ax = plt.subplots(figsize=(6, 3.6))
        for label, m in data.items():
            if name == "reward":
                r = np.floor((m["env_steps"] - 1) / round_len).astype(int)
                n = r.max() + 1
                ret = np.bincount(r, weights=m["return_sum"], minlength=n)
                eps = np.bincount(r, weights=m["episodes"], minlength=n)
                avg = np.where(eps > 0, ret / np.maximum(eps, 1), np.nan)
                ax.plot(np.arange(1, n + 1), avg, label=label)
                ax.set_xlabel(f"round ({round_len} environment steps)")
            else:
                y = m[name].copy()
                if name == "loss":
                    y[y == 0] = np.nan  # before learning starts
                k = max(1, len(y) // 200)
                ys = np.convolve(np.nan_to_num(y), np.ones(k) / k, mode="valid")
                ax.plot(m["env_steps"][k - 1 :], ys, label=label)
                ax.set_xlabel("environment steps")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        p = out_dir / f"{name}.png"
        fig.savefig(p, dpi=120)
        plt.close(fig)
        paths.append(p)
    return paths


def greedy_designs(ck: Checkpoint, library: Library, tasks, env: Env | None = None) -> np.ndarray:
    """The greedy policy's design for each task (module indices [T, Nmax], -1 padded)."""
    from modarm_jax.reach import grid_boxes  # noqa: F401  (tasks carry boxes, not grids)
    from modarm_jax.train import greedy_design

    if ck.state is None:
        raise ModarmError(f"{ck.path}: checkpoint has no state loaded")
    if env is None:
        env, _ = make_design_env(library)
    task6 = jnp.concatenate([jnp.asarray(tasks.position), jnp.asarray(tasks.direction)], axis=1)
    occ = jnp.asarray(_tasks_occupancy(tasks))
    f = jax.jit(jax.vmap(lambda t, o: greedy_design(ck.state.params, env.table, t, o)))
    return np.asarray(f(task6.astype(jnp.float32), occ))


def _tasks_occupancy(tasks) -> np.ndarray:
    """Occupancy grids [T, 8, 8, 4] of the tasks' obstacle boxes (cells a box overlaps)."""
    from modarm_jax.tasks import CELL, GRID_SHAPE, TASK_SPACE_LO

    T = len(tasks)
    occ = np.zeros((T, *GRID_SHAPE), bool)
    idx = np.argwhere(np.ones(GRID_SHAPE))
    lo = TASK_SPACE_LO + idx * CELL
    hi = lo + CELL
    for t in range(T):
        for blo, bhi in tasks.boxes(t):
            hit = np.all(lo < bhi - 1e-9, axis=1) & np.all(hi > blo + 1e-9, axis=1)
            occ[t][tuple(idx[hit].T)] = True
    return occ
