"""Named training presets (the paper's Table 3 and larger budgets), the reach test of the
training environment, and the tasks' tolerances carried into the reward."""

from __future__ import annotations

import dataclasses

import numpy as np

from modarm_jax.errors import ModarmError
from modarm_jax.ik import IKConfig
from modarm_jax.rl.learner import HParams, TrainConfig

__all__ = ["PRESETS", "preset", "hparams_for_tasks", "ENV_IK_CONFIG"]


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

# The reach test of the training environment: 4 restarts x 48 DLS iterations. Against a
# 16-restart, 192-iteration reference on 8,192 random designs and tasks, under the physical
# checks, it finds 86.6% of the reachable ones, 96 iterations 89.8% (before the physical
# checks: 94.6% and 95.1%; `python experiments/bench_train.py`, reach_accuracy),
# at about half the cost of the step's reach group.
ENV_IK_CONFIG = IKConfig(restarts=4, iterations=48)


def preset(name: str, **overrides) -> tuple[TrainConfig, HParams]:
    """A named preset with TrainConfig fields overridden (e.g. algo="dqn", num_rounds=10)."""
    if name not in PRESETS:
        raise ModarmError(f"unknown preset {name!r}; choose from {sorted(PRESETS)}")
    config, hp = PRESETS[name]
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    bad = set(overrides) - fields
    if bad:
        raise ModarmError(f"unknown TrainConfig fields {sorted(bad)}")
    try:
        return dataclasses.replace(config, **overrides), hp
    except ValueError as e:  # a field out of range (TrainConfig's checks), e.g. an unknown algo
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
