"""The sweep driver (`run_sweep`, behind `modarm sweep GRID.toml`): every point of a grid
trained, the hyperparameters that keep shapes vmapped together with the seeds into one compiled
program per compile group; resumable point by point (finished points found in the results
folder, each point written as soon as its block returns, stale evaluations rescored); blocks
run one after another here (local backend) or as Ray tasks; then the report. The grid format
is documented in `load_sweep`."""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np
from flax import serialization

from modarm_jax.host import (
    as_path,
    atomic_write,
    check_instance,
    check_int,
    check_number,
    to_jsonable,
)
from modarm_jax.library import Library, default_library_path, load_library
from modarm_jax.rl import TrainConfig, make_train_fns
from modarm_jax.sweep.blocks import (
    BlockJob,
    cached_design_env,
    eval_record,
    evaluate_points,
    run_block,
)
from modarm_jax.sweep.grid import EvalSpec, Sweep, SweepError
from modarm_jax.sweep.plan import block_size, compile_groups, group_label, make_blocks, replay_bytes
from modarm_jax.sweep.points import Point, digest, expand, train_context, unique_points
from modarm_jax.sweep.report import write_report
from modarm_jax.tasks import Tasks, load_tasks, sample_tasks, tasks_occupancy

__all__ = ["RESULTS_ROOT", "SweepResult", "run_sweep"]

RESULTS_ROOT = Path("experiments/results/sweeps")


# -------------------------------------------------------------------------------- backends


def _import_ray():
    try:
        import ray
    except ImportError:
        raise SweepError(
            "--backend ray needs Ray: pip install 'modarm_jax[ray]' (or: pip install ray==2.58.0)"
        ) from None
    return ray


def _run_local(jobs: list[BlockJob], on_result, bar) -> None:
    for job in jobs:
        n = len(job.ids)

        def progress(fraction: float, n: int = n) -> None:
            bar.update(fraction * n)

        on_result(job, run_block(job, on_progress=progress))


def _run_ray(
    jobs: list[BlockJob], on_result, address: str | None, num_cpus: int | None,
    cpus_per_task: float, gpus_per_task: float,
) -> None:  # fmt: skip
    """Every block a Ray task; results handled as they arrive. Starts a local Ray (num_cpus,
    no dashboard, 100 MB object store) unless `address` names a cluster or Ray is running."""
    import logging

    ray = _import_ray()
    started = False
    if not ray.is_initialized():
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        kw: dict[str, Any] = dict(
            include_dashboard=False, logging_level=logging.WARNING, log_to_driver=True
        )
        if address is None:
            kw.update(num_cpus=num_cpus or os.cpu_count(), object_store_memory=100 * 2**20)
        try:
            ray.init(address=address, **kw)
        except ConnectionError as e:
            raise SweepError(
                f"--address {address}: cannot connect to a Ray cluster ({e})"
            ) from None
        started = True
    remote = ray.remote(num_cpus=cpus_per_task, num_gpus=gpus_per_task, max_retries=0)(run_block)
    pending = {remote.remote(job): job for job in jobs}
    try:
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                on_result(pending.pop(ref), ray.get(ref))
    finally:
        for ref in pending:  # Ctrl-C or a failed block: stop the rest
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()


# ------------------------------------------------------------------ held-out tasks, points


def _eval_tasks(spec: EvalSpec) -> Tasks:
    if isinstance(spec.tasks, str):
        tasks = load_tasks(spec.tasks)
    else:
        tasks = sample_tasks(
            jax.random.PRNGKey(spec.seed), spec.tasks, p_o=spec.p_o, eps_p=spec.eps_p,
            eps_n=spec.eps_n,
        )  # fmt: skip
    return jax.tree.map(np.asarray, tasks)


def _eval_fingerprint(tasks: Tasks, spec: EvalSpec) -> str:
    return digest(
        np.asarray(tasks.position, np.float32), np.asarray(tasks.direction, np.float32),
        np.asarray(tasks.eps_p, np.float32), np.asarray(tasks.eps_n, np.float32),
        tasks_occupancy(tasks), spec.restarts, spec.seed,
    )  # fmt: skip


def _read_point(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None  # a torn or missing file: the point is trained again


def _readable_network(path: Path) -> bool:
    """Whether a point's saved Q-network exists and deserialises (a damaged one is said on
    stderr and its point trained again)."""
    if not path.exists():
        return False
    try:
        serialization.msgpack_restore(path.read_bytes())
    except Exception as e:  # untrusted bytes: msgpack raises assorted errors
        print(f"modarm: {path}: unreadable network ({type(e).__name__}); its point is trained "
              "again", file=sys.stderr)  # fmt: skip
        return False
    return True


def _resume_state(uniq: list[Point], pdir: Path, fingerprint: str) -> tuple[dict, list, list]:
    """The records of the points finished with this evaluation, the points finished with
    another evaluation whose network was saved (to rescore), and the points to train."""
    done, stale = {}, []
    for p in uniq:
        rec = _read_point(pdir / f"{p.id}.json")
        if rec is None:
            continue
        if rec.get("eval", {}).get("fingerprint") == fingerprint:
            done[p.id] = rec
        elif _readable_network(pdir / f"{p.id}.msgpack"):
            stale.append(p)
    stale_ids = {p.id for p in stale}
    todo = [p for p in uniq if p.id not in done and p.id not in stale_ids]
    return done, stale, todo


def _train_tasks(sweep: Sweep) -> Tasks | None:
    """The grid's training tasks as numpy arrays (None: random tasks)."""
    if sweep.train_tasks is None:
        return None
    return jax.tree.map(np.asarray, load_tasks(sweep.train_tasks))


def _start_folder(sweep: Sweep, out: Path, pdir: Path) -> None:
    """Create out/points/ and keep a copy of the grid file as out/grid.toml."""
    pdir.mkdir(parents=True, exist_ok=True)
    if sweep.path.exists():
        atomic_write(out / "grid.toml", sweep.path.read_bytes())


def _point_record(p: Point, r: dict, sweep: Sweep, backend: str) -> dict:
    return {
        "id": p.id,
        "sweep": sweep.name,
        "algo": p.config.algo,
        "seed": p.seed,
        "config": dataclasses.asdict(p.config),
        "hparams": to_jsonable(p.hparams),
        "rounds": r["rounds"],
        "eval": r["eval"],
        "timing": {**r["timing"], "backend": backend},
        "jax": jax.__version__,
    }


def _save_point(r: dict, by_id: dict, sweep: Sweep, backend: str, pdir: Path, done: dict):
    """Write one block result: <id>.msgpack (its Q-network), then <id>.json (its record)."""
    rec = _point_record(by_id[r["id"]], r, sweep, backend)
    atomic_write(pdir / f"{r['id']}.msgpack", r["params"])
    text = json.dumps(rec, indent=1) + "\n"
    atomic_write(pdir / f"{r['id']}.json", text.encode())
    done[r["id"]] = rec


# --------------------------------------------------------------------------------- the plan


def _log_status(log, sweep: Sweep, points, uniq, done, stale, todo, n_groups, out) -> None:
    n_dup = len(points) - len(uniq)
    log(
        f"sweep {sweep.name}: {len(uniq)} points ({len(points) // len(sweep.seeds)} grid points x "
        f"{len(sweep.seeds)} seeds" + (f", {n_dup} duplicates without effect" if n_dup else "")
        + f"), {len(done)} finished, {len(stale)} to rescore, {len(todo)} to train; "
        f"{n_groups} compile group(s) -> {out}"
    )  # fmt: skip


def _make_jobs(
    sweep: Sweep, groups: dict, todo: list[Point], size: int, log, **job_fields
) -> list[BlockJob]:
    """The block jobs of the points to train, group by group (each group's plan logged);
    job_fields: the BlockJob fields every block shares (library, eval tasks, ...)."""
    todo_ids = {p.id for p in todo}
    jobs: list[BlockJob] = []
    for config, members in groups.items():
        left = [p for p in members if p.id in todo_ids]
        blocks = make_blocks(left, block_size(len(members), size)) if left else []
        transitions = config.num_iterations * config.num_envs
        note = "" if config.replay_capacity >= transitions else (
            f"; replay {config.replay_capacity} < {transitions} transitions: the buffer wraps"
        )  # fmt: skip
        plan = f"{len(left)} to train in {len(blocks)} block(s) of {len(blocks[0][0])}" if blocks else "all finished"  # fmt: skip
        log(
            f"  {group_label(config, sweep.config)}: {len(members)} points, {plan}, replay "
            f"{replay_bytes(config) / 2**20:.1f} MiB/point{note}"
        )
        for pts, n_real in blocks:
            jobs.append(
                BlockJob(
                    config=config,
                    hparams=tuple(p.hparams for p in pts),
                    seeds=tuple(p.seed for p in pts),
                    ids=tuple(p.id for p in pts[:n_real]),
                    **job_fields,
                )
            )
    return jobs


# ------------------------------------------------------------------------------ the driver


def _train(jobs: list[BlockJob], total: int, progress: bool, save, backend: str, ray_opts) -> int:
    """Run the jobs on the backend with a progress bar; save(result) for every finished point.
    Returns the number of points trained."""
    from tqdm.auto import tqdm

    bar = tqdm(
        total=total, unit="pt", disable=not progress, dynamic_ncols=True,
        bar_format="{l_bar}{bar}| {n:.1f}/{total} points [{elapsed}<{remaining}]",
    )  # fmt: skip
    trained = 0

    def on_result(job: BlockJob, results: list[dict]) -> None:
        nonlocal trained
        for r in results:
            save(r)
        trained += len(results)
        bar.n = trained
        bar.refresh()

    try:
        if backend == "local":
            _run_local(jobs, on_result, bar)
        else:
            _run_ray(jobs, on_result, *ray_opts)
    finally:
        bar.close()
    return trained


def _rescore(stale, library, sweep, eval_tasks, fingerprint, pdir, done) -> int:
    """Re-evaluate points with a saved network whose evaluation is out of date (no training)."""
    if not stale:
        return 0
    groups: dict[TrainConfig, list[Point]] = {}
    for p in stale:
        groups.setdefault(p.config, []).append(p)
    env, tables = cached_design_env(library, sweep.ik_restarts, None)
    names = list(library.names)
    for config, members in groups.items():
        network = make_train_fns(config, env).network
        for pts, n_real in make_blocks(members, block_size(len(members), sweep.block)):
            trees = [serialization.msgpack_restore((pdir / f"{p.id}.msgpack").read_bytes())
                     for p in pts]  # fmt: skip
            params = jax.tree.map(lambda *xs: np.stack(xs), *trees)
            ev, _ = evaluate_points(env, tables, network, params, eval_tasks, sweep.eval)
            for i, p in enumerate(pts[:n_real]):
                rec = json.loads((pdir / f"{p.id}.json").read_text())
                rec["eval"] = eval_record({k: v[i] for k, v in ev.items()}, names, fingerprint)
                atomic_write(pdir / f"{p.id}.json", (json.dumps(rec, indent=1) + "\n").encode())
                done[p.id] = rec
    return len(stale)


@dataclasses.dataclass
class SweepResult:
    """What run_sweep did: output folder, points (unique), trained / skipped / rescored counts,
    wall time [s] and the report files."""

    out: Path
    points: list[Point]
    trained: int
    skipped: int
    rescored: int
    wall_s: float
    files: list[Path]


def _check_backend(backend: str, needs_ray: bool) -> None:
    if backend not in ("local", "ray"):
        raise SweepError(f"unknown backend {backend!r}; choose local or ray")
    if backend == "ray" and needs_ray:
        _import_ray()


def _check_resources(num_cpus, cpus_per_task, gpus_per_task, block) -> None:
    """The Ray resources and the block size, checked before any work (SweepError naming the
    argument and value)."""
    if num_cpus is not None:
        check_int("num_cpus", num_cpus, 1, error=SweepError)
    check_number("cpus_per_task", cpus_per_task, 0.0, None, SweepError)
    check_number("gpus_per_task", gpus_per_task, 0.0, None, SweepError)
    if block is not None:
        check_int("block", block, 1, error=SweepError)


def run_sweep(
    sweep: Sweep,
    out: str | Path | None = None,
    backend: str = "local",
    library: Library | str | Path | None = None,
    address: str | None = None,
    num_cpus: int | None = None,
    cpus_per_task: float = 1.0,
    gpus_per_task: float = 0.0,
    block: int | None = None,
    compile_cache: str | Path | None = None,
    progress: bool = True,
    dry_run: bool = False,
    report_only: bool = False,
    log: Callable[[str], None] = print,
) -> SweepResult:
    """Train every point of `sweep` not yet finished in `out` (default
    experiments/results/sweeps/NAME), then write the report (`write_report`). Each finished
    point is written atomically to out/points/<id>.json (+ <id>.msgpack, its Q-network) as
    soon as its block returns, so a rerun skips it and Ctrl-C loses at most the blocks in
    flight. Points whose held-out evaluation changed (other [eval] tasks or restarts) are
    rescored from their saved network without training. backend: "local" (blocks one after
    another in this process) or "ray" (blocks as Ray tasks; see `_run_ray`)."""
    check_instance("sweep", sweep, Sweep, SweepError)
    _check_backend(backend, needs_ray=not dry_run and not report_only)
    _check_resources(num_cpus, cpus_per_task, gpus_per_task, block)
    t_start = time.perf_counter()
    out = as_path("out", out, SweepError) if out is not None else RESULTS_ROOT / sweep.name
    if library is None or isinstance(library, str | Path):
        library = load_library(library or sweep.library or default_library_path())
    points = expand(sweep, train_context(library, sweep))
    uniq = unique_points(points)
    groups = compile_groups(points)
    eval_tasks = _eval_tasks(sweep.eval)
    fingerprint = _eval_fingerprint(eval_tasks, sweep.eval)
    pdir = out / "points"
    done, stale, todo = _resume_state(uniq, pdir, fingerprint)
    _log_status(log, sweep, points, uniq, done, stale, todo, len(groups), out)
    jobs = _make_jobs(
        sweep, groups, todo, block or sweep.block, log, library=library,
        ik_restarts=sweep.ik_restarts, train_tasks=_train_tasks(sweep), eval_tasks=eval_tasks,
        eval=sweep.eval, eval_fingerprint=fingerprint,
        compile_cache=None if compile_cache is None else str(compile_cache),
    )  # fmt: skip
    if dry_run:
        return SweepResult(out, uniq, 0, len(done), 0, time.perf_counter() - t_start, [])
    _start_folder(sweep, out, pdir)
    n_rescored = 0 if report_only else _rescore(stale, library, sweep, eval_tasks, fingerprint,
                                                 pdir, done)  # fmt: skip
    trained = 0
    if todo and not report_only:
        save = functools.partial(_save_point, by_id={p.id: p for p in uniq}, sweep=sweep,
                                 backend=backend, pdir=pdir, done=done)  # fmt: skip
        ray_opts = (address, num_cpus, cpus_per_task, gpus_per_task)
        trained = _train(jobs, len(todo), progress, save, backend, ray_opts)
    wall = time.perf_counter() - t_start
    files = write_report(sweep, points, done, out, wall_s=wall, backend=backend)
    return SweepResult(
        out, uniq, trained, len(uniq) - len(todo) - len(stale), n_rescored, wall, files
    )
