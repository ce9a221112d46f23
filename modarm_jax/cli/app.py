"""The `modarm` command line: library listing, design checks, exports and design search."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from modarm_jax.errors import ModarmError
from modarm_jax.host import format_table
from modarm_jax.library import add_import_parser
from modarm_jax.reach import add_parser as add_evaluate_parser
from modarm_jax.rl import PRESETS
from modarm_jax.sweep import add_parser as add_sweep_parser

__all__ = ["compilation_cache_dir", "main"]


def _library(args):
    from modarm_jax.library import default_library_path, load_library

    return load_library(args.library or default_library_path())


def format_library(lib) -> str:
    rows = [("module", "kind", "end-eff.", "mass [kg]", "joints", "range [deg]", "in->out [m]")]
    for m in lib.modules:
        rng = ", ".join(
            f"{np.degrees(lo):+.0f}..{np.degrees(hi):+.0f}" for lo, hi in m.joint_ranges
        )
        off = np.linalg.norm(m.T_seg_out[:3, 3]) if m.num_joints == 0 else None
        rows.append(
            (
                m.name,
                m.kind,
                "yes" if m.end_effector else "",
                f"{m.mass:.3f}",
                str(m.num_joints),
                rng or "-",
                f"{off:.3f}" if off is not None else "-",
            )
        )
    return format_table(rows) + f"\n{len(lib.modules)} modules in {lib.path}"


def format_evaluation(ev, tasks, d: int = 0) -> str:
    """A readable per-task table of one design's evaluation."""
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
                " ".join(f"{x:+.0f}" for x in q),
            )
        )
    total = ev.total_score[d]
    tail = (
        f"\nreached {int(ev.reached[d].sum())}/{len(tasks)} tasks; "
        f"score sum_i F(C,T_i) = {total:.3f} (F = 10*reach - W_J*N_J - W_M*M)"
    )
    return head + format_table(rows) + tail


def cmd_library(args) -> int:
    print(format_library(_library(args)))
    return 0


def cmd_check(args) -> int:
    import jax

    from modarm_jax.ik import IKConfig
    from modarm_jax.library import load_design
    from modarm_jax.reach import evaluate
    from modarm_jax.tasks import load_tasks

    lib = _library(args)
    design = load_design(args.design, lib)
    tasks = load_tasks(args.tasks)
    t0 = time.perf_counter()
    ev = evaluate(
        lib,
        design,
        tasks,
        key=jax.random.PRNGKey(args.seed),
        ik_config=IKConfig(restarts=args.restarts),
    )
    dt = time.perf_counter() - t0
    print(format_evaluation(ev, tasks))
    print(f"evaluated in {dt:.2f} s (including compilation)")
    if args.json:
        out = {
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
                }
                for t in range(len(tasks))
            ],
        }
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


def cmd_export(args) -> int:
    from modarm_jax.compiler import export_mjcf, export_urdf
    from modarm_jax.library import load_design

    if not args.mjcf and not args.urdf:
        raise ModarmError("export: give --mjcf PATH and/or --urdf PATH")
    lib = _library(args)
    design = load_design(args.design, lib)
    if args.mjcf:
        print(f"wrote {export_mjcf(lib, design, args.mjcf)}")
    if args.urdf:
        print(f"wrote {export_urdf(lib, design, args.urdf)}")
    return 0


def cmd_search(args) -> int:
    from modarm_jax.compiler import render_targets
    from modarm_jax.design_search import report_markdown, search
    from modarm_jax.library import NMAX
    from modarm_jax.tasks import load_tasks

    if args.method != "ddqn" and args.checkpoint:
        raise ModarmError("search: --checkpoint is only for --method ddqn")
    if args.budget is not None and args.budget < 1:
        raise ModarmError(f"search: --budget must be >= 1, got {args.budget}")
    if args.max_modules is not None and not 2 <= args.max_modules <= NMAX:
        raise ModarmError(f"search: --max-modules must be in 2..{NMAX}, got {args.max_modules}")
    lib = _library(args)
    tasks = load_tasks(args.tasks)
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ModarmError(f"search: --out {out}: cannot create the folder ({e})") from None
    res = search(
        tasks,
        lib,
        method=args.method,
        budget=args.budget,
        key=args.seed,
        top_k=args.top_k,
        max_modules=args.max_modules,
        progress=None if args.progress else False,
        **(
            {"checkpoint": args.checkpoint, "train_preset": args.train_preset,
             "beam_width": args.beam_width, "refine": args.refine}
            if args.method == "ddqn"
            else {}
        ),
    )  # fmt: skip
    print(res)
    design = lib.design(res.design)
    from modarm_jax.compiler import write_mjcf, write_urdf

    (out / "design.json").write_text(json.dumps(design.to_json(), indent=2) + "\n")
    write_urdf(design, out / "arm.urdf")
    write_mjcf(design, out / "arm.xml", obstacles=tasks.boxes(0))
    (out / "result.json").write_text(json.dumps(res.to_json(), indent=2) + "\n")
    info = render_targets(design, tasks, res.q, out) if not args.no_render else None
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
    (out / "report.md").write_text(report_markdown(res, how=how))
    written = ["design.json", "arm.urdf", "arm.xml", "result.json", "report.md"]
    if info is not None:
        written += [p.name for p in info.paths]
        if info.backend == "none":
            print(f"modarm: warning: no pictures ({info.note})", file=sys.stderr)
    print(f"\nwrote {', '.join(written)} to {out}")
    return 0


ALGOS = ("ddqn_per", "ddqn", "dqn")
ALGO_LABELS = {"ddqn_per": "DDQN+PER", "ddqn": "DDQN", "dqn": "DQN"}


def cmd_train(args) -> int:
    from modarm_jax.rl import TrainingInterrupted, plot_training, preset, train_design
    from modarm_jax.tasks import load_tasks

    if args.rounds is not None and args.rounds < 1:
        raise ModarmError(f"train: --rounds must be >= 1, got {args.rounds}")
    algos = ALGOS if args.algo == "all" else (args.algo,)
    overrides = {} if args.rounds is None else {"num_rounds": args.rounds}
    configs = {a: preset(args.preset, algo=a, **overrides) for a in algos}  # errors before work
    lib = _library(args)
    tasks = load_tasks(args.tasks) if args.tasks else None
    out = Path(args.out)
    runs = {a: (out / a if args.algo == "all" else out) for a in algos}
    times = {}
    for a in algos:
        config, hp = configs[a]
        print(
            f"training {ALGO_LABELS[a]} ({args.preset} preset: {config.num_envs} env(s) x "
            f"{config.num_iterations} iterations) into {runs[a]}",
            flush=True,
        )
        t0 = time.perf_counter()
        try:
            train_design(
                runs[a], lib, config, hp, seed=args.seed, resume=args.resume,
                progress=args.progress, tasks=tasks, checkpoint_every_s=args.checkpoint_every,
            )  # fmt: skip
        except TrainingInterrupted as e:
            kept = f"checkpoint of step {e.step}" if e.step else "no checkpoint yet"
            print(
                ("\n" if args.progress else "")
                + f"modarm: interrupted at step {e.at}; {kept} and its metrics kept in "
                f"{e.path}; rerun the same command to resume",
                file=sys.stderr,
            )
            return 130
        times[a] = time.perf_counter() - t0
    figs = plot_training({ALGO_LABELS[a]: runs[a] for a in algos}, out)
    for a in algos:
        last = _last_round(runs[a] / "rounds.csv")
        print(
            f"{ALGO_LABELS[a]}: {times[a]:.1f} s; last round: reward {last.get('episode_reward', '-')}"
            f", success {last.get('success', '-')}, epsilon {last.get('epsilon', '-')}"
        )
    files = "config.json, checkpoint.msgpack, params.msgpack, metrics.csv, rounds.csv"
    where = ", ".join(str(runs[a]) for a in algos)
    print(f"wrote {files} to {where}; {', '.join(p.name for p in figs)} to {out}")
    return 0


def _last_round(path: Path) -> dict:
    import csv

    rows = list(csv.reader(path.read_text().splitlines())) if path.exists() else []
    return dict(zip(rows[0], rows[-1], strict=True)) if len(rows) > 1 else {}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="modarm", description="Design modular robot arms with JAX.")
    p.add_argument("--library", help="module library folder (default: the bundled library/)")
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("library", help="list the modules of a library (or import one)")
    s.set_defaults(func=cmd_library)
    add_import_parser(s.add_subparsers(dest="library_command"))
    s = sub.add_parser("check", help="evaluate one design on a task file and print a table")
    s.add_argument("design", help='design JSON: {"modules": [names...]}')
    s.add_argument("tasks", help="task JSON (see README)")
    s.add_argument("--restarts", type=int, default=8, help="IK starts per target (default 8)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--json", help="also write the results as JSON to this path")
    s.set_defaults(func=cmd_check)
    s = sub.add_parser("export", help="write the assembled arm as MJCF and/or URDF")
    s.add_argument("design")
    s.add_argument("--mjcf")
    s.add_argument("--urdf")
    s.set_defaults(func=cmd_export)
    s = sub.add_parser("search", help="search the best design for a task file")
    s.add_argument("tasks", help="task JSON (see README)")
    s.add_argument("--method", choices=["ga", "exhaustive", "random", "ddqn"], default="ga")
    s.add_argument("--budget", type=int, help="distinct designs to evaluate (default per method)")
    s.add_argument("--max-modules", type=int, help="longest design (default 15; exhaustive: "
                   "the longest bound that fits the budget)")  # fmt: skip
    s.add_argument("--top-k", type=int, default=5, help="runners-up to re-check and report")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--no-render", action="store_true", help="skip the target_<i>.png pictures")
    s.add_argument("--no-progress", dest="progress", action="store_false",
                   help="no progress bar on stderr")  # fmt: skip
    s.add_argument("--checkpoint", help="ddqn: a run folder of `modarm train` (default: the "
                   "library's networks/ddqn_per, see --train-preset)")  # fmt: skip
    s.add_argument("--train-preset", default="bundled", choices=["bundled", *sorted(PRESETS)],
                   help="ddqn without --checkpoint: 'bundled' (default) uses the library's "
                        "networks/ddqn_per; a preset trains a network on the tasks first")  # fmt: skip
    s.add_argument("--beam-width", type=int, default=16, help="ddqn: beam width (default 16)")
    s.add_argument("--refine", type=float, default=0.5,
                   help="ddqn: share of the budget for a local search toward lighter designs and a "
                        "GA seeded with the beam's best designs "
                        "(default 0.5; 0: beam only)")  # fmt: skip
    s.set_defaults(func=cmd_search)
    s = sub.add_parser("train", help="train the DQN / DDQN / DDQN+PER design policy")
    s.add_argument("--preset", choices=sorted(PRESETS), default="paper",
                   help="paper: 1 env, Table 3; paper16: 16 envs, same 15k env steps; tiny: "
                   "a smoke test")  # fmt: skip
    s.add_argument("--algo", choices=[*ALGOS, "all"], default="ddqn_per",
                   help="all: the three into OUT/<algo>/, figures side by side in OUT/")  # fmt: skip
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--out", required=True, help="run folder (resumed when it holds a checkpoint)")
    s.add_argument("--library", default=argparse.SUPPRESS,
                   help="module library folder (as the global --library)")  # fmt: skip
    s.add_argument("--tasks", help="train on the tasks of this task JSON (default: random tasks)")
    s.add_argument("--no-resume", dest="resume", action="store_false",
                   help="start over even if OUT holds a checkpoint")  # fmt: skip
    s.add_argument("--rounds", type=int, help="rounds to train (default: the preset's)")
    s.add_argument("--checkpoint-every", type=float, default=10.0, metavar="S",
                   help="seconds between checkpoints (default 10; 0: after every chunk)")  # fmt: skip
    s.add_argument("--no-progress", dest="progress", action="store_false",
                   help="no progress bar on stderr")  # fmt: skip
    s.set_defaults(func=cmd_train)
    add_evaluate_parser(sub)
    add_sweep_parser(sub)
    return p


def compilation_cache_dir() -> Path | None:
    """Where the CLI keeps JAX's persistent compilation cache: $MODARM_CACHE_DIR, else
    $XDG_CACHE_HOME/modarm_jax/xla or ~/.cache/modarm_jax/xla; None when MODARM_CACHE_DIR is
    set to the empty string (no cache)."""
    env = os.environ.get("MODARM_CACHE_DIR")
    if env is not None:
        return Path(env) if env else None
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "modarm_jax" / "xla"


def _enable_compilation_cache() -> None:
    """Reuse XLA compilations across CLI runs (a second `modarm search` on the same shapes skips
    most of its compile time). Silently off when the folder cannot be created."""
    path = compilation_cache_dir()
    if path is None:
        return
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return
    import jax

    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    _enable_compilation_cache()
    try:
        return int(args.func(args) or 0)
    except ModarmError as e:
        print(f"modarm: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("modarm: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
