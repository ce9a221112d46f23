"""modarm_jax: JAX-accelerated batched search engine for designing modular robot arms."""

from modarm_jax._xla import configure_xla as _configure_xla

_configure_xla()  # before any JAX backend exists: LLVM options for the IK kernel (_xla.py)

from modarm_jax.compile_cache import enable_compilation_cache as _enable_compilation_cache

_enable_compilation_cache()  # the persistent compilation cache (compile_cache.py)

import importlib

from modarm_jax.kinematics import Chain
from modarm_jax.design_search import GAConfig, SearchResult, beam_search, search
from modarm_jax.errors import DesignError, LibraryError, ModarmError, TaskError
from modarm_jax.reach import Evaluation, evaluate
from modarm_jax.ik import Boxes, IKConfig, IKParams, IKResult, solve, solve_two_stage
from modarm_jax.library import (
    Design,
    Library,
    Module,
    default_library_path,
    load_design,
    load_library,
)
from modarm_jax.tasks import Tasks, load_tasks, make_tasks, sample_tasks

# Loaded on first use, so that `import modarm_jax` stays light: the exports (MuJoCo's compiler)
# and training (flax.linen, optax).
_LAZY = {
    **dict.fromkeys(
        ("design_chain", "export_mjcf", "export_urdf", "forward_kinematics"), "compiler"
    ),
    **dict.fromkeys(
        (
            "HParams",
            "PRESETS",
            "TrainConfig",
            "load_checkpoint",
            "make_train",
            "preset",
            "run_training",
            "train_design",
        ),
        "rl",
    ),  # fmt: skip
}

__all__ = [
    "Boxes",
    "Chain",
    "Design",
    "DesignError",
    "GAConfig",
    "HParams",
    "Evaluation",
    "IKConfig",
    "IKParams",
    "IKResult",
    "Library",
    "LibraryError",
    "ModarmError",
    "Module",
    "PRESETS",
    "SearchResult",
    "TaskError",
    "Tasks",
    "TrainConfig",
    "beam_search",
    "default_library_path",
    "design_chain",
    "evaluate",
    "export_mjcf",
    "export_urdf",
    "forward_kinematics",
    "load_checkpoint",
    "load_design",
    "load_library",
    "load_tasks",
    "make_tasks",
    "make_train",
    "preset",
    "run_training",
    "sample_tasks",
    "search",
    "solve",
    "solve_two_stage",
    "train_design",
]


def __getattr__(name: str):
    """The names of _LAZY load their subpackage on first use."""
    if name in _LAZY:
        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
