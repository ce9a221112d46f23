"""The `modarm` command line."""

from modarm_jax.cli.app import build_parser, main

__all__ = ["build_parser", "main"]
