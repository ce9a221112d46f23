"""Sweep benchmark: a small grid trained vmapped (one jit(vmap(run)) program over all points, as
`modarm sweep` does) against the same points trained one after another (run_training's jitted
programs, as `modarm train` does), on the bundled library with the real IK reach test.

Both are timed twice in one process: the first pass includes compilation (fresh programs), the
second reuses them (compilation excluded). The grid: learning rate x W_M x seeds (default
2 x 2 x 2 = 8 points) of a preset (default `paper`: 1 env, batch 12, replay covering the run)
with fewer rounds. Also reports how far apart the two give the networks (max |difference|:
float rounding of vmapped vs single matrix products, amplified over the run). Writes
experiments/results/sweep_bench.json.

    python experiments/bench_sweep.py [--preset paper] [--rounds 4] [--seeds 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import jax
import numpy as np
from benchutil import machine

from modarm_jax import load_library
from modarm_jax import sweep as S
from modarm_jax.rl import jitted, make_design_env, preset, run_training

ROOT = Path(__file__).resolve().parent.parent


def fresh_programs() -> None:
    """Forget every compiled training program (the next call compiles from scratch)."""
    jitted.cache_clear()
    S.clear_programs()
    jax.clear_caches()


def vmapped(env, config, hps, seeds) -> tuple[float, dict]:
    t0 = time.perf_counter()
    params, metrics, compile_s = S.train_points(env, config, hps, seeds)
    return time.perf_counter() - t0, {"params": params, "metrics": metrics, "compile_s": compile_s}


def sequential(env, config, hps, seeds) -> tuple[float, list]:
    t0 = time.perf_counter()
    params = []
    for hp, s in zip(hps, seeds, strict=True):
        state, _ = run_training(config, hp, jax.random.PRNGKey(s), env=env, progress=False)
        params.append(jax.device_get(state.params))
    return time.perf_counter() - t0, params


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--rounds", type=int, default=4, help="rounds per point (default 4)")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "experiments/results/sweep_bench.json"))
    args = ap.parse_args()

    config, hp0 = preset(args.preset, num_rounds=args.rounds)
    config = dataclasses.replace(
        config, replay_capacity=max(config.num_envs, config.num_iterations * config.num_envs)
    )
    grid = [(lr, wm) for lr in (2.5e-4, 1e-3) for wm in (0.05, 0.1)]
    hps, seeds = [], []
    for lr, wm in grid:
        for s in range(args.seeds):
            hps.append(hp0.replace(learning_rate=lr, env=hp0.env.replace(w_m=wm)))
            seeds.append(s)
    env, _ = make_design_env(load_library(ROOT / "library"))
    P = len(hps)
    print(f"{P} points, {config.num_iterations} iterations x {config.num_envs} env(s) each")

    fresh_programs()
    v_cold, v = vmapped(env, config, hps, seeds)
    v_warm, _ = vmapped(env, config, hps, seeds)
    print(f"vmapped: {v_cold:.1f} s with compile ({v['compile_s']:.1f} s), {v_warm:.1f} s warm")
    fresh_programs()
    s_cold, s_params = sequential(env, config, hps, seeds)
    s_warm, _ = sequential(env, config, hps, seeds)
    print(f"sequential: {s_cold:.1f} s with compile, {s_warm:.1f} s warm")

    diff = max(
        float(np.max(np.abs(np.asarray(a)[i] - np.asarray(b))))
        for i in range(P)
        for a, b in zip(jax.tree.leaves(v["params"]), jax.tree.leaves(s_params[i]), strict=True)
    )
    steps = P * config.num_iterations * config.num_envs
    out = {
        "command": f"python experiments/bench_sweep.py --preset {args.preset} "
        f"--rounds {args.rounds} --seeds {args.seeds}",
        "preset": args.preset,
        "points": P,
        "grid": "learning_rate [2.5e-4, 1e-3] x w_m [0.05, 0.1] x seeds",
        "iterations_per_point": config.num_iterations,
        "num_envs": config.num_envs,
        "replay_capacity": config.replay_capacity,
        "library": "library/ (bundled), IK reach test with 4 restarts",
        "vmapped": {
            "wall_incl_compile_s": v_cold,
            "wall_excl_compile_s": v_warm,
            "compile_s": v["compile_s"],
            "env_steps_per_s": steps / v_warm,
        },
        "sequential": {
            "wall_incl_compile_s": s_cold,
            "wall_excl_compile_s": s_warm,
            "compile_s_estimate": s_cold - s_warm,  # cold pass minus warm pass
            "env_steps_per_s": steps / s_warm,
        },
        "speedup_incl_compile": s_cold / v_cold,
        "speedup_excl_compile": s_warm / v_warm,
        "max_abs_param_diff": diff,
        "machine": machine(),
    }
    print(json.dumps({k: out[k] for k in ("speedup_incl_compile", "speedup_excl_compile")}))
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
