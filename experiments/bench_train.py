"""Training benchmark on the bundled library with the real IK reach test.

Measures, on this machine: environment steps/s and gradient updates/s of the jitted training
loop for 1, 16 and 256 parallel environments (replay capacity 1e6 as in the paper), compile
time, wall time of the whole paper budget (15,000 environment steps with their IK evaluations,
including compilation) for the `paper` (1 env) and `paper16` (16 envs) presets, and peak
resident memory. Writes experiments/results/train_bench.json.

    python experiments/bench_train.py [--quick]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import time
from pathlib import Path

import jax
import numpy as np
from benchutil import cpu_model

from modarm_jax import load_library
from modarm_jax.train import _jitted
from modarm_jax.training import make_design_env, preset

ROOT = Path(__file__).resolve().parent.parent


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def throughput(env, config, hp, iters: int) -> dict:
    init, run = _jitted(config, env)
    t0 = time.perf_counter()
    state = jax.block_until_ready(init(jax.random.PRNGKey(0), hp))
    # warm-up past learning_starts so that gradient steps are inside the timed window
    warm = config.learning_starts + 2
    state, _ = run(state, hp, warm)
    jax.block_until_ready(state.step)
    compile_s = time.perf_counter() - t0
    state, m = run(state, hp, iters)  # second length compiles once more
    jax.block_until_ready(state.step)
    t0 = time.perf_counter()
    state, m = run(state, hp, iters)
    jax.block_until_ready(state.step)
    dt = time.perf_counter() - t0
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
    from modarm_jax.train import run_training

    config, hp = preset(name)
    env, _ = make_design_env(lib)
    _jitted.cache_clear()
    t0 = time.perf_counter()
    state, hist = run_training(config, hp, jax.random.PRNGKey(0), env=env, progress=False)
    jax.block_until_ready(state.step)
    wall = time.perf_counter() - t0
    return {
        "preset": name,
        "num_envs": config.num_envs,
        "env_steps": config.num_iterations * config.num_envs,
        "wall_s_including_compile": wall,
        "final_success": hist[-1]["success"],
        "final_episode_reward": hist[-1]["episode_reward"],
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer iterations, no full budget")
    ap.add_argument("--out", default=str(ROOT / "experiments/results/train_bench.json"))
    args = ap.parse_args()
    lib = load_library(ROOT / "library")
    env, _ = make_design_env(lib)
    base_cfg, hp = preset("paper")
    rows = []
    for E in (1, 16, 256):
        cfg = dataclasses.replace(base_cfg, num_envs=E, learning_starts=4)
        iters = 50 if args.quick else (600 if E == 1 else 300 if E == 16 else 60)
        rows.append(throughput(env, cfg, hp, iters))
        print(rows[-1], flush=True)
    budgets = [] if args.quick else [full_budget(lib, "paper16"), full_budget(lib, "paper")]
    for b in budgets:
        print(b, flush=True)
    out = {
        "command": "python experiments/bench_train.py" + (" --quick" if args.quick else ""),
        "library": "library/ (13 modules)",
        "reach": "batched DLS IK, 4 restarts, obstacles from the 8x8x4 grid",
        "throughput": rows,
        "paper_budget": budgets,
        "peak_rss_mb": peak_rss_mb(),
        "replay_bytes_per_transition": None,
        "machine": {
            "cpu": cpu_model(),
            "cores": __import__("os").cpu_count(),
            "jax": jax.__version__,
        },
    }
    from modarm_jax import replay
    from modarm_jax.train import make_train_fns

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
