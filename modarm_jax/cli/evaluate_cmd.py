"""`modarm evaluate`: the reachability of one design over many random targets (or the targets
of a task file), as tables, summary.json and z-slice heat maps."""

from __future__ import annotations

import argparse
import sys

from modarm_jax.cli.library_cmds import library_from_args
from modarm_jax.cli.options import (
    CHUNK,
    WORKSPACE_STAGE2_RESTARTS,
    add_ik_options,
    ik_config_from_args,
    payload_from_args,
    seed_from_args,
    with_payload_from_args,
)
from modarm_jax.errors import WorkspaceError
from modarm_jax.host import check_int, make_output_dir

MAX_HEIGHTS, MAX_BINS = 64, 1000


def _check_args(args: argparse.Namespace):
    """Validate every argument before any work: (direction, region, eps_p, eps_n)."""
    from modarm_jax.reach import check_positive, parse_direction, parse_region

    if args.targets is not None:
        check_int("--targets", args.targets, 1, error=WorkspaceError)
    check_int("--chunk", args.chunk, 1, error=WorkspaceError)
    # the pictures: one slice per height, bins x bins cells each (a picture stays readable)
    check_int("--heights", args.heights, 1, MAX_HEIGHTS, error=WorkspaceError)
    check_int("--bins", args.bins, 1, MAX_BINS, error=WorkspaceError)
    if args.devices is not None:
        check_int("--devices", args.devices, 1, error=WorkspaceError)
    direction = parse_direction(args.direction, "--direction") if args.direction else None
    region = parse_region(args.region, "--region") if args.region else None
    if args.tasks and (direction is not None or region is not None):
        raise WorkspaceError("--direction/--region: only for sampled targets, not with --tasks")
    eps_p = check_positive("--eps-p", args.eps_p)
    eps_n = check_positive("--eps-n", args.eps_n)
    if args.p_obstacle is not None and not 0.0 <= args.p_obstacle <= 1.0:
        raise WorkspaceError(
            f"--p-obstacle: must be a probability in [0, 1], got {args.p_obstacle}"
        )
    seed_from_args(args)
    if args.out:
        make_output_dir("--out", args.out, WorkspaceError)
    return direction, region, eps_p, eps_n


def _obstacles(args: argparse.Namespace, key):
    """The obstacle boxes of --obstacles or --p-obstacle (None: no obstacles)."""
    import jax

    from modarm_jax.reach import load_obstacles, random_obstacles

    if args.obstacles:
        return load_obstacles(args.obstacles)
    if args.p_obstacle is not None:
        return random_obstacles(jax.random.fold_in(key, 7), args.p_obstacle)
    return None


def _report_extra(args: argparse.Namespace, direction) -> dict:
    """What summary.json records about the command beyond the map itself."""
    return {
        "arguments": {k: v for k, v in sorted(vars(args).items()) if not callable(v)},
        "seed": args.seed,
        "source": args.tasks or "sampled",
        "direction": None if direction is None else direction.tolist(),
        "obstacles_from": args.obstacles or (
            f"p_obstacle={args.p_obstacle}" if args.p_obstacle is not None else None
        ),
    }  # fmt: skip


def cmd_evaluate(args: argparse.Namespace) -> int:
    """`modarm evaluate`: validate every argument, run `workspace_map`, print, write --out."""
    import jax

    from modarm_jax.library import load_design
    from modarm_jax.reach import format_summary, workspace_map, write_report
    from modarm_jax.tasks import load_tasks

    direction, region, eps_p, eps_n = _check_args(args)
    cfg = ik_config_from_args(args, workspace=True)
    lib = library_from_args(args)
    design = load_design(args.design, lib)
    payload = payload_from_args(args)
    if args.tasks:
        targets, payload = with_payload_from_args(args, load_tasks(args.tasks)), 0.0
    else:
        targets = args.targets or 10000
    key = jax.random.PRNGKey(args.seed)
    obstacles = _obstacles(args, key)
    r = workspace_map(
        lib, design, targets, key, obstacles, chunk=args.chunk, progress=args.progress,
        devices=args.devices, region=region, direction=direction, eps_p=eps_p, eps_n=eps_n,
        ik_config=cfg, keep_q=False, payload=payload or 0.0,
    )  # fmt: skip
    print(format_summary(r, args.heights))
    if not args.out:
        print("\n(give --out DIR to write summary.json and the slice pictures)")
        return 0
    paths, note = write_report(r, args.out, args.heights, args.bins, _report_extra(args, direction))
    if note:
        print(f"modarm: warning: {note}", file=sys.stderr)
    print(f"\nwrote {', '.join(p.name for p in paths)} to {args.out}")
    return 0


def add_parsers(subparsers) -> None:
    """Register `evaluate`."""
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
    s.add_argument("--chunk", type=int, default=CHUNK,
                   help=f"targets per device batch, all devices together ({CHUNK})")  # fmt: skip
    add_ik_options(s, WORKSPACE_STAGE2_RESTARTS)
    s.add_argument("--devices", type=int, help="use the first N local devices (default: all)")
    s.add_argument("--heights", type=int, default=4, help="z slices in the pictures (4)")
    s.add_argument("--bins", type=int, default=20, help="x, y bins per slice (20)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--out", help="folder for summary.json, slices.png and slice_<k>.png")
    s.add_argument("--no-progress", dest="progress", action="store_false",
                   help="no progress bar on stderr")  # fmt: skip
    s.set_defaults(func=cmd_evaluate)
