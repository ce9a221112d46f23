"""Training benchmark on the bundled library with the real IK reach test.

Measures, on this machine: environment steps/s and gradient updates/s of the jitted training
loop for 1, 16 and 256 parallel environments (median of 3 timed calls, each size in its own
process) (replay capacity 1e6 as in the paper), compile
time, wall time of the whole paper budget (15,000 environment steps with their IK evaluations,
including compilation; each run a fresh process, `--repeats` runs per preset, as this VM's
speed drifts between runs) for the `paper` (1 env) and `paper16` (16 envs) presets, and peak
resident memory. Writes experiments/results/train_bench.json.

    python experiments/bench_train.py [--quick] [--repeats 5]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
from benchutil import cpu_model

from modarm_jax import load_library
from modarm_jax.rl import jitted, make_design_env, preset

ROOT = Path(__file__).resolve().parent.parent


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def throughput(env, config, hp, iters: int) -> dict:
    init, run = jitted(config, env)
    t0 = time.perf_counter()
    state = jax.block_until_ready(init(jax.random.PRNGKey(0), hp))
    # warm-up past learning_starts so that gradient steps are inside the timed window
    warm = config.learning_starts + 2
    state, _ = run(state, hp, warm)
    jax.block_until_ready(state.step)
    compile_s = time.perf_counter() - t0
    state, m = run(state, hp, iters)  # second length compiles once more
    jax.block_until_ready(state.step)
    times = []
    for _ in range(3):  # the median of 3 timed calls (the machine's load varies)
        t0 = time.perf_counter()
        state, m = run(state, hp, iters)
        jax.block_until_ready(state.step)
        times.append(time.perf_counter() - t0)
    dt = float(np.median(times))
    learned = int(np.asarray(m["learned"]).sum())
    return {
        "num_envs": config.num_envs,
        "iterations": iters,
        "env_steps_per_s": iters * config.num_envs / dt,
        "gradient_updates_per_s": learned * config.updates_per_iteration / dt,
        "compile_s": compile_s,
        "replay_capacity": config.replay_capacity,
    }


def full_budget(lib, name: str) -> dict:
    """One cold run of a preset's whole budget (call in a fresh process): run_training from
    the PRNG key to the last chunk, compilation included (the library is loaded before)."""
    from modarm_jax.rl import run_training

    config, hp = preset(name)
    env, _ = make_design_env(lib)
    t0 = time.perf_counter()
    state, hist = run_training(config, hp, jax.random.PRNGKey(0), env=env, progress=False)
    jax.block_until_ready(state.step)
    wall = time.perf_counter() - t0
    return {
        "preset": name,
        "num_envs": config.num_envs,
        "env_steps": config.num_iterations * config.num_envs,
        "wall_s_including_compile": wall,
        "first_chunk_s": config.chunk_size * config.num_envs / hist[0]["steps_per_s"],
        "final_success": hist[-1]["success"],
        "final_episode_reward": hist[-1]["episode_reward"],
    }


def _subprocess_row(args: list[str]) -> dict:
    out = subprocess.run(
        [sys.executable, __file__, *args], capture_output=True, text=True, check=True
    ).stdout
    return json.loads(next(x for x in out.splitlines() if x.startswith("ROW "))[4:])


def budget_runs(name: str, repeats: int) -> dict:
    """`repeats` cold runs of a preset, each in its own process: walls, median and max."""
    runs = [_subprocess_row(["--budget-only", name]) for _ in range(repeats)]
    walls = [r["wall_s_including_compile"] for r in runs]
    out = {
        k: v for k, v in runs[0].items() if k not in ("wall_s_including_compile", "first_chunk_s")
    }
    out.update(
        runs=repeats,
        wall_s_including_compile=float(np.median(walls)),
        wall_s_max=max(walls),
        wall_s_min=min(walls),
        wall_s_all=[round(w, 2) for w in walls],
        first_chunk_s_all=[round(r["first_chunk_s"], 2) for r in runs],
        same_result_all_runs=all(
            r["final_episode_reward"] == runs[0]["final_episode_reward"] for r in runs
        ),
    )
    return out


def reach_accuracy(lib, n: int = 8192) -> list[dict]:
    """Share of the designs a thorough reference (16 restarts x 192 DLS iterations) finds
    reachable that the env's reach test also finds, on n random designs (base, 5-12 body
    modules with >= 3 joint modules, gripper) x random tasks (the env's distribution)."""
    import jax.numpy as jnp

    from modarm_jax.ik import IKConfig
    from modarm_jax.kinematics import module_tables
    from modarm_jax.reach import make_reach_batch_fn
    from modarm_jax.rl import ENV_IK_CONFIG, EnvParams

    tables = module_tables(lib)
    rng = np.random.default_rng(1)
    ee = [i for i, m in enumerate(lib.modules) if m.end_effector][0]
    bases = [i for i, m in enumerate(lib.modules) if m.kind == "base"]
    others = [i for i, m in enumerate(lib.modules) if m.kind != "base" and not m.end_effector]
    joints = [i for i in others if int(tables.num_joints[i]) > 0]
    mods = np.full((n, 15), -1, np.int32)
    for k in range(n):
        body = list(rng.choice(others, rng.integers(5, 13)))
        for j in rng.choice(len(body), 3, replace=False):
            body[j] = rng.choice(joints)
        seq = [rng.choice(bases), *body, ee]
        mods[k, : len(seq)] = seq
    pos = rng.uniform([-0.5, -0.5, 0.0], [0.5, 0.5, 1.0], (n, 3)).astype(np.float32)
    d = rng.normal(size=(n, 3))
    d = (d / np.linalg.norm(d, axis=1, keepdims=True)).astype(np.float32)
    occ = rng.uniform(size=(n, 8, 8, 4)) < 0.005
    keys = jax.random.split(jax.random.key(0), n)
    args = (jnp.asarray(mods), jnp.asarray(pos), jnp.asarray(d), jnp.asarray(occ), EnvParams())
    configs = [
        ("reference", IKConfig(restarts=16, iterations=192)),
        ("env (ENV_IK_CONFIG)", ENV_IK_CONFIG),
        ("96 iterations", dataclasses.replace(ENV_IK_CONFIG, iterations=96)),
    ]
    rows, ref = [], None
    for name, cfg in configs:
        r = np.asarray(jax.jit(make_reach_batch_fn(tables, cfg))(keys, *args))
        ref = r if ref is None else ref
        rows.append({
            "ik": name, "restarts": cfg.restarts, "iterations": cfg.iterations,
            "reached": float(r.mean()), "recall_vs_reference": float(r[ref].mean()),
            "reached_not_by_reference": int((r & ~ref).sum()), "designs": n,
        })  # fmt: skip
        print(rows[-1], flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer iterations, no full budget")
    ap.add_argument("--out", default=str(ROOT / "experiments/results/train_bench.json"))
    ap.add_argument("--repeats", type=int, default=5, help="cold runs per preset budget")
    ap.add_argument("--throughput-only", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--budget-only", default="", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.repeats < 1:
        ap.error(f"--repeats must be >= 1, got {args.repeats}")
    lib = load_library(ROOT / "library")
    if args.budget_only:  # one cold budget run in this (fresh) process; printed as JSON
        print("ROW " + json.dumps(full_budget(lib, args.budget_only)), flush=True)
        return
    env, _ = make_design_env(lib)
    base_cfg, hp = preset("paper")
    if args.throughput_only:  # one row, in this (fresh) process; printed as JSON
        E = args.throughput_only
        cfg = dataclasses.replace(base_cfg, num_envs=E, learning_starts=4)
        iters = 50 if args.quick else (600 if E == 1 else 300)
        print("ROW " + json.dumps(throughput(env, cfg, hp, iters)), flush=True)
        return
    rows = []
    for E in (1, 16, 256):
        # each in a fresh process: after the 1- and 16-env runs, the same process measured the
        # 256-env loop ~20% slower (43k vs 53k env steps/s)
        rows.append(_subprocess_row(["--throughput-only", str(E)] + (["--quick"] * args.quick)))
        print(rows[-1], flush=True)
    budgets = []
    if not args.quick:
        budgets = [budget_runs(n, args.repeats) for n in ("paper16", "paper")]
    for b in budgets:
        print(b, flush=True)
    accuracy = [] if args.quick else reach_accuracy(lib)
    out = {
        "command": "python experiments/bench_train.py"
        + (" --quick" if args.quick else f" --repeats {args.repeats}"),
        "library": "library/ (13 modules)",
        "reach": "batched DLS IK (training.ENV_IK_CONFIG: 4 restarts x 48 iterations), "
        "obstacles from the 8x8x4 grid",
        "throughput": rows,
        "paper_budget": budgets,
        "reach_accuracy": accuracy,
        "peak_rss_mb": peak_rss_mb(),
        "replay_bytes_per_transition": None,
        "machine": {
            "cpu": cpu_model(),
            "cores": __import__("os").cpu_count(),
            "jax": jax.__version__,
        },
    }
    from modarm_jax.rl import make_train_fns
    from modarm_jax.rl import replay as replay

    fns = make_train_fns(base_cfg, env)
    st = jax.eval_shape(fns.init, jax.random.PRNGKey(0), hp)
    out["replay_bytes_total"] = int(
        sum(np.prod(x.shape) * x.dtype.itemsize for x in jax.tree.leaves(st.replay))
    )
    out["replay_bytes_per_transition"] = out["replay_bytes_total"] / base_cfg.replay_capacity
    del replay
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
