"""Every numeric option of the commands beyond the basic cases: NaN, inf, negative, zero and
out-of-range values exit with status 2 and one line on stderr naming the option and the
value, before anything compiles (run in-process; the solver and training are stubbed to fail
the test if reached)."""

from __future__ import annotations

import pytest
from helpers import ROOT

from modarm_jax.cli import main

DESIGN = str(ROOT / "experiments/tasks/demo_design.json")
TASKS = str(ROOT / "experiments/tasks/demo_tasks.json")
BIG = str(2**70)


def _argv(cmd: str, tmp) -> list[str]:
    return {
        "check": ["check", DESIGN, TASKS],
        "search": ["search", TASKS, "--out", str(tmp / "s"), "--no-progress"],
        "evaluate": ["evaluate", DESIGN, "--targets", "16", "--no-progress"],
        "train": ["train", "--preset", "tiny", "--out", str(tmp / "t"), "--no-progress"],
        "sweep": ["sweep", "GRID", "--out", str(tmp / "sw"), "--dry-run", "--no-progress"],
    }[cmd]


# (command, extra options, text of the one-line message: the option and the value)
CASES = [
    ("check", ["--seed", BIG], f"--seed: must be an integer in 0..4294967295, got {BIG}"),
    ("check", ["--payload", "inf"], "--payload: NaN or infinite value in inf"),
    ("check", ["--restarts", "-1"], "--restarts: must be an integer >= 1, got -1"),
    ("check", ["--restarts", "10000000"], "ik_config.restarts: 256 targets x 10,000,000 starts per solver call needs about"),
    ("check", ["--stage2-restarts", BIG], "ik_config.restarts: 256 targets x 1,180,591,620,717,411,303,424 starts"),
    ("evaluate", ["--restarts", "10000000"], "ik_config.restarts: 4,096 targets x 10,000,000 starts"),
    ("evaluate", ["--heights", "65"], "--heights: must be an integer in 1..64, got 65"),
    ("evaluate", ["--bins", "1001"], "--bins: must be an integer in 1..1000, got 1001"),
    ("search", ["--seed", BIG], "--seed: must be an integer in"),
    ("search", ["--payload", "-1"], "--payload: a payload must be 0..100 kg, got -1.0"),
    ("search", ["--refine", "inf", "--method", "ddqn"], "refine must be a number in [0, 1), got inf"),
    ("search", ["--out", "README.md"], "search: --out README.md: cannot create the folder"),
    ("evaluate", ["--seed", BIG], "--seed: must be an integer in"),
    ("evaluate", ["--eps-p", "inf"], "--eps-p: must be a finite number > 0.0, got inf"),
    ("evaluate", ["--eps-n", "nan"], "--eps-n: must be a finite number > 0.0, got nan"),
    ("evaluate", ["--eps-p", "0"], "--eps-p: must be a finite number > 0.0, got 0.0"),
    ("evaluate", ["--payload", "1e9"], "--payload: a payload must be 0..100 kg, got 1000000000.0"),
    ("evaluate", ["--out", "README.md"], "--out README.md: cannot create the folder"),
    ("evaluate", ["--targets", BIG], "targets: a workspace map of"),
    ("evaluate", ["--devices", "99"], "devices: 99 requested"),
    ("train", ["--seed", "-1"], "--seed: must be an integer in 0..4294967295, got -1"),
    ("train", ["--seed", BIG], f"--seed: must be an integer in 0..4294967295, got {BIG}"),
    ("train", ["--checkpoint-every", "nan"], "--checkpoint-every: must be a finite number >= 0.0, got nan"),
    ("train", ["--checkpoint-every", "-1"], "--checkpoint-every: must be a finite number >= 0.0, got -1.0"),
    ("train", ["--out", "README.md"], "train: --out README.md: cannot create the folder"),
    ("sweep", ["--num-cpus", "0"], "num_cpus: must be an integer >= 1, got 0"),
    ("sweep", ["--cpus-per-task", "nan"], "cpus_per_task: must be a finite number >= 0.0, got nan"),
    ("sweep", ["--gpus-per-task", "-1"], "gpus_per_task: must be a finite number >= 0.0, got -1.0"),
    ("sweep", ["--gpus-per-task", "inf"], "gpus_per_task: must be a finite number >= 0.0, got inf"),
]  # fmt: skip


@pytest.mark.parametrize(
    "cmd, extra, message", CASES, ids=[f"{c} {' '.join(e)}" for c, e, _ in CASES]
)
@pytest.mark.bad_input
def test_bad_option_value_exits_2_with_one_line(cmd, extra, message, tmp_path, capsys, no_work,
                                                monkeypatch):  # fmt: skip
    monkeypatch.chdir(ROOT)
    argv = _argv(cmd, tmp_path)
    if cmd == "sweep":
        grid = tmp_path / "g.toml"
        grid.write_text(
            'name = "t"\npreset = "tiny"\nseeds = [0]\n[grid]\nlearning_rate = [1e-3]\n'
        )
        argv[1] = str(grid)
    assert main(argv + extra) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert err.startswith("modarm: error: ") and message in err, err
