"""Training runs on a real module library: `train_design` writes a resumable run directory
(atomic checkpoints, per-iteration and per-chunk metrics) and survives Ctrl-C.

Files in a run directory: `config.json` (TrainConfig, HParams, library, algo, seed),
`checkpoint.msgpack` (the whole TrainState: networks, optimiser, replay, environments, key),
`params.msgpack` (the online Q-network parameters alone, what `search(method="ddqn")` loads),
`metrics.csv` (one row per iteration, METRIC_FIELDS), `rounds.csv` (one row per chunk/round,
ROUND_FIELDS) and, from `plot_training`, `loss.png`, `max_q.png`, `reward.png` (the paper's
Figures 14-16).
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import sys
import time
from pathlib import Path

import jax
import numpy as np
from flax import serialization

from modarm_jax import program_cache
from modarm_jax.errors import ConfigError, ModarmError, TaskError
from modarm_jax.host import (
    atomic_write,
    check_instance,
    check_int,
    check_number,
    make_output_dir,
)
from modarm_jax.ik import IKConfig
from modarm_jax.library import Library, default_library_path, load_library
from modarm_jax.rl.checkpoints import (
    Checkpoint,
    library_fingerprint,
    load_checkpoint,
    tasks_fingerprint,
    write_config,
)
from modarm_jax.rl.design_env import make_design_env
from modarm_jax.rl.env import Env
from modarm_jax.rl.learner import HParams, TrainConfig, TrainState, check_hparams, run_training
from modarm_jax.rl.presets import ENV_IK_CONFIG, PRESETS, hparams_for_tasks
from modarm_jax.tasks import Tasks

__all__ = ["TrainingInterrupted", "METRIC_FIELDS", "ROUND_FIELDS", "train_design"]

METRIC_FIELDS = ["step", "loss", "max_q", "episodes", "return_sum", "successes", "epsilon"]
ROUND_FIELDS = ["steps", "loss", "max_q", "episode_reward", "success", "episodes", "epsilon",
                "steps_per_s"]  # fmt: skip
_CSV_FILES = ("metrics.csv", "rounds.csv")


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C during train_design; `step` is the step of the checkpoint kept in `path` (0: none
    yet), `at` the step training had reached."""

    def __init__(self, path: Path, step: int, at: int):
        super().__init__(f"interrupted at step {at}; checkpoint of step {step} kept in {path}")
        self.path, self.step, self.at = path, step, at


# ----------------------------------------------------------------------------- csv files


def _append_metrics(path: Path, metrics: dict, first_step: int) -> None:
    new = not path.exists()
    n = len(np.asarray(metrics["loss"]))
    with open(path, "a", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        if new:
            w.writerow(METRIC_FIELDS)
        for i in range(n):
            w.writerow(
                [first_step + i + 1]
                + [f"{float(np.asarray(metrics[k])[i]):.6g}" for k in METRIC_FIELDS[1:]]
            )
        f.flush()
        os.fsync(f.fileno())


def _append_rounds(path: Path, summary: dict) -> None:
    new = not path.exists()
    with open(path, "a", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        if new:
            w.writerow(ROUND_FIELDS)
        w.writerow([f"{float(summary[k]):.6g}" for k in ROUND_FIELDS])
        f.flush()
        os.fsync(f.fileno())


def _truncate_csv(path: Path, max_step: int) -> None:
    """Drop the rows written after the checkpoint (a run interrupted between metrics and
    state: both files start each row with its step) and a torn last row (a kill while
    writing it; said on stderr)."""
    if not path.exists():
        return
    rows = list(csv.reader(path.read_text().splitlines()))
    if not rows:
        return
    whole = [r for r in rows[1:] if len(r) == len(rows[0]) and all(_is_number(x) for x in r)]
    torn = len(rows) - 1 - len(whole)
    if torn:
        print(f"modarm: {path}: dropped {torn} torn row(s) (an interrupted write)", file=sys.stderr)
    keep = [rows[0]] + [r for r in whole if int(float(r[0])) <= max_step]
    atomic_write(path, ("\n".join(",".join(r) for r in keep) + "\n").encode())


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


# ------------------------------------------------------------------------------ set-up


def _as_library(library: Library | str | Path | None) -> Library:
    """`library`, loaded when given as a folder (None: the bundled library)."""
    if library is None or isinstance(library, str | Path):
        library = load_library(library or default_library_path())
    return check_instance("library", library, Library)


def check_checkpoint_every(field: str, value) -> float:
    """A checkpoint interval [s]: a number >= 0, or inf (no checkpoint before the last one);
    else a ModarmError naming `field` and the value."""
    return math.inf if value == math.inf else check_number(field, value, 0.0)


def _check_args(config, hparams, seed, checkpoint_every_s, tasks) -> None:
    """train_design's settings checked before any work (a ModarmError naming each)."""
    if config is not None:
        check_instance("config", config, TrainConfig, ConfigError)
    if hparams is not None:
        check_hparams(hparams)
    if seed is not None:
        check_int("seed", seed, 0, program_cache.SEED_MAX)
    check_checkpoint_every("checkpoint_every_s", checkpoint_every_s)
    if tasks is not None:
        check_instance("tasks", tasks, Tasks, TaskError)


def _check_resumable(out: Path, library: Library, config: TrainConfig | None, tasks) -> Checkpoint:
    """The run in `out`, checked to continue with these modules, tasks and config (all fields
    but num_rounds equal); ModarmError otherwise."""
    ck = load_checkpoint(out, with_state=False)
    if ck.module_names != list(library.names):
        raise ModarmError(
            f"{out}: the checkpoint was trained on another library ({ck.library_path}: "
            f"{ck.module_names}); use another --out or --no-resume"
        )
    if ck.library_hash is not None and ck.library_hash != library_fingerprint(library):
        raise ModarmError(
            f"{out}: the checkpoint was trained on modules of the same names but other URDFs "
            f"({ck.library_path}); use another --out or --no-resume"
        )
    if ck.tasks != tasks_fingerprint(tasks):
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
    return ck


def _restore_state(out: Path, config: TrainConfig, env: Env) -> TrainState:
    """The checkpointed TrainState of `out`, with the CSV rows past it dropped."""
    state = load_checkpoint(out, env=env).state
    assert state is not None
    done = int(np.asarray(state.step))
    if done > config.num_iterations:
        raise ModarmError(
            f"{out}: the checkpoint is at step {done}, past the {config.num_iterations} "
            "iterations asked for (more rounds?)"
        )
    for f in _CSV_FILES:
        _truncate_csv(out / f, done)
    return state


def _clear_run(out: Path) -> None:
    for f in (*_CSV_FILES, "checkpoint.msgpack", "params.msgpack"):
        (out / f).unlink(missing_ok=True)


# ------------------------------------------------------------------------------ writing


class _RunWriter:
    """The chunk callback of run_training: appends the CSV rows and saves the checkpoint
    (and params.msgpack) after the final chunk or when the last save is `every_s` [s] old."""

    def __init__(self, out: Path, num_iterations: int, every_s: float, state: TrainState | None):
        self.out, self.num_iterations, self.every_s = out, num_iterations, every_s
        self.last_save = time.perf_counter()
        self.saved_step = 0 if state is None else int(np.asarray(state.step))
        self.step_now = self.saved_step

    def save(self, state: TrainState) -> None:
        host = jax.device_get(state)
        atomic_write(self.out / "checkpoint.msgpack", serialization.to_bytes(host))
        self.saved_step = int(np.asarray(host.step))
        atomic_write(self.out / "params.msgpack", serialization.to_bytes(host.params))
        self.last_save = time.perf_counter()

    def __call__(self, chunk: int, state: TrainState, summary: dict, metrics: dict) -> None:
        first = self.step_now
        _append_metrics(self.out / "metrics.csv", metrics, first)
        self.step_now = int(summary["steps"])
        _append_rounds(self.out / "rounds.csv", summary)
        final = self.step_now >= self.num_iterations
        if final or time.perf_counter() - self.last_save >= self.every_s:
            self.save(state)


# ----------------------------------------------------------------------------- training


def train_design(
    out: str | Path,
    library: Library | str | Path | None = None,
    config: TrainConfig | None = None,
    hparams: HParams | None = None,
    seed: int | None = None,
    resume: bool = True,
    progress: bool = True,
    checkpoint_every_s: float = 10.0,
    ik_config: IKConfig = ENV_IK_CONFIG,
    tasks=None,
) -> Checkpoint:
    """Train a Q-network on a library; write config.json, checkpoint.msgpack, params.msgpack,
    metrics.csv and rounds.csv into `out` (see the module docstring). Returns the Checkpoint
    (state not loaded).

    config/hparams None: the `paper` preset. seed: the run's PRNG seed (None: 0, or the
    checkpoint's when resuming; another seed than the checkpoint's is refused). With
    resume=True and a checkpoint in `out`, training continues from it (bitwise the same result
    as an uninterrupted run); the config must then be the same except num_rounds (which may
    grow to train longer), the library the same modules and `tasks` the same tasks. A finished
    run is returned as it is. Ctrl-C raises TrainingInterrupted (a KeyboardInterrupt): the last
    checkpoint (at most `checkpoint_every_s` [s] old; one after every chunk with 0, only the
    last with inf) stays intact and metrics.csv / rounds.csv keep only the rows up to it.
    `tasks`: train on these tasks (Tasks) instead of random ones; the reach test then uses
    their strictest tolerances (hparams_for_tasks)."""
    _check_args(config, hparams, seed, checkpoint_every_s, tasks)
    out = make_output_dir("train: --out", out)
    library = _as_library(library)
    state = None
    have = resume and (out / "checkpoint.msgpack").exists() and (out / "config.json").exists()
    if have:
        ck = _check_resumable(out, library, config, tasks)
        if seed is not None and seed != ck.seed:
            raise ModarmError(f"{out}: holds a run with seed {ck.seed}, not {seed}; use another "
                              "--out or --no-resume")  # fmt: skip
        config = ck.config if config is None else config
        hparams, seed = ck.hparams, ck.seed
    seed = 0 if seed is None else seed
    config = config or PRESETS["paper"][0]
    hparams = hparams or PRESETS["paper"][1]
    if tasks is not None and not have:
        hparams = hparams_for_tasks(hparams, tasks)
    env, _ = make_design_env(library, ik_config, tasks=tasks)
    if have:
        state = _restore_state(out, config, env)
    else:
        _clear_run(out)
    write_config(out, config, hparams, library, seed, tasks)

    writer = _RunWriter(out, config.num_iterations, checkpoint_every_s, state)
    key = jax.random.PRNGKey(seed)
    try:
        state, _ = run_training(
            config, hparams, key, callback=writer, env=env, state=state, progress=progress
        )
        if writer.saved_step < int(np.asarray(state.step)):  # e.g. nothing left to train
            writer.save(state)
    except KeyboardInterrupt:
        # metrics past the checkpoint are dropped so that a resume continues seamlessly
        for f in _CSV_FILES:
            _truncate_csv(out / f, writer.saved_step)
        raise TrainingInterrupted(out, writer.saved_step, writer.step_now) from None
    return load_checkpoint(out, with_state=False)
