"""workspace_map: chunking, padding and sharding leave answers unchanged, reach on FK
targets, the `modarm evaluate` command and its input errors.

One IK program (chunk 64, 4 restarts x 48 iterations, one obstacle box, the same program for
both stages) is shared by every test in this process; the 2-device run is a subprocess."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import ROOT

from modarm_jax.compiler import compile_chain
from modarm_jax.errors import ModarmError
from modarm_jax.ik import Boxes, IKConfig, IKParams, lane_collision_free, solve
from modarm_jax.kinematics import forward as kinematics
from modarm_jax.kinematics import trim_spheres
from modarm_jax.reach import workspace as ws
from modarm_jax.tasks import GRID_SHAPE, load_tasks, make_tasks

DEMO = ["base_pedestal", "shoulder", "elbow", "link_500", "elbow", "link_350", "wrist", "elbow",
        "gripper"]  # fmt: skip
CFG = IKConfig(restarts=4, iterations=48, stage2_restarts=4, stage2_iterations=48)
CHUNK = 64
CUBE = [[0.625, 0.625, 0.375]]  # one 0.25 m obstacle cube (as in demo_tasks.json)
N_FK, N_FAR = 120, 29  # + 1 target inside the cube = 150 targets: the last chunk is padded
SEED = 3


def _chain(library):
    return ws._f32(trim_spheres([compile_chain(library.design(DEMO), num_slots=5)])[0])


@pytest.fixture(scope="module")
def targets(library):
    """FK targets (tool poses of random in-limit q whose arm is free of the cube and the floor),
    far targets 3 m away, and one target inside the cube."""
    chain = jax.tree.map(jnp.asarray, _chain(library))
    lo, hi = np.asarray(chain.lower), np.asarray(chain.upper)
    q = np.random.default_rng(0).uniform(lo, hi, size=(8 * N_FK, lo.size)).astype(np.float32)
    cube = ws.obstacle_boxes(CUBE)
    boxes = Boxes(jnp.asarray(cube[:, 0]), jnp.asarray(cube[:, 1]), jnp.ones(1, bool))
    p, R = jax.vmap(kinematics.fk, (None, 0))(chain, q)
    free = jax.vmap(lambda qq: lane_collision_free(chain, qq, boxes, True))(q)
    p, n = np.asarray(p), np.asarray(R)[:, :, 2]
    keep = np.asarray(free) & np.all(np.abs(p[:, :2]) <= 1, 1) & (p[:, 2] >= 0) & (p[:, 2] <= 1)
    keep &= ~ws._inside(p, cube[:, 0], cube[:, 1], np.ones(1, bool))
    p, n = p[keep][:N_FK], n[keep][:N_FK]
    assert len(p) == N_FK
    rng = np.random.default_rng(1)
    ang = rng.uniform(0, 2 * np.pi, N_FAR)
    far = np.stack([3 * np.cos(ang), 3 * np.sin(ang), rng.uniform(0, 1, N_FAR)], 1)
    far_n = np.tile([0.0, 0.0, -1.0], (N_FAR, 1))
    pos = np.vstack([p, far, [[0.62, 0.63, 0.37]]])
    dirs = np.vstack([n, far_n, [[0.0, 0.0, -1.0]]])
    return pos, dirs


def _run(library, pos, dirs, **kw):
    kw = {"chunk": CHUNK, "ik_config": CFG, "progress": False, "obstacles": CUBE, **kw}
    return ws.workspace_map(library, DEMO, (pos, dirs), SEED, **kw)


@pytest.fixture(scope="module")
def run(library, targets):
    return _run(library, *targets)


FIELDS = ("reached", "q", "pos_err", "dir_err", "within_limits", "collision_free")


def _assert_same(a, b, n=None):
    for f in FIELDS:
        x, y = getattr(a, f), getattr(b, f)
        np.testing.assert_array_equal(x[:n] if n else x, y[:n] if n else y, err_msg=f)


def test_fk_targets_reached_far_and_inside_obstacle_never(run):
    assert run.info["chunk_stage1"] == CHUNK and len(run) == 150
    assert run.reached[:N_FK].mean() >= 0.9, run.reached[:N_FK].mean()
    assert not run.reached[N_FK:].any()
    assert run.inside_obstacle[-1] and run.inside_obstacle.sum() == 1
    assert run.pos_err[N_FK:-1].min() > 1.0  # 3 m away: no solution comes close
    ok = (run.pos_err <= 0.1) & (run.dir_err <= 0.1) & run.within_limits & run.collision_free
    np.testing.assert_array_equal(run.reached, ok & ~run.inside_obstacle)
    s = run.summary()
    assert s["reached"] == int(run.reached.sum()) and s["targets"] == 150
    assert s["failing_share"]["position"] >= N_FAR / 150
    assert s["pos_err_m"]["reached"]["p95"] <= 0.1


def test_padding_and_chunking_do_not_change_answers(run, library, targets):
    """150 targets (last chunk padded 22 -> 64) vs their first 128 (no padding): target i gets
    the starts of fold_in(key, i) whatever else runs, so the shared prefix is bit-identical."""
    pos, dirs = targets
    part = _run(library, pos[:128], dirs[:128])
    _assert_same(part, run, 128)


def test_stage1_equals_one_shot_solve(library, targets):
    """Chunked stage 1 == one ik.solve call over all 150 targets with the same per-target keys
    (up to float32 rounding)."""
    pos, dirs = targets
    r = _run(library, pos, dirs, two_stage=False)
    _, k1, _ = ws._stage_keys(jax.random.PRNGKey(SEED))
    keys = jax.vmap(jax.random.fold_in, (None, 0))(k1, jnp.arange(len(pos)))
    cube = ws.obstacle_boxes(CUBE).astype(np.float32)
    boxes = Boxes(cube[:, 0], cube[:, 1], np.ones(1, bool))
    prm = jax.tree.map(np.float32, IKParams())
    one = solve(_chain(library), pos.astype(np.float32), dirs.astype(np.float32), keys, boxes,
                CFG, prm)  # fmt: skip
    # Same maths, but a different XLA program (keys made inside it, other fusion boundaries),
    # so float32 rounding differs slightly; chunk sizes of the same program agree bit for bit.
    np.testing.assert_allclose(r.q, np.asarray(one.q)[:, : r.q.shape[1]], atol=1e-4)
    np.testing.assert_allclose(r.pos_err, np.asarray(one.pos_err), atol=1e-5)
    np.testing.assert_allclose(r.dir_err, np.asarray(one.dir_err), atol=1e-5)
    np.testing.assert_array_equal(r.within_limits, np.asarray(one.within_limits))
    np.testing.assert_array_equal(r.collision_free, np.asarray(one.collision_free))
    np.testing.assert_array_equal(r.reached, np.asarray(one.reached) & ~r.inside_obstacle)


SHARDED = """
import sys
import jax
import numpy as np
from modarm_jax.reach import workspace as ws
from modarm_jax.ik import IKConfig
from modarm_jax.library import load_library

assert len(jax.local_devices()) == 2, jax.local_devices()
data = np.load(sys.argv[1])
lib = load_library(sys.argv[2])
cfg = IKConfig(**{cfg!r})
r = ws.workspace_map(lib, {design!r}, (data["pos"], data["dirs"]), {seed}, {cube!r},
                    chunk={chunk}, ik_config=cfg, progress=False)
assert r.info["num_devices"] == 2 and r.info["chunk"] == {chunk}
# the chunk really is split over both devices, and they never talk
fn, rep, shard, box_sh = ws._chunk_program(cfg, tuple(jax.local_devices()), "shared")
assert len(shard.device_set) == 2 and r.info["cross_device_ops"] == 0, r.info
np.savez(sys.argv[3], **{{f: getattr(r, f) for f in {fields!r}}})
"""


def test_two_devices_match_one_device(run, targets, tmp_path):
    """The chunk's target axis sharded over 2 (forced host) devices gives bit-identical answers
    to the 1-device run with the same key and chunk, and the program has no collectives."""
    pos, dirs = targets
    np.savez(tmp_path / "targets.npz", pos=pos, dirs=dirs)
    script = SHARDED.format(cfg=CFG.__dict__, design=DEMO, seed=SEED, cube=CUBE, chunk=CHUNK,
                            fields=FIELDS)  # fmt: skip
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    env["XLA_FLAGS"] = (
        env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    ).strip()
    p = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(script), str(tmp_path / "targets.npz"),
         str(ROOT / "library"), str(tmp_path / "out.npz")],
        env=env, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    two = np.load(tmp_path / "out.npz")
    for f in FIELDS:
        np.testing.assert_array_equal(two[f], getattr(run, f), err_msg=f)


def _parser():
    root = argparse.ArgumentParser(prog="modarm")
    root.add_argument("--library")
    ws.add_parser(root.add_subparsers(dest="command", required=True))
    return root


def _cli(argv):
    args = _parser().parse_args(argv)
    return args.func(args)


def test_cli_writes_summary_and_pngs(tmp_path, capsys):
    obs = tmp_path / "obstacles.json"
    obs.write_text(json.dumps({"cubes": CUBE}))
    out = tmp_path / "out"
    rc = _cli(["--library", str(ROOT / "library"), "evaluate",
               str(ROOT / "experiments/tasks/demo_design.json"), "--targets", "100",
               "--obstacles", str(obs), "--chunk", str(CHUNK), "--restarts", "4",
               "--iterations", "48", "--seed", "1", "--out", str(out), "--no-progress"])  # fmt: skip
    assert rc == 0
    text = capsys.readouterr().out
    assert "reached" in text and "height z [m]" in text and "targets/s" in text
    doc = json.loads((out / "summary.json").read_text())
    s = doc["summary"]
    assert s["targets"] == 100 and 0 <= s["reached"] <= 100
    assert doc["design"] == DEMO and doc["obstacles"] == ws.obstacle_boxes(CUBE).tolist()
    assert np.sum(doc["slices"]["total"]) == 100
    assert np.sum(doc["slices"]["reached"]) == s["reached"]
    for name in ["slices.png"] + [f"slice_{k}.png" for k in range(4)]:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name


def test_cli_task_file(tmp_path, capsys):
    out = tmp_path / "out"
    rc = _cli(["--library", str(ROOT / "library"), "evaluate",
               str(ROOT / "experiments/tasks/demo_design.json"), "--tasks",
               str(ROOT / "experiments/tasks/demo_tasks.json"), "--chunk", str(CHUNK),
               "--restarts", "4", "--iterations", "48", "--out", str(out), "--no-progress"])  # fmt: skip
    assert rc == 0
    doc = json.loads((out / "summary.json").read_text())
    assert doc["summary"]["targets"] == 5 and doc["source"].endswith("demo_tasks.json")
    assert len(doc["obstacles"]) == 1
    assert doc["summary"]["reached"] >= 4  # the demo arm reaches its demo tasks


@pytest.fixture
def no_jit(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("compiled before the input was checked")

    monkeypatch.setattr(ws, "_chunk_program", boom)
    monkeypatch.setattr(ws, "compile_chain", boom)


@pytest.mark.parametrize(
    ("kw", "field"),
    [
        ({"chunk": 0}, "chunk"),
        ({"chunk": 2.5}, "chunk"),
        ({"targets": 0}, "targets"),
        ({"direction": (0, 0, 0)}, "direction"),
        ({"direction": (1, 0)}, "direction"),
        ({"direction": "1,nan,0"}, "direction"),
        ({"region": [[0, 0, 0], [0, 1, 1]]}, "region"),
        ({"eps_p": 0.0}, "eps_p"),
        ({"devices": 99}, "devices"),
        ({"obstacles": [[0.0, 0.0, 0.1]]}, "obstacles"),  # a cube on the base
        ({"targets": (np.zeros((2, 3)), np.zeros((2, 3)))}, "targets"),
    ],
)
def test_bad_arguments_raise_before_jit(library, no_jit, kw, field):
    kw = {"targets": 10, **kw}
    targets = kw.pop("targets")
    with pytest.raises(ModarmError, match=field):
        ws.workspace_map(library, DEMO, targets, 0, progress=False, **kw)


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
    ],
)
def test_cli_bad_input_names_field_and_value(no_jit, argv, message):
    with pytest.raises(ModarmError) as e:
        _cli(["--library", str(ROOT / "library"), "evaluate",
              str(ROOT / "experiments/tasks/demo_design.json"), "--no-progress", *argv])  # fmt: skip
    assert message in str(e.value)


def test_obstacle_scenes(tmp_path):
    assert len(ws.random_obstacles(jax.random.PRNGKey(0), 0.0)) == 0
    full = ws.random_obstacles(jax.random.PRNGKey(0), 1.0)
    assert len(full) == np.prod(GRID_SHAPE) - 4  # every cell but the 4 around the base
    grid = np.zeros(GRID_SHAPE, bool)
    grid[6, 6, 1] = True
    f = tmp_path / "grid.json"
    f.write_text(json.dumps(grid.astype(int).tolist()))
    np.testing.assert_allclose(ws.load_obstacles(f), ws.obstacle_boxes(CUBE))
    demo = ws.load_obstacles(ROOT / "experiments/tasks/demo_tasks.json")
    np.testing.assert_allclose(demo, ws.obstacle_boxes(CUBE))
    t = {"tasks": [{"position": [0.3, 0, 0.5], "direction": [0, 0, 1], "obstacles": CUBE},
                   {"position": [0.3, 0, 0.5], "direction": [0, 0, 1]}]}  # fmt: skip
    f.write_text(json.dumps(t))
    with pytest.raises(ModarmError, match="different obstacles"):
        ws.load_obstacles(f)
    f.write_text("{broken")
    with pytest.raises(ModarmError, match="broken JSON"):
        ws.load_obstacles(f)


def test_sample_targets_prefix_stable_and_in_region():
    key = jax.random.PRNGKey(5)
    p, d = ws.sample_targets(key, 1500, [-1, -1, 0], [1, 1, 1])
    p2, d2 = ws.sample_targets(key, 40, [-1, -1, 0], [1, 1, 1])
    np.testing.assert_array_equal(p[:40], p2)
    np.testing.assert_array_equal(d[:40], d2)
    assert p.min() >= -1 and p.max() <= 1 and p[:, 2].min() >= 0
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1, atol=1e-5)
    assert abs(d.mean(0)).max() < 0.1  # roughly uniform on the sphere
    _, d3 = ws.sample_targets(key, 40, [-1, -1, 0], [1, 1, 1], direction=(0, 0, -2))
    np.testing.assert_allclose(d3, np.tile([0, 0, -1], (40, 1)))


def test_slice_maps_and_obstacle_squares():
    pos = np.array([[0.1, 0.1, 0.1], [0.1, 0.1, 0.2], [-0.9, 0.9, 0.9], [5, 5, 5]])
    maps = ws.slice_maps(pos, np.array([True, False, True, True]), np.array([[-1, -1, 0],
                         [1, 1, 1]]), heights=4, bins=2)  # fmt: skip
    assert maps["total"].shape == (4, 2, 2) and maps["total"].sum() == 3  # (5,5,5) is outside
    assert maps["share"][0, 1, 1] == 0.5 and maps["share"][3, 0, 1] == 1.0
    assert np.isnan(maps["share"][1, 0, 0])
    cube = ws.obstacle_boxes(CUBE)
    assert ws._slice_boxes(cube, 0.25, 0.5) == [(0.5, 0.5, 0.75, 0.75)]
    assert ws._slice_boxes(cube, 0.5, 0.75) == []  # touching is not intersecting


@pytest.mark.slow
def test_per_target_obstacles_from_tasks(library):
    """Tasks whose obstacles differ: boxes go per target, sharded with the targets."""
    demo = load_tasks(ROOT / "experiments/tasks/demo_tasks.json")
    pos, dirs = np.asarray(demo.position), np.asarray(demo.direction)
    tasks = make_tasks(pos, dirs, obstacles=[[pos[0]], None, None, None, None])
    r = ws.workspace_map(library, DEMO, tasks, 0, chunk=CHUNK, ik_config=CFG, progress=False)
    assert r.per_target_obstacles and r.obstacles is None
    assert r.inside_obstacle.tolist() == [True, False, False, False, False]
    assert not r.reached[0] and r.reached[1:].sum() >= 3
