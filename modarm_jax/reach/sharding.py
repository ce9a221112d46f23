"""Chunked IK over JAX devices: which devices, the chunk program (ik.solve with the target axis
sharded over a 1-D mesh), its compilation and memory figures, and running a stage of targets
chunk by chunk with one chunk in flight."""

from __future__ import annotations

import dataclasses
import functools
import time
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from modarm_jax.errors import WorkspaceError
from modarm_jax.host import check_int, pow2_at_least
from modarm_jax.ik import Boxes, IKConfig, solve

__all__ = ["DEFAULT_CHUNK"]

DEFAULT_CHUNK = 4096  # targets per chunk (the device batch), over all devices together
AXIS = "targets"  # mesh axis the chunk's target axis is sharded over
_COLLECTIVES = ("all-gather", "all-reduce", "all-to-all", "collective-permute", "reduce-scatter")


def select_devices(devices) -> tuple:
    """The devices to shard over: None (every local device), a count N (the first N local
    devices) or a sequence of devices."""
    local = tuple(jax.local_devices())
    if devices is None:
        return local
    if isinstance(devices, int | np.integer) and not isinstance(devices, bool):
        n = check_int("devices", devices, 1, error=WorkspaceError)
        if n > len(local):
            raise WorkspaceError(f"devices: {n} requested, only {len(local)} local devices")
        return local[:n]
    try:
        out = tuple(devices)
    except TypeError:
        raise WorkspaceError(f"devices: expected a count or a list of JAX devices, got "
                             f"{devices!r}") from None  # fmt: skip
    if not out:
        raise WorkspaceError("devices: empty device list")
    bad = [d for d in out if not isinstance(d, jax.Device)]
    if bad:
        raise WorkspaceError(f"devices: expected JAX devices (jax.devices()), got {bad[0]!r}")
    return out


def stage_batch(n: int, floor: int, chunk_lanes: int, num_devices: int) -> int:
    """Lanes of a stage's chunk for n targets: the power of two >= n (at least floor) rounded up
    to a multiple of the device count, at most chunk_lanes (itself such a multiple)."""
    return min(chunk_lanes, -(-pow2_at_least(n, floor) // num_devices) * num_devices)


@functools.lru_cache(maxsize=16)
def chunk_program(config: IKConfig, devices: tuple, box_layout: str):
    """jit of one chunk: per-target keys fold_in(key, index) -> ik.solve (payloads [kg] per
    target), with the target axis sharded over a 1-D mesh of `devices` (chain, key, params and
    shared boxes replicated).
    box_layout: "none", "shared" or "per_target". Returns (fn, replicated sharding, target
    sharding, box sharding)."""
    mesh = Mesh(np.asarray(devices, dtype=object), (AXIS,))
    rep = NamedSharding(mesh, P())
    shard = NamedSharding(mesh, P(AXIS))
    box_sh = shard if box_layout == "per_target" else rep

    def run(chain, pos, dirs, index, key, boxes, params, payload):
        keys = jax.vmap(jax.random.fold_in, in_axes=(None, 0))(key, index)
        return solve(chain, pos, dirs, keys, boxes, config, params, payload)

    shardings = (rep, shard, shard, shard, rep, box_sh, rep, shard)
    fn = jax.jit(run, in_shardings=shardings, out_shardings=shard)
    return fn, rep, shard, box_sh


def float32_tree(tree):
    """Every floating leaf of a pytree as float32 numpy (other leaves as numpy)."""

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


def _cross_device_ops(compiled) -> int | None:
    """Collective ops in the compiled chunk program (0: the devices never talk)."""
    try:
        text = compiled.as_text()
    except Exception:  # not every backend gives the HLO text
        return None
    return sum(text.count(f" {op}(") + text.count(f" {op}-start(") for op in _COLLECTIVES)


@dataclasses.dataclass
class Placement:
    """What every chunk shares, on the devices: chain, stage keys, IK parameters and the shared
    boxes (None unless the layout is "shared"), with the shardings of the chunk program; and on
    the host the targets, their payloads [kg] and the boxes (lo, hi, mask) or None, per target
    when per_target."""

    shardings: tuple  # (replicated, target axis, boxes)
    chain: Any
    key1: Any
    key2: Any
    params: Any
    boxes: Any
    boxes_host: Any  # (lo, hi, mask) numpy or None
    per_target: bool
    pos: np.ndarray
    dirs: np.ndarray
    payload: np.ndarray

    def args(self, key, lanes: np.ndarray) -> tuple:
        """The chunk program's arguments for the targets `lanes` with the stage key `key`."""
        _, shard, box_sh = self.shardings
        if self.per_target:
            lo, hi, m = self.boxes_host
            bx = jax.device_put(Boxes(lo[lanes], hi[lanes], m[lanes]), box_sh)
        else:
            bx = self.boxes
        return (
            self.chain,
            jax.device_put(self.pos[lanes], shard),
            jax.device_put(self.dirs[lanes], shard),
            jax.device_put(lanes.astype(np.int32), shard),
            key,
            bx,
            self.params,
            jax.device_put(self.payload[lanes], shard),
        )


def place(shardings, chain, k1, k2, params, boxes_host, layout, pos, dirs, payload) -> Placement:
    """Replicate chain, stage keys, parameters and (layout "shared") the boxes on the mesh."""
    rep, _, box_sh = shardings
    chain_d = jax.device_put(chain, rep)
    key1, key2 = jax.device_put(k1, rep), jax.device_put(k2, rep)
    prm_d = jax.device_put(params, rep)
    shared_d = None
    if layout == "shared":
        shared_d = jax.device_put(Boxes(*boxes_host), box_sh)
    return Placement(shardings, chain_d, key1, key2, prm_d, shared_d, boxes_host,
                     layout == "per_target", pos, dirs, payload)  # fmt: skip


@dataclasses.dataclass
class Stage:
    """One compiled chunk program: its lanes per chunk, compile time [s], XLA's memory figures
    [bytes] and the count of collective ops in it."""

    compiled: Any
    batch: int
    compile_s: float
    memory: dict
    cross_device_ops: int | None


def prepare_stage(fn, shardings, batch: int, placement: Placement, key_d) -> Stage:
    """Compile `fn` (a chunk_program) for chunks of `batch` lanes."""
    _, shard, box_sh = shardings
    z3 = jax.device_put(np.zeros((batch, 3), np.float32), shard)
    idx = jax.device_put(np.zeros(batch, np.int32), shard)
    boxes_host = placement.boxes_host
    if boxes_host is None:
        bx = None
    elif placement.per_target:
        lo, hi, m = boxes_host
        bx = jax.device_put(Boxes(lo[:1].repeat(batch, 0), hi[:1].repeat(batch, 0),
                                  m[:1].repeat(batch, 0)), box_sh)  # fmt: skip
    else:
        bx = jax.device_put(Boxes(*boxes_host), box_sh)
    t0 = time.perf_counter()
    z1 = jax.device_put(np.zeros(batch, np.float32), shard)
    compiled = fn.lower(placement.chain, z3, z3, idx, key_d, bx, placement.params, z1).compile()
    dt = time.perf_counter() - t0
    return Stage(compiled, batch, dt, _memory(compiled), _cross_device_ops(compiled))


def run_stage(stage: Stage, order, put, collect, bar) -> None:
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
