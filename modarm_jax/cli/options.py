"""Options shared by several commands: the IK solver settings of `check` and `evaluate`, and
the training preset names (listed without importing the training code)."""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Sequence

from modarm_jax.host import check_int

__all__: list[str] = []  # used by the command modules only

# reach.DEFAULT_IK's values, repeated here so that `modarm --help` does not import JAX
# (tests/cli/test_options.py checks they agree)
RESTARTS, STAGE2_RESTARTS, ITERATIONS = 1, 8, 96


def add_ik_options(parser: argparse.ArgumentParser) -> None:
    """--restarts, --stage2-restarts and --iterations (defaults: reach.DEFAULT_IK)."""
    parser.add_argument("--restarts", type=int, default=RESTARTS,
                        help=f"IK starts per target in the first stage ({RESTARTS})")  # fmt: skip
    parser.add_argument("--stage2-restarts", type=int, default=STAGE2_RESTARTS, metavar="N",
                        help="IK starts per target the first stage missed, in the second "
                        f"stage ({STAGE2_RESTARTS}; 0: no second stage)")  # fmt: skip
    parser.add_argument("--iterations", type=int, default=ITERATIONS,
                        help=f"DLS iterations per start in the first stage ({ITERATIONS})")  # fmt: skip


def ik_config_from_args(args: argparse.Namespace):
    """The IKConfig of the options, each checked (a ModarmError naming the option)."""
    from modarm_jax.reach import DEFAULT_IK

    restarts = check_int("--restarts", args.restarts, 1)
    stage2 = check_int("--stage2-restarts", args.stage2_restarts, 0)
    iterations = check_int("--iterations", args.iterations, 1)
    return dataclasses.replace(
        DEFAULT_IK, restarts=restarts, stage2_restarts=stage2, iterations=iterations
    )


class PresetChoices(Sequence):
    """argparse choices: `extra` then the names of rl.PRESETS, which loads the training code
    only when an option's value is checked or the help is printed (not for every command)."""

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
