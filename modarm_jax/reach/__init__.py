"""Reachability: batched design scoring, evaluate, workspace maps."""

from modarm_jax.reach.batch import (
    DesignScores,
    design_cost,
    grid_boxes,
    make_reach_batch_fn,
    make_reach_fn,
    reach_batch,
    search_slots,
    slotted_chain,
)
from modarm_jax.reach.evaluation import DEFAULT_IK, Evaluation, cached_chain, evaluate
from modarm_jax.reach.sharding import DEFAULT_CHUNK
from modarm_jax.reach.targets import (
    check_positive,
    load_obstacles,
    obstacle_boxes,
    parse_direction,
    parse_region,
    random_obstacles,
    sample_targets,
)
from modarm_jax.reach.workspace_maps import WORKSPACE_IK, workspace_map
from modarm_jax.reach.workspace_report import format_summary, plot_slices, write_report
from modarm_jax.reach.workspace_result import Reachability, slice_maps, summarize

__all__ = [
    "DesignScores",
    "reach_batch",
    "make_reach_fn",
    "make_reach_batch_fn",
    "grid_boxes",
    "design_cost",
    "search_slots",
    "slotted_chain",
    "DEFAULT_IK",
    "Evaluation",
    "evaluate",
    "cached_chain",
    "DEFAULT_CHUNK",
    "check_positive",
    "parse_direction",
    "parse_region",
    "sample_targets",
    "obstacle_boxes",
    "random_obstacles",
    "load_obstacles",
    "WORKSPACE_IK",
    "workspace_map",
    "plot_slices",
    "write_report",
    "format_summary",
    "Reachability",
    "summarize",
    "slice_maps",
]
