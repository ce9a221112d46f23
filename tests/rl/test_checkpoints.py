"""Run directories: load_checkpoint round-trips the config, hparams and state of a training
run, load_params gives the same online parameters."""

from __future__ import annotations

import jax
import numpy as np
from flax import serialization

from modarm_jax.rl import load_checkpoint, load_params, preset

ALGO = "ddqn_per"


def test_load_checkpoint_round_trips_config_and_hparams(full_run, tiny_library):
    config, hp = preset("tiny", algo=ALGO)
    ck = load_checkpoint(full_run)
    assert ck.config == config and ck.hparams == hp and ck.seed == 0
    assert ck.module_names == list(tiny_library.names)
    assert int(ck.state.step) == config.num_iterations
    params, _ = load_params(full_run, tiny_library)
    jax.tree.map(
        np.testing.assert_array_equal, params, serialization.to_state_dict(ck.state.params)
    )
