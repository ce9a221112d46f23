"""Design search: exhaustive enumeration, random sampling, a genetic algorithm and a Q-guided beam
search over module sequences, all scoring candidates through the batched device scorer
`reach.reach_batch` (many designs x all tasks per call, batches padded to a few fixed sizes),
never scoring a design twice, and re-checking the best designs with the exact two-stage
`evaluate` for the reported result. Objective (paper): max_C sum_i F(C, T_i),
F = 10 * reach - W_J * N_J(C) - W_M * M(C).
"""

from __future__ import annotations

import dataclasses
import itertools
import sys
import time
import weakref
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from modarm_jax.errors import ModarmError
from modarm_jax.host import check_int, format_table
from modarm_jax.ik import Boxes, IKConfig, IKParams
from modarm_jax.kinematics import ModuleTables, module_tables
from modarm_jax.library import NMAX, Library, load_library
from modarm_jax.objective import REACH_REWARD, W_J, W_M
from modarm_jax.reach import Evaluation, evaluate, reach_batch
from modarm_jax.tasks import Tasks, inside_boxes, load_tasks, pad_boxes, tasks_occupancy

__all__ = [
    "mutate",
    "crossover",
    "module_sets",
    "lighter_neighbours",
    "METHODS",
    "DEFAULT_BUDGET",
    "SEARCH_IK",
    "FINAL_IK",
    "BATCH_SIZES",
    "GAConfig",
    "Candidate",
    "TaskFailure",
    "SearchResult",
    "TaskFeatures",
    "BeamResult",
    "search",
    "count_designs",
    "enumerate_designs",
    "random_design",
    "beam_search",
    "task_features",
    "network_q_fn",
    "report_markdown",
]

METHODS = ("ga", "exhaustive", "random", "ddqn")
DEFAULT_BUDGET = {"ga": 2000, "random": 2000, "exhaustive": 100_000, "ddqn": 500}
# Search-time scorer (single stage) and the final exact check (stage 2 equal to stage 1, so the
# two stages share one compilation).
SEARCH_IK = IKConfig(iterations=64, restarts=8, reseed_every=6)
FINAL_IK = IKConfig(iterations=64, restarts=8, stage2_restarts=8, stage2_iterations=64)
BATCH_SIZES = (64, 256, 1024)  # design batch buckets of the device scorer


@dataclasses.dataclass(frozen=True)
class GAConfig:
    """Genetic algorithm settings. population: designs per generation; elites: best designs
    copied unchanged; tournament: tournament size of the parent selection; crossover_rate:
    probability of a one-point crossover on the middle parts; mutation_rate: probability of one
    mutation (insert / delete / replace a module) per child; max_stall: stop after this many
    generations without a new (unscored) design; immigrants: share of a generation filled with
    fresh random designs when too few children are new (keeps the budget in use).
    shaping: selection only (the result is ranked by the true sum_i F): each unreached task adds
    shaping * exp(-pos_err / shaping_scale [m] - dir_err / 0.5), so that designs that get close
    to a target win tournaments over designs that are merely cheap (0 = pure sum_i F)."""

    population: int = 32
    elites: int = 2
    tournament: int = 3
    crossover_rate: float = 0.7
    mutation_rate: float = 0.6
    max_stall: int = 30
    immigrants: float = 0.25
    shaping: float = 4.0
    shaping_scale: float = 0.1


@dataclasses.dataclass(frozen=True)
class Candidate:
    """One evaluated design: names, score sum_i F (final evaluate), tasks reached, mass [kg],
    actuated joints, and the score the search-time scorer gave it."""

    names: tuple[str, ...]
    score: float
    num_reached: int
    mass: float
    num_joints: int
    search_score: float

    def to_json(self) -> dict:
        return {
            "modules": list(self.names),
            "score": self.score,
            "num_reached": self.num_reached,
            "mass": self.mass,
            "num_joints": self.num_joints,
            "search_score": self.search_score,
        }


@dataclasses.dataclass(frozen=True)
class TaskFailure:
    """Why task `task` is not reached. reason in {"out of reach", "blocked by obstacles",
    "orientation", "joint limits", "target inside an obstacle", "trade-off"}."""

    task: int
    reason: str
    detail: str


@dataclasses.dataclass(frozen=True)
class SearchResult:
    """Outcome of a search. Per-task arrays [T]: reached, pos_err [m], dir_err (1 - n.n_ee),
    within_limits, collision_free; q: per task the joint solution [N_J] [rad] (chain order =
    MJCF/URDF joint order) of the best design; target_pos, target_dir [T,3], eps_p [m], eps_n."""

    method: str
    design: tuple[str, ...]
    score: float
    mass: float
    num_joints: int
    reached: np.ndarray
    q: np.ndarray
    pos_err: np.ndarray
    dir_err: np.ndarray
    within_limits: np.ndarray
    collision_free: np.ndarray
    target_pos: np.ndarray
    target_dir: np.ndarray
    eps_p: np.ndarray
    eps_n: np.ndarray
    runners_up: tuple[Candidate, ...]
    failures: tuple[TaskFailure, ...]
    num_evaluated: int
    wall_time: float
    interrupted: bool = False
    budget: int = 0
    max_modules: int = NMAX
    seed: int | None = None
    notes: tuple[str, ...] = ()
    train_time: float = 0.0  # [s] ddqn: training the Q-network on the spot (not in wall_time)
    checkpoint: str | None = None  # ddqn: the run folder the Q-network came from

    @property
    def feasible(self) -> bool:
        """True when the best design reaches every task."""
        return bool(np.all(self.reached))

    @property
    def num_modules(self) -> int:
        return len(self.design)

    def __str__(self) -> str:
        return _format_result(self)

    def to_json(self) -> dict:
        fail = {f.task: f for f in self.failures}
        return {
            "method": self.method,
            "design": list(self.design),
            "score": self.score,
            "feasible": self.feasible,
            "num_modules": self.num_modules,
            "num_joints": self.num_joints,
            "mass": self.mass,
            "num_evaluated": self.num_evaluated,
            "wall_time": self.wall_time,
            "train_time": self.train_time,
            "checkpoint": self.checkpoint,
            "interrupted": self.interrupted,
            "budget": self.budget,
            "max_modules": self.max_modules,
            "seed": self.seed,
            "tasks": [
                {
                    "position": self.target_pos[t].tolist(),
                    "direction": self.target_dir[t].tolist(),
                    "eps_p": float(self.eps_p[t]),
                    "eps_n": float(self.eps_n[t]),
                    "reached": bool(self.reached[t]),
                    "q": np.asarray(self.q[t]).tolist(),
                    "pos_err": float(self.pos_err[t]),
                    "dir_err": float(self.dir_err[t]),
                    "within_limits": bool(self.within_limits[t]),
                    "collision_free": bool(self.collision_free[t]),
                    "failure": None
                    if t not in fail
                    else {"reason": fail[t].reason, "detail": fail[t].detail},
                }
                for t in range(len(self.reached))
            ],
            "runners_up": [c.to_json() for c in self.runners_up],
            "notes": list(self.notes),
        }


# ------------------------------------------------------------------------------ task helpers


def _take_tasks(tasks: Tasks, idx) -> Tasks:
    return jax.tree.map(lambda x: np.asarray(x)[np.asarray(idx)], tasks)


def _boxes(tasks: Tasks) -> Boxes:
    return Boxes(
        lo=jnp.asarray(tasks.box_lo, jnp.float32),
        hi=jnp.asarray(tasks.box_hi, jnp.float32),
        mask=jnp.asarray(tasks.box_mask),
    )


@struct.dataclass
class TaskFeatures:
    """What a Q-network sees of the tasks: task [T,6] (target position [m], unit direction)
    and occupancy [T,8,8,4] bool (grid cells overlapped by an obstacle box)."""

    task: jax.Array
    occupancy: jax.Array


def task_features(tasks: Tasks) -> TaskFeatures:
    """Task features of every task (occupancy grid cells over [-1,1]x[-1,1]x[0,1] m, 0.25 m)."""
    T = len(tasks)
    occ = tasks_occupancy(tasks)
    task = np.concatenate([np.asarray(tasks.position), np.asarray(tasks.direction)], -1)
    return TaskFeatures(
        task=jnp.asarray(task.reshape(T, 6), jnp.float32), occupancy=jnp.asarray(occ)
    )


# ------------------------------------------------------------------------------ design spaces


class _Sets(NamedTuple):
    bases: tuple[str, ...]
    middles: tuple[str, ...]
    ends: tuple[str, ...]
    nxt: dict[str, frozenset[str]] | None = None  # connector rules: name -> names that fit after


def module_sets(library: Library) -> _Sets:
    nxt = None
    if library.has_connector_rules:
        F, names = library.follow_matrix, library.names
        nxt = {a: frozenset(b for j, b in enumerate(names) if F[i, j]) for i, a in enumerate(names)}
    return _Sets(
        bases=tuple(m.name for m in library.modules if m.kind == "base"),
        middles=tuple(m.name for m in library.modules if m.kind != "base" and not m.end_effector),
        ends=tuple(m.name for m in library.modules if m.kind != "base" and m.end_effector),
        nxt=nxt,
    )


def _fits(s: _Sets, d: Sequence[str]) -> bool:
    """Every neighbouring pair of d fits by the connector rules (True without rules)."""
    return s.nxt is None or all(b in s.nxt[a] for a, b in itertools.pairwise(d))


def count_designs(library: Library, max_modules: int) -> int:
    """Number of valid complete designs with 2..max_modules modules (base, middles, end),
    respecting the library's connector rules."""
    s = module_sets(library)
    if (nxt := s.nxt) is not None:
        total, ways = 0, dict.fromkeys(s.bases, 1)  # ways: prefixes ending in each module
        for _ in range(max_modules - 1):
            total += sum(w for a, w in ways.items() for e in s.ends if e in nxt[a])
            step: dict[str, int] = {}
            for a, w in ways.items():
                for m in nxt[a].intersection(s.middles):
                    step[m] = step.get(m, 0) + w
            ways = step
        return total
    return len(s.bases) * len(s.ends) * sum(len(s.middles) ** k for k in range(max_modules - 1))


def _enumerate_fitting(s: _Sets, max_modules: int) -> Iterator[tuple[str, ...]]:
    """enumerate_designs under connector rules: the same order, pruned depth-first."""
    nxt = s.nxt
    assert nxt is not None

    def mids(prev: str, k: int) -> Iterator[tuple[str, ...]]:
        if k == 0:
            yield ()
            return
        for m in s.middles:
            if m in nxt[prev]:
                for rest in mids(m, k - 1):
                    yield (m, *rest)

    for k in range(max_modules - 1):
        for base in s.bases:
            for mid in mids(base, k):
                last = mid[-1] if mid else base
                for end in s.ends:
                    if end in nxt[last]:
                        yield (base, *mid, end)


def enumerate_designs(library: Library, max_modules: int) -> Iterator[tuple[str, ...]]:
    """Every valid complete design up to max_modules modules, shortest first (respecting the
    library's connector rules)."""
    s = module_sets(library)
    if s.nxt is not None:
        yield from _enumerate_fitting(s, max_modules)
        return
    for k in range(max_modules - 1):
        for base in s.bases:
            for mid in itertools.product(s.middles, repeat=k):
                for end in s.ends:
                    yield (base, *mid, end)


def random_design(rng: np.random.Generator, library: Library, max_modules: int) -> tuple[str, ...]:
    """A uniformly random valid design: length uniform in 2..max_modules, modules uniform.
    With connector rules: length uniform among the feasible ones, each module uniform among
    those that fit after the previous one and can still be completed."""
    return _random_design(rng, module_sets(library), max_modules)


def _random_fitting(rng, s: _Sets, max_modules: int) -> tuple[str, ...]:
    nxt = s.nxt
    assert nxt is not None
    ends, mids = frozenset(s.ends), frozenset(s.middles)
    # fin[j]: modules after which exactly j more middles and an end-effector can follow
    fin = [frozenset(a for a in (*s.bases, *s.middles) if nxt[a] & ends)]
    for _ in range(max_modules - 2):
        fin.append(frozenset(a for a in (*s.bases, *s.middles) if nxt[a] & mids & fin[-1]))
    ks = [k for k in range(max_modules - 1) if any(b in fin[k] for b in s.bases)]
    if not ks:
        raise ModarmError(
            f"the connector rules allow no complete design of up to {max_modules} modules"
        )
    k = ks[int(rng.integers(len(ks)))]
    bases = [b for b in s.bases if b in fin[k]]
    d = [bases[int(rng.integers(len(bases)))]]
    for j in range(k, 0, -1):
        cands = [m for m in s.middles if m in nxt[d[-1]] and m in fin[j - 1]]
        d.append(cands[int(rng.integers(len(cands)))])
    last = [e for e in s.ends if e in nxt[d[-1]]]
    d.append(last[int(rng.integers(len(last)))])
    return tuple(d)


def _random_design(rng, s: _Sets, max_modules: int) -> tuple[str, ...]:
    if s.nxt is not None:
        return _random_fitting(rng, s, max_modules)
    k = int(rng.integers(0, max_modules - 1)) if s.middles else 0
    mids = [s.middles[i] for i in rng.integers(0, max(1, len(s.middles)), size=k)]
    return (s.bases[rng.integers(len(s.bases))], *mids, s.ends[rng.integers(len(s.ends))])


# ------------------------------------------------------------------------------ batched scorer


class _Entry(NamedTuple):
    total: float
    reached: np.ndarray  # [T]
    pos_err: np.ndarray  # [T] [m]
    dir_err: np.ndarray  # [T]


@dataclasses.dataclass
class _Scorer:
    """Host-side cache around reach_batch (names -> sum_i F); counts unique evaluations."""

    tables: ModuleTables
    index: dict
    pos: jax.Array
    dirs: jax.Array
    boxes: Boxes
    params: IKParams
    config: IKConfig
    key: jax.Array
    w_j: float
    w_m: float
    batch_sizes: tuple[int, ...]
    budget: int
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
            self.keys = np.asarray(_fold_in_block(self.key, self.calls))
        self.calls += 1
        assert self.keys is not None
        if jax.dtypes.issubdtype(jnp.asarray(self.key).dtype, jax.dtypes.prng_key):
            return jax.random.wrap_key_data(self.keys[i], impl=jax.random.key_impl(self.key))
        return self.keys[i]

    @property
    def remaining(self) -> int:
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
def _fold_in_block(key: jax.Array, start: jax.Array) -> jax.Array:
    """key data of fold_in(key, start + i) for i < _KEY_BLOCK (raw [_KEY_BLOCK, 2] uint32)."""
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(start + jnp.arange(_KEY_BLOCK))
    if jax.dtypes.issubdtype(keys.dtype, jax.dtypes.prng_key):
        keys = jax.random.key_data(keys)
    return keys


def _score(sc: _Scorer, designs: Iterable[tuple[str, ...]]) -> int:
    """Score the designs not yet in the cache (up to the remaining budget); returns how many."""
    new = [d for d in dict.fromkeys(designs) if d not in sc.cache][: max(0, sc.remaining)]
    chunk = max(sc.batch_sizes)
    for s in range(0, len(new), chunk):
        _score_batch(sc, new[s : s + chunk])
    return len(new)


def _score_batch(sc: _Scorer, names: list[tuple[str, ...]]) -> None:
    n = len(names)
    B = next(b for b in sorted(sc.batch_sizes) if b >= n)
    idx = np.full((B, NMAX), -1, np.int32)
    for i, d in enumerate(names):
        idx[i, : len(d)] = [sc.index[x] for x in d]
    idx[n:] = idx[0]
    key = sc.next_key()
    res = reach_batch(
        sc.tables, idx, sc.pos, sc.dirs, sc.boxes, key,
        config=sc.config, params=sc.params, w_j=sc.w_j, w_m=sc.w_m,
    )  # fmt: skip
    out = jax.device_get((res.reached, res.pos_err, res.dir_err, res.score))
    reached, pos_err, dir_err, score = (np.asarray(x) for x in out)
    for i, d in enumerate(names):
        sc.cache[d] = _Entry(float(score[i].sum()), reached[i], pos_err[i], dir_err[i])
    if sc.bar is not None:
        sc.bar.update(n)


def _ranked(sc: _Scorer) -> list[tuple[tuple[str, ...], _Entry]]:
    return sorted(sc.cache.items(), key=lambda kv: (-kv[1].total, len(kv[0]), kv[0]))


# ------------------------------------------------------------------------------ drivers


def _run_exhaustive(sc: _Scorer, library: Library, max_modules: int, rng) -> None:
    chunk = max(sc.batch_sizes)
    it = enumerate_designs(library, max_modules)
    while sc.remaining > 0:
        batch = list(itertools.islice(it, min(chunk, sc.remaining)))
        if not batch:
            return
        _score(sc, batch)


def _run_random(sc: _Scorer, library: Library, max_modules: int, rng) -> None:
    s = module_sets(library)
    chunk = max(sc.batch_sizes)
    attempts = 0
    while sc.remaining > 0 and attempts < 50 * sc.budget + 1000:
        want = min(chunk, sc.remaining)
        batch: dict = {}
        while len(batch) < want and attempts < 50 * sc.budget + 1000:
            attempts += 1
            d = _random_design(rng, s, max_modules)
            if d not in sc.cache:
                batch[d] = None
        if not batch:
            return
        _score(sc, batch)


def _mutate_fitting(rng, d: tuple[str, ...], s: _Sets, max_modules: int) -> tuple[str, ...]:
    """mutate under connector rules: an op uniform among those with a fitting result, then a
    result uniform among that op's fitting ones (d itself when none fits)."""
    ok = s.nxt
    assert ok is not None
    n = len(d)
    ins, dele, repl = [], [], []
    if n < max_modules:
        for p in range(1, n):
            ins += [(*d[:p], m, *d[p:]) for m in s.middles if m in ok[d[p - 1]] and d[p] in ok[m]]
    for p in range(1, n - 1):
        if d[p + 1] in ok[d[p - 1]]:
            dele.append((*d[:p], *d[p + 1 :]))
    for p in range(n):
        pool = s.bases if p == 0 else s.ends if p == n - 1 else s.middles
        for x in pool:
            if x != d[p] and (p == 0 or x in ok[d[p - 1]]) and (p == n - 1 or d[p + 1] in ok[x]):
                repl.append((*d[:p], x, *d[p + 1 :]))
    live = [c for c in (ins, dele, repl) if c]
    if not live:
        return d
    pick = live[int(rng.integers(len(live)))]
    return pick[int(rng.integers(len(pick)))]


def mutate(rng, d: tuple[str, ...], s: _Sets, max_modules: int) -> tuple[str, ...]:
    if s.nxt is not None:
        return _mutate_fitting(rng, d, s, max_modules)
    base, mids, end = d[0], list(d[1:-1]), d[-1]
    ops = ["replace"]
    if s.middles and len(d) < max_modules:
        ops.append("insert")
    if mids:
        ops.append("delete")
    op = ops[rng.integers(len(ops))]
    if op == "insert":
        mids.insert(int(rng.integers(len(mids) + 1)), s.middles[rng.integers(len(s.middles))])
    elif op == "delete":
        del mids[int(rng.integers(len(mids)))]
    else:
        p = int(rng.integers(len(d)))
        if p == 0:
            base = s.bases[rng.integers(len(s.bases))]
        elif p == len(d) - 1:
            end = s.ends[rng.integers(len(s.ends))]
        else:
            mids[p - 1] = s.middles[rng.integers(len(s.middles))]
    return (base, *mids, end)


def crossover(
    rng, a: tuple[str, ...], b: tuple[str, ...], max_modules: int, s: _Sets | None = None
) -> tuple[str, ...]:
    """One-point crossover on the middle parts: a's base and middles up to a cut, then b's
    middles from a cut and b's end-effector (length capped at max_modules). With connector
    rules (s.nxt) the cut pair is uniform among those giving a fitting child (else a)."""
    ma, mb = a[1:-1], b[1:-1]
    if s is not None and s.nxt is not None:
        kids = [
            c
            for i in range(len(ma) + 1)
            for j in range(len(mb) + 1)
            if _fits(s, c := (a[0], *(ma[:i] + mb[j:])[: max_modules - 2], b[-1]))
        ]
        return kids[int(rng.integers(len(kids)))] if kids else a
    i = int(rng.integers(len(ma) + 1))
    j = int(rng.integers(len(mb) + 1))
    mids = (ma[:i] + mb[j:])[: max_modules - 2]
    return (a[0], *mids, b[-1])


def _run_ga(sc: _Scorer, library: Library, max_modules: int, rng, cfg: GAConfig, seeds=()) -> None:
    """The GA; `seeds` (already scored designs, best first) fill up to half of the first
    population, random designs the rest (keeps it diverse)."""
    s = module_sets(library)
    P = max(2, cfg.population)
    pop: list = [d for d in seeds if d in sc.cache][: P // 2]
    tries = 0
    while len(pop) < min(P, sc.remaining) and tries < 100 * P:
        tries += 1
        d = _random_design(rng, s, max_modules)
        if d not in pop:
            pop.append(d)
    _score(sc, pop)
    pop = [d for d in pop if d in sc.cache]

    def fit(d):
        e = sc.cache[d]
        bonus = np.exp(-e.pos_err / cfg.shaping_scale - e.dir_err / 0.5) * ~e.reached
        return e.total + cfg.shaping * float(bonus.sum())

    def tournament():
        k = rng.integers(0, len(pop), size=min(cfg.tournament, len(pop)))
        return max((pop[i] for i in k), key=fit)

    stall = 0
    while sc.remaining > 0 and stall < cfg.max_stall and pop:
        ranked = sorted(pop, key=lambda d: (-fit(d), len(d), d))
        elites = ranked[: cfg.elites]
        children: list = []
        for _ in range(10 * P):
            if len(children) >= P - len(elites):
                break
            a = tournament()
            c = (
                crossover(rng, a, tournament(), max_modules, s)
                if rng.random() < cfg.crossover_rate
                else a
            )
            if rng.random() < cfg.mutation_rate or c in sc.cache:
                c = mutate(rng, c, s, max_modules)
            children.append(c)
        n_new = _score(sc, children)
        want = int(np.ceil(cfg.immigrants * P))
        if n_new < want and sc.remaining > 0:  # converged: add fresh random designs
            imm: dict = {}
            for _ in range(50 * P):
                if len(imm) >= want - n_new:
                    break
                d = _random_design(rng, s, max_modules)
                if d not in sc.cache:
                    imm[d] = None
            n_new += _score(sc, imm)
            children += list(imm)
        stall = 0 if n_new else stall + 1
        children = [c for c in children if c in sc.cache]
        pop = elites + children
        if len(pop) < P:  # keep the population size with the next best designs
            extra = [d for d in ranked if d not in pop][: P - len(pop)]
            pop += extra


def lighter_neighbours(d: tuple[str, ...], s: _Sets, mass: dict) -> list[tuple[str, ...]]:
    """Designs one step lighter than d: one middle module deleted, or one module replaced by a
    lighter one of the same place (base, middle, end-effector), fitting the connector rules."""
    out = [(*d[:p], *d[p + 1 :]) for p in range(1, len(d) - 1)]
    for p in range(len(d)):
        pool = s.bases if p == 0 else s.ends if p == len(d) - 1 else s.middles
        out += [(*d[:p], x, *d[p + 1 :]) for x in pool if mass[x] < mass[d[p]]]
    return [c for c in dict.fromkeys(out) if _fits(s, c)]


def _run_lighten(sc: _Scorer, library: Library, starts: int = 3) -> None:
    """Local search from each of the `starts` best designs so far: score the lighter neighbours
    of the current design and move to the best of them while it beats the current one (a
    lighter design reaching as many tasks scores higher), until none does or the budget ends."""
    s = module_sets(library)
    mass = {m.name: m.mass for m in library.modules}
    for cur, _ in _ranked(sc)[:starts]:
        while sc.remaining > 0:
            nb = lighter_neighbours(cur, s, mass)
            _score(sc, nb)
            scored = [c for c in nb if c in sc.cache]
            if not scored:
                break
            best = max(scored, key=lambda c: (sc.cache[c].total, -len(c)))
            if sc.cache[best].total <= sc.cache[cur].total:
                break
            cur = best


# ------------------------------------------------------------------------------ Q-guided beam


class BeamResult(NamedTuple):
    """Complete designs found by the beam search: modules [C,Nmax] int32 (-1 padded), value [C]
    (the Q-value of the action that completed each design), best first."""

    modules: np.ndarray
    value: np.ndarray


QFn = Callable[[jax.Array, TaskFeatures], jax.Array]


def beam_search(
    q_fn: QFn,
    tables: ModuleTables,
    tasks: Tasks | TaskFeatures,
    beam_width: int = 8,
    max_modules: int = NMAX,
    max_candidates: int | None = None,
    follow: np.ndarray | None = None,
) -> BeamResult:
    """Q-guided beam search over partial designs.

    q_fn(partial_modules [B,Nmax] int32 (-1 padded), features: TaskFeatures) -> Q [B,M]: the
    value of appending each module (for several tasks, e.g. the mean Q over them). B is always
    beam_width (padded with copies), so a jitted q_fn compiles once. Each step expands every
    partial design in the beam by every valid module (base first, then non-bases; at the last
    slot only end-effectors); children ending in an end-effector are complete candidates, the
    best beam_width incomplete children (by Q) form the next beam. follow: optional [M,M] bool
    connector rules (Library.follow_matrix): after module i only modules j with follow[i, j].
    Returns up to max_candidates complete designs sorted by Q."""
    if beam_width < 1:
        raise ModarmError(f"beam_search: beam_width must be >= 1, got {beam_width}")
    feats = tasks if isinstance(tasks, TaskFeatures) else task_features(tasks)
    jitted = hasattr(q_fn, "lower")  # a jitted q_fn takes the numpy array as it is
    is_base = np.asarray(tables.is_base)
    is_end = np.asarray(tables.is_end_effector)
    M = is_base.shape[0]
    beam: list[tuple[tuple[int, ...], float]] = [((), 0.0)]
    done: dict[tuple[int, ...], float] = {}
    for depth in range(max_modules):
        if not beam:
            break
        part = np.full((beam_width, NMAX), -1, np.int32)
        for i, (d, _) in enumerate(beam):
            part[i, : len(d)] = d
        part[len(beam) :] = part[0]
        q = np.asarray(q_fn(part if jitted else jnp.asarray(part), feats), dtype=np.float64)
        if q.shape != (beam_width, M):
            raise ModarmError(
                f"beam_search: q_fn returned shape {q.shape}, expected {(beam_width, M)}"
            )
        kids = []
        for i, (d, _) in enumerate(beam):
            if depth == 0:
                mask = is_base
            elif depth == max_modules - 1:
                mask = ~is_base & is_end
            else:
                mask = ~is_base
            if follow is not None and depth > 0:
                mask = mask & np.asarray(follow, bool)[d[-1]]
            for a in np.flatnonzero(mask):
                child = (*d, int(a))
                if is_end[a]:
                    done[child] = max(done.get(child, -np.inf), float(q[i, a]))
                else:
                    kids.append((child, float(q[i, a])))
        kids.sort(key=lambda kv: (-kv[1], kv[0]))
        beam = kids[:beam_width]
    items = sorted(done.items(), key=lambda kv: (-kv[1], kv[0]))[:max_candidates]
    mods = np.full((len(items), NMAX), -1, np.int32)
    for i, (d, _) in enumerate(items):
        mods[i, : len(d)] = d
    return BeamResult(modules=mods, value=np.array([v for _, v in items]))


def network_q_fn(params, network=None) -> QFn:
    """q_fn for beam_search from trained QNetwork parameters: Q averaged over the tasks."""
    from modarm_jax.rl import network_from_params

    net = network_from_params(params) if network is None else network

    @jax.jit
    def q_fn(partial: jax.Array, feats: TaskFeatures) -> jax.Array:
        B, T = partial.shape[0], feats.task.shape[0]
        c = jnp.broadcast_to(partial[:, None, :], (B, T, partial.shape[-1]))
        t = jnp.broadcast_to(feats.task[None], (B, T, 6))
        o = jnp.broadcast_to(feats.occupancy[None], (B, T, *feats.occupancy.shape[1:]))
        return jnp.mean(net.apply(params, c, t, o), axis=1)

    return q_fn


def _run_ddqn(
    sc: _Scorer,
    library: Library,
    max_modules: int,
    feats,
    q_fn,
    beam_width: int,
    refine: float,
    rng: np.random.Generator,
    ga: GAConfig,
) -> None:
    """Score the greedy design (beam width 1) first, then the beam's designs in Q order; with
    refine > 0 the beam gets (1 - refine) of the budget, then a local search toward lighter
    designs from the best one (_run_lighten) and a GA started from the best designs
    (crossover, insert / delete / replace a module) spend the rest."""
    fol = library.follow_matrix if library.has_connector_rules else None
    beam_budget = max(1, int(round(sc.budget * (1.0 - refine))))
    greedy = beam_search(q_fn, sc.tables, feats, 1, max_modules, max_candidates=1, follow=fol)
    res = beam_search(
        q_fn, sc.tables, feats, beam_width, max_modules, max_candidates=beam_budget, follow=fol
    )
    rows = [*greedy.modules, *res.modules]
    names = [tuple(library.names[i] for i in row if i >= 0) for row in rows]
    _score(sc, names[:beam_budget])
    if refine > 0 and sc.remaining > 0:
        _run_lighten(sc, library)
    if refine > 0 and sc.remaining > 0:
        _run_ga(sc, library, max_modules, rng, ga, seeds=[d for d, _ in _ranked(sc)])


_Q_FNS: dict = {}  # (run folder, params mtime) -> q_fn, so repeated searches reuse the compile


def _checkpoint_q_fn(checkpoint, library: Library) -> QFn:
    from modarm_jax.rl import load_params

    params, ck = load_params(checkpoint, library)  # ModarmError if missing / other modules
    key = tuple(
        (str(f.resolve()), f.stat().st_mtime_ns)
        for f in (ck.path / "params.msgpack", ck.path / "checkpoint.msgpack")
        if f.exists()
    )
    if key not in _Q_FNS:
        _Q_FNS.clear()
        _Q_FNS[key] = network_q_fn(jax.tree.map(jnp.asarray, params))
    return _Q_FNS[key]


def _train_q_fn(tasks: Tasks, library: Library, train_preset: str, seed: int, progress) -> QFn:
    """Train a Q-network on the tasks (train_design into a temporary folder)."""
    import tempfile

    from modarm_jax.rl import load_params, preset, train_design

    config, hp = preset(train_preset)
    with tempfile.TemporaryDirectory(prefix="modarm_train_") as d:
        train_design(
            d, library, config, hp, seed=seed, resume=False, tasks=tasks,
            progress=bool(progress), checkpoint_every_s=float("inf"),
        )  # fmt: skip
        params, _ = load_params(d, library)
    return network_q_fn(jax.tree.map(jnp.asarray, params))


# ------------------------------------------------------------------------------ diagnosis


def _diagnose(
    library: Library,
    cands: list[tuple[str, ...]],
    tasks: Tasks,
    failed: list[int],
    sc: _Scorer,
    key: jax.Array,
    cfg: IKConfig,
    w_j: float,
    w_m: float,
) -> list[TaskFailure]:
    out: dict[int, TaskFailure] = {}
    inside = inside_boxes(tasks.position, tasks.box_lo, tasks.box_hi, tasks.box_mask)
    eps_p, eps_n = np.asarray(tasks.eps_p), np.asarray(tasks.eps_n)
    rest = []
    for t in failed:
        others = [d for d, e in sc.cache.items() if e.reached[t]]
        if inside[t]:
            out[t] = TaskFailure(
                t, "target inside an obstacle", "the target point lies in an obstacle box"
            )
        elif others:
            best = max(others, key=lambda d: sc.cache[d].total)
            out[t] = TaskFailure(
                t, "trade-off",
                f"reached by {len(others)} searched design(s) (e.g. {' -> '.join(best)}) that miss "
                "other tasks; no searched design reaches them all",
            )  # fmt: skip
        else:
            rest.append(t)
    if rest:
        sub = _take_tasks(tasks, rest)
        free = sub.replace(box_mask=np.zeros_like(np.asarray(sub.box_mask)))
        k1, k2 = jax.random.split(key)
        e_free = evaluate(
            library, cands, free, key=k1, ik_config=cfg, w_j=w_j, w_m=w_m, fixed_shapes=True
        )
        e_pos = evaluate(
            library, cands, free.replace(eps_n=np.full(len(rest), 2.0)), key=k2, ik_config=cfg,
            ik_params=IKParams(dir_weight=0.0), w_j=w_j, w_m=w_m, fixed_shapes=True,
        )  # fmt: skip
        for j, t in enumerate(rest):
            pe_ok = e_free.pos_err[:, j] <= eps_p[t]
            de_ok = e_free.dir_err[:, j] <= eps_n[t]
            closest = min(
                float(e_pos.pos_err[:, j].min()),
                float(min(e.pos_err[t] for e in sc.cache.values())) if sc.cache else np.inf,
            )
            if e_free.reached[:, j].any():
                d = cands[int(np.argmax(e_free.reached[:, j]))]
                out[t] = TaskFailure(
                    t, "blocked by obstacles",
                    f"{' -> '.join(d)} reaches it without the obstacles, no design with them",
                )  # fmt: skip
            elif (pe_ok & de_ok & ~e_free.within_limits[:, j]).any():
                out[t] = TaskFailure(t, "joint limits", "pose met only outside the joint limits")
            elif e_pos.reached[:, j].any():
                best_dir = float(e_free.dir_err[pe_ok, j].min()) if pe_ok.any() else float("nan")
                out[t] = TaskFailure(
                    t, "orientation",
                    f"position within eps_p, but no tool direction within eps_n={eps_n[t]:g} "
                    f"(best 1 - n.n_ee {best_dir:.3f} at the position)",
                )  # fmt: skip
            elif (e_pos.pos_err[:, j] <= eps_p[t]).any():
                out[t] = TaskFailure(
                    t, "joint limits", "position met only outside the joint limits"
                )
            else:
                out[t] = TaskFailure(
                    t, "out of reach",
                    f"closest approach {closest:.3f} m > eps_p {eps_p[t]:g} m, even without "
                    "obstacles and tool direction",
                )  # fmt: skip
    return [out[t] for t in sorted(out)]


# ------------------------------------------------------------------------------ search


def search(
    tasks: Tasks | str | Path,
    library: Library | str | Path | None = None,
    method: str = "ga",
    budget: int | None = None,
    key: jax.Array | int | None = None,
    top_k: int = 5,
    max_modules: int | None = None,
    w_j: float = W_J,
    w_m: float = W_M,
    ik_config: IKConfig = SEARCH_IK,
    final_config: IKConfig = FINAL_IK,
    batch_sizes: Sequence[int] = BATCH_SIZES,
    ga: GAConfig = GAConfig(),  # noqa: B008 (frozen)
    q_fn: QFn | None = None,
    beam_width: int = 16,
    refine: float = 0.5,
    progress: bool | None = None,
    checkpoint: str | Path | None = None,
    train_preset: str = "bundled",
) -> SearchResult:
    """Search the design that maximises sum_i F(C, T_i) over the tasks.

    tasks: Tasks or a task file; library: Library, folder, or None (bundled library).
    method: "exhaustive" (every valid design up to max_modules, refused with a ModarmError when
    that is more than the budget; max_modules None: the longest bound that fits), "random",
    "ga" (genetic algorithm, see GAConfig) or "ddqn" (Q-guided beam search, see beam_search:
    the greedy design, then the beam's designs in Q order, up to (1 - refine) of the budget, then
    a local search toward lighter designs from the best three and a GA seeded with the best
    designs for the rest; the Q-network is q_fn, or the one of
    `checkpoint` (a `modarm train` run folder, trained on the same module names), or with
    train_preset "bundled" (default) the library's own networks/ddqn_per (the bundled library
    ships one trained on random tasks), or else one trained first on these tasks with the
    `train_preset` preset, whose time is reported as train_time, apart from wall_time). budget: number of distinct designs the device scorer may
    evaluate (None: the method's DEFAULT_BUDGET). refine: share of a ddqn budget for the local
    search and the seeded GA (0: beam only). key: PRNG key or int seed. top_k: runners-up re-checked and
    reported. max_modules: longest design (2..15; None: 15). w_j [1/joint], w_m [1/kg]: cost
    weights. ik_config: the search-time IK; final_config: the two-stage IK of the final check.
    batch_sizes: design batch buckets of the scorer (each compiles once). progress: a tqdm bar
    on stderr (None: when the budget is at least 500). Ctrl-C returns the best design so far
    (interrupted=True).
    """
    t0 = time.perf_counter()
    if method not in METHODS:
        raise ModarmError(f"search: method must be one of {', '.join(METHODS)}, got {method!r}")
    if not isinstance(tasks, Tasks):
        tasks = load_tasks(tasks)
    if library is None:
        from modarm_jax.library import default_library_path

        library = default_library_path()
    if not isinstance(library, Library):
        library = load_library(library)
    budget = DEFAULT_BUDGET[method] if budget is None else check_int("search: budget", budget, 1)
    top_k = check_int("search: top_k", top_k, 0)
    batch_sizes = (
        tuple(check_int("search: batch_sizes", int(b), 1) for b in batch_sizes) or BATCH_SIZES
    )
    notes: list[str] = []
    if method == "exhaustive" and max_modules is None:
        fits = [n for n in range(2, NMAX + 1) if count_designs(library, n) <= budget]
        if not fits:
            raise ModarmError(
                f"search: exhaustive: even the {count_designs(library, 2)} designs of 2 modules "
                f"exceed the budget {budget}"
            )
        max_modules = fits[-1]
        notes.append(f"exhaustive bound max_modules={max_modules} (largest that fits the budget)")
    max_modules = (
        NMAX if max_modules is None else check_int("search: max_modules", max_modules, 2, NMAX)
    )
    if method == "exhaustive":
        n = count_designs(library, max_modules)
        if n > budget:
            raise ModarmError(
                f"search: exhaustive: {n} designs of up to {max_modules} modules exceed the budget "
                f"{budget}; lower max_modules or raise the budget"
            )
    if method != "ddqn" and checkpoint is not None:
        raise ModarmError(f"search: checkpoint is only for method 'ddqn', not {method!r}")
    if method == "ddqn":
        if q_fn is not None and checkpoint is not None:
            raise ModarmError("search: give q_fn or checkpoint, not both")
        beam_width = check_int("search: beam_width", beam_width, 1)
        if not (isinstance(refine, int | float) and 0.0 <= float(refine) < 1.0):
            raise ModarmError(f"search: refine must be a number in [0, 1), got {refine!r}")
        if q_fn is None and checkpoint is None:
            from modarm_jax.rl import PRESETS

            if train_preset not in PRESETS and train_preset != "bundled":
                raise ModarmError(
                    f"search: train_preset must be 'bundled' or one of {', '.join(PRESETS)}, "
                    f"got {train_preset!r}"
                )
    if isinstance(key, int | np.integer):
        seed: int | None = int(key)
        key = jax.random.PRNGKey(seed)
    elif key is None:
        seed, key = 0, jax.random.PRNGKey(0)
    else:
        seed = None
    k_search, k_final, k_diag, k_rng = jax.random.split(key, 4)
    rng = np.random.default_rng(np.asarray(jax.random.randint(k_rng, (2,), 0, 2**31 - 1)))
    train_time = 0.0
    bundled = Path(library.path) / "networks" / "ddqn_per"
    if method == "ddqn" and q_fn is None and checkpoint is None and train_preset == "bundled":
        if not (bundled / "config.json").exists():
            raise ModarmError(
                f"search: the library {library.path} has no networks/ddqn_per; give a "
                "checkpoint, or a train_preset to train one on these tasks"
            )
        checkpoint = bundled
    if method == "ddqn" and q_fn is None:
        if checkpoint is not None:
            q_fn = _checkpoint_q_fn(checkpoint, library)
            notes.append(f"Q-network of the run {checkpoint}")
        else:
            t_train = time.perf_counter()
            q_fn = _train_q_fn(tasks, library, train_preset, 0 if seed is None else seed, progress)
            train_time = time.perf_counter() - t_train
            t0 += train_time  # wall_time counts the search alone
            notes.append(
                f"Q-network trained on these tasks first ({train_preset} preset, "
                f"{train_time:.1f} s, not in the search time)"
            )

    ptasks = pad_boxes(tasks)
    eps_p, eps_n = np.asarray(tasks.eps_p), np.asarray(tasks.eps_n)
    if np.ptp(eps_p) > 0 or np.ptp(eps_n) > 0:
        notes.append("tasks have different tolerances: the search scorer uses the strictest")
    sc = _Scorer(
        tables=_library_tables(library),
        index={n: i for i, n in enumerate(library.names)},
        pos=jnp.asarray(ptasks.position, jnp.float32),
        dirs=jnp.asarray(ptasks.direction, jnp.float32),
        boxes=_boxes(ptasks),
        params=IKParams(eps_p=float(eps_p.min()), eps_n=float(eps_n.min())),
        config=ik_config,
        key=k_search,
        w_j=float(w_j),
        w_m=float(w_m),
        batch_sizes=batch_sizes,
        budget=budget,
    )
    show = budget >= 500 if progress is None else progress
    if show:
        from tqdm.auto import tqdm

        total = count_designs(library, max_modules) if method == "exhaustive" else budget
        sc.bar = tqdm(
            total=total, desc=f"search {method}", unit="design", file=sys.stderr, leave=False
        )
    interrupted = False
    try:
        if method == "exhaustive":
            _run_exhaustive(sc, library, max_modules, rng)
        elif method == "random":
            _run_random(sc, library, max_modules, rng)
        elif method == "ga":
            _run_ga(sc, library, max_modules, rng, ga)
        else:
            _run_ddqn(
                sc, library, max_modules, task_features(tasks), q_fn, beam_width, refine, rng, ga
            )
    except KeyboardInterrupt:
        interrupted = True
        if not sc.cache:
            raise
        notes.append("interrupted (Ctrl-C): best design found so far")
    finally:
        if sc.bar is not None:
            sc.bar.close()
    if not sc.cache:
        raise ModarmError(f"search: {method} evaluated no design")

    ranked = _ranked(sc)
    cands = [d for d, _ in ranked[: top_k + 1]]
    ev = evaluate(
        library, cands, ptasks, key=k_final, ik_config=final_config, w_j=w_j, w_m=w_m,
        fixed_shapes=True,
    )  # fmt: skip
    order = sorted(
        range(len(cands)),
        key=lambda i: (-ev.total_score[i], -sc.cache[cands[i]].total, len(cands[i]), cands[i]),
    )
    b = order[0]
    best = ev.designs[b]
    failed = [int(t) for t in np.flatnonzero(~ev.reached[b])]
    failures = []
    if failed:  # diagnose with the top designs plus the closest design of each failed task
        closest = [min(sc.cache, key=lambda d: (sc.cache[d].pos_err[t], d)) for t in failed]  # noqa: B023
        diag = list(dict.fromkeys(cands + closest))
        failures = _diagnose(library, diag, ptasks, failed, sc, k_diag, final_config, w_j, w_m)
    return SearchResult(
        method=method,
        design=best.names,
        score=float(ev.total_score[b]),
        mass=best.mass,
        num_joints=best.num_joints,
        reached=ev.reached[b].copy(),
        q=np.stack([ev.joint_solution(b, t) for t in range(len(tasks))]),
        pos_err=ev.pos_err[b].copy(),
        dir_err=ev.dir_err[b].copy(),
        within_limits=ev.within_limits[b].copy(),
        collision_free=ev.collision_free[b].copy(),
        target_pos=np.asarray(tasks.position, dtype=np.float64),
        target_dir=np.asarray(tasks.direction, dtype=np.float64),
        eps_p=eps_p.astype(np.float64),
        eps_n=eps_n.astype(np.float64),
        runners_up=tuple(_candidate(ev, i, sc.cache[cands[i]].total) for i in order[1:]),
        failures=tuple(failures),
        num_evaluated=len(sc.cache),
        wall_time=time.perf_counter() - t0,
        interrupted=interrupted,
        budget=budget,
        max_modules=max_modules,
        seed=seed,
        notes=tuple(notes),
        train_time=train_time,
        checkpoint=None if checkpoint is None else str(checkpoint),
    )


def _candidate(ev: Evaluation, i: int, search_score: float) -> Candidate:
    d = ev.designs[i]
    return Candidate(
        names=d.names,
        score=float(ev.total_score[i]),
        num_reached=int(ev.reached[i].sum()),
        mass=d.mass,
        num_joints=d.num_joints,
        search_score=search_score,
    )


# ------------------------------------------------------------------------------ formatting


def _task_rows(r: SearchResult) -> list[tuple]:
    fail = {f.task: f for f in r.failures}
    rows = [
        (
            "task",
            "target [m]",
            "direction",
            "reached",
            "pos err [mm]",
            "dir err",
            "q [deg]",
            "reason",
        )
    ]
    for t in range(len(r.reached)):
        rows.append(
            (
                str(t),
                "(" + ", ".join(f"{x:+.3f}" for x in r.target_pos[t]) + ")",
                "(" + ", ".join(f"{x:+.2f}" for x in r.target_dir[t]) + ")",
                "yes" if r.reached[t] else "NO",
                f"{1000 * r.pos_err[t]:.1f}",
                f"{r.dir_err[t]:.4f}",
                " ".join(f"{x:+.0f}" for x in np.degrees(r.q[t])),
                f"{fail[t].reason}: {fail[t].detail}" if t in fail else "",
            )
        )
    return rows


def _runner_rows(r: SearchResult) -> list[tuple]:
    rows = [("rank", "score", "reached", "modules", "joints", "mass [kg]", "design")]
    everyone = [Candidate(r.design, r.score, int(r.reached.sum()), r.mass, r.num_joints, np.nan)]
    for i, c in enumerate(everyone + list(r.runners_up)):
        rows.append(
            (str(i + 1), f"{c.score:.3f}", f"{c.num_reached}/{len(r.reached)}", str(len(c.names)),
             str(c.num_joints), f"{c.mass:.3f}", " -> ".join(c.names))
        )  # fmt: skip
    return rows


def _summary(r: SearchResult) -> str:
    flag = " (INTERRUPTED: best so far)" if r.interrupted else ""
    return (
        f"method {r.method}: {r.num_evaluated} designs evaluated in {r.wall_time:.1f} s{flag}"
        + (f" (+ {r.train_time:.1f} s training the Q-network)" if r.train_time else "")
        + "\n"
        f"best design: {' -> '.join(r.design)}\n"
        f"modules {r.num_modules}, actuated joints {r.num_joints}, mass {r.mass:.3f} kg\n"
        f"score sum_i F(C,T_i) = {r.score:.3f}; reached {int(r.reached.sum())}/{len(r.reached)} "
        f"tasks; feasible: {'yes' if r.feasible else 'NO'}"
    )


def _format_result(r: SearchResult) -> str:
    parts = [_summary(r), format_table(_task_rows(r))]
    if r.runners_up:
        parts.append("top designs (final two-stage check):\n" + format_table(_runner_rows(r)))
    parts += list(r.notes)
    return "\n\n".join(parts)


def report_markdown(r: SearchResult, how: str = "") -> str:
    """A Markdown report: summary, per-task rows, runners-up and how the result was obtained."""
    fj = r.to_json()
    lines = [
        "# Design search report",
        "",
        "```",
        _summary(r),
        "```",
        "",
        "## Tasks",
        "",
        format_table(_task_rows(r), md=True),
        "",
        "## Top designs",
        "",
        format_table(_runner_rows(r), md=True),
        "",
        "## How it was obtained",
        "",
        f"- method `{r.method}`, budget {r.budget} designs, max_modules {r.max_modules}, "
        f"seed {fj['seed']}; {r.num_evaluated} distinct designs scored by the batched device "
        "IK (`reach_batch`), the best "
        f"{len(r.runners_up) + 1} re-checked by the two-stage `evaluate` (reported numbers).",
        f"- objective: max sum_i F(C, T_i), F = {REACH_REWARD:g} * reach - {W_J:g} * N_J - {W_M:g} * M [kg] "
        "(reach: position within eps_p, 1 - n.n_ee within eps_n, joint limits, no collision).",
        "- q is in the joint order of `arm.urdf` / `arm.xml` (chain order).",
    ]
    lines += [f"- {n}" for n in r.notes]
    if how:
        lines.append(f"- {how}")
    return "\n".join(lines) + "\n"
