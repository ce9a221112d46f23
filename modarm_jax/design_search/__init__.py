"""Design search: exhaustive, random, GA, lighten and DDQN-guided beam search."""

from modarm_jax.design_search.beam import BeamResult, QFn, TaskFeatures, beam_search, task_features
from modarm_jax.design_search.driver import (
    BATCH_SIZES,
    DEFAULT_BUDGET,
    FINAL_IK,
    METHODS,
    SEARCH_IK,
    TOP_K,
    check_lanes,
    search,
)
from modarm_jax.design_search.methods import GAConfig
from modarm_jax.design_search.qnet import network_q_fn
from modarm_jax.design_search.result import Candidate, SearchResult, TaskFailure, report_markdown
from modarm_jax.design_search.space import (
    ModuleSets,
    count_designs,
    crossover,
    enumerate_designs,
    lighter_neighbours,
    module_sets,
    mutate,
    random_design,
    sample_design,
)

__all__ = [
    "TaskFeatures",
    "task_features",
    "BeamResult",
    "QFn",
    "beam_search",
    "METHODS",
    "DEFAULT_BUDGET",
    "SEARCH_IK",
    "FINAL_IK",
    "BATCH_SIZES",
    "TOP_K",
    "check_lanes",
    "search",
    "GAConfig",
    "network_q_fn",
    "Candidate",
    "TaskFailure",
    "SearchResult",
    "report_markdown",
    "ModuleSets",
    "module_sets",
    "count_designs",
    "enumerate_designs",
    "random_design",
    "sample_design",
    "mutate",
    "crossover",
    "lighter_neighbours",
]
