"""`modarm sweep`: train every point of a hyperparameter grid (TOML), resumably, locally or on
Ray, into one results table with plots."""

from __future__ import annotations

import sys
from pathlib import Path


def _compile_cache(args) -> str | None:
    """--compile-cache: 'none' turns it off; by default the user cache folder, except on a Ray
    cluster given by --address (whose workers have their own disks)."""
    from modarm_jax.sweep import default_compile_cache

    cache = args.compile_cache
    if cache is None:
        cache = None if args.address else str(default_compile_cache())
    elif cache.lower() == "none":
        cache = None
    return cache


def cmd_sweep(args) -> int:
    """`modarm sweep`: 0 on success, 130 after Ctrl-C (finished points kept)."""
    from modarm_jax.sweep import RESULTS_ROOT, SweepError, load_sweep, run_sweep

    if args.block is not None and args.block < 1:
        raise SweepError(f"sweep: --block must be >= 1, got {args.block}")
    sweep = load_sweep(args.grid)
    out = Path(args.out) if args.out else RESULTS_ROOT / sweep.name
    cache = _compile_cache(args)
    try:
        res = run_sweep(
            sweep, out, backend=args.backend, library=getattr(args, "library", None),
            address=args.address, num_cpus=args.num_cpus, cpus_per_task=args.cpus_per_task,
            gpus_per_task=args.gpus_per_task, block=args.block, compile_cache=cache,
            progress=args.progress, dry_run=args.dry_run, report_only=args.report_only,
        )  # fmt: skip
    except KeyboardInterrupt:
        n = len(list((out / "points").glob("*.json"))) if (out / "points").exists() else 0
        print(f"\nmodarm: interrupted; {n} finished points kept in {out / 'points'}; rerun the "
              "same command to resume", file=sys.stderr)  # fmt: skip
        return 130
    if args.dry_run:
        return 0
    names = ", ".join(p.name for p in res.files)
    print(f"trained {res.trained}, skipped {res.skipped} finished, rescored {res.rescored} "
          f"points in {res.wall_s:.1f} s; wrote {names} to {res.out}")  # fmt: skip
    return 0


def add_parsers(subparsers) -> None:
    """Register `sweep`."""
    s = subparsers.add_parser(
        "sweep", help="train every point of a hyperparameter grid (TOML) into one table",
        description="Train every point of a TOML grid (format: experiments/sweeps/README.md), "
        "resumably, into OUT/points/ and write results.csv, results.md, summary.csv, "
        "curves.csv, reward_curves.png and heatmap.png.",
    )  # fmt: skip
    s.add_argument("grid", help="grid file (TOML), e.g. experiments/sweeps/paper.toml")
    s.add_argument("--out", help="results folder (default: experiments/results/sweeps/NAME)")
    s.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="local: blocks one after another here; ray: Ray tasks")  # fmt: skip
    s.add_argument("--address", help="ray: address of a running cluster (e.g. auto or "
                   "ray://host:10001; default: start a local Ray)")  # fmt: skip
    s.add_argument("--num-cpus", type=int, help="ray: CPUs of the local Ray (default: all)")
    s.add_argument("--cpus-per-task", type=float, default=1.0, help="ray: CPUs per block task")
    s.add_argument("--gpus-per-task", type=float, default=0.0, help="ray: GPUs per block task")
    s.add_argument("--block", type=int, help="points per compiled call (default: the grid's)")
    s.add_argument("--compile-cache", metavar="DIR", help="persistent XLA compilation cache, "
                   "so reruns and local Ray workers skip compiling (default: "
                   "~/.cache/modarm_jax/xla without --address; 'none': off)")  # fmt: skip
    s.add_argument("--dry-run", action="store_true", help="print the plan, train nothing")
    s.add_argument("--report-only", action="store_true",
                   help="write the report of the finished points, train nothing")  # fmt: skip
    s.add_argument("--no-progress", dest="progress", action="store_false",
                   help="no progress bar on stderr")  # fmt: skip
    s.set_defaults(func=cmd_sweep)
