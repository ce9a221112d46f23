"""`python -m modarm_jax.cli` runs the `modarm` command."""

from modarm_jax.cli.app import entry

entry()
