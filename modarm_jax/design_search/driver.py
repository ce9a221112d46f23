"""Design search: exhaustive enumeration, random sampling, a genetic algorithm and a Q-guided beam
search over module sequences, all scoring candidates through the batched device scorer
`reach.reach_batch` (many designs x all tasks per call, batches padded to a few fixed sizes),
never scoring a design twice, and re-checking the best designs with the exact two-stage
`evaluate` for the reported result. Objective (paper): max_C sum_i F(C, T_i),
F = 10 * reach - W_J * N_J(C) - W_M * M(C).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from modarm_jax import program_cache
from modarm_jax.design_search.beam import QFn, task_features
from modarm_jax.design_search.diagnosis import diagnose
from modarm_jax.design_search.methods import (
    GAConfig,
    check_ga,
    run_exhaustive,
    run_ga,
    run_random,
)
from modarm_jax.design_search.qnet import QSource, resolve_q_fn, run_ddqn
from modarm_jax.design_search.result import Candidate, SearchResult, TaskFailure
from modarm_jax.design_search.scorer import Scorer, make_scorer, ranked
from modarm_jax.design_search.space import count_designs
from modarm_jax.errors import LibraryError, ModarmError, TaskError
from modarm_jax.host import as_path, check_int, check_memory, pow2_at_least
from modarm_jax.ik import IKConfig, with_constraints
from modarm_jax.library import Library, load_library
from modarm_jax.objective import NMAX, W_J, W_M
from modarm_jax.reach import DEFAULT_CHUNK, Evaluation, evaluate
from modarm_jax.reach.evaluation import check_config, check_solver_memory, check_weights
from modarm_jax.tasks import Tasks, load_tasks, pad_boxes, task_bucket

__all__ = [
    "METHODS",
    "DEFAULT_BUDGET",
    "SEARCH_IK",
    "FINAL_IK",
    "BATCH_SIZES",
    "TOP_K",
    "check_lanes",
    "search",
]

METHODS = ("ga", "exhaustive", "random", "ddqn")
DEFAULT_BUDGET = {"ga": 2000, "random": 2000, "exhaustive": 100_000, "ddqn": 500}
# Search-time scorer (single stage; only `reached` and the errors of the near misses count, so
# the self-collision check skips the starts that miss the tolerances) and the final exact check
# (stage 2 equal to stage 1, so the two stages share one compilation; every failed design-task
# pair gets the same 8 second-stage starts whatever else failed: the search ranks designs by it,
# stage2_fill=False). Neither restarts physically infeasible solutions mid-solve
# (IKConfig.physical_reseeds): with eight starts per target, in the scorer it cost 33-44% per
# call and reached no more design-task pairs.
SEARCH_IK = IKConfig(
    iterations=64, restarts=8, reseed_every=6, self_check_misses=False, physical_reseeds=0
)
FINAL_IK = IKConfig(
    iterations=64,
    restarts=8,
    stage2_restarts=8,
    stage2_iterations=64,
    stage2_fill=False,
    physical_reseeds=0,
)
# design batch sizes of the device scorer, each one compiled program: the GA and the ddqn
# search score at most a few dozen new designs at a time (64), exhaustive and random search
# score many (1024); a batch between them runs as several calls of 64 (scorer.batch_plan)
BATCH_SIZES = (64, 1024)
TOP_K = 5  # runners-up the final check re-checks and reports
CHECK_MIN_LANES = 64  # smallest lane batch of the final check and the failure diagnosis


def check_lanes(num_tasks: int, num_designs: int = TOP_K + 1) -> int:
    """Lanes per batch (evaluate's chunk) of the final check and the failure diagnosis: the
    final check's designs (the top_k + 1 best) on task_bucket(num_tasks) tasks, rounded up to a
    power of two (at least CHECK_MIN_LANES, at most reach.DEFAULT_CHUNK). The final check runs
    in one batch, the diagnosis in batches of it: one program per task bucket, and a search on
    a few tasks does not solve evaluate's 256 lanes (each check ~3x faster at 64 lanes)."""
    n = num_designs * task_bucket(num_tasks)
    return min(DEFAULT_CHUNK, pow2_at_least(n, CHECK_MIN_LANES))


def search(
    tasks: Tasks | str | Path,
    library: Library | str | Path | None = None,
    method: str = "ga",
    budget: int | None = None,
    key: jax.Array | int | None = None,
    top_k: int = TOP_K,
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
    constraints: str | None = None,
) -> SearchResult:
    """Search the design that maximises sum_i F(C, T_i) over the tasks.

    tasks: Tasks or a task file; library: Library, folder, or None (bundled library). method:
    "exhaustive" (every valid design up to max_modules, refused with a ModarmError when that is more
    than the budget; max_modules None: the longest bound that fits), "random", "ga" (genetic
    algorithm, see GAConfig) or "ddqn" (Q-guided beam search, see beam_search: the greedy design,
    then the beam's designs in Q order, up to (1 - refine) of the budget, then a local search toward
    lighter designs from the best three and a GA seeded with the best designs for the rest; the
    Q-network is q_fn, or the one of `checkpoint` (a `modarm train` run folder, trained on the same
    module names), or with train_preset "bundled" (default) the library's own networks/ddqn_per (the
    bundled library ships one trained on random tasks), or else one trained first on these tasks
    with the `train_preset` preset, whose time is reported as train_time, apart from wall_time).
    budget: number of distinct designs the device scorer may evaluate (None: the method's
    DEFAULT_BUDGET). refine: share of a ddqn budget for the local search and the seeded GA (0: beam
    only). key: PRNG key or int seed. top_k: runners-up re-checked and reported. max_modules:
    longest design (2..15; None: 15). w_j [1/joint], w_m [1/kg]: cost weights. ik_config: the
    search-time IK; final_config: the two-stage IK of the final check. batch_sizes: design batch
    buckets of the scorer (each compiles once). progress: a tqdm bar on stderr (None: when the
    budget is at least 500). constraints: "physical" (the default configs': no self-collision,
    static joint torques with the tasks' payloads within the efforts) or "paper" (the paper's
    acceptance, for its Table 5 protocol); None: as ik_config and final_config say. Ctrl-C
    returns the best design so far (interrupted=True).
    """
    t0 = time.perf_counter()
    ik_config = with_constraints(check_config(ik_config, "search: ik_config"), constraints)
    final_config = with_constraints(check_config(final_config, "search: final_config"), constraints)
    w_j, w_m = check_weights(w_j, w_m)
    check_ga(ga)
    notes: list[str] = []
    a = _checked_args(
        tasks, library, method, budget, top_k, max_modules, batch_sizes, q_fn, checkpoint,
        beam_width, refine, train_preset, notes,
    )  # fmt: skip
    # the scorer solves a design batch on every (padded) task at once
    lanes = max(a.batch_sizes) * task_bucket(len(a.tasks))
    check_solver_memory("search: ik_config", lanes, ik_config)
    seed, (k_search, k_final, k_diag), rng = _keys(key)
    qs = resolve_q_fn(method, q_fn, checkpoint, train_preset, a.tasks, a.library, seed, progress)
    t0 += qs.train_time  # wall_time counts the search alone
    notes += [qs.note] if qs.note else []
    sc, ptasks = _set_up_scorer(a, ik_config, k_search, w_j, w_m, notes)
    interrupted = _run_method(sc, method, a, progress, rng, ga, qs.q_fn, refine, notes)
    final = _final_check(sc, a, ptasks, k_final, k_diag, final_config, w_j, w_m)
    return _result(method, a, final, sc, t0, interrupted, seed, notes, qs)


# ------------------------------------------------------------------------------ argument checks


class _Args(NamedTuple):
    """search's arguments, checked: tasks and library loaded, the bounds as ints."""

    tasks: Tasks
    library: Library
    budget: int
    top_k: int
    max_modules: int
    batch_sizes: tuple[int, ...]
    beam_width: int


def _checked_args(
    tasks, library, method, budget, top_k, max_modules, batch_sizes, q_fn, checkpoint,
    beam_width, refine, train_preset, notes: list[str],
) -> _Args:  # fmt: skip
    """search's arguments checked in order (ModarmError naming the first bad one), with the
    tasks and the library loaded; notes gets the exhaustive bound when it was chosen."""
    if method not in METHODS:
        raise ModarmError(f"search: method must be one of {', '.join(METHODS)}, got {method!r}")
    if not isinstance(tasks, Tasks):
        tasks = load_tasks(as_path("search: tasks", tasks, TaskError))
    if library is None:
        from modarm_jax.library import default_library_path

        library = default_library_path()
    if not isinstance(library, Library):
        library = load_library(as_path("search: library", library, LibraryError))
    budget = DEFAULT_BUDGET[method] if budget is None else check_int("search: budget", budget, 1)
    per_design = 1024 + 24 * len(tasks)  # a scored design: its modules and per-task answers
    check_memory("search: budget", budget * per_design, f"scoring {budget:,} designs")
    top_k = check_int("search: top_k", top_k, 0)
    if not isinstance(batch_sizes, Sequence) or isinstance(batch_sizes, str):
        raise ModarmError(f"search: batch_sizes: expected a list of integers >= 1, got "
                          f"{batch_sizes!r}")  # fmt: skip
    batch_sizes = (
        tuple(check_int(f"search: batch_sizes[{i}]", b, 1) for i, b in enumerate(batch_sizes))
        or BATCH_SIZES
    )
    max_modules = _checked_max_modules(library, method, max_modules, budget, notes)
    if method != "ddqn" and checkpoint is not None:
        raise ModarmError(f"search: checkpoint is only for method 'ddqn', not {method!r}")
    if method == "ddqn":
        beam_width = _checked_ddqn_args(q_fn, checkpoint, beam_width, refine, train_preset)
    return _Args(tasks, library, budget, top_k, max_modules, batch_sizes, beam_width)


def _checked_max_modules(
    library: Library, method: str, max_modules: int | None, budget: int, notes: list[str]
) -> int:
    """max_modules checked (None: NMAX, for exhaustive the largest bound whose designs fit the
    budget); an exhaustive space larger than the budget is refused."""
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
    return max_modules


def _checked_ddqn_args(q_fn, checkpoint, beam_width, refine, train_preset) -> int:
    """The ddqn arguments checked; returns beam_width as an int."""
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
    return beam_width


def _keys(
    key: jax.Array | int | None,
) -> tuple[int | None, tuple[jax.Array, jax.Array, jax.Array], np.random.Generator]:
    """The seed to report (None for a key given as a key; key None: seed 0), the keys of the
    scorer, the final check and the diagnosis, and the host generator of the method."""
    if isinstance(key, int | np.integer) and not isinstance(key, bool):
        seed: int | None = int(key)
    else:
        seed = 0 if key is None else None
    key = program_cache.as_key(key)
    k_search, k_final, k_diag, k_rng = program_cache.split(key, 4)
    draw = program_cache.call("rng_seed", _rng_seed, (k_rng,))
    rng = np.random.default_rng(np.asarray(draw))
    return seed, (k_search, k_final, k_diag), rng


def _rng_seed(key: jax.Array) -> jax.Array:
    """The seed [2] of the method's host generator."""
    return jax.random.randint(key, (2,), 0, 2**31 - 1)


def _set_up_scorer(
    a: _Args, ik_config: IKConfig, key: jax.Array, w_j: float, w_m: float, notes: list[str]
) -> tuple[Scorer, Tasks]:
    """The scorer on the tasks with their boxes padded (and those tasks); with tolerances that
    differ between tasks it uses the strictest, and notes says so."""
    ptasks = pad_boxes(a.tasks)
    if np.ptp(np.asarray(a.tasks.eps_p)) > 0 or np.ptp(np.asarray(a.tasks.eps_n)) > 0:
        notes.append("tasks have different tolerances: the search scorer uses the strictest")
    sc = make_scorer(
        a.library, ptasks, ik_config, key, w_j, w_m, a.batch_sizes, a.budget, a.max_modules
    )
    return sc, ptasks


# ------------------------------------------------------------------------------ running a method


def _run_method(
    sc: Scorer, method: str, a: _Args, progress: bool | None, rng: np.random.Generator,
    ga: GAConfig, q_fn: QFn | None, refine: float, notes: list[str],
) -> bool:  # fmt: skip
    """Run the method on the scorer (with a progress bar when asked); returns whether Ctrl-C
    stopped it (then notes says so). A ModarmError when it scored nothing."""
    show = a.budget >= 500 if progress is None else progress
    if show:
        from tqdm.auto import tqdm

        total = count_designs(a.library, a.max_modules) if method == "exhaustive" else a.budget
        sc.bar = tqdm(
            total=total, desc=f"search {method}", unit="design", file=sys.stderr, leave=False
        )
    interrupted = False
    try:
        if method == "exhaustive":
            run_exhaustive(sc, a.library, a.max_modules, rng)
        elif method == "random":
            run_random(sc, a.library, a.max_modules, rng)
        elif method == "ga":
            run_ga(sc, a.library, a.max_modules, rng, ga)
        else:
            feats = task_features(a.tasks, task_bucket(len(a.tasks)))
            run_ddqn(sc, a.library, a.max_modules, feats, q_fn, a.beam_width, refine, rng, ga)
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
    return interrupted


# ------------------------------------------------------------------------------ final check


class _Final(NamedTuple):
    """The final check: the exact evaluation of the best searched designs `cands`, their order
    by it (best first) and why the best one misses tasks."""

    ev: Evaluation
    order: list[int]
    cands: list[tuple[str, ...]]
    failures: list[TaskFailure]


def _final_check(
    sc: Scorer, a: _Args, ptasks: Tasks, key: jax.Array, k_diag: jax.Array,
    final_config: IKConfig, w_j: float, w_m: float,
) -> _Final:  # fmt: skip
    """The top_k + 1 best searched designs re-checked by the exact two-stage evaluate, ordered
    by that check (ties: search score, shorter, by name), and the best one's failures
    diagnosed with them plus the searched design closest to each failed task."""
    cands = [d for d, _ in ranked(sc)[: a.top_k + 1]]
    lanes = check_lanes(len(ptasks), len(cands))
    ev = evaluate(
        a.library, cands, ptasks, key=key, ik_config=final_config, w_j=w_j, w_m=w_m,
        chunk=lanes, fixed_shapes=True,
    )  # fmt: skip
    order = sorted(
        range(len(cands)),
        key=lambda i: (-ev.total_score[i], -sc.cache[cands[i]].total, len(cands[i]), cands[i]),
    )
    failed = [int(t) for t in np.flatnonzero(~ev.reached[order[0]])]
    failures = []
    if failed:
        closest = [min(sc.cache, key=lambda d: (sc.cache[d].pos_err[t], d)) for t in failed]  # noqa: B023
        diag = list(dict.fromkeys(cands + closest))
        failures = diagnose(
            a.library, diag, ptasks, failed, sc, k_diag, final_config, w_j, w_m, lanes
        )
    return _Final(ev, order, cands, failures)


def _result(
    method: str, a: _Args, final: _Final, sc: Scorer, t0: float, interrupted: bool,
    seed: int | None, notes: list[str], qs: QSource,
) -> SearchResult:  # fmt: skip
    """The SearchResult of the best design (the first of the order) with the runners-up."""
    (ev, order, cands, failures), tasks = final, a.tasks
    b = order[0]
    best = ev.designs[b]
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
        constraints=ev.constraints,
        self_collision_free=None
        if ev.self_collision_free is None
        else ev.self_collision_free[b].copy(),
        torque_ratio=None if ev.torque_ratio is None else ev.torque_ratio[b].copy(),
        target_pos=np.asarray(tasks.position, dtype=np.float64),
        target_dir=np.asarray(tasks.direction, dtype=np.float64),
        eps_p=np.asarray(tasks.eps_p).astype(np.float64),
        eps_n=np.asarray(tasks.eps_n).astype(np.float64),
        runners_up=tuple(_candidate(ev, i, sc.cache[cands[i]].total) for i in order[1:]),
        failures=tuple(failures),
        num_evaluated=len(sc.cache),
        wall_time=time.perf_counter() - t0,
        interrupted=interrupted,
        budget=a.budget,
        max_modules=a.max_modules,
        seed=seed,
        notes=tuple(notes),
        train_time=qs.train_time,
        checkpoint=None if qs.checkpoint is None else str(qs.checkpoint),
    )


def _candidate(ev: Evaluation, i: int, search_score: float) -> Candidate:
    """Row i of the final check as a Candidate."""
    d = ev.designs[i]
    return Candidate(
        names=d.names,
        score=float(ev.total_score[i]),
        num_reached=int(ev.reached[i].sum()),
        mass=d.mass,
        num_joints=d.num_joints,
        search_score=search_score,
    )
