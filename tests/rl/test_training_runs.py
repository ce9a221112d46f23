"""Training runs on a real (tiny) module library: the `modarm train` CLI writes every file and
the figures, Ctrl-C keeps a loadable checkpoint with the metrics up to it, resuming gives bitwise
the same parameters and metrics as an uninterrupted run, a resume with another config is
refused, and the trained network drives `search(method="ddqn", checkpoint=...)`.

Every run uses the `tiny` preset (ddqn_per) on the tiny library of tests/urdfs.py (the
`full_run` fixture of conftest.py), so the training loop compiles once; the search shares the
scorer shapes of test_search.py.
"""

from __future__ import annotations

import contextlib
import io
import json

import jax
import numpy as np
import pytest

from modarm_jax.cli import main
from modarm_jax.errors import ModarmError
from modarm_jax.rl import load_checkpoint, preset, training_runs

ALGO = "ddqn_per"


@pytest.fixture(scope="module")
def interrupted_run(tiny_library, tmp_path_factory, full_run, train):
    """The same run, Ctrl-C after the second chunk's metrics (before its checkpoint), then
    the same command again."""
    out = tmp_path_factory.mktemp("interrupted")
    real, calls = training_runs._append_rounds, []

    def rounds_then_ctrl_c(path, summary):
        calls.append(summary["steps"])
        if len(calls) == 2:
            raise KeyboardInterrupt
        real(path, summary)

    mp = pytest.MonkeyPatch()
    mp.setattr(training_runs, "_append_rounds", rounds_then_ctrl_c)
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            rc = train(tiny_library.path, out, "--checkpoint-every", "0")
    finally:
        mp.undo()
    snapshot = {
        "rc": rc,
        "err": err.getvalue(),
        "metrics": (out / "metrics.csv").read_text(),
        "rounds": (out / "rounds.csv").read_text(),
        "checkpoint": load_checkpoint(out),
    }
    assert train(tiny_library.path, out) == 0  # resume
    return out, snapshot


def test_cli_train_writes_every_file_and_the_figures(full_run, capsys):
    for f in ("config.json", "checkpoint.msgpack", "params.msgpack", "metrics.csv", "rounds.csv"):
        assert (full_run / f).stat().st_size > 0, f
    for f in ("loss.png", "max_q.png", "reward.png"):
        assert (full_run / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", f
    config, _ = preset("tiny", algo=ALGO)
    rows = (full_run / "metrics.csv").read_text().splitlines()
    assert rows[0] == "step,loss,max_q,episodes,return_sum,successes,epsilon"
    assert len(rows) == 1 + config.num_iterations
    steps = [int(r.split(",")[0]) for r in rows[1:]]
    assert steps == list(range(1, config.num_iterations + 1))
    rounds = (full_run / "rounds.csv").read_text().splitlines()
    assert len(rounds) == 1 + config.num_iterations // config.chunk_size
    meta = json.loads((full_run / "config.json").read_text())
    assert meta["config"]["algo"] == ALGO and meta["seed"] == 0 and meta["tasks"] is None


def test_ctrl_c_keeps_the_checkpoint_and_the_metrics_up_to_it(interrupted_run, capsys):
    _, snap = interrupted_run
    assert snap["rc"] == 130
    assert snap["err"].count("\n") == 1 and "rerun the same command to resume" in snap["err"]
    config, _ = preset("tiny", algo=ALGO)
    step = int(snap["checkpoint"].state.step)
    assert step == config.chunk_size  # the first chunk's checkpoint; the second was not saved
    rows = snap["metrics"].splitlines()[1:]
    assert [int(r.split(",")[0]) for r in rows] == list(range(1, step + 1))
    assert [int(float(r.split(",")[0])) for r in snap["rounds"].splitlines()[1:]] == [step]


def test_resume_gives_bitwise_the_uninterrupted_run(interrupted_run, full_run):
    out, _ = interrupted_run
    a, b = load_checkpoint(full_run).state, load_checkpoint(out).state
    assert int(b.step) == int(a.step)
    jax.tree.map(np.testing.assert_array_equal, a.params, b.params)
    jax.tree.map(np.testing.assert_array_equal, a.target_params, b.target_params)
    # same seed, same metrics (the resumed run's rows equal the uninterrupted run's), bytes
    # too: one line ending throughout
    assert (out / "metrics.csv").read_bytes() == (full_run / "metrics.csv").read_bytes()
    assert b"\r" not in (out / "rounds.csv").read_bytes()

    def rounds(d):  # all but steps_per_s (wall-clock)
        return [r.rsplit(",", 1)[0] for r in (d / "rounds.csv").read_text().splitlines()]

    assert rounds(out) == rounds(full_run)


@pytest.mark.bad_input
def test_resume_refuses_another_config(full_run, tiny_library, capsys):
    rc = main(["--library", str(tiny_library.path), "train", "--preset", "paper", "--algo", ALGO,
               "--out", str(full_run), "--no-progress"])  # fmt: skip
    assert rc == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "another config" in err and "num_envs=1" in err


def test_ddqn_search_with_the_checkpoint(full_run, tiny_library, tmp_path):
    from helpers import BATCH, KNOWN, MAXM, mujoco_fk

    from modarm_jax.design_search import search
    from modarm_jax.tasks import make_tasks

    poses = [mujoco_fk(tiny_library, KNOWN, q) for q in ([0.5, 0.8], [-1.0, -0.6])]
    tasks = make_tasks([p for p, _ in poses], [n for _, n in poses], eps_p=0.05, eps_n=0.1)
    r = search(tasks, tiny_library, "ddqn", checkpoint=full_run, budget=64, beam_width=8,
               max_modules=MAXM, batch_sizes=BATCH, top_k=1)  # fmt: skip
    tiny_library.design(r.design)  # a valid design (raises otherwise)
    assert r.method == "ddqn" and 1 <= r.num_evaluated <= 64 and r.train_time == 0.0
    assert r.checkpoint == str(full_run) and r.to_json()["checkpoint"] == str(full_run)
    # the same through the CLI
    from modarm_jax.tasks import tasks_to_json

    (tmp_path / "tasks.json").write_text(json.dumps(tasks_to_json(tasks)))
    rc = main(["--library", str(tiny_library.path), "search", str(tmp_path / "tasks.json"),
               "--method", "ddqn", "--checkpoint", str(full_run), "--budget", "64",
               "--beam-width", "8", "--max-modules", str(MAXM), "--top-k", "1",
               "--no-progress", "--out", str(tmp_path / "s")])  # fmt: skip
    assert rc == 0
    res = json.loads((tmp_path / "s" / "result.json").read_text())
    assert res["method"] == "ddqn" and res["design"] == list(r.design)
    assert res["checkpoint"] == str(full_run) and res["train_time"] == 0.0
    # another library (other module names) is refused before any work
    from urdfs import tiny_library as modules
    from urdfs import write_library

    from modarm_jax.library import load_library

    other = load_library(write_library(tmp_path / "other", {
        k: v for k, v in modules().items() if k != "link_150"}))  # fmt: skip
    with pytest.raises(ModarmError, match="trained on modules"):
        search(tasks, other, "ddqn", checkpoint=full_run)


@pytest.mark.slow
def test_cli_train_all_plots_the_three_side_by_side(tiny_library, tmp_path):
    rc = main(["--library", str(tiny_library.path), "train", "--preset", "tiny", "--algo", "all",
               "--rounds", "2", "--out", str(tmp_path), "--no-progress"])  # fmt: skip
    assert rc == 0
    for algo in ("ddqn_per", "ddqn", "dqn"):
        assert (tmp_path / algo / "checkpoint.msgpack").exists()
    for f in ("loss.png", "max_q.png", "reward.png"):
        assert (tmp_path / f).exists()


@pytest.mark.slow
def test_ddqn_search_trains_on_the_spot(tiny_library):
    from helpers import BATCH, KNOWN, MAXM, mujoco_fk

    from modarm_jax.design_search import search
    from modarm_jax.tasks import make_tasks

    poses = [mujoco_fk(tiny_library, KNOWN, q) for q in ([0.5, 0.8], [-1.0, -0.6])]
    tasks = make_tasks([p for p, _ in poses], [n for _, n in poses], eps_p=0.05, eps_n=0.1)
    r = search(tasks, tiny_library, "ddqn", train_preset="tiny", budget=64, beam_width=8,
               max_modules=MAXM, batch_sizes=BATCH, top_k=1)  # fmt: skip
    tiny_library.design(r.design)
    assert r.train_time > 0 and r.checkpoint is None
    assert any("trained on these tasks" in n for n in r.notes)


@pytest.mark.bad_input
def test_resume_refuses_another_seed_and_changed_urdfs(full_run, tiny_library, tmp_path, capsys):
    """Nothing in the run folder changes: the refusals come before anything is written."""
    import shutil

    before = {f.name: f.read_bytes() for f in full_run.iterdir() if f.is_file()}
    assert main(["--library", str(tiny_library.path), "train", "--preset", "tiny", "--algo",
                 ALGO, "--seed", "1", "--out", str(full_run), "--no-progress"]) == 2  # fmt: skip
    assert "holds a run with seed 0, not 1" in capsys.readouterr().err
    changed = tmp_path / "lib"
    shutil.copytree(tiny_library.path, changed)
    roll = changed / "roll.urdf"
    roll.write_text(roll.read_text().replace('<mass value="1.0"/>', '<mass value="1.2"/>'))
    assert roll.read_text() != (tiny_library.path / "roll.urdf").read_text()
    assert main(["--library", str(changed), "train", "--preset", "tiny", "--algo", ALGO,
                 "--out", str(full_run), "--no-progress"]) == 2  # fmt: skip
    assert "same names but other URDFs" in capsys.readouterr().err
    assert {f.name: f.read_bytes() for f in full_run.iterdir() if f.is_file()} == before


@pytest.mark.bad_input
def test_torn_rows_are_dropped_and_said(tmp_path, capsys):
    """A kill while a row is written leaves it torn: the resume drops it (and the rows past
    the checkpoint) and says so on stderr."""
    path = tmp_path / "metrics.csv"
    path.write_text("step,loss\n1,0.5\n2,0.25\n3,0.125\n4")
    training_runs._truncate_csv(path, 2)
    assert path.read_text() == "step,loss\n1,0.5\n2,0.25\n"
    assert "dropped 1 torn row" in capsys.readouterr().err
    path.write_text("step,loss\n1,0.5\n2,0.2")  # torn inside a number: a whole row, kept
    training_runs._truncate_csv(path, 5)
    assert path.read_text() == "step,loss\n1,0.5\n2,0.2\n"
