"""`modarm evaluate`: summary.json and the slice pictures, task files, and input errors that
name the field and value before anything compiles."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import ROOT
from reach.workspace_cases import CHUNK, CUBE, DEMO

from modarm_jax.cli import main
from modarm_jax.reach import obstacle_boxes


@pytest.mark.slow  # a workspace map and its pictures (~20 s); test_cli_task_file runs the command
def test_cli_writes_summary_and_pngs(tmp_path, capsys):
    obs = tmp_path / "obstacles.json"
    obs.write_text(json.dumps({"cubes": CUBE}))
    out = tmp_path / "out"
    rc = main(["--library", str(ROOT / "library"), "evaluate",
               str(ROOT / "experiments/tasks/demo_design.json"), "--targets", "100",
               "--obstacles", str(obs), "--chunk", str(CHUNK), "--restarts", "4",
               "--iterations", "48", "--seed", "1", "--out", str(out), "--no-progress"])  # fmt: skip
    assert rc == 0
    text = capsys.readouterr().out
    assert "reached" in text and "height z [m]" in text and "targets/s" in text
    doc = json.loads((out / "summary.json").read_text())
    s = doc["summary"]
    assert s["targets"] == 100 and 0 <= s["reached"] <= 100
    assert doc["design"] == DEMO and doc["obstacles"] == obstacle_boxes(CUBE).tolist()
    assert np.sum(doc["slices"]["total"]) == 100
    assert np.sum(doc["slices"]["reached"]) == s["reached"]
    for name in ["slices.png"] + [f"slice_{k}.png" for k in range(4)]:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name


def test_cli_task_file(tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["--library", str(ROOT / "library"), "evaluate",
               str(ROOT / "experiments/tasks/demo_design.json"), "--tasks",
               str(ROOT / "experiments/tasks/demo_tasks.json"), "--chunk", str(CHUNK),
               "--restarts", "4", "--iterations", "48", "--out", str(out), "--no-progress",
               "--paper-checks"])  # fmt: skip
    assert rc == 0
    doc = json.loads((out / "summary.json").read_text())
    assert doc["summary"]["targets"] == 5 and doc["source"].endswith("demo_tasks.json")
    assert len(doc["obstacles"]) == 1
    # the demo arm reaches its demo tasks under the paper's acceptance (it self-collides there)
    assert doc["summary"]["reached"] >= 4


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--targets", "0"], "--targets: must be an integer >= 1, got 0"),
        (["--chunk", "0"], "--chunk: must be an integer >= 1, got 0"),
        (["--direction", "0,0,0"], "--direction: zero direction '0,0,0'"),
        (["--direction", "1,x,0"], "--direction: expected 3 numbers"),
        (["--p-obstacle", "1.5"], "--p-obstacle: must be a probability in [0, 1], got 1.5"),
        (["--region", "0,0,0,1,1"], "--region: expected 6 numbers"),
        (["--tasks", "/nonexistent/tasks.json"], "/nonexistent/tasks.json: cannot read"),
        (["--obstacles", "/nonexistent/grid.json"], "obstacles: /nonexistent/grid.json"),
        (["--payload", "-1"], "--payload: a payload must be 0..100 kg, got -1.0"),
        (["--payload", "nan"], "--payload: NaN or infinite value in nan"),
    ],
)
@pytest.mark.bad_input
def test_cli_bad_input_names_field_and_value(no_jit, capsys, argv, message):
    rc = main(["--library", str(ROOT / "library"), "evaluate",
               str(ROOT / "experiments/tasks/demo_design.json"), "--no-progress", *argv])  # fmt: skip
    assert rc == 2  # a ModarmError, printed as one line
    assert message in capsys.readouterr().err
