"""Presets: overrides of TrainConfig fields, refused names and values, and the tasks'
tolerances carried into the environment."""

from __future__ import annotations

import numpy as np
import pytest

from modarm_jax.errors import ModarmError
from modarm_jax.rl import ENV_IK_CONFIG, PRESETS, HParams, hparams_for_tasks, preset
from modarm_jax.tasks import make_tasks


@pytest.mark.bad_input
def test_preset_overrides_and_refusals():
    config, hp = preset("tiny", algo="dqn", num_rounds=2)
    assert config.algo == "dqn" and config.num_rounds == 2 and hp == PRESETS["tiny"][1]
    assert config.num_envs == PRESETS["tiny"][0].num_envs
    with pytest.raises(ModarmError, match="unknown preset"):
        preset("huge")
    with pytest.raises(ModarmError, match="unknown TrainConfig fields"):
        preset("tiny", rounds=2)
    with pytest.raises(ModarmError, match="num_rounds: must be an integer >= 1, got 0"):
        preset("tiny", num_rounds=0)
    with pytest.raises(ModarmError, match="preset 'tiny'"):
        preset("tiny", algo="rainbow")
    assert (ENV_IK_CONFIG.restarts, ENV_IK_CONFIG.iterations) == (4, 48)


def test_hparams_for_tasks_takes_the_strictest_tolerances():
    tasks = make_tasks(
        [[0.3, 0.0, 0.4], [0.0, 0.3, 0.5]], [[0, 0, 1], [1, 0, 0]], eps_p=[0.05, 0.02], eps_n=0.1
    )
    hp = hparams_for_tasks(HParams(), tasks)
    assert hp.env.eps_p == pytest.approx(0.02) and hp.env.eps_n == pytest.approx(0.1)
    assert hp.replace(env=HParams().env) == HParams()
    assert np.isfinite(hp.env.w_j)
