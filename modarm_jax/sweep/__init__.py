"""Hyperparameter sweeps: grid files, compile groups, vmapped blocks, backends, reports."""

from modarm_jax.sweep.backends import RESULTS_ROOT, SweepResult, run_sweep
from modarm_jax.sweep.blocks import (
    BlockJob,
    clear_programs,
    default_compile_cache,
    evaluate_points,
    run_block,
    train_points,
)
from modarm_jax.sweep.grid import EvalSpec, Sweep, SweepError, load_sweep
from modarm_jax.sweep.plan import (
    block_size,
    compile_groups,
    group_label,
    make_blocks,
    replay_bytes,
    stack_hparams,
)
from modarm_jax.sweep.points import Point, expand, point_id, train_context, unique_points
from modarm_jax.sweep.report import METRICS, point_metrics, write_report

__all__ = [
    "RESULTS_ROOT",
    "SweepResult",
    "run_sweep",
    "BlockJob",
    "train_points",
    "evaluate_points",
    "run_block",
    "default_compile_cache",
    "clear_programs",
    "SweepError",
    "EvalSpec",
    "Sweep",
    "load_sweep",
    "compile_groups",
    "block_size",
    "make_blocks",
    "group_label",
    "replay_bytes",
    "stack_hparams",
    "Point",
    "point_id",
    "train_context",
    "expand",
    "unique_points",
    "METRICS",
    "point_metrics",
    "write_report",
]
