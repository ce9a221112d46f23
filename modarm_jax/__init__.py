"""modarm_jax: JAX-accelerated batched search engine for designing modular robot arms."""

from modarm_jax._xla import configure_xla as _configure_xla

_configure_xla()  # before any JAX backend exists: LLVM options for the IK kernel (_xla.py)

from modarm_jax.compile_cache import enable_compilation_cache as _enable_compilation_cache

_enable_compilation_cache()  # the persistent compilation cache (compile_cache.py)

import importlib
from typing import TYPE_CHECKING

from modarm_jax.errors import DesignError, LibraryError, ModarmError, TaskError

# Every other name loads its subpackage on first use, so `import modarm_jax` costs nothing
# (`modarm library`, `modarm --help` never load JAX); the engine core (JAX) loads with the
# first of its names, training (flax.linen, optax) and the exports (MuJoCo's compiler) with
# theirs.
_LAZY = {
    **dict.fromkeys(("Chain",), "kinematics"),
    **dict.fromkeys(("GAConfig", "SearchResult", "beam_search", "search"), "design_search"),
    **dict.fromkeys(("Evaluation", "evaluate"), "reach"),
    **dict.fromkeys(
        ("Boxes", "IKConfig", "IKParams", "IKResult", "solve", "solve_two_stage"), "ik"
    ),
    **dict.fromkeys(
        ("Design", "Library", "Module", "default_library_path", "load_design", "load_library"),
        "library",
    ),
    **dict.fromkeys(("Tasks", "load_tasks", "make_tasks", "sample_tasks"), "tasks"),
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

if TYPE_CHECKING:  # the names for type checkers and editors
    from modarm_jax.compiler import design_chain, export_mjcf, export_urdf, forward_kinematics
    from modarm_jax.design_search import GAConfig, SearchResult, beam_search, search
    from modarm_jax.ik import Boxes, IKConfig, IKParams, IKResult, solve, solve_two_stage
    from modarm_jax.kinematics import Chain
    from modarm_jax.library import (
        Design,
        Library,
        Module,
        default_library_path,
        load_design,
        load_library,
    )
    from modarm_jax.reach import Evaluation, evaluate
    from modarm_jax.rl import (
        PRESETS,
        HParams,
        TrainConfig,
        load_checkpoint,
        make_train,
        preset,
        run_training,
        train_design,
    )
    from modarm_jax.tasks import Tasks, load_tasks, make_tasks, sample_tasks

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
