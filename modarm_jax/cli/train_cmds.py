"""`modarm train`: train the DQN / DDQN / DDQN+PER design policy (one algorithm or all three
side by side), resumably, and plot the training curves."""

from __future__ import annotations

import csv
import sys
import time
from pathlib import Path

from modarm_jax.cli.library_cmds import library_from_args
from modarm_jax.cli.options import PresetChoices, seed_from_args
from modarm_jax.errors import ModarmError

ALGOS = ("ddqn_per", "ddqn", "dqn")
ALGO_LABELS = {"ddqn_per": "DDQN+PER", "ddqn": "DDQN", "dqn": "DQN"}
RUN_FILES = "config.json, checkpoint.msgpack, params.msgpack, metrics.csv, rounds.csv"


def _last_round(path: Path) -> dict:
    rows = list(csv.reader(path.read_text().splitlines())) if path.exists() else []
    return dict(zip(rows[0], rows[-1], strict=True)) if len(rows) > 1 else {}


def _train_one(args, algo: str, run: Path, config, hp, lib, tasks) -> float | None:
    """Train one algorithm into its run folder: the seconds it took, or None after Ctrl-C (the
    message printed)."""
    from modarm_jax.rl import TrainingInterrupted, train_design

    print(
        f"training {ALGO_LABELS[algo]} ({args.preset} preset: {config.num_envs} env(s) x "
        f"{config.num_iterations} iterations) into {run}",
        flush=True,
    )
    t0 = time.perf_counter()
    try:
        train_design(
            run, lib, config, hp, seed=args.seed, resume=args.resume,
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
        return None
    return time.perf_counter() - t0


def cmd_train(args) -> int:
    """`modarm train`: 0 on success, 130 after Ctrl-C (checkpoint and metrics kept)."""
    from modarm_jax.rl import plot_training, preset
    from modarm_jax.rl.training_runs import check_checkpoint_every
    from modarm_jax.tasks import load_tasks

    if args.rounds is not None and args.rounds < 1:
        raise ModarmError(f"train: --rounds must be >= 1, got {args.rounds}")
    seed_from_args(args)
    check_checkpoint_every("--checkpoint-every", args.checkpoint_every)
    algos = ALGOS if args.algo == "all" else (args.algo,)
    overrides = {} if args.rounds is None else {"num_rounds": args.rounds}
    configs = {a: preset(args.preset, algo=a, **overrides) for a in algos}  # errors before work
    lib = library_from_args(args)
    tasks = load_tasks(args.tasks) if args.tasks else None
    out = Path(args.out)
    runs = {a: (out / a if args.algo == "all" else out) for a in algos}
    times = {}
    for a in algos:
        config, hp = configs[a]
        dt = _train_one(args, a, runs[a], config, hp, lib, tasks)
        if dt is None:
            return 130
        times[a] = dt
    figs = plot_training({ALGO_LABELS[a]: runs[a] for a in algos}, out)
    for a in algos:
        last = _last_round(runs[a] / "rounds.csv")
        print(
            f"{ALGO_LABELS[a]}: {times[a]:.1f} s; last round: reward {last.get('episode_reward', '-')}"
            f", success {last.get('success', '-')}, epsilon {last.get('epsilon', '-')}"
        )
    where = ", ".join(str(runs[a]) for a in algos)
    print(f"wrote {RUN_FILES} to {where}; {', '.join(p.name for p in figs)} to {out}")
    return 0


def add_parsers(subparsers) -> None:
    """Register `train`."""
    s = subparsers.add_parser("train", help="train the DQN / DDQN / DDQN+PER design policy")
    s.add_argument("--preset", choices=PresetChoices(), default="paper",
                   metavar="NAME", help="%(choices)s; paper: 1 env, Table 3; paper16: 16 envs, "
                   "same 15k env steps; tiny: a smoke test")  # fmt: skip
    s.add_argument("--algo", choices=[*ALGOS, "all"], default="ddqn_per",
                   help="all: the three into OUT/<algo>/, figures side by side in OUT/")  # fmt: skip
    s.add_argument("--seed", type=int, default=None,
                   help="PRNG seed (default 0, or the run's when resuming)")  # fmt: skip
    s.add_argument("--out", required=True, help="run folder (resumed when it holds a checkpoint)")
    s.add_argument("--tasks", help="train on the tasks of this task JSON (default: random tasks)")
    s.add_argument("--no-resume", dest="resume", action="store_false",
                   help="start over even if OUT holds a checkpoint")  # fmt: skip
    s.add_argument("--rounds", type=int, help="rounds to train (default: the preset's)")
    s.add_argument("--checkpoint-every", type=float, default=10.0, metavar="S",
                   help="seconds between checkpoints (default 10; 0: after every chunk; inf: only at the end)")  # fmt: skip
    s.add_argument("--no-progress", dest="progress", action="store_false",
                   help="no progress bar on stderr")  # fmt: skip
    s.set_defaults(func=cmd_train)
