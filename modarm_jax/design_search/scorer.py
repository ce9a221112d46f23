"""The batched scorer of a design search: a host-side cache of sum_i F per design (each
design scored once, within a budget), filled by the device scorer `reach.reach_batch` (many
designs x all tasks per call, batches padded to a few fixed sizes, so that each size compiles
once), with one PRNG key per call: fold_in(key, call)."""

from __future__ import annotations

import dataclasses
import weakref
from collections.abc import Iterable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from modarm_jax import program_cache
from modarm_jax.host import to_device
from modarm_jax.ik import Boxes, IKConfig, IKParams
from modarm_jax.kinematics import ModuleTables, module_tables
from modarm_jax.library import Library
from modarm_jax.objective import NMAX
from modarm_jax.reach import DesignScores, reach_batch, search_slots
from modarm_jax.tasks import Tasks, pad_tasks

__all__: list[str] = []


class ScoreEntry(NamedTuple):
    """What the scorer keeps of one design: sum_i F and the per-task results."""

    total: float
    reached: np.ndarray  # [T]
    pos_err: np.ndarray  # [T] [m]
    dir_err: np.ndarray  # [T]


@dataclasses.dataclass
class Scorer:
    """Host-side cache around reach_batch (names -> sum_i F); counts unique evaluations. The
    device arrays hold the tasks padded to task_bucket(num_tasks) (copies of task 0, results
    dropped), so searches with 1-8 tasks share one compiled program per batch size."""

    tables: ModuleTables
    num_tasks: int
    index: dict
    pos: jax.Array
    dirs: jax.Array
    boxes: Boxes
    payload: jax.Array  # [T] [kg]
    params: IKParams
    config: IKConfig
    key: jax.Array
    w_j: float
    w_m: float
    batch_sizes: tuple[int, ...]
    budget: int
    num_slots: int = NMAX  # joint slots of the solver (reach.search_slots)
    cache: dict = dataclasses.field(default_factory=dict)
    calls: int = 0
    bar: object = None
    keys: np.ndarray | None = None  # fold_in(key, i) for the current block of 64 calls

    def next_key(self) -> jax.Array | np.ndarray:
        """fold_in(key, calls), derived 64 at a time in one jitted call (an eager fold_in per
        scorer call cost ~1 ms of dispatch): raw uint32 key data for a raw key, a typed key
        of the same implementation for a typed one."""
        i = self.calls % _KEY_BLOCK
        if i == 0:
            start = np.int32(self.calls)
            block = program_cache.call("fold_in_block", fold_in_block, (self.key, start))
            self.keys = np.asarray(block)
        self.calls += 1
        assert self.keys is not None
        if jax.dtypes.issubdtype(self.key.dtype, jax.dtypes.prng_key):
            return jax.random.wrap_key_data(self.keys[i], impl=jax.random.key_impl(self.key))
        return self.keys[i]

    @property
    def remaining(self) -> int:
        """Designs the budget still allows."""
        return self.budget - len(self.cache)


_KEY_BLOCK = 64
_TABLES: dict[int, tuple[weakref.ref, ModuleTables]] = {}


def _library_tables(library: Library) -> ModuleTables:
    """module_tables(library), kept per Library object (~6 ms per search otherwise)."""
    hit = _TABLES.get(id(library))
    if hit is not None and hit[0]() is library:
        return hit[1]
    for k in [k for k, (ref, _) in _TABLES.items() if ref() is None]:
        del _TABLES[k]
    tables = module_tables(library)
    _TABLES[id(library)] = (weakref.ref(library), tables)
    return tables


@jax.jit
def fold_in_block(key: jax.Array, start: jax.Array) -> jax.Array:
    """key data of fold_in(key, start + i) for i < _KEY_BLOCK (raw [_KEY_BLOCK, 2] uint32)."""
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(start + jnp.arange(_KEY_BLOCK))
    if jax.dtypes.issubdtype(keys.dtype, jax.dtypes.prng_key):
        keys = jax.random.key_data(keys)
    return keys


def make_scorer(
    library: Library,
    tasks: Tasks,
    config: IKConfig,
    key: jax.Array,
    w_j: float,
    w_m: float,
    batch_sizes: tuple[int, ...],
    budget: int,
    max_modules: int = NMAX,
) -> Scorer:
    """A scorer of the library's designs of up to max_modules modules on the tasks (boxes
    already padded), with the strictest of the tasks' tolerances."""
    eps_p, eps_n = np.asarray(tasks.eps_p), np.asarray(tasks.eps_n)
    num_tasks, tasks = len(tasks), pad_tasks(tasks)
    tables = _library_tables(library)
    return Scorer(
        tables=tables,
        num_tasks=num_tasks,
        index={n: i for i, n in enumerate(library.names)},
        pos=to_device(tasks.position, np.float32),
        dirs=to_device(tasks.direction, np.float32),
        boxes=_task_boxes(tasks),
        payload=to_device(tasks.payload, np.float32),
        params=IKParams(eps_p=float(eps_p.min()), eps_n=float(eps_n.min())),
        config=config,
        key=key,
        w_j=float(w_j),
        w_m=float(w_m),
        batch_sizes=batch_sizes,
        budget=budget,
        num_slots=search_slots(tables, max_modules),
    )


def _task_boxes(tasks: Tasks) -> Boxes:
    """The tasks' obstacle boxes as float32 device arrays."""
    return Boxes(
        lo=to_device(tasks.box_lo, np.float32),
        hi=to_device(tasks.box_hi, np.float32),
        mask=to_device(tasks.box_mask, bool),
    )


def batch_plan(n: int, batch_sizes: tuple[int, ...]) -> list[int]:
    """How many designs each reach_batch call of n designs scores: full calls of the largest
    batch size, then the rest in calls of the size that pads it least (ties: fewer calls), so
    that a search of small batches only ever compiles the smallest size."""
    big = max(batch_sizes)
    plan = [big] * (n // big)
    rest = n - big * len(plan)
    if rest:
        b = min(sorted(batch_sizes, reverse=True), key=lambda b: -(-rest // b) * b)
        plan += [b] * (rest // b) + ([rest % b] if rest % b else [])
    return plan


def score_new(sc: Scorer, designs: Iterable[tuple[str, ...]]) -> int:
    """Score the designs not yet in the cache (up to the remaining budget); returns how many."""
    new = [d for d in dict.fromkeys(designs) if d not in sc.cache][: max(0, sc.remaining)]
    s = 0
    for n in batch_plan(len(new), sc.batch_sizes):
        score_batch(sc, new[s : s + n])
        s += n
    return len(new)


def score_batch(sc: Scorer, names: list[tuple[str, ...]]) -> None:
    """Score up to max(batch_sizes) new designs in one reach_batch call (padded to the next
    batch size with copies of the first) and cache them."""
    n = len(names)
    B = next(b for b in sorted(sc.batch_sizes) if b >= n)
    idx = np.full((B, NMAX), -1, np.int32)
    for i, d in enumerate(names):
        idx[i, : len(d)] = [sc.index[x] for x in d]
    idx[n:] = idx[0]
    key = sc.next_key()
    res = _reach_batch(sc, idx, key)
    out = jax.device_get((res.reached, res.pos_err, res.dir_err, res.score))
    reached, pos_err, dir_err, score = (np.asarray(x)[:, : sc.num_tasks] for x in out)
    for i, d in enumerate(names):
        sc.cache[d] = ScoreEntry(float(score[i].sum()), reached[i], pos_err[i], dir_err[i])
    if sc.bar is not None:
        sc.bar.update(n)


def _reach_batch(sc: Scorer, modules: np.ndarray, key) -> DesignScores:
    """reach_batch of the designs `modules` [B, NMAX] on the scorer's tasks, through
    program_cache (a later process loads the compiled program)."""
    config, num_slots = sc.config, sc.num_slots

    def run(tables, modules, pos, dirs, boxes, key, params, w_j, w_m, payload):
        return reach_batch(
            tables, modules, pos, dirs, boxes, key, config=config, params=params, w_j=w_j,
            w_m=w_m, num_slots=num_slots, payload=payload,
        )  # fmt: skip

    args = (sc.tables, modules, sc.pos, sc.dirs, sc.boxes, key, sc.params, sc.w_j, sc.w_m,
            sc.payload)  # fmt: skip
    return program_cache.call("reach_batch", run, args, static=(config, num_slots))


def ranked(sc: Scorer) -> list[tuple[tuple[str, ...], ScoreEntry]]:
    """The scored designs, best first (ties: shorter, then by name)."""
    return sorted(sc.cache.items(), key=lambda kv: (-kv[1].total, len(kv[0]), kv[0]))
