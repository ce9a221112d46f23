"""Benchmark of `modarm evaluate` (reach.workspace_map): targets/s for 10,000 and 100,000
random targets on this machine, compile time, and memory as the target count grows.

Each target count runs in a fresh child process, so every figure is that run's own: compile
time (both IK stages share one program; compiled by a warm-up run of one chunk), IK time and
targets/s, the process's peak resident memory (resource.getrusage ru_maxrss) after the warm-up
and after the timed run, XLA's estimate of the
device buffers of one chunk, and the host bytes of the per-target results. Device memory is
per chunk, so only the host arrays (a few floats per target) grow with N. Writes
experiments/results/evaluate_bench.json and prints a markdown table.

    python experiments/bench_evaluate.py [--quick] [--label shared|quiet]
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

import jax

ROOT = Path(__file__).resolve().parent.parent
DESIGN = ROOT / "experiments" / "tasks" / "demo_design.json"
SCENE = ROOT / "experiments" / "tasks" / "demo_tasks.json"  # its one obstacle cube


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
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)  # child process mode
    args = ap.parse_args()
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
        p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
        lines = [x for x in p.stdout.splitlines() if x.startswith("RESULT ")]
        if p.returncode != 0 or not lines:
            print(p.stderr[-4000:], file=sys.stderr)
            return 1
        row = json.loads(lines[-1][7:])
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
