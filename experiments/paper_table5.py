"""Paper Table 5 scaffold: design search on 50 randomized test groups (one target + up to 5
obstacle cubes each), comparing exhaustive (bounded length), GA and random search with the
paper's DQN and DDQN+PER rows.

Solutions are accepted as the paper does (`--constraints paper`, the default: tolerances, joint
limits, obstacles, floor); `--constraints physical` also requires no self-collision and static
joint torques within the efforts. The output states which. Per method: (1) share of groups with a feasible design, (2) average mass [kg] and (3) average
number of modules of the feasible designs, (4) average wall time per group [s]. Writes
experiments/results/paper_table5.json and .md.

    python experiments/paper_table5.py                       # full run: 50 groups
    python experiments/paper_table5.py --groups 5 --budget 300 --exhaustive-budget 2300
    python experiments/paper_table5.py --groups 10 --methods exhaustive,dqn,ddqn_per \
        --exhaustive-budget 2300 --out experiments/results/paper_table5_rl

DQN / DDQN+PER rows (methods "dqn", "ddqn_per"): each network is trained once (--rl-preset,
default paper16: 16 envs, the paper's 15,000 environment steps) on random tasks of the
environment's distribution (target uniform in [-0.5,0.5]^2 x [0,1] m, random direction, each
grid cell an obstacle with p_o = 0.005), not on the test groups, into --checkpoints/<algo>
(reused when already trained); then every group runs search(method="ddqn") with that checkpoint:
the greedy design plus a Q-guided beam (--beam-width), at most --rl-budget designs scored by the
batched IK, the best re-checked by evaluate as for the other methods.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from modarm_jax.design_search import count_designs, search  # noqa: E402
from modarm_jax.library import default_library_path, load_library  # noqa: E402
from modarm_jax.rl import PRESETS, load_checkpoint, preset, train_design  # noqa: E402
from modarm_jax.tasks import BASE_KEEPOUT, CELL, GRID_SHAPE, TASK_SPACE_LO, make_tasks, pad_boxes  # noqa: E402

PAPER = {  # paper Table 5 (success share, mass [kg], modules, time per group [s])
    "DQN (paper)": {"success": 0.24, "mass": 7.23, "modules": 7.5, "time": 7.807},
    "DDQN+PER (paper)": {"success": 0.32, "mass": 5.92, "modules": 5.75, "time": 7.984},
}
RL = {"dqn": "DQN (modarm_jax)", "ddqn_per": "DDQN+PER (modarm_jax)"}
MEAN = np.array([0.0, 0.0, 0.5])  # [m] target distribution
STD = np.array([0.2, 0.2, 0.2])
LO, HI = np.array([-0.5, -0.5, 0.0]), np.array([0.5, 0.5, 1.0])


def _cells():
    idx = np.argwhere(np.ones(GRID_SHAPE, dtype=bool))
    lo = TASK_SPACE_LO + idx * CELL
    return idx, lo, lo + CELL


def make_groups(
    n: int, seed: int = 0, max_obstacles: int = 5, eps_p: float = 0.1, eps_n: float = 0.1
):
    """n test groups: target ~ N(MEAN, STD) clipped to x, y in [-0.5, 0.5], z in [0, 1] [m],
    a uniform random unit direction, and 0..max_obstacles random occupied grid cells (0.25 m
    cubes), never a cell overlapping the base nor one containing the target."""
    rng = np.random.default_rng(seed)
    idx, c_lo, c_hi = _cells()
    base = np.all(c_lo < BASE_KEEPOUT[1], axis=1) & np.all(c_hi > BASE_KEEPOUT[0], axis=1)
    groups = []
    for _ in range(n):
        p = np.clip(rng.normal(MEAN, STD), LO, HI)
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        on_target = np.all((c_lo <= p + 1e-9) & (c_hi >= p - 1e-9), axis=1)
        free = np.flatnonzero(~base & ~on_target)
        k = int(rng.integers(0, max_obstacles + 1))
        grid = np.zeros(GRID_SHAPE, dtype=bool)
        for c in rng.choice(free, size=k, replace=False):
            grid[tuple(idx[c])] = True
        t = make_tasks(p[None], d[None], obstacles=grid, eps_p=eps_p, eps_n=eps_n)
        groups.append(pad_boxes(t, max(1, max_obstacles)))  # one obstacle shape: one compile
    return groups


def _summary(rows: list[dict]) -> dict:
    ok = [r for r in rows if r["feasible"]]
    return {
        "groups": len(rows),
        "success": len(ok) / max(1, len(rows)),
        "mass": float(np.mean([r["mass"] for r in ok])) if ok else None,
        "modules": float(np.mean([r["modules"] for r in ok])) if ok else None,
        "time": float(np.mean([r["time"] for r in rows])) if rows else None,
        "time_median": float(np.median([r["time"] for r in rows])) if rows else None,
        # steady state: without the first group, which pays the JAX compilation
        "time_after_first": float(np.mean([r["time"] for r in rows[1:]]))
        if len(rows) > 1
        else None,
        "evaluated": float(np.mean([r["evaluated"] for r in rows])) if rows else None,
    }


def _fmt(v, spec):
    return "-" if v is None else format(v, spec)


def to_markdown(out: dict) -> str:
    cfg = out["config"]
    lines = [
        "# Paper Table 5: design search on randomized test groups",
        "",
        f"{cfg['groups']} groups (seed {cfg['seed']}), target ~ N((0, 0, 0.5), 0.2) clipped, "
        f"random unit direction, up to {cfg['max_obstacles']} obstacle cubes; eps_p "
        f"{cfg['eps_p']} m, eps_n {cfg['eps_n']}; budget {cfg['budget']} designs (ga, random); "
        f"device: {cfg['device']}.",
        "",
        "| method | success | mass [kg] | modules | time / group [s] | after the first [s] | "
        "median time [s] | designs evaluated |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, s in out["methods"].items():
        lines.append(
            f"| {name} | {s['success']:.0%} | {_fmt(s['mass'], '.2f')} | "
            f"{_fmt(s['modules'], '.2f')} | {_fmt(s['time'], '.3f')} | "
            f"{_fmt(s.get('time_after_first'), '.3f')} | {_fmt(s.get('time_median'), '.3f')} | "
            f"{_fmt(s['evaluated'], '.0f')} |"
        )
    for name, s in out["ours_rl"].items():
        if s is None:
            lines.append(f"| {name} | (not run) | | | | | | |")
        else:
            lines.append(
                f"| {name} | {s['success']:.0%} | {_fmt(s['mass'], '.2f')} | "
                f"{_fmt(s['modules'], '.2f')} | {_fmt(s['time'], '.3f')} | "
                f"{_fmt(s.get('time_after_first'), '.3f')} | {_fmt(s.get('time_median'), '.3f')} | "
                f"{_fmt(s['evaluated'], '.0f')} |"
            )
    for name, s in PAPER.items():
        lines.append(
            f"| {name} | {s['success']:.0%} | {s['mass']:.2f} | {s['modules']:.2f} | "
            f"{s['time']:.3f} | | | |"
        )
    lines += ["", *[f"- {n}" for n in out["notes"]], ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--groups", type=int, default=50)
    ap.add_argument("--budget", type=int, default=2000, help="designs per group for ga and random")
    ap.add_argument("--exhaustive-max-modules", type=int, default=7)
    ap.add_argument("--exhaustive-budget", type=int, default=250_000,
                    help="largest enumeration allowed; the bound shrinks to fit it")  # fmt: skip
    ap.add_argument("--methods", default="exhaustive,ga,random")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-obstacles", type=int, default=5)
    ap.add_argument("--eps-p", type=float, default=0.1)
    ap.add_argument("--eps-n", type=float, default=0.1)
    ap.add_argument("--library", default=None)
    ap.add_argument("--constraints", default="paper", choices=["paper", "physical"],
                    help="acceptance of a solution: the paper's (default, the Table 5 "
                    "protocol) or also no self-collision and joint torques within the efforts")  # fmt: skip
    ap.add_argument("--rl-preset", default="paper16", choices=sorted(PRESETS),
                    help="training preset of the dqn / ddqn_per rows")  # fmt: skip
    ap.add_argument("--rl-budget", type=int, default=32, help="designs per group (dqn, ddqn_per)")
    ap.add_argument("--beam-width", type=int, default=8)
    ap.add_argument("--refine", type=float, default=0.5,
                    help="share of the RL budget for the GA seeded with the beam's designs")  # fmt: skip
    ap.add_argument("--checkpoints", default=str(ROOT / "out" / "table5_runs"),
                    help="run folders <DIR>/<algo> (trained when missing)")  # fmt: skip
    ap.add_argument("--out", default=str(ROOT / "experiments" / "results" / "paper_table5"))
    args = ap.parse_args(argv)

    import jax

    lib = load_library(args.library or default_library_path())
    groups = make_groups(args.groups, args.seed, args.max_obstacles, args.eps_p, args.eps_n)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    notes = []
    bound = args.exhaustive_max_modules
    if "exhaustive" in methods:
        while bound > 2 and count_designs(lib, bound) > args.exhaustive_budget:
            bound -= 1
        n = count_designs(lib, bound)
        if bound < args.exhaustive_max_modules:
            notes.append(
                f"exhaustive bounded to <= {bound} modules ({n} designs): <= "
                f"{args.exhaustive_max_modules} modules would be "
                f"{count_designs(lib, args.exhaustive_max_modules)} designs, over "
                f"--exhaustive-budget {args.exhaustive_budget}"
            )
        else:
            notes.append(f"exhaustive over every design of <= {bound} modules ({n} designs)")
    notes.append(
        "times include the JAX compilation of the first group of each method (one compile per "
        "design-batch bucket); later groups reuse it"
    )
    rows: dict[str, list[dict]] = {}
    training: dict[str, dict] = {}
    for m in methods:
        if m in RL:  # train once (or reuse a finished run)
            run = Path(args.checkpoints) / m
            config, hp = preset(args.rl_preset, algo=m)
            timing = run / "train_time.json"
            finished = (run / "checkpoint.msgpack").exists() and timing.exists()
            t0 = time.perf_counter()
            train_design(run, lib, config, hp, seed=args.seed, resume=True)
            if not finished:  # wall time of the training itself, compilation included
                timing.write_text(json.dumps({"wall_time": time.perf_counter() - t0}) + "\n")
            prev = json.loads(timing.read_text())
            ck = load_checkpoint(run, with_state=False)
            training[RL[m]] = {
                "preset": args.rl_preset,
                "run": str(run),
                "env_steps": ck.config.num_iterations * ck.config.num_envs,
                "wall_time": prev["wall_time"],
            }
            print(f"{m}: trained ({args.rl_preset}) in {prev['wall_time']:.1f} s -> {run}")
    for m in methods:
        name = f"exhaustive (<= {bound} modules)" if m == "exhaustive" else RL.get(m, m)
        rows[name] = []
        for g, tasks in enumerate(groups):
            if m == "exhaustive":
                kw = {"max_modules": bound, "budget": count_designs(lib, bound)}
            elif m in RL:
                kw = {
                    "method": "ddqn",
                    "checkpoint": str(Path(args.checkpoints) / m),
                    "budget": args.rl_budget,
                    "beam_width": args.beam_width,
                    "refine": args.refine,
                }
            else:
                kw = {"method": m, "budget": args.budget}
            kw.setdefault("method", m)
            t0 = time.perf_counter()
            r = search(tasks, lib, key=args.seed * 1000 + g, top_k=2, progress=False,
                       constraints=args.constraints, **kw)  # fmt: skip
            dt = time.perf_counter() - t0
            rows[name].append(
                {
                    "group": g,
                    "feasible": r.feasible,
                    "design": list(r.design),
                    "mass": r.mass,
                    "modules": r.num_modules,
                    "joints": r.num_joints,
                    "score": r.score,
                    "time": dt,
                    "evaluated": r.num_evaluated,
                    "failure": [f.reason for f in r.failures],
                }
            )
            print(
                f"{name:>26s} group {g:2d}: {'ok ' if r.feasible else 'NO '} "
                f"{r.num_modules:2d} modules {r.mass:6.2f} kg {dt:7.2f} s "
                f"{','.join(f.reason for f in r.failures)}",
                flush=True,
            )
    out = {
        "config": {
            "groups": args.groups,
            "seed": args.seed,
            "budget": args.budget,
            "constraints": args.constraints,
            "exhaustive_max_modules": bound,
            "max_obstacles": args.max_obstacles,
            "eps_p": args.eps_p,
            "eps_n": args.eps_n,
            "library": str(lib.path),
            "device": str(jax.devices()[0]),
            "command": "python experiments/paper_table5.py "
            + " ".join(sys.argv[1:] if argv is None else argv),
            "rl_budget": args.rl_budget,
            "beam_width": args.beam_width,
            "refine": args.refine,
        },
        "methods": {k: _summary(v) for k, v in rows.items() if k not in RL.values()},
        "ours_rl": {n: (_summary(rows[n]) if n in rows else None) for n in RL.values()},
        "training": training,
        "paper": PAPER,
        "per_group": rows,
        "notes": notes,
    }
    for n, t in training.items():
        notes.append(
            f"{n}: trained once ({t['preset']} preset, {t['env_steps']} environment steps, "
            f"{t['wall_time']:.1f} s wall incl. compilation, this machine) on random tasks of the "
            f"environment's distribution, not on these groups; per group: greedy + beam (width "
            f"{args.beam_width}) for {1 - args.refine:.0%} of <= {args.rl_budget} designs, then a "
            f"local search toward lighter designs and a GA seeded with the best designs for the "
            f"rest; run {t['run']}"
        )
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.with_suffix(".json").write_text(json.dumps(out, indent=2) + "\n")
    path.with_suffix(".md").write_text(to_markdown(out))
    print(to_markdown(out))
    print(f"wrote {path.with_suffix('.json')} and {path.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
