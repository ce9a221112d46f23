"""Time to the first answer: what a user waits for, each case in a fresh process.

Cases (median of --repeats runs each; cold = an empty compilation cache, warm = after
`modarm warmup`, or for a former version without that command after one run of the same
command):
  import   python -c "import modarm_jax"
  check    modarm check experiments/tasks/demo_design.json experiments/tasks/demo_tasks.json
  search   modarm search experiments/tasks/demo_tasks.json --method ddqn --budget 500 --out DIR
           (no pictures: the default now, --no-render for a former version)
  search-pictures  the same with the five pictures (--pictures; a former version's default)
  calls    one process, 20 search(method="ga", budget=64) calls on tasks of 1-8 targets among
           0-8 obstacle cubes: programs compiled by each call after the first, median seconds
  two-joint  modarm --library DIR search TASKS --method ga --budget 200 on a library of
           two-joint modules (--two-joint-library, e.g. Timor's IMPROV imported with
           `modarm library import`): wall time and peak resident memory, cold
With --old DIR (a checkout of a former version, run from DIR) every case runs for
both versions in the same run, side by side. Writes experiments/results/latency_bench.json and
prints a markdown table.

    python experiments/bench_latency.py [--old DIR] [--repeats 3] [--cases import check ...]
        [--old-repeats N] [--two-joint-library DIR] [--timeout 600]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DESIGN = "experiments/tasks/demo_design.json"
TASKS = "experiments/tasks/demo_tasks.json"
CASES = ("import", "check", "search", "search-pictures", "calls", "two-joint")

CALLS_SCRIPT = r"""
import json, statistics, sys, time
import numpy as np
import modarm_jax as m
from modarm_jax.tasks import make_tasks
try:
    from modarm_jax.compile_cache import count_compilations
except ImportError:  # a former version: the same counter, written here
    import contextlib, jax
    @contextlib.contextmanager
    def count_compilations():
        names = []
        def f(name, secs, **kw):
            if name == "/jax/core/compile/backend_compile_duration":
                names.append(kw.get("fun_name", "?"))
        jax.monitoring.register_event_duration_secs_listener(f)
        try:
            yield names
        finally:
            jax.monitoring.unregister_event_duration_listener(f)
lib = m.load_library(m.default_library_path())
rng = np.random.default_rng(0)
corners = np.array([[x, y, 0.125 + 0.25 * k] for x in (-0.875, 0.875) for y in (-0.875, 0.875)
                    for k in range(2)])
rows = []
for i in range(20):
    T, K = 1 + i % 8, (3 * i) % 9
    a = rng.uniform(0, 2 * np.pi, T)
    pos = np.stack([0.5 * np.cos(a), 0.5 * np.sin(a), rng.uniform(0.2, 0.7, T)], 1)
    dirs = np.tile([0.0, 0.0, -1.0], (T, 1))
    tasks = make_tasks(pos, dirs, corners[:K] if K else None)
    t = time.perf_counter()
    with count_compilations() as names:
        m.search(tasks, lib, "ga", budget=64, key=i, progress=False)
    rows.append({"tasks": T, "cubes": K, "seconds": time.perf_counter() - t,
                 "compiled": len(names)})
print("RESULT " + json.dumps(rows))
"""


# runs a former checkout: its folder first on sys.path, the editable install's finder dropped
LAUNCH = (
    "import runpy, sys; sys.path.insert(0, sys.argv.pop(1)); "
    "sys.meta_path[:] = [f for f in sys.meta_path if 'editable' not in repr(f).lower()]; "
    "what = sys.argv.pop(1); "
    "exec(what) if what.startswith('#') else runpy.run_module(what, run_name='__main__')"
)


def _env(code: str | None, cache: str) -> dict:
    env = dict(os.environ, MODARM_CACHE_DIR=cache)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    return env


def _py(code: str | None, module: str | None = None, source: str | None = None) -> list[str]:
    """The interpreter running `module` (as -m) or `source` (as -c) of this version or of the
    checkout `code`."""
    if code is None:
        return [sys.executable, "-m", module] if module else [sys.executable, "-c", source or ""]
    return [sys.executable, "-c", LAUNCH, code, module or "#\n" + (source or "")]


def _run(cmd: list[str], env: dict, timeout: float) -> dict:
    """Run cmd; wall seconds, exit code, peak resident memory [MiB] (VmHWM), stdout."""
    t = time.perf_counter()
    p = subprocess.Popen(cmd, env=env, cwd=ROOT, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)  # fmt: skip
    peak, out = 0.0, ""
    try:
        while p.poll() is None and time.perf_counter() - t < timeout:
            peak = max(peak, _hwm(p.pid))
            time.sleep(0.2)
        if p.poll() is None:
            peak = max(peak, _hwm(p.pid))
            p.kill()
            p.wait()
            return {"s": time.perf_counter() - t, "rc": None, "peak_mib": peak, "out": ""}
        out = p.stdout.read() if p.stdout else ""
        err = p.stderr.read() if p.stderr else ""
    finally:
        if p.poll() is None:
            p.kill()
    if p.returncode:
        print(f"  failed ({p.returncode}): {' '.join(cmd)}\n{err[-2000:]}", file=sys.stderr)
    return {"s": time.perf_counter() - t, "rc": p.returncode, "peak_mib": peak, "out": out}


def _hwm(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return 0.0


def _cli(code: str | None) -> list[str]:
    return _py(code, module="modarm_jax.cli")


def _command(case: str, code: str | None, out: str, lib2: str | None) -> list[str]:
    if case == "import":
        return _py(code, source="import modarm_jax")
    if case == "check":
        return [*_cli(code), "check", DESIGN, TASKS]
    if case in ("search", "search-pictures"):
        # without pictures: this version's default, the former version's --no-render; with
        # them: --pictures here, the former version's default
        extra = []
        if case == "search-pictures" and code is None:
            extra = ["--pictures"]
        elif case == "search" and code is not None:
            extra = ["--no-render"]
        return [*_cli(code), "search", TASKS, "--method", "ddqn", "--budget", "500", "--seed", "0",
                "--no-progress", *extra, "--out", out]  # fmt: skip
    if case == "calls":
        return _py(code, source=CALLS_SCRIPT)
    assert lib2
    return [*_cli(code), "--library", lib2, "search", TASKS, "--method", "ga", "--budget", "200",
            "--seed", "0", "--no-progress", "--out", out]  # fmt: skip


def _warm(code: str | None, case: str, cache: str, tmp: str, timeout: float) -> None:
    """Fill the cache: `modarm warmup` where it exists, else one run of the case itself."""
    env = _env(code, cache)
    r = _run([*_cli(code), "warmup"], env, timeout)
    if r["rc"] != 0:
        _run(_command(case, code, f"{tmp}/warm-out", None), env, timeout)


def bench_case(case: str, code: str | None, repeats: int, lib2, timeout: float) -> dict:
    """The case's cold runs (each on an empty cache) and warm runs (on one cache filled once by
    `modarm warmup`) for one version (code: its PYTHONPATH, None: this one)."""
    res: dict = {"cold": [], "warm": []}
    cold_only = case in ("two-joint", "calls", "import")
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(1 if case == "two-joint" else repeats):
            cache = f"{tmp}/cold{rep}"
            res["cold"].append(_run(_command(case, code, f"{tmp}/out", lib2), _env(code, cache),
                                    timeout))  # fmt: skip
        if not cold_only:
            _warm(code, case, f"{tmp}/warm", tmp, timeout)
            for rep in range(repeats):
                res["warm"].append(_run(_command(case, code, f"{tmp}/out{rep}", lib2),
                                        _env(code, f"{tmp}/warm"), timeout))  # fmt: skip
    print(f"  {case} ({'former' if code else 'this'} version): "
          + ", ".join(f"{k} {[round(r['s'], 1) for r in v]} s" for k, v in res.items() if v),
          flush=True)  # fmt: skip
    return _summary(case, res)


def _summary(case: str, res: dict) -> dict:
    out = {}
    for kind, runs in res.items():
        if not runs:
            continue
        ok = [r for r in runs if r["rc"] == 0]
        out[kind] = {
            "median_s": statistics.median(r["s"] for r in ok) if ok else None,
            "runs_s": [r["s"] for r in runs],
            "failed_or_killed": len(runs) - len(ok),
            "peak_mib": max(r["peak_mib"] for r in runs),
        }
    if case == "calls":
        lines = [x for r in res["cold"] for x in r["out"].splitlines() if x.startswith("RESULT ")]
        if lines:
            rows = json.loads(lines[-1][7:])
            out["calls"] = rows
            out["compiled_after_first"] = sum(r["compiled"] for r in rows[1:])
            out["median_call_s"] = statistics.median(r["seconds"] for r in rows)
            out["first_call_s"] = rows[0]["seconds"]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--old", help="checkout of a former version to run side by side")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--old-repeats", type=int, help="repeats of the former version (--repeats)")
    ap.add_argument("--cases", nargs="+", choices=CASES, default=list(CASES))
    ap.add_argument("--two-joint-library", help="library folder of two-joint modules")
    ap.add_argument("--timeout", type=float, default=600, help="per run [s] (killed after)")
    ap.add_argument("--out", default=str(ROOT / "experiments" / "results" / "latency_bench.json"))
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT / "experiments"))
    from benchutil import machine

    cases = [c for c in args.cases if c != "two-joint" or args.two_joint_library]
    versions = {"this": None, **({"former": str(Path(args.old).resolve())} if args.old else {})}
    results: dict = {c: {} for c in cases}
    for case in cases:
        for name, code in versions.items():
            n = args.repeats if code is None else (args.old_repeats or args.repeats)
            results[case][name] = bench_case(case, code, n, args.two_joint_library, args.timeout)
    doc = {
        "command": "python experiments/bench_latency.py " + " ".join(sys.argv[1:]),
        "machine": machine(),
        "load_average_1_5_15": os.getloadavg(),
        "repeats": args.repeats,
        "old_repeats": args.old_repeats or args.repeats,
        "timeout_s": args.timeout,
        "versions": versions,
        "results": results,
    }
    Path(args.out).write_text(json.dumps(doc, indent=2) + "\n")
    print(f"wrote {args.out}\n")
    _print_table(results, versions)
    return 0


def _fmt(x) -> str:
    return "-" if x is None else f"{x:.1f}"


def _print_table(results: dict, versions: dict) -> None:
    head = " | ".join(f"{v} cold s | {v} warm s" for v in versions)
    print(f"| case | {head} |")
    print("|---|" + "---|" * (2 * len(versions)))
    for case, per in results.items():
        cells = []
        for v in versions:
            r = per.get(v, {})
            cold, warm = r.get("cold", {}), r.get("warm", {})
            c = _fmt(cold.get("median_s"))
            if cold.get("failed_or_killed"):
                c += f" ({cold['failed_or_killed']} killed/failed)"
            if case == "two-joint":
                c += f", peak {cold.get('peak_mib', 0):.0f} MiB"
            if case == "calls":
                c = (f"first {_fmt(r.get('first_call_s'))}, median {r.get('median_call_s', 0):.2f}"
                     f", {r.get('compiled_after_first')} compiles after the first")  # fmt: skip
            cells += [c, _fmt(warm.get("median_s"))]
        print(f"| {case} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    sys.exit(main())
