"""The `modarm` command line."""

from modarm_jax.cli.app import compilation_cache_dir, main

__all__ = ["compilation_cache_dir", "main"]
