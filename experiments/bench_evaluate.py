"""Benchmark of `modarm evaluate` (reach.workspace_map): targets/s for 10,000 and 100,000
random targets on this machine, compile time, and memory as the target count grows; and the
solver defaults of `evaluate` side by side (`--defaults`): the former default, 8 starts per
target in both stages, against today's, one re-seeded start then 4 starts for the failures only,
on the same reachable (forward-kinematics) targets in one process, under the paper's acceptance
(most random poses self-collide or overload a joint: experiments/bench_feasibility.py measures
the physical checks on targets of feasible poses).

Each target count runs in a fresh child process, so every figure is that run's own: compile
time (both IK stages share one program; compiled by a warm-up run of one chunk), IK time and
targets/s, the process's peak resident memory (resource.getrusage ru_maxrss) after the warm-up
and after the timed run, XLA's estimate of the
device buffers of one chunk, and the host bytes of the per-target results. Device memory is
per chunk, so only the host arrays (a few floats per target) grow with N. Writes
experiments/results/evaluate_bench.json and prints a markdown table.

    python experiments/bench_evaluate.py [--quick] [--label shared|quiet]
    python experiments/bench_evaluate.py --defaults [--targets 8192]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("MODARM_CACHE_DIR", "off")  # compile figures without caches

import jax  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
DESIGN = ROOT / "experiments" / "tasks" / "demo_design.json"
SCENE = ROOT / "experiments" / "tasks" / "demo_tasks.json"  # its one obstacle cube
DESIGN6 = ("base_pedestal", "shoulder", "elbow", "link_350", "elbow", "link_200", "wrist",
           "elbow", "wrist", "gripper")  # fmt: skip
OLD_DEFAULT = {"restarts": 8, "stage2_restarts": 8, "stage2_iterations": 48, "iterations": 96}


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def one_run(n: int, chunk: int, restarts: int, iterations: int, seed: int) -> dict:
    """Child process: one reachability run of n targets; returns its figures."""
    from modarm_jax.ik import IKConfig
    from modarm_jax.library import default_library_path, load_design, load_library
    from modarm_jax.reach import load_obstacles, workspace_map

    rss_start = peak_rss_mb()
    lib = load_library(default_library_path())
    design = load_design(DESIGN, lib)
    obstacles = load_obstacles(SCENE)
    cfg = IKConfig(restarts=restarts, iterations=iterations, stage2_restarts=restarts,
                   stage2_iterations=iterations)  # fmt: skip
    # warm-up: compiles the sampler and the one IK program (chunk lanes) of the timed run
    t0 = time.perf_counter()
    w = workspace_map(lib, design, min(n, chunk), seed + 1, obstacles, chunk=chunk,
                     ik_config=cfg, progress=False)  # fmt: skip
    warm_s = time.perf_counter() - t0
    rss_warm = peak_rss_mb()
    t0 = time.perf_counter()
    r = workspace_map(lib, design, n, seed, obstacles, chunk=chunk, ik_config=cfg,
                     progress=False, keep_q=True)  # fmt: skip
    wall = time.perf_counter() - t0
    i = r.info
    s = r.summary()
    return {
        "targets": n,
        "chunk": i["chunk_stage1"],
        "devices": i["num_devices"],
        "compile_s": w.info["compile_s"],
        "warmup_s_including_compile": warm_s,
        "compile_s_in_timed_run": i["compile_s"],
        "sample_s": i["sample_s"],
        "ik_s": i["run_s"],
        "stage2_targets": i["stage2_targets"],
        "targets_per_s": i["targets_per_s"],
        "targets_per_s_end_to_end": n / wall,
        "wall_s": wall,
        "reached_share": s["reached_share"],
        "device_bytes_per_chunk": i["device_bytes_per_chunk"],
        "device_memory": i["device_memory"],
        "one_shot_device_bytes_estimate": int(i["device_bytes_per_chunk"] * n / i["chunk_stage1"])
        if i["device_bytes_per_chunk"]
        else None,
        "host_result_bytes": i["host_bytes"],
        "peak_rss_mb_at_start": rss_start,
        "peak_rss_mb_after_compile": rss_warm,
        "peak_rss_mb_after_run": peak_rss_mb(),
    }


def child_result(cmd: list[str]):
    """Run a child process of this script; the JSON of its last RESULT line, or None (its
    stderr printed) when it failed."""
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    lines = [x for x in p.stdout.splitlines() if x.startswith("RESULT ")]
    if p.returncode != 0 or not lines:
        print(p.stderr[-4000:], file=sys.stderr)
        return None
    return json.loads(lines[-1][7:])


def fk_tasks(lib, names, n: int, seed: int, eps: float, accept=None):
    """n reachable tasks of design `names`: the tool pose at random in-limit joint angles, kept
    when inside the task space and above the floor (tolerances eps [m] and eps) and, given
    accept (joint angles [K, N_J] -> [K] bool), when it accepts them."""
    import numpy as np

    from modarm_jax import forward_kinematics, make_tasks

    d = lib.design(names)
    lo = np.array([j.lower for m in d.modules for j in m.joints])
    hi = np.array([j.upper for m in d.modules for j in m.joints])
    rng = np.random.default_rng(seed)
    pos, dirs = [], []
    while sum(len(p) for p in pos) < n:
        q = rng.uniform(lo, hi, size=(4 * n, len(lo)))
        p, z = (np.asarray(x, np.float64) for x in forward_kinematics(lib, d, q))
        keep = (np.abs(p[:, :2]) <= 0.95).all(1) & (p[:, 2] >= 0.05) & (p[:, 2] <= 0.95)
        if accept is not None:
            keep &= accept(q)
        pos.append(p[keep])
        dirs.append(z[keep] / np.linalg.norm(z[keep], axis=1, keepdims=True))
    pos, dirs = np.concatenate(pos)[:n], np.concatenate(dirs)[:n]
    return d, make_tasks(pos, dirs, eps_p=eps, eps_n=eps)


def defaults_run(n: int, seed: int, repeats: int = 9) -> dict:
    """Child process: evaluate() on n FK targets with the former and today's default solver
    settings, each compiled by one untimed call, then timed `repeats` times, the two taking
    turns (ABBA order, so a drift of the machine's speed falls on both): medians, and the
    median of the per-round ratios."""
    import statistics

    import numpy as np

    from modarm_jax import IKConfig, evaluate
    from modarm_jax.library import default_library_path, load_library
    from modarm_jax.reach import DEFAULT_IK

    lib = load_library(default_library_path())
    d, tasks = fk_tasks(lib, DESIGN6, n, seed, 0.01)
    key = jax.random.PRNGKey(seed)
    cfgs = {"former default": IKConfig(**OLD_DEFAULT), "default": DEFAULT_IK}

    def call(cfg):
        t0 = time.perf_counter()
        ev = evaluate(lib, d, tasks, key=key, ik_config=cfg, constraints="paper")
        return time.perf_counter() - t0, ev

    first = {label: call(cfg) for label, cfg in cfgs.items()}
    times: dict[str, list[float]] = {label: [] for label in cfgs}
    for i in range(repeats):
        for label in list(cfgs)[:: 1 if i % 2 == 0 else -1]:
            times[label].append(call(cfgs[label])[0])
    rows = {}
    for label, cfg in cfgs.items():
        med = statistics.median(times[label])
        rows[label] = {
            "ik_config": {k: getattr(cfg, k) for k in OLD_DEFAULT},
            "first_call_s_including_compile": first[label][0],
            "median_s": med,
            "times_s": times[label],
            "targets_per_s": n / med,
            "reached_share": float(np.mean(first[label][1].reached)),
        }
    ratios = [a / b for a, b in zip(times["former default"], times["default"], strict=True)]
    return {"runs": rows, "round_ratio_median": statistics.median(ratios)}


def defaults_main(args) -> int:
    """Run defaults_run in a fresh process; write and print its comparison."""
    from benchutil import machine

    cmd = [sys.executable, __file__, "--one-defaults", str(args.targets[0]), "--seed",
           str(args.seed)]  # fmt: skip
    out = child_result(cmd)
    if out is None:
        return 1
    rows = out["runs"]
    old, new = rows["former default"], rows["default"]
    result = {
        "command": f"python experiments/bench_evaluate.py --defaults --targets {args.targets[0]}",
        "what": "evaluate(library, design, tasks, constraints='paper') with the former default "
        "IKConfig and with reach.DEFAULT_IK, the same tasks and key, warm (median of 9 calls "
        "after one compiling call, the two taking turns), one fresh process; the paper's acceptance, under which "
        "these targets are reachable (bench_feasibility.py measures the physical checks)",
        "design": list(DESIGN6),
        "targets": f"{args.targets[0]} forward-kinematics poses of random in-limit joint angles "
        "inside the task space, eps_p 0.01 m, eps_n 0.01, no obstacles",
        "machine": machine(),
        "load_average_1_5_15": os.getloadavg(),
        "runs": rows,
        "speedup": new["targets_per_s"] / old["targets_per_s"],
        "speedup_median_of_round_ratios": out["round_ratio_median"],
        "reached_share_change_points": 100 * (new["reached_share"] - old["reached_share"]),
    }
    out = ROOT / "experiments" / "results" / "evaluate_defaults.json"
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}\n")
    print("| evaluate solver | first call s (compile) | warm s | targets/s | reached |")
    print("|---|---|---|---|---|")
    for label, r in rows.items():
        c = r["ik_config"]
        print(f"| {label}: {c['restarts']} start(s), stage 2 {c['stage2_restarts']} | "
              f"{r['first_call_s_including_compile']:.1f} | {r['median_s']:.3f} | "
              f"{r['targets_per_s']:,.0f} | {100 * r['reached_share']:.2f} % |")  # fmt: skip
    print(f"\nspeedup {result['speedup']:.1f}x (median of the rounds' ratios "
          f"{result['speedup_median_of_round_ratios']:.1f}x), reached share "
          f"{result['reached_share_change_points']:+.2f} points")  # fmt: skip
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--targets", type=int, nargs="+", default=[10_000, 100_000])
    ap.add_argument("--chunk", type=int, default=4096)
    ap.add_argument("--restarts", type=int, default=8)
    ap.add_argument("--iterations", type=int, default=96)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="1,000 and 4,000 targets, chunk 512")
    ap.add_argument("--label", default="shared",
                    help="'shared' (other jobs on the machine) or 'quiet'")  # fmt: skip
    ap.add_argument("--out", default=str(ROOT / "experiments" / "results" / "evaluate_bench.json"))
    ap.add_argument("--defaults", action="store_true",
                    help="evaluate()'s former and current solver defaults side by side")  # fmt: skip
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)  # child process mode
    ap.add_argument("--one-defaults", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one_defaults is not None:
        print("RESULT " + json.dumps(defaults_run(args.one_defaults, args.seed)), flush=True)
        return 0
    if args.defaults:
        if args.targets == [10_000, 100_000]:
            args.targets = [8192]
        return defaults_main(args)
    if args.one is not None:
        row = one_run(args.one, args.chunk, args.restarts, args.iterations, args.seed)
        print("RESULT " + json.dumps(row), flush=True)
        return 0
    if args.quick:
        args.targets, args.chunk = [1000, 4000], 512
    from benchutil import machine

    rows = []
    load_before = os.getloadavg()
    for n in args.targets:
        cmd = [sys.executable, __file__, "--one", str(n), "--chunk", str(args.chunk),
               "--restarts", str(args.restarts), "--iterations", str(args.iterations),
               "--seed", str(args.seed)]  # fmt: skip
        row = child_result(cmd)
        if row is None:
            return 1
        rows.append(row)
        print(json.dumps(row), flush=True)
    big, small = rows[-1], rows[0]
    result = {
        "command": "python experiments/bench_evaluate.py" + (" --quick" if args.quick else ""),
        "label": args.label,
        "note": (
            "machine shared with other jobs (see load_average): figures are indicative, rerun "
            "on a quiet machine"
            if args.label == "shared"
            else "quiet machine"
        ),
        "load_average_1_5_15": {"before": load_before, "after": os.getloadavg()},
        "design": str(DESIGN.relative_to(ROOT)),
        "obstacles": f"{SCENE.relative_to(ROOT)} (one 0.25 m cube)",
        "targets": "uniform in the task space [-1,1]x[-1,1]x[0,1] m, directions uniform on the "
        "sphere, eps_p 0.1 m, eps_n 0.1",
        "ik": {
            "restarts": args.restarts,
            "iterations": args.iterations,
            "stage2": "failures re-solved with fresh starts, same program",
        },  # fmt: skip
        "machine": machine(),
        "devices": [str(d) for d in jax.local_devices()],
        "runs": rows,
        "memory_growth": {
            "targets_ratio": big["targets"] / small["targets"],
            "peak_rss_mb": [r["peak_rss_mb_after_run"] for r in rows],
            "peak_rss_growth_mb_over_compiled": [
                r["peak_rss_mb_after_run"] - r["peak_rss_mb_after_compile"] for r in rows
            ],
            "peak_rss_ratio": big["peak_rss_mb_after_run"] / small["peak_rss_mb_after_run"],
            "device_bytes_per_chunk": [r["device_bytes_per_chunk"] for r in rows],
            "host_result_bytes": [r["host_result_bytes"] for r in rows],
        },
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"\nwrote {out} ({args.label} machine)\n")
    print("| targets | chunk | compile s | IK s | targets/s | reached | device MiB/chunk | "
          "one-shot MiB (est.) | host MiB | peak RSS MiB (compiled -> run) |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        dev = r["device_bytes_per_chunk"] or 0
        one = r["one_shot_device_bytes_estimate"] or 0
        print(
            f"| {r['targets']:,} | {r['chunk']} | {r['compile_s']:.1f} | {r['ik_s']:.1f} | "
            f"{r['targets_per_s']:,.0f} | {100 * r['reached_share']:.1f} % | "
            f"{dev / 2**20:.1f} | {one / 2**20:,.0f} | {r['host_result_bytes'] / 2**20:.1f} | "
            f"{r['peak_rss_mb_after_compile']:.0f} -> {r['peak_rss_mb_after_run']:.0f} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
