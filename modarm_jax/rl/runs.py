"""Training on a real module library: the design environment with the batched IK, presets,
checkpoints (atomic, resumable), per-iteration metrics and the paper's training figures.

Files in a run directory: `config.json` (TrainConfig, HParams, library, algo, seed),
`checkpoint.msgpack` (the whole TrainState: networks, optimiser, replay, environments, key),
`params.msgpack` (the online Q-network parameters alone, what `search(method="ddqn")` loads),
`metrics.csv` (one row per iteration), `rounds.csv` (one row per chunk/round) and, from
`plot_training`, `loss.png`, `max_q.png`, `reward.png` (the paper's Figures 14-16).

Reward (the paper's): F = 10 * reach - W_J * N_J - W_M * M when the end-effector is added (the
episode ends), -1 when Nmax modules are placed without one, 0 otherwise; invalid actions are
masked out of the policy and the TD targets.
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

from modarm_jax.errors import ModarmError
from modarm_jax.host import atomic_write, to_jsonable
from modarm_jax.ik import IKConfig
from modarm_jax.kinematics import ModuleTables, module_tables
from modarm_jax.library import Library, load_library
from modarm_jax.reach import make_reach_batch_fn, make_reach_fn
from modarm_jax.rl.env import ActionTable, Env, EnvParams, TaskSet, make_env
from modarm_jax.rl.learner import HParams, TrainConfig, TrainState, jitted, run_training
from modarm_jax.tasks import tasks_occupancy

__all__ = [
    "PRESETS",
    "preset",
    "make_design_env",
    "train_design",
    "load_checkpoint",
    "Checkpoint",
    "plot_training",
    "METRIC_FIELDS",
    "TrainingInterrupted",
    "load_params",
    "hparams_for_tasks",
    "greedy_designs",
    "ENV_IK_CONFIG",
]


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C during train_design; `step` is the step of the checkpoint kept in `path` (0: none
    yet), `at` the step training had reached."""

    def __init__(self, path: Path, step: int, at: int):
        super().__init__(f"interrupted at step {at}; checkpoint of step {step} kept in {path}")
        self.path, self.step, self.at = path, step, at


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
    # Not the paper's: a larger budget for a network meant to generalise over random tasks
    # (1.02 M env steps: 256 envs x 4,000 iterations, 2 updates of 256 transitions each).
    "scaled": (
        TrainConfig(
            num_envs=256,
            num_rounds=40,
            actions_per_round=100,
            batch_size=256,
            updates_per_iteration=2,
            learning_starts=20,
            target_sync_period=50,
            hidden=256,
            chunk_size=200,
        ),
        HParams(eps_decay=3.75e-4, learning_rate=5e-4),
    ),
    "tiny": (
        TrainConfig(
            num_envs=8,
            num_rounds=4,
            actions_per_round=25,
            replay_capacity=4096,
            learning_starts=5,
            target_sync_period=10,
            chunk_size=50,
            hidden=32,
            embed=16,
        ),  # fmt: skip
        HParams(eps_decay=1e-2),
    ),
}

METRIC_FIELDS = ["step", "loss", "max_q", "episodes", "return_sum", "successes", "epsilon"]


def preset(name: str, **overrides) -> tuple[TrainConfig, HParams]:
    """A named preset with TrainConfig fields overridden (e.g. algo="dqn", num_rounds=10)."""
    if name not in PRESETS:
        raise ModarmError(f"unknown preset {name!r}; choose from {sorted(PRESETS)}")
    config, hp = PRESETS[name]
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    bad = set(overrides) - fields
    if bad:
        raise ModarmError(f"unknown TrainConfig fields {sorted(bad)}")
    if "num_rounds" in overrides and (
        not isinstance(overrides["num_rounds"], int) or overrides["num_rounds"] < 1
    ):
        raise ModarmError(f"rounds must be an integer >= 1, got {overrides['num_rounds']!r}")
    try:
        return dataclasses.replace(config, **overrides), hp
    except ValueError as e:  # e.g. an unknown algo
        raise ModarmError(f"preset {name!r}: {e}") from None


def hparams_for_tasks(hp: HParams, tasks) -> HParams:
    """hp with the environment's success tolerances set to the tasks' strictest eps_p [m] and
    eps_n, so that the reward's reach test matches the tasks'."""
    return hp.replace(
        env=hp.env.replace(
            eps_p=float(np.min(np.asarray(tasks.eps_p))),
            eps_n=float(np.min(np.asarray(tasks.eps_n))),
        )
    )


def _tasks_fingerprint(tasks) -> str | None:
    """A short hash of the tasks a run trains on (None: random tasks)."""
    if tasks is None:
        return None
    import hashlib

    h = hashlib.sha256()
    for x in (tasks.position, tasks.direction, tasks_occupancy(tasks)):
        h.update(np.ascontiguousarray(np.asarray(x, np.float32)).tobytes())
    return h.hexdigest()[:16]


_ENV_CACHE: dict = {}

# The reach test of the training environment: 4 restarts x 48 DLS iterations. Against a
# 16-restart, 192-iteration reference on 8,192 random designs and tasks it finds 94.6% of the
# reachable ones, 96 iterations 95.1% (`python experiments/bench_train.py`, reach_accuracy),
# at about half the cost of the step's reach group.
ENV_IK_CONFIG = IKConfig(restarts=4, iterations=48)


def make_design_env(
    library: Library,
    ik_config: IKConfig = ENV_IK_CONFIG,
    tasks=None,
) -> tuple[Env, ModuleTables]:
    """The paper's design MDP on a module library, reach from the batched IK with obstacles.
    With `tasks` (a Tasks), episodes draw from those tasks (obstacle boxes become the grid
    cells they overlap) instead of random ones. Without tasks the env is cached per library
    folder, module list and IK config, so repeated runs reuse their compiled programs."""
    rules = library.follow_matrix.tobytes() if library.has_connector_rules else None
    cache_key = (str(Path(library.path).resolve()), tuple(library.names), rules, ik_config)
    if tasks is None and cache_key in _ENV_CACHE:
        return _ENV_CACHE[cache_key]
    tables = module_tables(library)
    table = ActionTable(
        is_base=tables.is_base,
        is_end_effector=tables.is_end_effector,
        mass=tables.mass,
        num_joints=tables.num_joints,
        follow=jnp.asarray(library.follow_matrix) if library.has_connector_rules else None,
    )
    task_set = None
    if tasks is not None:
        task_set = TaskSet(
            target_pos=jnp.asarray(tasks.position, jnp.float32),
            target_dir=jnp.asarray(tasks.direction, jnp.float32),
            occupancy=jnp.asarray(tasks_occupancy(tasks)),
        )
    env = make_env(
        table,
        make_reach_fn(tables, ik_config),
        task_set=task_set,
        reach_batch_fn=make_reach_batch_fn(tables, ik_config),
    )
    out = env, tables
    if tasks is None:
        _ENV_CACHE[cache_key] = out
    return out


# ---------------------------------------------------------------------------------- files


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
    tasks: str | None = None  # fingerprint of the training tasks (None: random tasks)


def _write_config(out: Path, config, hp, library: Library, seed: int, tasks=None) -> None:
    meta = {
        "config": dataclasses.asdict(config),
        "hparams": to_jsonable(hp),
        "library": str(Path(library.path).resolve()),
        "modules": list(library.names),
        "seed": seed,
        "tasks": _tasks_fingerprint(tasks),
        "jax": jax.__version__,
    }
    atomic_write(out / "config.json", (json.dumps(meta, indent=2) + "\n").encode())


def load_checkpoint(
    path: str | Path, with_state: bool = True, env: Env | None = None
) -> Checkpoint:
    """Read a run directory written by train_design (raises ModarmError if incomplete)."""
    path = Path(path)
    cfg_file = path / "config.json"
    if not cfg_file.exists():
        raise ModarmError(f"{path}: not a training run directory (no config.json)")
    try:
        meta = json.loads(cfg_file.read_text())
        config = TrainConfig(**meta["config"])
        hp = _hparams_from_json(dict(meta["hparams"]))
        ck = Checkpoint(
            path, config, hp, Path(meta["library"]), list(meta["modules"]), int(meta["seed"]),
            None, meta.get("tasks"),
        )  # fmt: skip
    except (ValueError, KeyError, TypeError) as e:
        raise ModarmError(f"{cfg_file}: malformed run configuration ({e!r})") from None
    if with_state:
        blob = path / "checkpoint.msgpack"
        if not blob.exists():
            raise ModarmError(f"{path}: no checkpoint.msgpack yet")
        if env is None:
            env, _ = make_design_env(load_library(ck.library_path))
        init, _ = jitted(config, env)
        template = jax.eval_shape(init, jax.random.PRNGKey(0), hp)
        template = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), template)
        try:
            ck.state = serialization.from_bytes(template, blob.read_bytes())
        except (ValueError, KeyError, TypeError) as e:
            raise ModarmError(f"{blob}: does not match config.json / the library ({e})") from None
    return ck


def load_params(path: str | Path, library: Library | None = None) -> tuple[Any, Checkpoint]:
    """The trained online Q-network parameters of a run directory (params.msgpack, or the
    params of checkpoint.msgpack), without building the environment. With `library`, checks
    that the run was trained on the same module names (ModarmError otherwise)."""
    ck = load_checkpoint(path, with_state=False)
    if library is not None and list(library.names) != ck.module_names:
        raise ModarmError(
            f"{ck.path}: the checkpoint was trained on modules {ck.module_names}, the library "
            f"{library.path} has {list(library.names)}"
        )
    blob, full = ck.path / "params.msgpack", ck.path / "checkpoint.msgpack"
    if blob.exists() and (not full.exists() or blob.stat().st_mtime >= full.stat().st_mtime):
        params = serialization.msgpack_restore(blob.read_bytes())
    elif (ck.path / "checkpoint.msgpack").exists():
        params = serialization.msgpack_restore((ck.path / "checkpoint.msgpack").read_bytes())[
            "params"
        ]
    else:
        raise ModarmError(f"{ck.path}: no params.msgpack / checkpoint.msgpack yet")
    return params, ck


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
    if not rows:
        return
    keep = [rows[0]] + [r for r in rows[1:] if r and int(float(r[0])) <= max_step]
    atomic_write(path, ("\n".join(",".join(r) for r in keep) + "\n").encode())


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
    ik_config: IKConfig = ENV_IK_CONFIG,
    tasks=None,
) -> Checkpoint:
    """Train a Q-network on a library; write config.json, checkpoint.msgpack, params.msgpack,
    metrics.csv and rounds.csv into `out` (see the module docstring). Returns the Checkpoint
    (state not loaded).

    config/hparams None: the `paper` preset. With resume=True and a checkpoint in `out`,
    training continues from it (bitwise the same result as an uninterrupted run); the config
    must then be the same except num_rounds (which may grow to train longer), the library the
    same modules and `tasks` the same tasks. A finished run is returned as it is.
    Ctrl-C raises TrainingInterrupted (a KeyboardInterrupt): the last checkpoint (at most
    `checkpoint_every_s` [s] old; one after every chunk with 0) stays intact and metrics.csv /
    rounds.csv keep only the rows up to it. `tasks`: train on these tasks (Tasks) instead of
    random ones; the reach test then uses their strictest tolerances (hparams_for_tasks)."""
    from modarm_jax.library import default_library_path

    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ModarmError(f"train: --out {out}: cannot create the folder ({e})") from None
    if library is None or isinstance(library, str | Path):
        library = load_library(library or default_library_path())
    state = None
    have = resume and (out / "checkpoint.msgpack").exists() and (out / "config.json").exists()
    if have:
        ck = load_checkpoint(out, with_state=False)
        if ck.module_names != list(library.names):
            raise ModarmError(
                f"{out}: the checkpoint was trained on another library ({ck.library_path}: "
                f"{ck.module_names}); use another --out or --no-resume"
            )
        if ck.tasks != _tasks_fingerprint(tasks):
            raise ModarmError(
                f"{out}: the checkpoint was trained on other tasks; use another --out or --no-resume"
            )
        if config is not None and dataclasses.replace(config, num_rounds=ck.config.num_rounds) != (
            ck.config
        ):
            diff = [
                f"{f.name}={getattr(config, f.name)!r} (checkpoint {getattr(ck.config, f.name)!r})"
                for f in dataclasses.fields(TrainConfig)
                if f.name != "num_rounds" and getattr(config, f.name) != getattr(ck.config, f.name)
            ]
            raise ModarmError(
                f"{out}: holds a run with another config ({', '.join(diff)}); use another --out "
                "or --no-resume"
            )
        config = ck.config if config is None else config
        hparams, seed = ck.hparams, ck.seed
    config = config or PRESETS["paper"][0]
    hparams = hparams or PRESETS["paper"][1]
    if tasks is not None and not have:
        hparams = hparams_for_tasks(hparams, tasks)
    env, _ = make_design_env(library, ik_config, tasks=tasks)
    if have:
        state = load_checkpoint(out, env=env).state
        done = int(np.asarray(state.step))
        if done > config.num_iterations:
            raise ModarmError(
                f"{out}: the checkpoint is at step {done}, past the {config.num_iterations} "
                "iterations asked for (more rounds?)"
            )
        for f in ("metrics.csv", "rounds.csv"):
            _truncate_csv(out / f, done)
    else:
        for f in ("metrics.csv", "rounds.csv", "checkpoint.msgpack", "params.msgpack"):
            (out / f).unlink(missing_ok=True)
    _write_config(out, config, hparams, library, seed, tasks)

    last_save = [time.perf_counter()]
    saved_step = [0 if state is None else int(np.asarray(state.step))]
    step_now = [saved_step[0]]

    def save(state) -> None:
        host = jax.device_get(state)
        atomic_write(out / "checkpoint.msgpack", serialization.to_bytes(host))
        saved_step[0] = int(np.asarray(host.step))
        atomic_write(out / "params.msgpack", serialization.to_bytes(host.params))
        last_save[0] = time.perf_counter()

    def callback(chunk: int, state, summary: dict, metrics: dict) -> None:
        first = step_now[0]
        _append_metrics(out / "metrics.csv", metrics, first)
        step_now[0] = int(summary["steps"])
        _append_rounds(out / "rounds.csv", summary)
        final = step_now[0] >= config.num_iterations
        if final or time.perf_counter() - last_save[0] >= checkpoint_every_s:
            save(state)

    key = jax.random.PRNGKey(seed)
    try:
        state, _ = run_training(
            config, hparams, key, callback=callback, env=env, state=state, progress=progress
        )
        if saved_step[0] < int(np.asarray(state.step)):  # e.g. nothing left to train
            save(state)
    except KeyboardInterrupt:
        # metrics past the checkpoint are dropped so that a resume continues seamlessly
        for f in ("metrics.csv", "rounds.csv"):
            _truncate_csv(out / f, saved_step[0])
        raise TrainingInterrupted(out, saved_step[0], step_now[0]) from None
    return load_checkpoint(out, with_state=False)


ROUND_FIELDS = ["steps", "loss", "max_q", "episode_reward", "success", "episodes", "epsilon",
                "steps_per_s"]  # fmt: skip


def _append_rounds(path: Path, summary: dict) -> None:
    new = not path.exists()
    with open(path, "a", newline="") as f:
        w = csv.writer(f)
        if new:
            w.writerow(ROUND_FIELDS)
        w.writerow([f"{float(summary[k]):.6g}" for k in ROUND_FIELDS])
        f.flush()
        os.fsync(f.fileno())


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    rows = list(csv.reader(path.read_text().splitlines()))
    head, data = rows[0], np.array([[float(x) for x in r] for r in rows[1:] if r])
    return {h: data[:, i] for i, h in enumerate(head)}


FIGURES = {"loss": 14, "max_q": 15, "reward": 16}  # the paper's figure numbers


def plot_training(
    runs: dict[str, str | Path], out_dir: str | Path, round_len: int = 150
) -> list[Path]:
    """The paper's Figures 14-16 for several runs side by side: loss, max Q and average reward
    per round of `round_len` environment steps (the paper's round). runs: label -> run
    directory. Writes loss.png, max_q.png and reward.png into out_dir; returns their paths."""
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
    for name, ylabel in (
        ("loss", "loss"),
        ("max_q", "max Q"),
        ("reward", "average reward per round"),
    ):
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
                x, y = m["env_steps"], m[name]
                if name == "loss":  # only the iterations with a gradient step
                    keep = y != 0
                    x, y = x[keep], y[keep]
                k = max(1, len(y) // 200)  # moving average over ~0.5% of the run
                if len(y) >= k and len(y):
                    ax.plot(x[k - 1 :], np.convolve(y, np.ones(k) / k, mode="valid"), label=label)
                ax.set_xlabel("environment steps")
        ax.set_ylabel(ylabel)
        ax.set_title(f"Fig. {FIGURES[name]}: {ylabel}")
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
    from modarm_jax.rl.learner import greedy_design

    if ck.state is None:
        raise ModarmError(f"{ck.path}: checkpoint has no state loaded")
    if env is None:
        env, _ = make_design_env(library)
    task6 = jnp.concatenate([jnp.asarray(tasks.position), jnp.asarray(tasks.direction)], axis=1)
    occ = jnp.asarray(tasks_occupancy(tasks))
    f = jax.jit(jax.vmap(lambda t, o: greedy_design(ck.state.params, env.table, t, o)))
    return np.asarray(f(task6.astype(jnp.float32), occ))
