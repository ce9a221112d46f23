"""Options shared by several commands: the IK solver settings of `check` and `evaluate`, and
the training preset names (listed without importing the training code)."""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Sequence

from modarm_jax import program_cache
from modarm_jax.host import check_int

__all__: list[str] = []  # used by the command modules only

# reach.DEFAULT_IK's values (the second stage's starts also of reach.WORKSPACE_IK),
# reach.DEFAULT_CHUNK and design_search.TOP_K, repeated here so that building the parser does
# not import JAX (tests/cli/test_options.py checks they agree)
RESTARTS, STAGE2_RESTARTS, ITERATIONS = 1, 3, 96
WORKSPACE_STAGE2_RESTARTS = 8
CHUNK = 4096
TOP_K = 5


def add_ik_options(parser: argparse.ArgumentParser, stage2_restarts: int = STAGE2_RESTARTS) -> None:
    """--restarts, --stage2-restarts and --iterations (defaults: reach.DEFAULT_IK; the second
    stage's starts: stage2_restarts)."""
    parser.add_argument("--restarts", type=int, default=RESTARTS,
                        help=f"IK starts per target in the first stage ({RESTARTS})")  # fmt: skip
    parser.add_argument("--stage2-restarts", type=int, default=stage2_restarts, metavar="N",
                        help="IK starts (at least) per target the first stage missed, in the "
                        f"second stage ({stage2_restarts}; 0: no second stage)")  # fmt: skip
    parser.add_argument("--iterations", type=int, default=ITERATIONS,
                        help=f"DLS iterations per start in the first stage ({ITERATIONS})")  # fmt: skip
    add_constraint_options(parser)


def add_constraint_options(parser: argparse.ArgumentParser) -> None:
    """--paper-checks: the paper's acceptance instead of the physical checks; --payload."""
    parser.add_argument("--paper-checks", action="store_true",
                        help="accept solutions as the paper does (tolerances, joint limits, "
                        "obstacles, floor); default: also no self-collision and static joint "
                        "torques within the efforts, holding each task's payload")  # fmt: skip
    parser.add_argument("--payload", type=float, default=None, metavar="KG",
                        help="payload [kg] held at the tool at every target, for the torque "
                        "check (default: each task's payload field, else 0)")  # fmt: skip


SEED_RANGE = (0, program_cache.SEED_MAX)  # what a PRNG key's seed may be


def seed_from_args(args: argparse.Namespace) -> int | None:
    """--seed checked to be in SEED_RANGE (a ModarmError naming the option), or None when not
    given."""
    return None if args.seed is None else check_int("--seed", args.seed, *SEED_RANGE)


def constraints_from_args(args: argparse.Namespace) -> str:
    """ "paper" with --paper-checks, else "physical"."""
    return "paper" if getattr(args, "paper_checks", False) else "physical"


def payload_from_args(args: argparse.Namespace) -> float | None:
    """--payload [kg], checked (0..tasks.MAX_PAYLOAD; a ModarmError naming the option), or None
    when not given."""
    value = getattr(args, "payload", None)
    if value is None:
        return None
    from modarm_jax.errors import ModarmError
    from modarm_jax.tasks import check_payloads

    return float(check_payloads(value, 1, "--payload", ModarmError)[0])


def with_payload_from_args(args: argparse.Namespace, tasks):
    """tasks with every payload set to --payload when it is given."""
    import numpy as np

    value = payload_from_args(args)
    if value is None:
        return tasks
    return tasks.replace(payload=np.full_like(np.asarray(tasks.payload), value))


def ik_config_from_args(args: argparse.Namespace, workspace: bool = False):
    """The IKConfig of the options, each checked (a ModarmError naming the option), over
    reach.DEFAULT_IK (workspace: reach.WORKSPACE_IK, whose second stage keeps its own
    iterations)."""
    from modarm_jax.reach import DEFAULT_IK, WORKSPACE_IK

    restarts = check_int("--restarts", args.restarts, 1)
    stage2 = check_int("--stage2-restarts", args.stage2_restarts, 0)
    iterations = check_int("--iterations", args.iterations, 1)
    base = WORKSPACE_IK if workspace else DEFAULT_IK
    # DEFAULT_IK's second stage runs as many iterations as the first (one program)
    its2 = base.stage2_iterations if workspace else iterations
    on = constraints_from_args(args) == "physical"
    return dataclasses.replace(
        base, restarts=restarts, stage2_restarts=stage2, iterations=iterations,
        stage2_iterations=its2, self_collision=on, torques=on,
    )  # fmt: skip


class PresetChoices(Sequence):
    """argparse choices: `extra` then the names of rl.PRESETS, which loads the training code
    only when an option's value is checked or the help is printed (not for every command; give
    the option a metavar, or argparse lists the choices when the parser is built)."""

    def __init__(self, *extra: str):
        self.extra = extra

    def _names(self) -> list[str]:
        from modarm_jax.rl import PRESETS

        return [*self.extra, *sorted(PRESETS)]

    def __getitem__(self, i):
        return self._names()[i]

    def __len__(self) -> int:
        return len(self._names())

    def __contains__(self, name) -> bool:
        return name in self._names()
