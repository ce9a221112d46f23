"""Grid files: paths relative to the file, training tasks setting the tolerances, and every
malformed file refused with a message naming the file, the field and the value, before any
jit (also through `modarm sweep`)."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from helpers import ROOT

from modarm_jax.cli import main
from modarm_jax.sweep import SweepError, load_sweep


def test_paths_are_relative_to_the_grid_file_and_train_tasks_set_the_tolerances(
    tmp_path, write_grid
):
    from modarm_jax.tasks import load_tasks

    tasks = ROOT / "experiments/tasks/demo_tasks.json"
    (tmp_path / "t.json").write_text(tasks.read_text())
    path = write_grid("""
library = "lib"
train_tasks = "t.json"
[grid]
gamma = [0.9]
""")  # fmt: skip
    sw = load_sweep(path)
    assert sw.library == tmp_path / "lib" and sw.train_tasks == tmp_path / "t.json"
    t = load_tasks(tasks)
    assert sw.hparams.env.eps_p == pytest.approx(float(np.min(t.eps_p)))
    assert sw.hparams.env.eps_n == pytest.approx(float(np.min(t.eps_n)))


BAD = [
    ('preset = "tiny"\nbogus = 1\n[grid]\ngamma = [0.9]\n', "bogus"),
    ("[grid]\nlearning_rat = [0.1]\n", "learning_rat"),
    ('[grid]\nalgo = ["ddqn", "sarsa"]\n', "sarsa"),
    ("[grid]\nlearning_rate = []\n", "learning_rate = []"),
    ('[grid]\nlearning_rate = [1e-3, "fast"]\n', "'fast'"),
    ("[grid]\nhidden = [16.5]\n", "hidden = 16.5"),
    ("[grid]\nw_m = [true]\n", "w_m = True"),
    ("[grid]\np_o = [5.0]\n", "p_o = 5.0: must be a number in [0.0, 1.0], got 5.0"),
    ("[grid]\nw_j = [-0.5]\n", "w_j = -0.5: must be a number >= 0.0, got -0.5"),
    ("[hparams]\neps_p = 0.0\n[grid]\ngamma = [0.9]\n", "eps_p = 0.0: must be a number > 0.0"),
    ("[grid]\ngamma = 0.9\n", "gamma = 0.9"),
    ("[config]\nbatch_size = 0\n[grid]\ngamma = [0.9]\n", "batch_size = 0"),
    ("[hparams]\nnum_envs = 2\n[grid]\ngamma = [0.9]\n", "num_envs"),
    ("seeds = 0\n[grid]\ngamma = [0.9]\n", "seeds = 0"),
    ('preset = "huge"\n[grid]\ngamma = [0.9]\n', "huge"),
    ("[grid]\nseed = [1, 2]\n", "seeds = ..."),
    ("[eval]\ntask = 3\n[grid]\ngamma = [0.9]\n", "task"),
    ('[eval]\ntasks = "missing.json"\n[grid]\ngamma = [0.9]\n', "missing.json"),
    (
        "[eval]\np_o = 5.0\n[grid]\ngamma = [0.9]\n",
        "[eval] p_o: must be a finite number in [0.0, 1.0], got 5.0",
    ),
    (
        "[eval]\neps_p = 0\n[grid]\ngamma = [0.9]\n",
        "[eval] eps_p: must be a finite number > 0.0, got 0",
    ),
    (
        '[eval]\neps_n = "big"\n[grid]\ngamma = [0.9]\n',
        "[eval] eps_n: must be a finite number > 0.0, got 'big'",
    ),
    (
        "[eval]\neps_n = nan\n[grid]\ngamma = [0.9]\n",
        "[eval] eps_n: must be a finite number > 0.0, got nan",
    ),
    ('[plot]\nheatmap = ["gamma", "beta"]\n[grid]\ngamma = [0.9]\n', "'beta'"),
    ("[grid]\nnum_envs = [8]\nreplay_capacity = [4]\n", "replay_capacity"),
    ("name = 'x'\n[grid\n", "not valid TOML"),
    ('preset = "tiny"\n', "no [grid]"),
]


@pytest.mark.parametrize("text,needle", BAD)
@pytest.mark.bad_input
def test_bad_grid_files_raise_naming_file_field_and_value(write_grid, monkeypatch, text, needle):
    def no_jit(*a, **k):
        raise AssertionError("jit called before the grid was validated")

    monkeypatch.setattr(jax, "jit", no_jit)
    path = write_grid(text, "bad_grid.toml")
    with pytest.raises(SweepError) as e:
        load_sweep(path)
    msg = str(e.value)
    assert "bad_grid.toml" in msg and needle in msg, msg


@pytest.mark.bad_input
def test_cli_bad_grid_exits_2_with_the_message(tmp_path, write_grid, capsys):
    path = write_grid('[grid]\nalgo = ["sarsa"]\n')
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "modarm: error:" in err and "algo = 'sarsa'" in err and "g.toml" in err
    assert not (tmp_path / "out").exists()
