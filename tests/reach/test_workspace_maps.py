"""workspace_map: chunking, padding and sharding leave answers unchanged, reach on FK targets,
input errors before anything compiles.

One IK program (chunk 64, 4 restarts x 48 iterations, one obstacle box, the same program for
both stages) is shared by every test in this process; the 2-device run is a subprocess."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import ROOT
from reach.workspace_cases import CFG, CHUNK, CUBE, DEMO

from modarm_jax.errors import ModarmError
from modarm_jax.ik import Boxes, IKParams, lane_collision_free, solve
from modarm_jax.kinematics import forward as kinematics
from modarm_jax.reach import obstacle_boxes, workspace_map, workspace_maps
from modarm_jax.reach import targets as reach_targets
from modarm_jax.tasks import inside_boxes, load_tasks, make_tasks

N_FK, N_FAR = 120, 29  # + 1 target inside the cube = 150 targets: the last chunk is padded
SEED = 3


def _chain(library):
    return workspace_maps.workspace_chain(library.design(DEMO), 5)


@pytest.fixture(scope="module")
def fk_targets(library):
    """FK targets (tool poses of random in-limit q whose arm is free of the cube and the floor),
    far targets 3 m away, and one target inside the cube."""
    chain = jax.tree.map(jnp.asarray, _chain(library))
    lo, hi = np.asarray(chain.lower), np.asarray(chain.upper)
    q = np.random.default_rng(0).uniform(lo, hi, size=(8 * N_FK, lo.size)).astype(np.float32)
    cube = obstacle_boxes(CUBE)
    boxes = Boxes(jnp.asarray(cube[:, 0]), jnp.asarray(cube[:, 1]), jnp.ones(1, bool))
    # jitted whole (op by op, every primitive would compile on its own)
    p, R = jax.jit(jax.vmap(kinematics.fk, (None, 0)))(chain, q)
    free = jax.jit(jax.vmap(lambda qq: lane_collision_free(chain, qq, boxes, True)))(q)
    p, n = np.asarray(p), np.asarray(R)[:, :, 2]
    keep = np.asarray(free) & np.all(np.abs(p[:, :2]) <= 1, 1) & (p[:, 2] >= 0) & (p[:, 2] <= 1)
    keep &= ~inside_boxes(p, cube[:, 0], cube[:, 1], np.ones(1, bool))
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
    return workspace_map(library, DEMO, (pos, dirs), SEED, **kw)


@pytest.fixture(scope="module")
def run(library, fk_targets):
    return _run(library, *fk_targets)


FIELDS = ("reached", "q", "pos_err", "dir_err", "within_limits", "collision_free",
          "self_collision_free", "torque_ratio")  # fmt: skip


def _assert_same(a, b, n=None):
    for f in FIELDS:
        x, y = getattr(a, f), getattr(b, f)
        np.testing.assert_array_equal(x[:n] if n else x, y[:n] if n else y, err_msg=f)


def test_payload_enters_the_torque_check(library, fk_targets):
    """With the torque check on, 100 kg at the tool overloads a joint at every target: nothing
    is reached and the summary names the joint torque; without a payload some are reached."""
    pos, dirs = (x[:CHUNK] for x in fk_targets)
    cfg = dataclasses.replace(CFG, torques=True)
    runs = [_run(library, pos, dirs, payload=p, ik_config=cfg, two_stage=False) for p in (0, 100)]
    light, heavy = runs
    assert not heavy.reached.any() and np.all(heavy.torque_ratio > 1.0)
    assert heavy.summary()["failing_share"]["joint_torque"] == 1.0
    assert light.reached.any() and light.summary()["failing_share"]["joint_torque"] < 1.0


def test_fk_targets_reached_far_and_inside_obstacle_never(run):
    assert run.info["chunk_stage1"] == CHUNK and len(run) == 150
    assert run.reached[:N_FK].mean() >= 0.9, run.reached[:N_FK].mean()
    assert not run.reached[N_FK:].any()
    assert run.inside_obstacle[-1] and run.inside_obstacle.sum() == 1
    assert run.pos_err[N_FK:-1].min() > 1.0  # 3 m away: no solution comes close
    ok = (run.pos_err <= 0.1) & (run.dir_err <= 0.1) & run.within_limits & run.collision_free
    ok &= run.self_collision_free & (run.torque_ratio <= 1.0)
    np.testing.assert_array_equal(run.reached, ok & ~run.inside_obstacle)
    s = run.summary()
    assert s["reached"] == int(run.reached.sum()) and s["targets"] == 150
    assert s["failing_share"]["position"] >= N_FAR / 150
    assert s["pos_err_m"]["reached"]["p95"] <= 0.1


def test_padding_and_chunking_do_not_change_answers(run, library, fk_targets):
    """150 targets (last chunk padded 22 -> 64) vs their first 128 (no padding): target i gets
    the starts of fold_in(key, i) whatever else runs, so the shared prefix is bit-identical."""
    pos, dirs = fk_targets
    part = _run(library, pos[:128], dirs[:128])
    _assert_same(part, run, 128)


def test_stage1_equals_one_shot_solve(library, fk_targets):
    """Chunked stage 1 == one ik.solve call over all 150 targets with the same per-target keys
    (up to float32 rounding)."""
    pos, dirs = fk_targets
    r = _run(library, pos, dirs, two_stage=False)
    _, k1, _ = reach_targets.stage_keys(jax.random.PRNGKey(SEED))
    keys = jax.vmap(jax.random.fold_in, (None, 0))(k1, jnp.arange(len(pos)))
    cube = obstacle_boxes(CUBE).astype(np.float32)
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
    np.testing.assert_array_equal(r.self_collision_free, np.asarray(one.self_collision_free))
    np.testing.assert_allclose(r.torque_ratio, np.asarray(one.torque_ratio), rtol=1e-4)
    np.testing.assert_array_equal(r.reached, np.asarray(one.reached) & ~r.inside_obstacle)


SHARDED = """
import sys
import jax
import numpy as np
from modarm_jax.reach import sharding, workspace_map
from modarm_jax.ik import IKConfig
from modarm_jax.library import load_library

assert len(jax.local_devices()) == 2, jax.local_devices()
data = np.load(sys.argv[1])
lib = load_library(sys.argv[2])
cfg = IKConfig(**{cfg!r})
r = workspace_map(lib, {design!r}, (data["pos"], data["dirs"]), {seed}, {cube!r},
                  chunk={chunk}, ik_config=cfg, progress=False)
assert r.info["num_devices"] == 2 and r.info["chunk"] == {chunk}
# the chunk really is split over both devices, and they never talk
fn, rep, shard, box_sh = sharding.chunk_program(cfg, tuple(jax.local_devices()), "shared")
assert len(shard.device_set) == 2 and r.info["cross_device_ops"] == 0, r.info
np.savez(sys.argv[3], **{{f: getattr(r, f) for f in {fields!r}}})
"""


def test_two_devices_match_one_device(run, fk_targets, tmp_path):
    """The chunk's target axis sharded over 2 (forced host) devices gives bit-identical answers
    to the 1-device run with the same key and chunk, and the program has no collectives."""
    pos, dirs = fk_targets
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
        ({"targets": 5.5}, "targets"),
        ({"payload": -1.0}, "payload"),
        ({"payload": float("nan")}, "payload"),
        ({"payload": [1.0, 2.0]}, "payload"),  # not one per target
    ],
)
@pytest.mark.bad_input
def test_bad_arguments_raise_before_jit(library, no_jit, kw, field):
    kw = {"targets": 10, **kw}
    targets = kw.pop("targets")
    with pytest.raises(ModarmError, match=field):
        workspace_map(library, DEMO, targets, 0, progress=False, **kw)


@pytest.mark.slow
def test_per_target_obstacles_from_tasks(library):
    """Tasks whose obstacles differ: boxes go per target, sharded with the targets."""
    demo = load_tasks(ROOT / "experiments/tasks/demo_tasks.json")
    pos, dirs = np.asarray(demo.position), np.asarray(demo.direction)
    tasks = make_tasks(pos, dirs, obstacles=[[pos[0]], None, None, None, None])
    r = workspace_map(library, DEMO, tasks, 0, chunk=CHUNK, ik_config=CFG, progress=False)
    assert r.per_target_obstacles and r.obstacles is None
    assert r.inside_obstacle.tolist() == [True, False, False, False, False]
    assert not r.reached[0] and r.reached[1:].sum() >= 3
