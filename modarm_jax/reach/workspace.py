"""Workspace reachability of one design over many targets: chunked IK sharded over JAX devices,
error and failure statistics, and z-slice heat maps of the reached share."""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from modarm_jax.compiler import compile_chain
from modarm_jax.errors import ModarmError, TaskError
from modarm_jax.host import check_int, format_table, read_json, to_jsonable
from modarm_jax.ik import Boxes, IKConfig, IKParams, IKResult, solve
from modarm_jax.kinematics import Chain, trim_spheres
from modarm_jax.library import Design, Library
from modarm_jax.tasks import (
    BASE_KEEPOUT,
    CELL,
    GRID_SHAPE,
    TASK_SPACE_HI,
    TASK_SPACE_LO,
    Tasks,
    box_bucket,
    grid_to_boxes,
    inside_boxes,
    load_tasks,
    make_tasks,
    pad_box_arrays,
)

__all__ = [
    "WorkspaceError",
    "Reachability",
    "workspace_map",
    "sample_targets",
    "obstacle_boxes",
    "random_obstacles",
    "load_obstacles",
    "parse_direction",
    "summarize",
    "slice_maps",
    "plot_slices",
    "write_report",
    "format_summary",
    "add_parser",
    "cmd_evaluate",
    "DEFAULT_CHUNK",
]

DEFAULT_CHUNK = 4096  # targets per chunk (the device batch), over all devices together
AXIS = "targets"  # mesh axis the chunk's target axis is sharded over
_SAMPLE_BLOCK = 8192  # targets per sampling call: one fixed shape, so prefixes are bit-stable


class WorkspaceError(ModarmError):
    """Bad input to the reachability evaluation (names the field and value)."""


# ---------------------------------------------------------------------------------- inputs


def _check_pos(field: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0 < value < np.inf:
        raise WorkspaceError(f"{field}: must be a number > 0, got {value!r}")
    return float(value)


def parse_direction(value, field: str = "direction") -> np.ndarray:
    """A fixed tool direction from "x,y,z" or 3 numbers -> unit vector [3] (any non-zero norm)."""
    raw = value
    if isinstance(value, str):
        parts = [p for p in value.replace(" ", ",").split(",") if p]
        try:
            value = [float(p) for p in parts]
        except ValueError:
            raise WorkspaceError(f"{field}: expected 3 numbers x,y,z, got {raw!r}") from None
    try:
        d = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise WorkspaceError(f"{field}: expected 3 numbers x,y,z, got {raw!r}") from None
    if d.shape != (3,):
        raise WorkspaceError(f"{field}: expected 3 numbers x,y,z, got {raw!r}")
    if not np.all(np.isfinite(d)):
        raise WorkspaceError(f"{field}: NaN or infinite value in {raw!r}")
    norm = float(np.linalg.norm(d))
    if norm < 1e-9:
        raise WorkspaceError(f"{field}: zero direction {raw!r}")
    return d / norm


def _parse_region(value, field: str = "region") -> np.ndarray:
    """Sampling box from "x0,y0,z0,x1,y1,z1" or [[x0,y0,z0],[x1,y1,z1]] -> [2,3] [m]."""
    raw = value
    if isinstance(value, str):
        try:
            value = [float(p) for p in value.replace(" ", ",").split(",") if p]
        except ValueError:
            raise WorkspaceError(
                f"{field}: expected 6 numbers x0,y0,z0,x1,y1,z1, got {raw!r}"
            ) from None
    try:
        r = np.asarray(value, dtype=np.float64).reshape(2, 3)
    except (TypeError, ValueError):
        raise WorkspaceError(
            f"{field}: expected 6 numbers x0,y0,z0,x1,y1,z1, got {raw!r}"
        ) from None
    if not np.all(np.isfinite(r)) or np.any(r[0] >= r[1]):
        raise WorkspaceError(f"{field}: needs finite lo < hi on every axis, got {raw!r}")
    return r


def _as_key(key) -> jax.Array:
    if key is None:
        return jax.random.PRNGKey(0)
    if isinstance(key, int | np.integer) and not isinstance(key, bool):
        return jax.random.PRNGKey(int(key))
    return key


def _stage_keys(key: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(sampling key, stage-1 key, stage-2 key). Target i of stage s starts from the IK starts
    of the key fold_in(stage key, i): answers depend on the target index only."""
    k = jax.random.split(key, 3)
    return k[0], k[1], k[2]


def _devices(devices) -> tuple:
    local = tuple(jax.local_devices())
    if devices is None:
        return local
    if isinstance(devices, int | np.integer) and not isinstance(devices, bool):
        n = check_int("devices", devices, 1, error=WorkspaceError)
        if n > len(local):
            raise WorkspaceError(f"devices: {n} requested, only {len(local)} local devices")
        return local[:n]
    out = tuple(devices)
    if not out:
        raise WorkspaceError("devices: empty device list")
    return out


# ------------------------------------------------------------------------------ obstacles


def _base_cells() -> np.ndarray:
    """Grid cells [8,8,4] bool that overlap the base keep-out box."""
    idx = np.argwhere(np.ones(GRID_SHAPE, dtype=bool))
    lo = TASK_SPACE_LO + idx * CELL
    hit = np.all(lo < BASE_KEEPOUT[1], axis=1) & np.all(lo + CELL > BASE_KEEPOUT[0], axis=1)
    out = np.zeros(GRID_SHAPE, dtype=bool)
    out[tuple(idx[hit].T)] = True
    return out


def obstacle_boxes(spec) -> np.ndarray:
    """One obstacle scene -> boxes [K,2,3] (lo, hi) [m]. spec: None; boxes [K,2,3]; cube centres
    [K,3] (edge 0.25 m); an occupancy grid [8,8,4]; or a dict {"cubes", "edge", "grid",
    "boxes"} as in task files. Validated like task obstacles (TaskError names the field)."""
    if spec is None:
        return np.zeros((0, 2, 3))
    if not isinstance(spec, dict):
        try:
            arr = np.asarray(spec)
        except (TypeError, ValueError):
            raise WorkspaceError(f"obstacles: cannot read {spec!r} as an array") from None
        if arr.size == 0:
            return np.zeros((0, 2, 3))
        if arr.shape == GRID_SHAPE:
            spec = {"grid": arr.tolist()}
        elif arr.ndim == 3 and arr.shape[1:] == (2, 3):
            spec = {"boxes": arr.tolist()}
        elif arr.ndim == 2 and arr.shape[1] == 3:
            spec = {"cubes": arr.tolist()}
        else:
            raise WorkspaceError(
                f"obstacles: expected boxes [K,2,3], cube centres [K,3] or an occupancy grid "
                f"{GRID_SHAPE}, got shape {arr.shape}"
            )
    probe = make_tasks([[0.0, 0.0, 0.5]], [[0.0, 0.0, 1.0]], obstacles=spec)
    return probe.boxes(0)


def random_obstacles(key: jax.Array, p: float) -> np.ndarray:
    """A random scene: each cell of the 8 x 8 x 4 grid occupied with probability p, never a cell
    overlapping the base; returned as boxes [K,2,3] [m]."""
    if isinstance(p, bool) or not isinstance(p, int | float) or not 0.0 <= p <= 1.0:
        raise WorkspaceError(f"p_obstacle: must be a probability in [0, 1], got {p!r}")
    occ = np.asarray(jax.random.uniform(_as_key(key), GRID_SHAPE)) < p
    return grid_to_boxes(occ & ~_base_cells())


def load_obstacles(path: str | Path) -> np.ndarray:
    """Obstacle scene from JSON: a task file (all its tasks must share one scene), an occupancy
    grid [8,8,4], cube centres [K,3], or a dict {"cubes"/"grid"/"boxes"/"edge"} (optionally
    under "obstacles"). Returns boxes [K,2,3] [m]; errors name the file."""
    path = Path(path)
    data = read_json(path, WorkspaceError, prefix="obstacles: ")
    if isinstance(data, dict) and "tasks" in data:
        tasks = load_tasks(path)
        scenes = [tasks.boxes(t) for t in range(len(tasks))]
        if any(not np.array_equal(b, scenes[0]) for b in scenes[1:]):
            raise WorkspaceError(
                f"obstacles: {path}: its tasks have different obstacles; give one scene here, "
                "or evaluate the task file itself with --tasks"
            )
        return scenes[0]
    if isinstance(data, dict) and "obstacles" in data:
        inner = data["obstacles"]
        if isinstance(inner, dict) and "edge" in data and "edge" not in inner:
            inner = {**inner, "edge": data["edge"]}
        elif not isinstance(inner, dict) and "edge" in data:
            inner = {"cubes": inner, "edge": data["edge"]}
        data = inner
    try:
        return obstacle_boxes(data)
    except TaskError as e:
        raise WorkspaceError(f"obstacles: {path}: {e}") from None


def _pow2_at_least(n: int, floor: int = 1) -> int:
    return max(floor, 1 << max(0, int(np.ceil(np.log2(max(n, 1))))))


# -------------------------------------------------------------------------------- sampling


@functools.partial(jax.jit, static_argnames=("fixed",))
def _sample_block(key, index, lo, hi, direction, fixed: bool):
    def one(i):
        kp, kd = jax.random.split(jax.random.fold_in(key, i))
        p = lo + (hi - lo) * jax.random.uniform(kp, (3,), jnp.float32)
        if fixed:
            return p, direction
        d = jax.random.normal(kd, (3,), jnp.float32)
        return p, d / jnp.maximum(jnp.linalg.norm(d), 1e-12)

    return jax.vmap(one)(index)


def sample_targets(
    key: jax.Array, n: int, lo=TASK_SPACE_LO, hi=TASK_SPACE_HI, direction=None
) -> tuple[np.ndarray, np.ndarray]:
    """n targets: positions [n,3] uniform in the box [lo, hi] [m], directions [n,3] uniform on
    the unit sphere (or the fixed `direction`, normalised), float32 numpy.

    Target i depends only on (key, i): the first m targets of n are sample_targets(key, m)."""
    n = check_int("targets", n, 1, error=WorkspaceError)
    region = _parse_region([lo, hi])
    fixed = direction is not None
    d = parse_direction(direction) if fixed else np.zeros(3)
    pos = np.empty((n, 3), np.float32)
    dirs = np.empty((n, 3), np.float32)
    block = _SAMPLE_BLOCK
    args = (jnp.asarray(region[0], jnp.float32), jnp.asarray(region[1], jnp.float32))
    for start in range(0, n, block):
        k = min(block, n - start)
        index = jnp.arange(start, start + block, dtype=jnp.int32)
        p, dd = _sample_block(key, index, *args, jnp.asarray(d, jnp.float32), fixed)
        pos[start : start + k] = np.asarray(p)[:k]
        dirs[start : start + k] = np.asarray(dd)[:k]
    return pos, dirs


# ---------------------------------------------------------------------------------- result


@dataclasses.dataclass
class Reachability:
    """Per-target results of `workspace_map` (host numpy, N targets).

    position, direction [N,3] float32 (target [m], unit tool direction); eps_p [N] [m], eps_n
    [N] (1 - n.n_ee): tolerances; reached, within_limits, collision_free, inside_obstacle [N]
    bool; pos_err [N] [m], dir_err [N] (1 - n.n_ee) of the best IK solution; q [N, N_J] float32
    [rad] (design's joints, chain order; None with keep_q=False); obstacles: the shared scene as
    boxes [K,2,3] [m] (None when there is none or the obstacles differ per target); region [2,3]
    [m]: the box the slices cover; info: settings, timings [s], device memory [bytes].
    """

    design: tuple[str, ...]
    position: np.ndarray
    direction: np.ndarray
    eps_p: np.ndarray
    eps_n: np.ndarray
    reached: np.ndarray
    within_limits: np.ndarray
    collision_free: np.ndarray
    inside_obstacle: np.ndarray
    pos_err: np.ndarray
    dir_err: np.ndarray
    q: np.ndarray | None
    obstacles: np.ndarray | None
    per_target_obstacles: bool
    region: np.ndarray
    info: dict

    def __len__(self) -> int:
        return int(self.reached.shape[0])

    def summary(self) -> dict:
        return summarize(self)

    def slices(self, heights: int = 4, bins: int = 20) -> dict:
        return slice_maps(self.position, self.reached, self.region, heights, bins)

    def to_json(self, heights: int = 4, bins: int = 20) -> dict:
        """JSON-serialisable summary, settings, timings and the slice maps (no per-target
        arrays)."""
        maps = self.slices(heights, bins)
        return {
            "design": list(self.design),
            "summary": self.summary(),
            "region": self.region.tolist(),
            "obstacles": None if self.obstacles is None else self.obstacles.tolist(),
            "per_target_obstacles": self.per_target_obstacles,
            "info": to_jsonable(self.info, nonfinite_as_none=True),
            "slices": to_jsonable(maps, nonfinite_as_none=True),
        }


def _stats(x: np.ndarray) -> dict:
    if x.size == 0:
        return {"mean": None, "median": None, "p95": None}
    x = np.asarray(x, np.float64)
    return {
        "mean": float(x.mean()),
        "median": float(np.median(x)),
        "p95": float(np.percentile(x, 95)),
    }


def summarize(r: Reachability) -> dict:
    """Reached share and count; statistics (mean, median, p95) of the final position error [m]
    and direction error (1 - n.n_ee) over all targets and over the reached ones; shares of all
    targets failing each criterion (not exclusive: a target may fail several)."""
    n = len(r)
    fail_p = r.pos_err > r.eps_p
    fail_n = r.dir_err > r.eps_n
    return {
        "targets": n,
        "reached": int(r.reached.sum()),
        "reached_share": float(r.reached.mean()),
        "pos_err_m": {"all": _stats(r.pos_err), "reached": _stats(r.pos_err[r.reached])},
        "dir_err": {"all": _stats(r.dir_err), "reached": _stats(r.dir_err[r.reached])},
        "failing_share": {
            "joint_limits": float((~r.within_limits).mean()),
            "collision": float((~r.collision_free).mean()),
            "position": float(fail_p.mean()),
            "orientation": float(fail_n.mean()),
            "inside_obstacle": float(r.inside_obstacle.mean()),
        },
    }


def slice_maps(
    position: np.ndarray, reached: np.ndarray, region: np.ndarray, heights: int = 4, bins: int = 20
) -> dict:
    """Targets binned into `heights` z bands and bins x bins cells in x, y over region [2,3] [m]:
    counts total, reached [heights, bins, bins] (index [z, x, y]), share = reached / total (NaN
    where a cell has no target), and the x, y, z bin edges [m]."""
    heights = check_int("heights", heights, 1, error=WorkspaceError)
    bins = check_int("bins", bins, 1, error=WorkspaceError)
    lo, hi = np.asarray(region, np.float64)
    edges = [np.linspace(lo[i], hi[i], n + 1) for i, n in enumerate((bins, bins, heights))]
    pos = np.asarray(position, np.float64)
    total, _ = np.histogramdd(pos, bins=edges)
    hit, _ = np.histogramdd(pos[np.asarray(reached, bool)], bins=edges)
    total = np.moveaxis(total, 2, 0).astype(np.int64)
    hit = np.moveaxis(hit, 2, 0).astype(np.int64)
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(total > 0, hit / np.maximum(total, 1), np.nan)
    return {
        "x_edges": edges[0],
        "y_edges": edges[1],
        "z_edges": edges[2],
        "total": total,
        "reached": hit,
        "share": share,
    }


# ------------------------------------------------------------------------------ the solver


@functools.lru_cache(maxsize=16)
def _chunk_program(config: IKConfig, devices: tuple, box_layout: str):
    """jit of one chunk: per-target keys fold_in(key, index) -> ik.solve, with the target axis
    sharded over a 1-D mesh of `devices` (chain, key, params and shared boxes replicated).
    box_layout: "none", "shared" or "per_target"."""
    mesh = Mesh(np.asarray(devices, dtype=object), (AXIS,))
    rep = NamedSharding(mesh, P())
    shard = NamedSharding(mesh, P(AXIS))
    box_sh = shard if box_layout == "per_target" else rep

    def run(chain, pos, dirs, index, key, boxes, params):
        keys = jax.vmap(jax.random.fold_in, in_axes=(None, 0))(key, index)
        return solve(chain, pos, dirs, keys, boxes, config, params)

    fn = jax.jit(
        run, in_shardings=(rep, shard, shard, shard, rep, box_sh, rep), out_shardings=shard
    )
    return fn, rep, shard, box_sh


def _f32(tree):
    def conv(x):
        x = np.asarray(x)
        return x.astype(np.float32) if x.dtype.kind == "f" else x

    return jax.tree.map(conv, tree)


def _memory(compiled) -> dict:
    try:
        m = compiled.memory_analysis()
        out = {
            "argument_bytes": int(m.argument_size_in_bytes),
            "output_bytes": int(m.output_size_in_bytes),
            "temp_bytes": int(m.temp_size_in_bytes),
        }
    except Exception:  # not every backend reports it
        return {}
    out["total_bytes"] = sum(out.values())
    return out


_COLLECTIVES = ("all-gather", "all-reduce", "all-to-all", "collective-permute", "reduce-scatter")


def _cross_device_ops(compiled) -> int | None:
    """Collective ops in the compiled chunk program (0: the devices never talk)."""
    try:
        text = compiled.as_text()
    except Exception:  # not every backend gives the HLO text
        return None
    return sum(text.count(f" {op}(") + text.count(f" {op}-start(") for op in _COLLECTIVES)


@dataclasses.dataclass
class _Stage:
    compiled: Any
    batch: int
    compile_s: float
    memory: dict
    cross_device_ops: int | None


def _prepare(fn, shardings, batch, chain_d, key_d, params_d, boxes_host, per_target) -> _Stage:
    rep, shard, box_sh = shardings
    z3 = jax.device_put(np.zeros((batch, 3), np.float32), shard)
    idx = jax.device_put(np.zeros(batch, np.int32), shard)
    if boxes_host is None:
        bx = None
    elif per_target:
        lo, hi, m = boxes_host
        bx = jax.device_put(Boxes(lo[:1].repeat(batch, 0), hi[:1].repeat(batch, 0),
                                  m[:1].repeat(batch, 0)), box_sh)  # fmt: skip
    else:
        bx = jax.device_put(Boxes(*boxes_host), box_sh)
    t0 = time.perf_counter()
    compiled = fn.lower(chain_d, z3, z3, idx, key_d, bx, params_d).compile()
    dt = time.perf_counter() - t0
    return _Stage(compiled, batch, dt, _memory(compiled), _cross_device_ops(compiled))


def _run_stage(stage, order, put, collect, bar) -> None:
    """Solve the targets `order` in chunks of stage.batch lanes (the last one padded with copies
    of its first target, masked on collection); one chunk in flight while the previous one is
    collected, so at most two chunks live on the devices."""
    pending = None
    B = stage.batch
    for start in range(0, len(order), B):
        idx = order[start : start + B]
        lanes = np.concatenate([idx, np.full(B - len(idx), idx[0], idx.dtype)])
        res = stage.compiled(*put(lanes))
        if pending is not None:
            collect(*pending)
            bar.update(len(pending[0]))
        pending = (idx, res)
    if pending is not None:
        collect(*pending)
        bar.update(len(pending[0]))


def _targets_from(targets, k_sample, region, direction, eps_p, eps_n):
    """-> pos [N,3], dirs [N,3] float32, eps_p, eps_n [N] float32, task boxes or None, region."""
    if isinstance(targets, Tasks):
        pos = np.asarray(targets.position, np.float32)
        dirs = np.asarray(targets.direction, np.float32)
        ep = np.asarray(targets.eps_p, np.float32)
        en = np.asarray(targets.eps_n, np.float32)
        lo, hi, m = (np.asarray(x) for x in (targets.box_lo, targets.box_hi, targets.box_mask))
        boxes = (lo, hi, m) if m.any() else None
    elif isinstance(targets, int | np.integer) and not isinstance(targets, bool):
        n = check_int("targets", targets, 1, error=WorkspaceError)
        pos, dirs = sample_targets(k_sample, n, region[0], region[1], direction)
        ep = np.full(n, eps_p, np.float32)
        en = np.full(n, eps_n, np.float32)
        boxes = None
    elif isinstance(targets, Sequence) and len(targets) == 2:
        pos = np.asarray(targets[0], np.float64)
        dirs = np.asarray(targets[1], np.float64)
        if pos.ndim != 2 or pos.shape[1] != 3 or len(pos) == 0:
            raise WorkspaceError(f"targets: positions must have shape [N,3], got {pos.shape}")
        if dirs.shape != pos.shape:
            raise WorkspaceError(f"targets: directions must have shape {pos.shape}, got "
                                 f"{dirs.shape}")  # fmt: skip
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(dirs))):
            raise WorkspaceError("targets: NaN or infinite value in positions or directions")
        norm = np.linalg.norm(dirs, axis=1)
        if np.any(norm < 1e-9):
            i = int(np.argmin(norm))
            raise WorkspaceError(f"targets: zero direction at index {i}: {dirs[i].tolist()}")
        pos, dirs = pos.astype(np.float32), (dirs / norm[:, None]).astype(np.float32)
        ep = np.full(len(pos), eps_p, np.float32)
        en = np.full(len(pos), eps_n, np.float32)
        boxes = None
    else:
        raise WorkspaceError(
            f"targets: give a count, Tasks, or (positions, directions), got {type(targets).__name__}"
        )
    return pos, dirs, ep, en, boxes


def _slice_region(pos: np.ndarray, region: np.ndarray | None) -> np.ndarray:
    if region is not None:
        return region
    space = np.stack([TASK_SPACE_LO, TASK_SPACE_HI])
    inside = np.all((pos >= space[0]) & (pos <= space[1]))
    if inside:
        return space
    lo, hi = pos.min(0).astype(np.float64), pos.max(0).astype(np.float64)
    return np.stack([np.minimum(lo, space[0]), np.maximum(hi, space[1])])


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
) -> Reachability:
    """Reachability of one design (Design or module names) over many targets.

    targets: a count N (positions uniform in `region` [2,3] [m], default the task space
    [-1,1] x [-1,1] x [0,1]; directions uniform on the sphere or the fixed `direction`), Tasks
    (their targets, tolerances and obstacles), or (positions [N,3] [m], directions [N,3]).
    obstacles: one shared scene added to every target (see `obstacle_boxes`); a target inside an
    obstacle is unreachable. key: PRNG key or int seed. Two IK stages as in ik.solve_two_stage:
    every target with ik_config (default 8 restarts), then the failures again with
    stage2_restarts / stage2_iterations (two_stage=False: stage 1 only). Target i always gets
    the IK starts of fold_in(stage key, i), so answers do not depend on chunk, padding, device
    count or which other targets run: the same key gives the same answers.

    Work runs in fixed-size chunks of `chunk` lanes (rounded up to a multiple of the device
    count; smaller when N is small), padded at the end and masked, so each stage compiles once.
    The chunk's target axis is sharded over `devices` (default: every local JAX device) with a
    1-D Mesh and NamedSharding(P("targets")); chain, key and shared obstacles are replicated.
    num_slots: joint slots S of the padded chain (default: exactly the design's joints).
    keep_q: keep the joint solutions (N_J floats per target on the host).

    Memory bound: device memory is per chunk only, at most two chunks in flight (one running,
    one being copied back): each needs about chunk * (restarts * (S + 4) + 40) * 4 bytes of
    arguments, results and IK state plus XLA's temporaries for the collision check, the bulk:
    about restarts * chunk * P * (16 + K) * 4 bytes (P = padded collision spheres, K = boxes;
    ~60 KiB per target with 8 restarts and P = 128), all independent of N; XLA's own figure is
    info["device_bytes_per_chunk"] (per device). Host memory is
    O(N): about 60 + 4 * S bytes per target (positions, directions, tolerances, errors,
    flags, q), plus 25 * K bytes per target when the obstacles differ per target.
    """
    t_start = time.perf_counter()
    chunk = check_int("chunk", chunk, 1, error=WorkspaceError)
    eps_p = _check_pos("eps_p", eps_p)
    eps_n = _check_pos("eps_n", eps_n)
    devs = _devices(devices)
    if direction is not None:
        if isinstance(targets, Tasks):
            raise WorkspaceError("direction: a fixed direction is only for sampled targets")
        direction = parse_direction(direction)
    if region is not None:
        if not isinstance(targets, int | np.integer):
            raise WorkspaceError("region: a sampling region is only for sampled targets")
        region = _parse_region(region)
    elif isinstance(targets, int | np.integer) and not isinstance(targets, bool):
        region = np.stack([TASK_SPACE_LO, TASK_SPACE_HI])
    extra = obstacle_boxes(obstacles)
    cfg = ik_config or IKConfig(restarts=8)
    if cfg.restarts < 1 or cfg.iterations < 1:
        raise WorkspaceError(
            f"ik_config: restarts and iterations must be >= 1, got {cfg.restarts}, {cfg.iterations}"
        )
    two_stage = two_stage and cfg.stage2_restarts > 0 and cfg.stage2_iterations > 0
    d = design if isinstance(design, Design) else library.design(design)
    key = _as_key(key)
    k_sample, k1, k2 = _stage_keys(key)

    t0 = time.perf_counter()
    pos, dirs, ep, en, task_boxes = _targets_from(targets, k_sample, region, direction, eps_p,
                                                  eps_n)  # fmt: skip
    sample_s = time.perf_counter() - t0
    N = len(pos)

    # obstacles: shared (replicated) when every target has the same scene, else per target
    per_target = False
    shared = extra
    if task_boxes is not None:
        lo, hi, m = task_boxes
        same = all(np.array_equal(x, x[:1].repeat(len(x), 0)) for x in (lo, hi, m))
        if same:
            shared = np.concatenate([np.stack([lo[0][m[0]], hi[0][m[0]]], 1), extra])
        else:
            per_target = True
            K = len(extra)
            lo = np.concatenate([lo, np.broadcast_to(extra[:, 0], (N, K, 3))], 1)
            hi = np.concatenate([hi, np.broadcast_to(extra[:, 1], (N, K, 3))], 1)
            m = np.concatenate([m, np.ones((N, K), bool)], 1)
            boxes_host = pad_box_arrays(
                lo.astype(np.float32), hi.astype(np.float32), m, box_bucket(m.shape[-1])
            )
    if not per_target:
        if len(shared):
            boxes_host = pad_box_arrays(
                shared[:, 0].astype(np.float32),
                shared[:, 1].astype(np.float32),
                np.ones(len(shared), bool),
                box_bucket(len(shared)),
            )
        else:
            boxes_host = None
    layout = "per_target" if per_target else ("none" if boxes_host is None else "shared")

    # the chain, replicated on the mesh
    if num_slots is None:  # one design: exactly its joints (less work, shorter compile)
        num_slots = max(1, d.num_joints)
    elif num_slots < d.num_joints:
        raise WorkspaceError(f"num_slots: {num_slots} < the design's {d.num_joints} joints")
    chain: Chain = _f32(trim_spheres([compile_chain(d, num_slots=num_slots)])[0])
    prm = ik_params or IKParams()
    prm = prm.replace(eps_p=float(ep.min()), eps_n=float(en.min()))
    prm = jax.tree.map(np.float32, prm)

    nd = len(devs)
    B = -(-chunk // nd) * nd
    B1 = min(B, -(-_pow2_at_least(N, 64) // nd) * nd)
    fn1, *shardings = _chunk_program(cfg, devs, layout)
    rep, shard, box_sh = shardings
    chain_d = jax.device_put(chain, rep)
    key1, key2 = jax.device_put(k1, rep), jax.device_put(k2, rep)
    prm_d = jax.device_put(prm, rep)
    shared_d = None
    if layout == "shared":
        shared_d = jax.device_put(Boxes(*boxes_host), box_sh)
    stage1 = _prepare(fn1, shardings, B1, chain_d, key1, prm_d, boxes_host, per_target)

    # host results
    S = chain.num_slots
    q = np.zeros((N, S), np.float32)
    pe = np.zeros(N, np.float32)
    de = np.zeros(N, np.float32)
    within = np.zeros(N, bool)
    free = np.zeros(N, bool)
    ok = np.zeros(N, bool)
    inside = np.zeros(N, bool)

    def put_for(key_d):
        def put(lanes):
            if layout == "per_target":
                lo, hi, m = boxes_host
                bx = jax.device_put(Boxes(lo[lanes], hi[lanes], m[lanes]), box_sh)
            else:
                bx = shared_d
            return (
                chain_d,
                jax.device_put(pos[lanes], shard),
                jax.device_put(dirs[lanes], shard),
                jax.device_put(lanes.astype(np.int32), shard),
                key_d,
                bx,
                prm_d,
            )

        return put

    def collect1(idx, res: IKResult):
        r = jax.device_get(res)
        k = len(idx)
        q[idx] = r.q[:k]
        pe[idx] = r.pos_err[:k]
        de[idx] = r.dir_err[:k]
        within[idx] = r.within_limits[:k]
        free[idx] = r.collision_free[:k]
        ok[idx] = r.reached[:k]
        if boxes_host is not None:
            lo, hi, m = boxes_host
            if per_target:
                inside[idx] = inside_boxes(pos[idx], lo[idx], hi[idx], m[idx])
            else:
                inside[idx] = inside_boxes(pos[idx], lo, hi, m)

    from tqdm.auto import tqdm

    t_run = time.perf_counter()
    with tqdm(total=N, desc="IK", unit="target", unit_scale=True, disable=not progress,
              file=sys.stderr, dynamic_ncols=True) as bar:  # fmt: skip
        _run_stage(stage1, np.arange(N, dtype=np.int64), put_for(key1), collect1, bar)
    run1_s = time.perf_counter() - t_run
    stage2 = None
    fail = np.flatnonzero(~ok & ~inside)
    run2_s = 0.0
    if two_stage and fail.size:
        cfg2 = dataclasses.replace(
            cfg, restarts=cfg.stage2_restarts, iterations=cfg.stage2_iterations
        )
        fn2, *sh2 = _chunk_program(cfg2, devs, layout)
        B2 = min(B, -(-_pow2_at_least(fail.size, max(1, cfg.stage2_min_batch)) // nd) * nd)
        stage2 = _prepare(fn2, sh2, B2, chain_d, key2, prm_d, boxes_host, per_target)
        sp, sn = float(prm.eps_p), float(prm.eps_n)

        def collect2(idx, res: IKResult):
            r = jax.device_get(res)
            k = len(idx)
            err1 = np.maximum(pe[idx] / sp, de[idx] / sn)
            err2 = np.maximum(r.pos_err[:k] / sp, r.dir_err[:k] / sn)
            sel = np.asarray(r.reached[:k]) | (err2 < err1)
            better = idx[sel]
            q[better] = r.q[:k][sel]
            pe[better] = r.pos_err[:k][sel]
            de[better] = r.dir_err[:k][sel]
            within[better] = r.within_limits[:k][sel]
            free[better] = r.collision_free[:k][sel]
            ok[better] = r.reached[:k][sel]

        t_run = time.perf_counter()
        with tqdm(total=fail.size, desc="IK stage 2", unit="target", unit_scale=True,
                  disable=not progress, file=sys.stderr, dynamic_ncols=True) as bar:  # fmt: skip
            _run_stage(stage2, fail, put_for(key2), collect2, bar)
        run2_s = time.perf_counter() - t_run

    reached = (pe <= ep) & (de <= en) & within & free & ~inside
    compile_s = stage1.compile_s + (stage2.compile_s if stage2 else 0.0)
    run_s = run1_s + run2_s
    mem = [stage1.memory] + ([stage2.memory] if stage2 else [])
    info = {
        "devices": [str(x) for x in devs],
        "num_devices": nd,
        "chunk": B,
        "chunk_stage1": stage1.batch,
        "chunk_stage2": stage2.batch if stage2 else None,
        "num_slots": S,
        "num_spheres": int(np.asarray(chain.sphere_radius).shape[-1]),
        "num_boxes": 0 if boxes_host is None else int(boxes_host[2].shape[-1]),
        "restarts": cfg.restarts,
        "iterations": cfg.iterations,
        "stage2_restarts": cfg.stage2_restarts if two_stage else 0,
        "stage2_iterations": cfg.stage2_iterations if two_stage else 0,
        "stage2_targets": int(fail.size) if two_stage else 0,
        "solver_eps_p": float(prm.eps_p),
        "solver_eps_n": float(prm.eps_n),
        "sample_s": sample_s,
        "compile_s": compile_s,
        "run_s": run_s,
        "stage1_s": run1_s,
        "stage2_s": run2_s,
        "total_s": time.perf_counter() - t_start,
        "targets_per_s": N / run_s if run_s > 0 else None,
        "device_bytes_per_chunk": max((m.get("total_bytes", 0) for m in mem), default=0) or None,
        "device_memory": {"stage1": stage1.memory, "stage2": stage2.memory if stage2 else None},
        "cross_device_ops": stage1.cross_device_ops,
        "host_bytes": int(
            sum(a.nbytes for a in (pos, dirs, ep, en, pe, de, within, free, ok, inside))
            + (N * d.num_joints * 4 if keep_q else 0)
            + (sum(a.nbytes for a in boxes_host) if per_target else 0)
        ),
    }
    return Reachability(
        design=tuple(d.names),
        position=pos,
        direction=dirs,
        eps_p=ep,
        eps_n=en,
        reached=reached,
        within_limits=within,
        collision_free=free,
        inside_obstacle=inside,
        pos_err=pe,
        dir_err=de,
        q=np.ascontiguousarray(q[:, : d.num_joints]) if keep_q else None,
        obstacles=None if per_target or not len(shared) else shared,
        per_target_obstacles=per_target,
        region=_slice_region(pos, region),
        info=info,
    )


# -------------------------------------------------------------------------------- pictures


def _slice_boxes(boxes: np.ndarray | None, z0: float, z1: float) -> list[tuple]:
    """(x0, y0, x1, y1) of the boxes that overlap the band z0 <= z < z1 with positive height."""
    if boxes is None:
        return []
    out = []
    for lo, hi in np.asarray(boxes).reshape(-1, 2, 3):
        if lo[2] < z1 and hi[2] > z0:
            out.append((float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])))
    return out


def plot_slices(
    maps: dict,
    path: str | Path,
    obstacles: np.ndarray | None = None,
    title: str = "",
    panels: Sequence[int] | None = None,
) -> Path:
    """Heat maps of the reached share in x, y, one panel per z band of `maps` (slice_maps; or
    the bands listed in `panels`), obstacles that intersect a band drawn as hatched squares, the
    base as a cross; saved as PNG with matplotlib (Agg). Raises ImportError without matplotlib."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import ListedColormap
    from matplotlib.figure import Figure
    from matplotlib.patches import Rectangle
    from matplotlib.ticker import MaxNLocator

    xe, ye, ze = (np.asarray(maps[k]) for k in ("x_edges", "y_edges", "z_edges"))
    share, total = np.asarray(maps["share"], np.float64), np.asarray(maps["total"])
    idx = list(range(len(ze) - 1)) if panels is None else list(panels)
    n = len(idx)
    cols = min(n, 4)
    rows = -(-n // cols)
    fig = Figure(figsize=(3.3 * cols + 0.8, 3.3 * rows + 0.5), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    cmap = ListedColormap(
        np.vstack([np.linspace([0.75, 0.1, 0.1, 1], [0.95, 0.85, 0.2, 1], 128),
                   np.linspace([0.95, 0.85, 0.2, 1], [0.1, 0.6, 0.25, 1], 128)])
    )  # fmt: skip
    cmap = cmap.with_extremes(bad=(0.88, 0.88, 0.88, 1.0))
    axes = fig.subplots(rows, cols, squeeze=False)
    im = None
    for a, k in enumerate(idx):
        ax = axes[a // cols][a % cols]
        im = ax.imshow(
            share[k].T, origin="lower", extent=(xe[0], xe[-1], ye[0], ye[-1]), vmin=0.0,
            vmax=1.0, cmap=cmap, interpolation="nearest", aspect="equal",
        )  # fmt: skip
        for x0, y0, x1, y1 in _slice_boxes(obstacles, ze[k], ze[k + 1]):
            ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, hatch="///",
                                   edgecolor="black", lw=1.0))  # fmt: skip
        ax.plot([0], [0], marker="+", color="black", ms=8, mew=1.5)
        ax.set_xlim(xe[0], xe[-1])
        ax.set_ylim(ye[0], ye[-1])
        cnt = int(total[k].sum())
        hit = int(np.nansum(share[k] * total[k]))
        pct = f"{100 * hit / cnt:.1f} %" if cnt else "-"
        ax.set_title(f"z {ze[k]:.2f}..{ze[k + 1]:.2f} m: {pct} of {cnt}", fontsize=9)
        ax.set_xlabel("x [m]", fontsize=8)
        ax.set_ylabel("y [m]", fontsize=8)
        ax.xaxis.set_major_locator(MaxNLocator(5))
        ax.yaxis.set_major_locator(MaxNLocator(5))
        ax.tick_params(labelsize=7)
    for a in range(n, rows * cols):
        axes[a // cols][a % cols].set_axis_off()
    if im is not None:
        cb = fig.colorbar(im, ax=axes.ravel().tolist(), shrink=0.85)
        cb.set_label("reached share (grey: no target)", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    path = Path(path)
    fig.savefig(path)
    return path


def write_report(r: Reachability, out: str | Path, heights: int = 4, bins: int = 20,
                 extra: dict | None = None) -> tuple[list[Path], str]:  # fmt: skip
    """Write summary.json (Reachability.to_json plus `extra`) and the slice pictures
    slices.png (all heights) and slice_<k>.png (one per height) to the folder `out`.
    Returns (paths written, note: why the pictures are missing, empty when they are not)."""
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise WorkspaceError(f"out: {out}: cannot create the folder ({e})") from None
    doc = r.to_json(heights, bins)
    if extra:
        doc = {**to_jsonable(extra, nonfinite_as_none=True), **doc}
    paths = [out / "summary.json"]
    paths[0].write_text(json.dumps(doc, indent=1) + "\n")
    maps = r.slices(heights, bins)
    name = " - ".join(r.design)
    if len(name) > 100:
        name = name[:97] + "..."
    s = r.summary()
    title = f"{name}\nreached {100 * s['reached_share']:.1f} % of {len(r)} targets"
    if r.per_target_obstacles:
        title += " (obstacles differ per target: not drawn)"
    try:
        paths.append(plot_slices(maps, out / "slices.png", r.obstacles, title))
        for k in range(heights):
            paths.append(plot_slices(maps, out / f"slice_{k}.png", r.obstacles, title, [k]))
    except ImportError as e:
        return paths, f"no pictures: matplotlib is missing ({e}); pip install matplotlib"
    return paths, ""


# --------------------------------------------------------------------------------- the CLI


def format_summary(r: Reachability, heights: int = 4) -> str:
    """Readable tables: reached share, errors, failure shares, reached share per height, and
    how the run went (devices, chunk, timings)."""
    s = r.summary()
    n = s["targets"]

    def pct(x):
        return f"{100 * x:.1f} %"

    def err_row(label, st, scale, fmt):
        a, h = st["all"], st["reached"]
        cells = [label]
        for part in (a, h):
            cells += [("-" if part[k] is None else fmt.format(scale * part[k]))
                      for k in ("mean", "median", "p95")]  # fmt: skip
        return tuple(cells)

    head = f"design: {' -> '.join(r.design)}\n"
    top = [
        ("targets", "reached", "share"),
        (str(n), str(s["reached"]), pct(s["reached_share"])),
    ]
    errs = [
        ("final error", "mean", "median", "p95", "mean (reached)", "median", "p95"),
        err_row("position [mm]", s["pos_err_m"], 1000.0, "{:.1f}"),
        err_row("direction (1 - n.n_ee)", s["dir_err"], 1.0, "{:.4f}"),
    ]
    f = s["failing_share"]
    fails = [
        ("failing (not exclusive)", "share of targets"),
        ("position > eps_p", pct(f["position"])),
        ("direction > eps_n", pct(f["orientation"])),
        ("joint limits", pct(f["joint_limits"])),
        ("collision", pct(f["collision"])),
        ("target inside an obstacle", pct(f["inside_obstacle"])),
    ]
    maps = r.slices(heights, 1)
    z = maps["z_edges"]
    bands = [("height z [m]", "targets", "reached share")]
    for k in range(len(z) - 1):
        t = int(maps["total"][k].sum())
        h = int(maps["reached"][k].sum())
        bands.append((f"{z[k]:.2f}..{z[k + 1]:.2f}", str(t), pct(h / t) if t else "-"))
    i = r.info
    tps = i["targets_per_s"]
    run = (
        f"{i['num_devices']} device(s) ({', '.join(sorted(set(i['devices'])))}), chunk "
        f"{i['chunk_stage1']} ({i['restarts']} restarts x {i['iterations']} iterations"
        + (f"; stage 2: {i['stage2_targets']} targets, {i['stage2_restarts']} x "
           f"{i['stage2_iterations']}" if i["stage2_targets"] else "")
        + f"); compile {i['compile_s']:.1f} s, IK {i['run_s']:.1f} s"
        + (f" = {tps:,.0f} targets/s" if tps else "")
    )  # fmt: skip
    mem = i["device_bytes_per_chunk"]
    if mem:
        run += f"; device memory per chunk ~{mem / 2**20:.1f} MiB"
    return "\n\n".join(
        [
            head + format_table(top),
            format_table(errs),
            format_table(fails),
            format_table(bands),
            run,
        ]
    )


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register `modarm evaluate` on an argparse subparsers object (func=cmd_evaluate)."""
    s = subparsers.add_parser(
        "evaluate",
        help="reachability of one design over many random targets (tables, JSON, slice maps)",
        description="Solve the IK of one design for many targets in fixed-size chunks sharded "
        "over every local JAX device; print the reached share, errors and failure reasons, and "
        "with --out write summary.json and z-slice heat maps of the reached share.",
    )
    s.add_argument("design", help='design JSON: {"modules": [names...]}')
    src = s.add_mutually_exclusive_group()
    src.add_argument("--targets", type=int, help="random targets to sample (default 10000)")
    src.add_argument("--tasks", help="evaluate the targets of this task JSON instead")
    obs = s.add_mutually_exclusive_group()
    obs.add_argument("--obstacles", help="obstacle scene: a task JSON (its shared obstacles) or "
                     "a JSON grid [8][8][4] / cube centres / {cubes, grid, boxes, edge}")  # fmt: skip
    obs.add_argument("--p-obstacle", type=float, metavar="P",
                     help="random scene: each 0.25 m cell occupied with probability P")  # fmt: skip
    s.add_argument("--direction", metavar="X,Y,Z",
                   help="fixed tool direction (default: uniform on the sphere)")  # fmt: skip
    s.add_argument("--region", metavar="X0,Y0,Z0,X1,Y1,Z1",
                   help="sampling box [m] (default: the task space -1,-1,0,1,1,1)")  # fmt: skip
    s.add_argument("--eps-p", type=float, default=0.1, help="position tolerance [m] (0.1)")
    s.add_argument("--eps-n", type=float, default=0.1, help="direction tolerance 1-n.n (0.1)")
    s.add_argument("--chunk", type=int, default=DEFAULT_CHUNK,
                   help=f"targets per device batch, all devices together ({DEFAULT_CHUNK})")  # fmt: skip
    s.add_argument("--restarts", type=int, default=8, help="IK starts per target (8)")
    s.add_argument("--iterations", type=int, default=96,
                   help="DLS iterations per start (96)")  # fmt: skip
    s.add_argument("--devices", type=int, help="use the first N local devices (default: all)")
    s.add_argument("--heights", type=int, default=4, help="z slices in the pictures (4)")
    s.add_argument("--bins", type=int, default=20, help="x, y bins per slice (20)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--out", help="folder for summary.json, slices.png and slice_<k>.png")
    s.add_argument("--no-progress", dest="progress", action="store_false",
                   help="no progress bar on stderr")  # fmt: skip
    s.set_defaults(func=cmd_evaluate)
    return s


def cmd_evaluate(args: argparse.Namespace) -> int:
    """`modarm evaluate`: validate every argument, run `workspace_map`, print, write --out."""
    from modarm_jax.library import default_library_path, load_design, load_library

    if args.targets is not None:
        check_int("--targets", args.targets, 1, error=WorkspaceError)
    check_int("--chunk", args.chunk, 1, error=WorkspaceError)
    check_int("--restarts", args.restarts, 1, error=WorkspaceError)
    check_int("--iterations", args.iterations, 1, error=WorkspaceError)
    check_int("--heights", args.heights, 1, error=WorkspaceError)
    check_int("--bins", args.bins, 1, error=WorkspaceError)
    if args.devices is not None:
        check_int("--devices", args.devices, 1, error=WorkspaceError)
    direction = parse_direction(args.direction, "--direction") if args.direction else None
    region = _parse_region(args.region, "--region") if args.region else None
    if args.tasks and (direction is not None or region is not None):
        raise WorkspaceError("--direction/--region: only for sampled targets, not with --tasks")
    eps_p = _check_pos("--eps-p", args.eps_p)
    eps_n = _check_pos("--eps-n", args.eps_n)
    if args.p_obstacle is not None and not 0.0 <= args.p_obstacle <= 1.0:
        raise WorkspaceError(
            f"--p-obstacle: must be a probability in [0, 1], got {args.p_obstacle}"
        )
    lib = load_library(getattr(args, "library", None) or default_library_path())
    design = load_design(args.design, lib)
    targets = load_tasks(args.tasks) if args.tasks else (args.targets or 10000)
    key = jax.random.PRNGKey(args.seed)
    if args.obstacles:
        obstacles = load_obstacles(args.obstacles)
    elif args.p_obstacle is not None:
        obstacles = random_obstacles(jax.random.fold_in(key, 7), args.p_obstacle)
    else:
        obstacles = None
    # stage 2 runs the same program (no second compile) with fresh starts on the failures
    cfg = IKConfig(
        restarts=args.restarts,
        iterations=args.iterations,
        stage2_restarts=args.restarts,
        stage2_iterations=args.iterations,
    )
    r = workspace_map(
        lib, design, targets, key, obstacles, chunk=args.chunk, progress=args.progress,
        devices=args.devices, region=region, direction=direction, eps_p=eps_p, eps_n=eps_n,
        ik_config=cfg, keep_q=False,
    )  # fmt: skip
    print(format_summary(r, args.heights))
    if not args.out:
        print("\n(give --out DIR to write summary.json and the slice pictures)")
        return 0
    extra = {
        "arguments": {k: v for k, v in sorted(vars(args).items()) if not callable(v)},
        "seed": args.seed,
        "source": args.tasks or "sampled",
        "direction": None if direction is None else direction.tolist(),
        "obstacles_from": args.obstacles or (
            f"p_obstacle={args.p_obstacle}" if args.p_obstacle is not None else None
        ),
    }  # fmt: skip
    paths, note = write_report(r, args.out, args.heights, args.bins, extra)
    if note:
        print(f"modarm: warning: {note}", file=sys.stderr)
    print(f"\nwrote {', '.join(p.name for p in paths)} to {args.out}")
    return 0
