"""The `modarm` command line: the parser of every command group, the global options and the
error handling of `main` (the persistent compilation cache is on for every process that imports
modarm_jax, see modarm_jax/compile_cache.py)."""

from __future__ import annotations

import argparse
import signal
import sys

from modarm_jax.cli import (
    design_cmds,
    evaluate_cmd,
    library_cmds,
    sweep_cmd,
    train_cmds,
    warmup_cmd,
)
from modarm_jax.errors import ModarmError

__all__ = ["build_parser", "main", "entry"]

# every command group, in the order of `modarm --help`
COMMAND_GROUPS = (library_cmds, design_cmds, train_cmds, evaluate_cmd, sweep_cmd, warmup_cmd)

# the options every command accepts, before or after its name: (flags, help)
GLOBAL_OPTIONS = (
    (
        ("--library",),
        "module library folder; default: the bundled library/ (sweep: the grid's library)",
    ),
)

EPILOG = (
    "Global options (--library) go before or after the command: `modarm --library DIR search "
    "TASKS.json` and `modarm search TASKS.json --library DIR` are the same; when given in both "
    "places, the one after the command wins."
)


class _Parser(argparse.ArgumentParser):
    """argparse's parser with one-line errors, like the command's own (exit 2): the usage is
    one --help away. The sub-command parsers are of this class too."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _add_global_options(parser: argparse.ArgumentParser, after_command: bool) -> None:
    """Add the global options to `parser`. After a command they default to SUPPRESS, so an
    option given there replaces the one given before the command, and one not given there
    leaves it alone."""
    for flags, help_text in GLOBAL_OPTIONS:
        if after_command:
            help_text = f"{help_text}; wins over {flags[0]} given before the command"
            parser.add_argument(*flags, default=argparse.SUPPRESS, help=help_text)
        else:
            parser.add_argument(*flags, default=None, help=help_text)


def _commands(parser: argparse.ArgumentParser):
    """Every parser of a (sub-)command below `parser`, depth first."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield sub
                yield from _commands(sub)


def build_parser() -> argparse.ArgumentParser:
    """The `modarm` parser: every command group's sub-commands, each accepting the global
    options too."""
    p = _Parser(prog="modarm", description="Design modular robot arms with JAX.", epilog=EPILOG)
    _add_global_options(p, after_command=False)
    sub = p.add_subparsers(dest="command", required=True)
    for group in COMMAND_GROUPS:
        group.add_parsers(sub)
    for command in _commands(p):
        _add_global_options(command, after_command=True)
    return p


def main(argv: list[str] | None = None) -> int:
    """Run `modarm` on argv (default: sys.argv[1:]): the command's exit code; 2 with a one-line
    message on bad input, 130 after Ctrl-C."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ModarmError as e:
        print(f"modarm: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("modarm: interrupted", file=sys.stderr)
        return 130


def entry() -> None:
    """The `modarm` console command: main() and its exit code. After a handled Ctrl-C, further
    ones are ignored while the process winds down, so quick repeated presses cannot land in a
    finalizer and print an "Exception ignored" traceback (the checkpoint or the finished
    points are already kept)."""
    try:
        rc = main()
    except KeyboardInterrupt:  # a second Ctrl-C while the first one was being handled
        print("modarm: interrupted", file=sys.stderr)
        rc = 130
    if rc == 130:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    sys.exit(rc)


if __name__ == "__main__":
    entry()
