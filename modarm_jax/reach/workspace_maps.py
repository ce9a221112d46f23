"""Workspace map of one design over many targets: inputs checked, obstacles laid out (none,
shared or per target), the chain compiled, then two IK stages run in chunks sharded over the
JAX devices and merged on the host into a Reachability.

Memory bound of `workspace_map`: device memory is per chunk only, at most two chunks in flight
(one running, one being copied back): each needs about chunk * (restarts * (S + 4) + 40) * 4
bytes of arguments, results and IK state plus XLA's temporaries for the collision check, the
bulk: about restarts * chunk * P * (16 + K) * 4 bytes (P = padded collision spheres, K = boxes;
~60 KiB per target with 8 restarts and P = 128), all independent of N; XLA's own figure is
info["device_bytes_per_chunk"] (per device). Host memory is O(N): about 60 + 4 * S bytes per
target (positions, directions, tolerances, errors, flags, q), plus 25 * K bytes per target when
the obstacles differ per target.
"""

from __future__ import annotations

import dataclasses
import functools
import sys
import time
from types import SimpleNamespace

import jax
import numpy as np

from modarm_jax.host import check_instance, check_int, check_memory, tree_take
from modarm_jax.ik import IKConfig, IKParams, IKResult, stage2_improves
from modarm_jax.kinematics import NUM_SLOTS, Chain, trim_spheres, with_self_pairs
from modarm_jax.library import Design, Library, as_design
from modarm_jax.reach import sharding
from modarm_jax.reach.evaluation import (
    cached_chain,
    check_config,
    check_params,
    check_solver_memory,
)
from modarm_jax.reach.sharding import DEFAULT_CHUNK, Placement, Stage
from modarm_jax.reach.targets import (
    WorkspaceError,
    as_key,
    check_positive,
    obstacle_boxes,
    parse_direction,
    parse_region,
    stage_keys,
    target_arrays,
)
from modarm_jax.reach.workspace_result import Reachability
from modarm_jax.tasks import (
    TASK_SPACE_HI,
    TASK_SPACE_LO,
    Tasks,
    box_bucket,
    check_payloads,
    inside_boxes,
    pad_box_arrays,
)

__all__ = ["WORKSPACE_IK", "workspace_map"]

# The default solver of workspace_map (`modarm evaluate`): one re-seeded start per target, then
# 8 starts x 48 iterations for the failures (a second program; many random targets fail, so a
# shorter second stage pays here)
WORKSPACE_IK = IKConfig()


@dataclasses.dataclass
class _Settings:
    """Checked arguments of workspace_map."""

    chunk: int
    eps_p: float
    eps_n: float
    devices: tuple
    direction: np.ndarray | None
    region: np.ndarray | None
    extra: np.ndarray  # the `obstacles` argument as boxes [K,2,3]
    config: IKConfig
    two_stage: bool
    design: Design
    k_sample: jax.Array
    k1: jax.Array
    k2: jax.Array


def _check_settings(library, design, targets, key, obstacles, chunk, devices, region, direction,
                    eps_p, eps_n, ik_config, ik_params, two_stage, num_slots, payload) -> _Settings:  # fmt: skip
    """Every argument checked (WorkspaceError names it) before anything compiles."""
    check_instance("library", library, Library, WorkspaceError)
    chunk = check_int("chunk", chunk, 1, error=WorkspaceError)
    if num_slots is not None:
        check_int("num_slots", num_slots, 1, NUM_SLOTS, WorkspaceError)
    _check_memory(targets)
    if isinstance(targets, int | np.integer) and not isinstance(targets, bool):
        check_int("targets", targets, 1, error=WorkspaceError)
        check_payloads(payload, int(targets), error=WorkspaceError)  # before sampling
    eps_p = check_positive("eps_p", eps_p)
    eps_n = check_positive("eps_n", eps_n)
    devs = sharding.select_devices(devices)
    if direction is not None:
        if isinstance(targets, Tasks):
            raise WorkspaceError("direction: a fixed direction is only for sampled targets")
        direction = parse_direction(direction)
    if region is not None:
        if not isinstance(targets, int | np.integer):
            raise WorkspaceError("region: a sampling region is only for sampled targets")
        region = parse_region(region)
    elif isinstance(targets, int | np.integer) and not isinstance(targets, bool):
        region = np.stack([TASK_SPACE_LO, TASK_SPACE_HI])
    extra = obstacle_boxes(obstacles)
    cfg = check_config(ik_config or WORKSPACE_IK, error=WorkspaceError)
    check_solver_memory("ik_config", chunk, cfg, WorkspaceError)
    check_params(ik_params or IKParams(), error=WorkspaceError)
    two_stage = two_stage and cfg.has_stage2
    d = as_design(library, design)
    if num_slots is not None and num_slots < d.num_joints:
        raise WorkspaceError(f"num_slots: {num_slots} < the design's {d.num_joints} joints")
    k_sample, k1, k2 = stage_keys(as_key(key))
    return _Settings(chunk, eps_p, eps_n, devs, direction, region, extra, cfg, two_stage, d,
                     k_sample, k1, k2)  # fmt: skip


@dataclasses.dataclass
class _Scene:
    """The obstacles of a run: shared (replicated) when every target has the same scene, else
    per target; boxes_host: padded (lo, hi, mask) float32 arrays or None (no boxes)."""

    per_target: bool
    shared: np.ndarray  # boxes [K,2,3] of the shared scene (the extra ones when per target)
    boxes_host: tuple | None

    @property
    def layout(self) -> str:
        if self.per_target:
            return "per_target"
        return "none" if self.boxes_host is None else "shared"


def _scene(task_boxes, extra: np.ndarray, n: int) -> _Scene:
    """The tasks' boxes (lo, hi, mask) or None, plus the extra boxes for every target."""
    per_target = False
    shared = extra
    boxes_host = None
    if task_boxes is not None:
        lo, hi, m = task_boxes
        same = all(np.array_equal(x, x[:1].repeat(len(x), 0)) for x in (lo, hi, m))
        if same:
            shared = np.concatenate([np.stack([lo[0][m[0]], hi[0][m[0]]], 1), extra])
        else:
            per_target = True
            K = len(extra)
            lo = np.concatenate([lo, np.broadcast_to(extra[:, 0], (n, K, 3))], 1)
            hi = np.concatenate([hi, np.broadcast_to(extra[:, 1], (n, K, 3))], 1)
            m = np.concatenate([m, np.ones((n, K), bool)], 1)
            boxes_host = pad_box_arrays(
                lo.astype(np.float32), hi.astype(np.float32), m, box_bucket(m.shape[-1])
            )
    if not per_target and len(shared):
        boxes_host = pad_box_arrays(
            shared[:, 0].astype(np.float32),
            shared[:, 1].astype(np.float32),
            np.ones(len(shared), bool),
            box_bucket(len(shared)),
        )
    return _Scene(per_target, shared, boxes_host)


def workspace_chain(design: Design, num_slots: int, self_margin: float = 0.0) -> Chain:
    """The design's chain as workspace_map solves it: num_slots joint slots, collision spheres
    trimmed to the used ones, its self-collision pairs listed (kinematics.with_self_pairs, for
    the margin self_margin [m]), float32 numpy leaves."""
    chain = trim_spheres([cached_chain(design, num_slots)])[0]
    return sharding.float32_tree(with_self_pairs(chain, self_margin))


BYTES_PER_TARGET = 256  # host memory of a target [bytes] (measured: ~170 per target at 100k)


def _check_memory(targets) -> None:
    """Refuse a map whose targets cannot fit in memory, before sampling them (targets of
    another kind are left to target_arrays, which names them)."""
    if isinstance(targets, int | np.integer) and not isinstance(targets, bool):
        n = int(targets)
    elif isinstance(targets, Tasks):
        n = len(targets)
    elif isinstance(targets, list | tuple) and len(targets) == 2 and hasattr(targets[0], "__len__"):
        n = len(targets[0])
    else:
        return
    check_memory("targets", n * BYTES_PER_TARGET, f"a workspace map of {n:,} targets",
                 WorkspaceError)  # fmt: skip


def _chain_and_params(d: Design, num_slots, ik_params, ep, en) -> tuple[Chain, IKParams]:
    """The chain (num_slots None: exactly the design's joints, less work and a shorter compile)
    and the IK parameters with the smallest tolerances of the targets, float32."""
    if num_slots is None:
        num_slots = max(1, d.num_joints)
    prm = (ik_params or IKParams()).replace(eps_p=float(ep.min()), eps_n=float(en.min()))
    chain = workspace_chain(d, num_slots, float(prm.self_margin))
    prm = jax.tree.map(np.float32, prm)
    return chain, prm


@dataclasses.dataclass
class _Host:
    """Per-target results on the host, filled chunk by chunk."""

    q: np.ndarray
    pe: np.ndarray
    de: np.ndarray
    within: np.ndarray
    free: np.ndarray
    self_free: np.ndarray
    ratio: np.ndarray
    ok: np.ndarray
    inside: np.ndarray

    @classmethod
    def zeros(cls, n: int, num_slots: int) -> _Host:
        def flags():
            return np.zeros(n, bool)

        q = np.zeros((n, num_slots), np.float32)
        pe, de, ratio = (np.zeros(n, np.float32) for _ in range(3))
        return cls(q, pe, de, flags(), flags(), flags(), ratio, flags(), flags())

    def _write(self, idx, r: IKResult) -> None:
        self.q[idx] = r.q
        self.pe[idx] = r.pos_err
        self.de[idx] = r.dir_err
        self.within[idx] = r.within_limits
        self.free[idx] = r.collision_free
        self.self_free[idx] = r.self_collision_free
        self.ratio[idx] = r.torque_ratio
        self.ok[idx] = r.reached

    def collect1(self, place: Placement, idx, res: IKResult) -> None:
        """Stage 1: store the chunk's answers and whether each target lies inside a box."""
        r = jax.device_get(res)
        self._write(idx, tree_take(r, slice(0, len(idx))))
        if place.boxes_host is not None:
            lo, hi, m = place.boxes_host
            if place.per_target:
                self.inside[idx] = inside_boxes(place.pos[idx], lo[idx], hi[idx], m[idx])
            else:
                self.inside[idx] = inside_boxes(place.pos[idx], lo, hi, m)

    def collect2(self, eps_p, eps_n, idx, res: IKResult) -> None:
        """Stage 2: replace the answers that ik.stage2_improves picks."""
        second = tree_take(jax.device_get(res), slice(0, len(idx)))
        first = SimpleNamespace(reached=self.ok[idx], pos_err=self.pe[idx], dir_err=self.de[idx])
        sel = stage2_improves(first, second, eps_p, eps_n)
        self._write(idx[sel], tree_take(second, sel))


@dataclasses.dataclass
class _Run:
    """Everything the stages of one workspace_map share."""

    s: _Settings
    scene: _Scene
    chain: Chain
    prm: IKParams
    ep: np.ndarray
    en: np.ndarray
    place: Placement
    host: _Host
    chunk_lanes: int  # lanes of a full chunk: `chunk` rounded up to a multiple of the devices
    stage1: Stage


def _start(s: _Settings, scene: _Scene, chain: Chain, prm, pos, dirs, ep, en, pay) -> _Run:
    """Stage 1's chunk program compiled, with chain, keys, params and shared boxes placed."""
    nd = len(s.devices)
    B = -(-s.chunk // nd) * nd
    B1 = sharding.stage_batch(len(pos), 64, B, nd)
    fn1, *shardings = sharding.chunk_program(s.config, s.devices, scene.layout)
    place = sharding.place(shardings, chain, s.k1, s.k2, prm, scene.boxes_host, scene.layout,
                           pos, dirs, pay)  # fmt: skip
    stage1 = sharding.prepare_stage(fn1, shardings, B1, place, place.key1)
    host = _Host.zeros(len(pos), chain.num_slots)
    return _Run(s, scene, chain, prm, ep, en, place, host, B, stage1)


def _bar(total: int, desc: str, progress: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="target", unit_scale=True, disable=not progress,
                file=sys.stderr, dynamic_ncols=True)  # fmt: skip


def _stage1(run: _Run, progress: bool) -> float:
    """Solve every target. -> run time [s]."""
    place = run.place
    order = np.arange(len(place.pos), dtype=np.int64)
    put = functools.partial(place.args, place.key1)
    collect = functools.partial(run.host.collect1, place)
    t_run = time.perf_counter()
    with _bar(len(order), "IK", progress) as bar:
        sharding.run_stage(run.stage1, order, put, collect, bar)
    return time.perf_counter() - t_run


def _stage2(run: _Run, fail: np.ndarray, progress: bool) -> tuple[Stage, float]:
    """Re-solve the failed targets `fail` with stage2_restarts x stage2_iterations and fresh
    starts (stage key 2). -> (its Stage, run time [s])."""
    cfg, devs, place = run.s.config, run.s.devices, run.place
    cfg2 = dataclasses.replace(cfg, restarts=cfg.stage2_restarts, iterations=cfg.stage2_iterations)
    fn2, *sh2 = sharding.chunk_program(cfg2, devs, run.scene.layout)
    floor = max(1, cfg.stage2_min_batch)
    B2 = sharding.stage_batch(fail.size, floor, run.chunk_lanes, len(devs))
    stage2 = sharding.prepare_stage(fn2, sh2, B2, place, place.key2)
    put = functools.partial(place.args, place.key2)
    collect = functools.partial(run.host.collect2, run.prm.eps_p, run.prm.eps_n)
    t_run = time.perf_counter()
    with _bar(fail.size, "IK stage 2", progress) as bar:
        sharding.run_stage(stage2, fail, put, collect, bar)
    return stage2, time.perf_counter() - t_run


def _info(run: _Run, stage2: Stage | None, fail, times: dict, keep_q: bool, t_start) -> dict:
    """Settings, timings [s] and memory figures [bytes] of a run."""
    s, place, host, stage1, chain = run.s, run.place, run.host, run.stage1, run.chain
    cfg, two_stage, N = s.config, s.two_stage, len(place.pos)
    compile_s = stage1.compile_s + (stage2.compile_s if stage2 else 0.0)
    run_s = times["stage1_s"] + times["stage2_s"]
    mem = [stage1.memory] + ([stage2.memory] if stage2 else [])
    arrays = (place.pos, place.dirs, run.ep, run.en, host.pe, host.de, host.within, host.free,
              host.self_free, host.ratio, host.ok, host.inside)  # fmt: skip
    return {
        "devices": [str(x) for x in s.devices],
        "num_devices": len(s.devices),
        "chunk": run.chunk_lanes,
        "chunk_stage1": stage1.batch,
        "chunk_stage2": stage2.batch if stage2 else None,
        "num_slots": chain.num_slots,
        "num_spheres": int(np.asarray(chain.sphere_radius).shape[-1]),
        "num_boxes": 0 if place.boxes_host is None else int(place.boxes_host[2].shape[-1]),
        "restarts": cfg.restarts,
        "iterations": cfg.iterations,
        "stage2_restarts": cfg.stage2_restarts if two_stage else 0,
        "stage2_iterations": cfg.stage2_iterations if two_stage else 0,
        "stage2_targets": int(fail.size) if two_stage else 0,
        "solver_eps_p": float(run.prm.eps_p),
        "solver_eps_n": float(run.prm.eps_n),
        "sample_s": times["sample_s"],
        "compile_s": compile_s,
        "run_s": run_s,
        "stage1_s": times["stage1_s"],
        "stage2_s": times["stage2_s"],
        "total_s": time.perf_counter() - t_start,
        "targets_per_s": N / run_s if run_s > 0 else None,
        "device_bytes_per_chunk": max((m.get("total_bytes", 0) for m in mem), default=0) or None,
        "device_memory": {"stage1": stage1.memory, "stage2": stage2.memory if stage2 else None},
        "cross_device_ops": stage1.cross_device_ops,
        "host_bytes": int(
            sum(a.nbytes for a in arrays)
            + (N * s.design.num_joints * 4 if keep_q else 0)
            + (sum(a.nbytes for a in place.boxes_host) if place.per_target else 0)
        ),
    }


def _slice_region(pos: np.ndarray, region: np.ndarray | None) -> np.ndarray:
    if region is not None:
        return region
    space = np.stack([TASK_SPACE_LO, TASK_SPACE_HI])
    inside = np.all((pos >= space[0]) & (pos <= space[1]))
    if inside:
        return space
    lo, hi = pos.min(0).astype(np.float64), pos.max(0).astype(np.float64)
    return np.stack([np.minimum(lo, space[0]), np.maximum(hi, space[1])])


def _result(run: _Run, stage2: Stage | None, fail, times: dict, keep_q: bool, t_start):
    """The Reachability of a finished run: reached = within both tolerances and the limits, free
    of collisions (and, under the physical checks, of self-collision with the static torques
    within the efforts), and not inside an obstacle."""
    h, place, nj, per_target = run.host, run.place, run.s.design.num_joints, run.scene.per_target
    feasible = h.free & h.self_free & (h.ratio <= 1.0)
    reached = (h.pe <= run.ep) & (h.de <= run.en) & h.within & feasible & ~h.inside
    info = _info(run, stage2, fail, times, keep_q, t_start)
    shared = run.scene.shared
    return Reachability(
        design=tuple(run.s.design.names),
        position=place.pos,
        direction=place.dirs,
        eps_p=run.ep,
        eps_n=run.en,
        reached=reached,
        within_limits=h.within,
        collision_free=h.free,
        self_collision_free=h.self_free,
        torque_ratio=h.ratio,
        inside_obstacle=h.inside,
        pos_err=h.pe,
        dir_err=h.de,
        q=np.ascontiguousarray(h.q[:, :nj]) if keep_q else None,
        obstacles=None if per_target or not len(shared) else shared,
        per_target_obstacles=per_target,
        region=_slice_region(place.pos, run.s.region),
        info=info,
    )


def workspace_map(
    library: Library,
    design,
    targets,
    key: jax.Array | int | None = None,
    obstacles=None,
    *,
    chunk: int = DEFAULT_CHUNK,
    progress: bool = True,
    devices=None,
    region=None,
    direction=None,
    eps_p: float = 0.1,
    eps_n: float = 0.1,
    ik_config: IKConfig | None = None,
    ik_params: IKParams | None = None,
    two_stage: bool = True,
    num_slots: int | None = None,
    keep_q: bool = True,
    payload=0.0,
) -> Reachability:
    """Reachability of one design (Design or module names) over many targets.

    targets: a count N (positions uniform in `region` [2,3] [m], default the task space
    [-1,1] x [-1,1] x [0,1]; directions uniform on the sphere or the fixed `direction`), Tasks
    (their targets, tolerances, obstacles and payloads), or (positions [N,3] [m], directions
    [N,3]). payload [kg]: held at the tool (the static torque check) at sampled or given
    targets, one number or one per target (Tasks carry their own).
    obstacles: one shared scene added to every target (see `obstacle_boxes`); a target inside an
    obstacle is unreachable. key: PRNG key or int seed. Two IK stages as in ik.solve_two_stage:
    every target with ik_config (default WORKSPACE_IK: one start), then the failures again with
    stage2_restarts / stage2_iterations (two_stage=False: stage 1 only). Target i always gets
    the IK starts of fold_in(stage key, i), so answers do not depend on chunk, padding, device
    count or which other targets run: the same key gives the same answers.

    Work runs in fixed-size chunks of `chunk` lanes (rounded up to a multiple of the device
    count; smaller when N is small), padded at the end and masked, so each stage compiles once.
    The chunk's target axis is sharded over `devices` (default: every local JAX device) with a
    1-D Mesh and NamedSharding(P("targets")); chain, key and shared obstacles are replicated.
    num_slots: joint slots S of the padded chain (default: exactly the design's joints).
    keep_q: keep the joint solutions (N_J floats per target on the host).
    (Memory bound: see the module docstring.)
    """
    t_start = time.perf_counter()
    s = _check_settings(library, design, targets, key, obstacles, chunk, devices, region,
                        direction, eps_p, eps_n, ik_config, ik_params, two_stage, num_slots, payload)  # fmt: skip
    t0 = time.perf_counter()
    pos, dirs, ep, en, pay, task_boxes = target_arrays(targets, s.k_sample, s.region, s.direction,
                                                       s.eps_p, s.eps_n, payload)  # fmt: skip
    times = {"sample_s": time.perf_counter() - t0}
    scene = _scene(task_boxes, s.extra, len(pos))
    chain, prm = _chain_and_params(s.design, num_slots, ik_params, ep, en)
    run = _start(s, scene, chain, prm, pos, dirs, ep, en, pay)
    times["stage1_s"] = _stage1(run, progress)
    stage2 = None
    fail = np.flatnonzero(~run.host.ok & ~run.host.inside)
    times["stage2_s"] = 0.0
    if s.two_stage and fail.size:
        stage2, times["stage2_s"] = _stage2(run, fail, progress)
    return _result(run, stage2, fail, times, keep_q, t_start)
