"""The `modarm` command line."""

from modarm_jax.cli.app import build_parser, compilation_cache_dir, main

__all__ = ["build_parser", "compilation_cache_dir", "main"]
