"""modarm_jax: JAX-accelerated batched search engine for designing modular robot arms."""

from modarm_jax.api import (
    default_library_path,
    design_chain,
    export_mjcf,
    export_urdf,
    forward_kinematics,
)
from modarm_jax.chain import Chain
from modarm_jax.errors import DesignError, LibraryError, ModarmError, TaskError
from modarm_jax.evaluate import Evaluation, evaluate
from modarm_jax.ik import Boxes, IKConfig, IKParams, IKResult, solve, solve_two_stage
from modarm_jax.library import Design, Library, Module, load_design, load_library
from modarm_jax.tasks import Tasks, load_tasks, make_tasks, sample_tasks

__all__ = [
    "Boxes",
    "Chain",
    "Design",
    "DesignError",
    "Evaluation",
    "IKConfig",
    "IKParams",
    "IKResult",
    "Library",
    "LibraryError",
    "ModarmError",
    "Module",
    "TaskError",
    "Tasks",
    "default_library_path",
    "design_chain",
    "evaluate",
    "export_mjcf",
    "export_urdf",
    "forward_kinematics",
    "load_design",
    "load_library",
    "load_tasks",
    "make_tasks",
    "sample_tasks",
    "solve",
    "solve_two_stage",
]
