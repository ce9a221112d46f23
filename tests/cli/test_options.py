"""The CLI's copies of the solver defaults (kept so the parser does not import JAX) agree with
the engine's, and the IK options are checked."""

from __future__ import annotations

import argparse

import pytest

from modarm_jax.cli import options
from modarm_jax.design_search import TOP_K
from modarm_jax.errors import ModarmError
from modarm_jax.reach import DEFAULT_CHUNK, DEFAULT_IK, WORKSPACE_IK


def test_cli_defaults_are_the_engine_defaults():
    assert options.RESTARTS == DEFAULT_IK.restarts
    assert options.STAGE2_RESTARTS == DEFAULT_IK.stage2_restarts
    assert options.ITERATIONS == DEFAULT_IK.iterations
    assert options.CHUNK == DEFAULT_CHUNK
    assert options.TOP_K == TOP_K
    p = argparse.ArgumentParser()
    options.add_ik_options(p)
    assert options.ik_config_from_args(p.parse_args([])) == DEFAULT_IK
    assert options.WORKSPACE_STAGE2_RESTARTS == WORKSPACE_IK.stage2_restarts
    p = argparse.ArgumentParser()
    options.add_ik_options(p, options.WORKSPACE_STAGE2_RESTARTS)
    assert options.ik_config_from_args(p.parse_args([]), workspace=True) == WORKSPACE_IK


@pytest.mark.parametrize(
    "argv, field",
    [(["--restarts", "0"], "--restarts"), (["--restarts", "-3"], "--restarts"),
     (["--stage2-restarts", "-1"], "--stage2-restarts"), (["--iterations", "0"], "--iterations")],
)  # fmt: skip
@pytest.mark.bad_input
def test_bad_ik_options_name_the_option(argv, field):
    p = argparse.ArgumentParser()
    options.add_ik_options(p)
    with pytest.raises(ModarmError, match=field):
        options.ik_config_from_args(p.parse_args(argv))


def test_parser_does_not_import_jax():
    import subprocess
    import sys

    code = ("import sys; from modarm_jax.cli import build_parser; build_parser(); "
            "print(sorted(m for m in ('jax', 'flax', 'mujoco', 'yourdfpy') if m in sys.modules))")  # fmt: skip
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
