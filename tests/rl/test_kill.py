"""kill -9 of `modarm train` at a random moment (while importing, compiling, training, writing
a checkpoint or the metrics), then the same command again: it resumes and ends bitwise equal
to an uninterrupted run (parameters and metrics), and a checkpoint on disk after the kill
always loads. Subprocesses with the tiny preset on the tiny library; slow (about 30 s each)."""

from __future__ import annotations

import os
import random
import subprocess
import sys
import time

import jax
import numpy as np
import pytest

from modarm_jax.rl import load_checkpoint

ALGO = "ddqn_per"


def _command(lib_path, out) -> list[str]:
    return [sys.executable, "-m", "modarm_jax.cli", "--library", str(lib_path), "train",
            "--preset", "tiny", "--algo", ALGO, "--seed", "0", "--out", str(out),
            "--no-progress", "--checkpoint-every", "0"]  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kill_9_at_a_random_moment_loses_nothing(tiny_library, full_run, tmp_path, seed):
    out = tmp_path / "run"
    cmd = _command(tiny_library.path, out)
    env = dict(os.environ)
    t0 = time.perf_counter()
    subprocess.run(cmd, env=env, check=True, capture_output=True)  # how long a run takes here
    whole = time.perf_counter() - t0
    for f in out.iterdir():
        f.unlink()
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(random.Random(seed).uniform(0.2, 0.95) * whole)
    proc.kill()  # SIGKILL: no handler runs
    proc.wait()
    if (out / "checkpoint.msgpack").exists() and (out / "config.json").exists():
        load_checkpoint(out)  # whatever the kill interrupted, the checkpoint kept is whole
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    a, b = load_checkpoint(full_run).state, load_checkpoint(out).state
    assert int(a.step) == int(b.step)
    jax.tree.map(np.testing.assert_array_equal, a.params, b.params)
    assert (out / "metrics.csv").read_bytes() == (full_run / "metrics.csv").read_bytes()


@pytest.mark.slow
def test_three_quick_ctrl_c_print_no_traceback(tiny_library, tmp_path):
    """SIGINT three times, 30 ms apart, once training has written its first checkpoint: exit
    130 with the one-line message, no "Exception ignored" or traceback, the checkpoint loads."""
    import signal

    out = tmp_path / "run"
    proc = subprocess.Popen(_command(tiny_library.path, out), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    deadline = time.monotonic() + 120
    while not (out / "checkpoint.msgpack").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert (out / "checkpoint.msgpack").exists(), "training did not start"
    for _ in range(3):
        proc.send_signal(signal.SIGINT)
        time.sleep(0.03)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "Exception ignored" not in err, err
    assert "interrupted" in err
    load_checkpoint(out)


@pytest.fixture(scope="module")
def sweep_reference(tmp_path_factory):
    """The tiny sweep grid run once to the end in a subprocess: its folder and wall time [s]."""
    out = tmp_path_factory.mktemp("sweep_ref")
    t0 = time.perf_counter()
    subprocess.run(_sweep_command(out), check=True, capture_output=True)
    return out, time.perf_counter() - t0


def _sweep_command(out) -> list[str]:
    from helpers import ROOT

    return [sys.executable, "-m", "modarm_jax.cli", "sweep",
            str(ROOT / "experiments/sweeps/tiny.toml"), "--out", str(out), "--no-progress"]  # fmt: skip


def _points(out) -> dict:
    import json

    recs = {p.stem: json.loads(p.read_text()) for p in (out / "points").glob("*.json")}
    return {
        k: (r["eval"], r["rounds"]["episodes"], r["rounds"]["successes"]) for k, r in recs.items()
    }


@pytest.mark.slow
@pytest.mark.parametrize("fraction", [0.45, 0.8])
def test_kill_9_of_a_sweep_loses_no_finished_point(sweep_reference, tmp_path, fraction):
    """SIGKILL of `modarm sweep` part way (a share of the reference run's length), then the
    same command: every point the killed run had finished is kept as it was, and the rerun
    ends with the reference's points (same evaluation, same training counts)."""
    ref, whole = sweep_reference
    out = tmp_path / "sweep"
    proc = subprocess.Popen(_sweep_command(out), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)  # fmt: skip
    time.sleep(fraction * whole)
    proc.kill()
    proc.wait()
    kept = {p.name: p.read_bytes() for p in (out / "points").glob("*.json")}
    done = subprocess.run(_sweep_command(out), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    for name, data in kept.items():  # a finished point's record is never lost nor rewritten
        assert (out / "points" / name).read_bytes() == data, name
    assert _points(out) == _points(ref)
