"""The design environment on a real module library: action table from the library's module
tables and connector rules, reach from the batched IK with obstacles, episodes on random tasks
or on a given task set."""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp

from modarm_jax.ik import IKConfig
from modarm_jax.kinematics import ModuleTables, module_tables
from modarm_jax.library import Library
from modarm_jax.reach import make_reach_batch_fn, make_reach_fn
from modarm_jax.rl.env import ActionTable, Env, TaskSet, make_env
from modarm_jax.rl.presets import ENV_IK_CONFIG
from modarm_jax.tasks import tasks_occupancy

__all__ = ["make_design_env"]

_ENV_CACHE: dict = {}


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
