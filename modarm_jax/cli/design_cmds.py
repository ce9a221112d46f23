"""`modarm check` (one design on a task file), `modarm export` (MJCF / URDF of a design) and
`modarm search` (the best design for a task file, with its files and report)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from modarm_jax.cli.library_cmds import library_from_args
from modarm_jax.cli.options import (
    TOP_K,
    PresetChoices,
    add_constraint_options,
    add_ik_options,
    constraints_from_args,
    ik_config_from_args,
    seed_from_args,
    with_payload_from_args,
)
from modarm_jax.errors import ModarmError
from modarm_jax.host import check_output_file, format_table, make_output_dir
from modarm_jax.objective import NMAX

SEARCH_FILES = ["design.json", "arm.urdf", "arm.xml", "result.json", "report.md"]


# ------------------------------------------------------------------------------------ check


def format_evaluation(ev, tasks, d: int = 0) -> str:
    """A readable per-task table of one design's evaluation."""
    from modarm_jax.design_search.result import physical_cells

    design = ev.designs[d]
    head = (
        f"design: {' -> '.join(design.names)}\n"
        f"modules {len(design)}, actuated joints {design.num_joints}, mass {design.mass:.3f} kg\n"
    )
    rows = [
        (
            "task",
            "target [m]",
            "direction",
            "reached",
            "pos err [mm]",
            "dir err",
            "limits",
            "free",
            "self-coll.",
            "torque/effort",
            "q [deg]",
        )
    ]
    for t in range(len(tasks)):
        p = np.asarray(tasks.position[t])
        n = np.asarray(tasks.direction[t])
        q = np.degrees(ev.joint_solution(d, t))
        rows.append(
            (
                str(t),
                "(" + ", ".join(f"{x:+.3f}" for x in p) + ")",
                "(" + ", ".join(f"{x:+.2f}" for x in n) + ")",
                "yes" if ev.reached[d, t] else "NO",
                f"{1000 * ev.pos_err[d, t]:.1f}",
                f"{ev.dir_err[d, t]:.4f}",
                "ok" if ev.within_limits[d, t] else "out",
                "ok" if ev.collision_free[d, t] else "hit",
                *physical_cells(ev.self_collision_free, ev.torque_ratio, d, t),
                " ".join(f"{x:+.0f}" for x in q),
            )
        )
    total = ev.total_score[d]
    checks = (
        "physical checks: no self-collision, torques within the efforts"
        if ev.constraints == "physical"
        else f"{ev.constraints} checks"
    )
    tail = (
        f"\nreached {int(ev.reached[d].sum())}/{len(tasks)} tasks ({checks}); "
        f"score sum_i F(C,T_i) = {total:.3f} (F = 10*reach - W_J*N_J - W_M*M)"
    )
    return head + format_table(rows) + tail


def evaluation_json(ev, design, tasks) -> dict:
    """The --json document of `modarm check`: the design, its score and every task's answer."""
    from modarm_jax.design_search.result import physical_fields

    return {
        "design": list(design.names),
        "num_joints": design.num_joints,
        "mass": design.mass,
        "score": float(ev.total_score[0]),
        "tasks": [
            {
                "reached": bool(ev.reached[0, t]),
                "q": ev.joint_solution(0, t).tolist(),
                "pos_err": float(ev.pos_err[0, t]),
                "dir_err": float(ev.dir_err[0, t]),
                "within_limits": bool(ev.within_limits[0, t]),
                "collision_free": bool(ev.collision_free[0, t]),
                **physical_fields(ev.self_collision_free, ev.torque_ratio, 0, t),
            }
            for t in range(len(tasks))
        ],
        "constraints": ev.constraints,
    }


def cmd_check(args) -> int:
    """`modarm check`: evaluate one design on a task file, print the table, write --json."""
    from modarm_jax import program_cache
    from modarm_jax.library import load_design
    from modarm_jax.reach import evaluate
    from modarm_jax.tasks import load_tasks

    cfg = ik_config_from_args(args)
    seed_from_args(args)
    if args.json:
        check_output_file("--json", args.json)
    lib = library_from_args(args)
    design = load_design(args.design, lib)
    tasks = with_payload_from_args(args, load_tasks(args.tasks))
    t0 = time.perf_counter()
    ev = evaluate(
        lib,
        design,
        tasks,
        key=program_cache.prng_key(args.seed),
        ik_config=cfg,
    )
    dt = time.perf_counter() - t0
    print(format_evaluation(ev, tasks))
    print(f"evaluated in {dt:.2f} s (including compilation)")
    if args.json:
        out = evaluation_json(ev, design, tasks)
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


# ----------------------------------------------------------------------------------- export


def cmd_export(args) -> int:
    """`modarm export`: write the design as MJCF (--mjcf) and/or URDF (--urdf)."""
    from modarm_jax.compiler import export_mjcf, export_urdf
    from modarm_jax.library import load_design

    if not args.mjcf and not args.urdf:
        raise ModarmError("export: give --mjcf PATH and/or --urdf PATH")
    lib = library_from_args(args)
    design = load_design(args.design, lib)
    if args.mjcf:
        print(f"wrote {export_mjcf(lib, design, args.mjcf)}")
    if args.urdf:
        print(f"wrote {export_urdf(lib, design, args.urdf)}")
    return 0


# ----------------------------------------------------------------------------------- search


def _check_search_args(args) -> None:
    seed_from_args(args)
    if args.method != "ddqn" and args.checkpoint:
        raise ModarmError("search: --checkpoint is only for --method ddqn")
    if args.budget is not None and args.budget < 1:
        raise ModarmError(f"search: --budget must be >= 1, got {args.budget}")
    if args.max_modules is not None and not 2 <= args.max_modules <= NMAX:
        raise ModarmError(f"search: --max-modules must be in 2..{NMAX}, got {args.max_modules}")


def _run_search(args, tasks, lib):
    from modarm_jax.design_search import search

    return search(
        tasks,
        lib,
        method=args.method,
        budget=args.budget,
        key=args.seed,
        top_k=args.top_k,
        max_modules=args.max_modules,
        progress=None if args.progress else False,
        constraints=constraints_from_args(args),
        **(
            {"checkpoint": args.checkpoint, "train_preset": args.train_preset,
             "beam_width": args.beam_width, "refine": args.refine}
            if args.method == "ddqn"
            else {}
        ),
    )  # fmt: skip


def _search_how(args, res, lib, info) -> str:
    """The report's account of how the result was made (command, library, network, pictures)."""
    how = (
        f"command: modarm search {args.tasks} --method {args.method} --budget "
        f"{res.budget} --seed {args.seed}; library {lib.path}"
    )
    if args.method == "ddqn":
        how += (
            f"; Q-network from {args.checkpoint}"
            if args.checkpoint
            else f"; Q-network trained on the tasks first ({args.train_preset} preset, "
            f"{res.train_time:.1f} s)"
        )
    if info is not None:
        how += f"; pictures target_<i>.png rendered with {info.backend}"
        if info.note:
            how += f" ({info.note})"
    return how


def cmd_search(args) -> int:
    """`modarm search`: search, then write the design, arm files, result, report (and with
    --pictures the pictures)."""
    from modarm_jax.compiler import render_targets, write_mjcf, write_urdf
    from modarm_jax.design_search import report_markdown
    from modarm_jax.tasks import load_tasks

    _check_search_args(args)
    lib = library_from_args(args)
    tasks = with_payload_from_args(args, load_tasks(args.tasks))
    out = make_output_dir("search: --out", args.out)
    res = _run_search(args, tasks, lib)
    print(res)
    design = lib.design(res.design)
    (out / "design.json").write_text(json.dumps(design.to_json(), indent=2) + "\n")
    write_urdf(design, out / "arm.urdf")
    write_mjcf(design, out / "arm.xml", obstacles=tasks.boxes(0))
    (out / "result.json").write_text(json.dumps(res.to_json(), indent=2) + "\n")
    info = render_targets(design, tasks, res.q, out) if args.pictures else None
    (out / "report.md").write_text(report_markdown(res, how=_search_how(args, res, lib, info)))
    written = list(SEARCH_FILES)
    if info is not None:
        written += [p.name for p in info.paths]
        if info.backend == "none":
            print(f"modarm: warning: no pictures ({info.note})", file=sys.stderr)
    print(f"\nwrote {', '.join(written)} to {out}")
    return 0


# ---------------------------------------------------------------------------------- parsers


def _add_check_parser(sub) -> None:
    s = sub.add_parser("check", help="evaluate one design on a task file and print a table")
    s.add_argument("design", help='design JSON: {"modules": [names...]}')
    s.add_argument("tasks", help="task JSON (see README)")
    add_ik_options(s)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--json", help="also write the results as JSON to this path")
    s.set_defaults(func=cmd_check)


def _add_export_parser(sub) -> None:
    s = sub.add_parser("export", help="write the assembled arm as MJCF and/or URDF")
    s.add_argument("design")
    s.add_argument("--mjcf")
    s.add_argument("--urdf")
    s.set_defaults(func=cmd_export)


def _add_search_parser(sub) -> None:
    s = sub.add_parser("search", help="search the best design for a task file")
    s.add_argument("tasks", help="task JSON (see README)")
    s.add_argument("--method", choices=["ga", "exhaustive", "random", "ddqn"], default="ga")
    add_constraint_options(s)
    s.add_argument("--budget", type=int, help="distinct designs to evaluate (default per method)")
    s.add_argument("--max-modules", type=int, help="longest design (default 15; exhaustive: "
                   "the longest bound that fits the budget)")  # fmt: skip
    s.add_argument(
        "--top-k", type=int, default=TOP_K, help=f"runners-up to re-check and report ({TOP_K})"
    )
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument(
        "--pictures",
        action="store_true",
        help="also render target_<i>.png, the arm "
        "at each task's solution (MuJoCo offscreen in a child process: ~1 s each)",
    )
    s.add_argument(
        "--no-render", action="store_false", dest="pictures", help=argparse.SUPPRESS
    )  # the former opt-out; no pictures is the default
    s.add_argument("--no-progress", dest="progress", action="store_false",
                   help="no progress bar on stderr")  # fmt: skip
    s.add_argument("--checkpoint", help="ddqn: a run folder of `modarm train` (default: the "
                   "library's networks/ddqn_per, see --train-preset)")  # fmt: skip
    s.add_argument("--train-preset", default="bundled", choices=PresetChoices("bundled"),
                   metavar="NAME", help="ddqn without --checkpoint: 'bundled' (default) uses the "
                   "library's networks/ddqn_per; a preset trains a network on the tasks first "
                   "(%(choices)s)")  # fmt: skip
    s.add_argument("--beam-width", type=int, default=16, help="ddqn: beam width (default 16)")
    s.add_argument("--refine", type=float, default=0.5,
                   help="ddqn: share of the budget for a local search toward lighter designs and a "
                        "GA seeded with the beam's best designs "
                        "(default 0.5; 0: beam only)")  # fmt: skip
    s.set_defaults(func=cmd_search)


def add_parsers(subparsers) -> None:
    """Register `check`, `export` and `search`."""
    _add_check_parser(subparsers)
    _add_export_parser(subparsers)
    _add_search_parser(subparsers)
