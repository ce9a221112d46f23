"""The `modarm` command line."""

from modarm_jax.cli.app import build_parser, entry, main

__all__ = ["build_parser", "main", "entry"]
