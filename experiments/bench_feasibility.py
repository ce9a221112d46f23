"""Cost and effect of the physical checks (self-collision, static joint torques), side by side
with the paper's acceptance, in one process:

1. the IK benchmark path: `evaluate` of a 6-joint design on 8192 forward-kinematics targets
   (no obstacles), warm, median of 15 calls, the two acceptances taking turns: targets/s,
   reached share and cost per acceptance;
2. the search's scorer: one `reach_batch` call of 64 random designs on the demo tasks, warm,
   median of 9, the acceptances taking turns: ms per call, and the first call (trace and
   compile, no caches);
3. Table 5 groups (experiments/paper_table5.py's generator: one target, up to 5 obstacle
   cubes): a GA search per group with the paper's acceptance; its best design re-checked with
   the physical checks at payload 0 and 1 kg (how many feasible designs the checks turn
   infeasible); then a GA search with the physical checks at payload 0 and 1 kg (how many
   groups stay solvable);
4. the mid-solve physical re-seeds (IKConfig.physical_reseeds) on targets of feasible poses:
   one jitted first stage of 4096 targets per number of rounds (median of 21 calls, the
   configurations and the paper's acceptance taking turns), and the targets `evaluate` of
   8192 misses per rounds and second-stage starts;
5. (--parts tiles, not by default) the solver's in-loop checks of the lanes its re-seed
   rounds check, per lanes gathered per step;
6. (--parts versions --old DIR, not by default) case 1's targets of feasible poses with the
   default solver under each acceptance, for this checkout and the checkout DIR, the four
   calls taking turns in one process: the two versions' costs and speeds side by side.

Writes experiments/results/feasibility_bench.json and prints markdown tables.

    python experiments/bench_feasibility.py [--groups 10] [--budget 300] [--parts ik scorer table5]
        [--parts tiles] [--parts versions --old DIR]
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "experiments"))
os.environ.setdefault("MODARM_CACHE_DIR", "off")  # compile figures without caches

import jax  # noqa: E402
import numpy as np  # noqa: E402
from bench_evaluate import DESIGN6, fk_tasks  # noqa: E402
from benchutil import machine  # noqa: E402
from paper_table5 import make_groups  # noqa: E402

from modarm_jax import evaluate, search  # noqa: E402
from modarm_jax.design_search.driver import SEARCH_IK  # noqa: E402
from modarm_jax.design_search.scorer import _reach_batch, make_scorer  # noqa: E402
from modarm_jax.design_search.space import random_design  # noqa: E402
from modarm_jax.ik import IKConfig, with_constraints  # noqa: E402
from modarm_jax.library import default_library_path, load_library  # noqa: E402
from modarm_jax.objective import NMAX  # noqa: E402
from modarm_jax.reach import DEFAULT_IK  # noqa: E402
from modarm_jax.tasks import load_tasks, pad_boxes  # noqa: E402

ACCEPTANCE = ("paper", "physical")
PARTS = ("ik", "scorer", "table5", "reseeds", "tiles", "versions")
OPTIONAL_PARTS = ("tiles", "versions")  # not run by default
DEFAULT_PARTS = [p for p in PARTS if p not in OPTIONAL_PARTS]


def _median_s(fn, repeats: int = 5) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def design_chain(lib, names):
    """The float32 chain (8 slots, trimmed spheres, its self-collision pair list) of design
    `names`, as evaluate builds it."""
    from modarm_jax.compiler import compile_chain
    from modarm_jax.ik import as_f32_chain
    from modarm_jax.kinematics import trim_spheres, with_self_pairs

    return as_f32_chain(with_self_pairs(trim_spheres([compile_chain(lib.design(names), 8)])[0]))


def feasible_fk_tasks(lib, names, n: int, seed: int, eps: float):
    """n FK tasks of design `names` (as bench_evaluate.fk_tasks) whose sampled pose itself
    passes the physical checks (no self-collision, static torques within the efforts)."""
    from modarm_jax.ik import lanes_self_free, lanes_torque_ratio, pack_chain

    ch = design_chain(lib, names)

    @jax.jit
    def ok(q):
        P = pack_chain(ch)
        return lanes_self_free(ch, P, q, 0.0) & (lanes_torque_ratio(ch, P, q) <= 1.0)

    def accept(q):
        q8 = np.zeros((1, len(q), 8), np.float32)
        q8[0, :, : q.shape[1]] = q
        return np.asarray(ok(q8))[0]

    return fk_tasks(lib, names, n, seed, eps, accept)


def ik_path(lib, n: int = 8192, repeats: int = 15) -> dict:
    """evaluate() on n FK targets of DESIGN6 under each acceptance, the two timed alternately
    (median of `repeats` warm calls, the two taking turns in ABBA order; the cost also as the
    median of the rounds' ratios): with the default solver on targets from random poses
    (most of them self-collide or overload a joint, so the second stage re-solves them), with
    the default solver on targets from physically feasible poses, and with the first stage
    alone, without its mid-solve physical re-seeds, on the random poses' targets (the same work
    per target: the checks' own cost)."""
    key = jax.random.PRNGKey(0)
    random_targets = fk_tasks(lib, DESIGN6, n, 0, 0.01)
    feasible_targets = feasible_fk_tasks(lib, DESIGN6, n, 0, 0.01)
    cases = (
        ("default", DEFAULT_IK, random_targets),
        ("default_feasible_poses", DEFAULT_IK, feasible_targets),
        ("stage1", IKConfig(stage2_restarts=0, physical_reseeds=0), random_targets),
    )
    out: dict = {}
    for label, cfg, (d, tasks) in cases:

        def call(c, cfg=cfg, d=d, tasks=tasks):
            return evaluate(lib, d, tasks, key=key, ik_config=cfg, constraints=c)

        rows: dict = {}
        for c in ACCEPTANCE:
            t0 = time.perf_counter()
            ev = call(c)
            rows[c] = {"first_call_s": time.perf_counter() - t0}
            met = (ev.pos_err <= 0.01) & (ev.dir_err <= 0.01) & ev.within_limits
            rows[c] |= {
                "reached_share": float(ev.reached.mean()),
                "pose_met_share": float(met.mean()),
            }
            if c == "physical":
                rows[c]["self_collision_free_share_of_met"] = float(
                    ev.self_collision_free[met].mean()
                )
                rows[c]["torque_ok_share_of_met"] = float(ev.torque_ok[met].mean())
        times = _time_in_turns({c: (lambda c=c: call(c)) for c in ACCEPTANCE}, repeats)
        for c in ACCEPTANCE:
            med = statistics.median(times[c])
            rows[c] |= {"median_s": med, "targets_per_s": n / med, "times_s": times[c]}
        rows |= _costs(times["paper"], times["physical"])
        out[label] = rows
    return out


def versions_path(old_dir: Path, n: int = 8192, repeats: int = 15) -> dict:
    """The third ik_path case (`evaluate`, default solver, n targets of feasible poses) under
    each acceptance, for this checkout and for the checkout old_dir, the four calls taking turns
    in one process (each version's package under its own module objects, installed for its
    calls): the versions' costs and speeds measured side by side, without the drift between
    separate runs."""
    versions = {"this": _Version(None), "old": _Version(old_dir)}
    calls, out = {}, {"old_checkout": _describe_checkout(old_dir)}
    for v, ver in versions.items():
        with ver.active():
            mod = ver.script()
            lib = mod.load_library(mod.default_library_path())
            d, tasks = mod.feasible_fk_tasks(lib, mod.DESIGN6, n, 0, 0.01)
        for c in ACCEPTANCE:

            def call(ver=ver, mod=mod, lib=lib, d=d, tasks=tasks, c=c):
                """The evaluate call and its seconds, timed inside the version's block (the
                module swap of `active` is not counted)."""
                with ver.active():
                    key = mod.jax.random.PRNGKey(0)
                    cfg = mod.DEFAULT_IK
                    t0 = time.perf_counter()
                    ev = mod.evaluate(lib, d, tasks, key=key, ik_config=cfg, constraints=c)
                    return ev, time.perf_counter() - t0

            calls[(v, c)] = call
            out.setdefault(v, {})[c] = {"reached_share": float(call()[0].reached.mean())}
    times = _time_in_turns(calls, repeats, timed=lambda call: call()[1])
    for (v, c), t in times.items():
        med = statistics.median(t)
        out[v][c] |= {"median_s": med, "targets_per_s": n / med, "times_s": t}
    for v in versions:
        out[v] |= _costs(times[(v, "paper")], times[(v, "physical")])
    old_t, new_t = times[("old", "physical")], times[("this", "physical")]
    speedup = statistics.median([a / b for a, b in zip(old_t, new_t, strict=True)])
    out["physical_speedup_median_of_round_ratios"] = speedup
    return out


def _time_in_turns(calls: dict, repeats: int, timed=None) -> dict:
    """Seconds of `repeats` calls of each of calls' functions, the calls taking turns in their
    order, reversed every other round (ABBA: a drift of the machine's speed falls on all);
    timed(call) -> seconds, where given, measures a call (default: the whole call)."""
    timed = timed or (lambda call: _median_s(call, 1))
    order = list(calls)
    times: dict = {k: [] for k in order}
    for i in range(repeats):
        for k in order[:: 1 if i % 2 == 0 else -1]:
            times[k].append(timed(calls[k]))
    return times


def _costs(t_paper: list, t_physical: list) -> dict:
    """The physical checks' throughput cost from the two acceptances' call times (taken in
    turns): of the medians, and as the median of the rounds' ratios."""
    ratios = [b / a for a, b in zip(t_paper, t_physical, strict=True)]
    return {
        "throughput_cost": 1 - statistics.median(t_paper) / statistics.median(t_physical),
        "throughput_cost_median_of_round_ratios": 1 - 1 / statistics.median(ratios),
    }


def _describe_checkout(root: Path) -> str:
    """`checkout of <commit>` for a git checkout, else its folder's name (for the results)."""
    try:
        commit = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
            capture_output=True, text=True, check=True,
        ).stdout.strip()  # fmt: skip
        return f"checkout of {commit}"
    except (OSError, subprocess.CalledProcessError):
        return root.name


class _Version:
    """One checkout's modarm_jax and experiment modules (None: this one's), as a set of module
    objects that `active()` installs in sys.modules (with its paths first on sys.path) for the
    duration of a block: every import its code makes then, at any depth, is its own."""

    PREFIXES = ("modarm_jax", "bench_evaluate", "bench_feasibility", "benchutil", "paper_table5")

    def __init__(self, root: Path | None):
        self.root = root
        self.modules = None if root is None else {}
        self.paths = [] if root is None else [str(root), str(root / "experiments")]

    def _ours(self) -> dict:
        return {m: x for m, x in sys.modules.items() if m.split(".")[0] in self.PREFIXES}

    @contextlib.contextmanager
    def active(self):
        if self.modules is None:  # this checkout's modules are the ones loaded
            yield
            return
        saved, path = self._ours(), list(sys.path)
        for m in saved:
            del sys.modules[m]
        sys.modules.update(self.modules)
        sys.path[:0] = self.paths
        try:
            yield
        finally:
            self.modules = self._ours()
            for m in self.modules:
                del sys.modules[m]
            sys.modules.update(saved)
            sys.path[:] = path

    def script(self):
        """This script's module as the checkout has it (call inside active())."""
        if self.root is None:
            return sys.modules[__name__]
        import bench_feasibility as script

        import modarm_jax

        if not Path(modarm_jax.__file__).resolve().is_relative_to(self.root.resolve()):
            raise SystemExit(f"--old {self.root}: imported {modarm_jax.__file__} instead")
        return script


def scorer_path(lib, repeats: int = 9) -> dict:
    """One reach_batch call of 64 random designs on the demo tasks under each acceptance, and
    under the physical checks with the re-seed rounds the scorer leaves out
    (physical_reseeds=3: "physical_reseeds"): the first call (trace and compile), then the
    median of `repeats` warm calls, the three taking turns."""
    tasks = pad_boxes(load_tasks(ROOT / "experiments" / "tasks" / "demo_tasks.json"))
    rng = np.random.default_rng(0)
    designs = [random_design(rng, lib, 15) for _ in range(64)]
    out: dict = {}
    calls = {}
    reseeds = dataclasses.replace(SEARCH_IK, physical_reseeds=3)
    for c, cfg in [(c, with_constraints(SEARCH_IK, c)) for c in ACCEPTANCE] + [
        ("physical_reseeds", reseeds)
    ]:
        sc = make_scorer(lib, tasks, cfg, jax.random.PRNGKey(0), 0.1, 0.1, (64,), 10_000)
        idx = np.full((64, NMAX), -1, np.int32)
        for i, d in enumerate(designs):
            idx[i, : len(d)] = [sc.index[x] for x in d]

        def call(sc=sc, idx=idx):
            return jax.block_until_ready(_reach_batch(sc, idx, sc.next_key()))

        t0 = time.perf_counter()
        r = call()
        first = time.perf_counter() - t0
        calls[c] = call
        out[c] = {
            "first_call_s": first,
            "design_task_pairs_reached": int(np.asarray(r.reached)[:, : len(tasks)].sum()),
        }
    for c, t in _time_in_turns(calls, repeats).items():
        out[c]["median_ms"] = 1e3 * statistics.median(t)
    out["slowdown"] = out["physical"]["median_ms"] / out["paper"]["median_ms"]
    out["reseeds_slowdown"] = out["physical_reseeds"]["median_ms"] / out["physical"]["median_ms"]
    return out


def tile_path(lib, repeats: int = 41) -> dict:
    """The solver's in-loop checks (ik.lanes_feasible_where, both checks) of 4096 lanes of the
    benchmark design at random joint values, for the lanes its re-seed rounds check on targets
    of feasible poses (3698, 1173, 520 and 492 of 4096), per lanes gathered per step
    (feasibility._LANE_TILE): ms per call, the tile sizes taking turns (median of `repeats`)."""
    from modarm_jax.ik import feasibility, lanes_feasible_where, pack_chain

    ch = design_chain(lib, DESIGN6)
    P, rng = pack_chain(ch), np.random.default_rng(0)
    q = jax.numpy.asarray(rng.uniform(-2, 2, (1, 4096, 8)), np.float32)
    default, fns = feasibility._LANE_TILE, {}
    for tile in (192, 256, 512, 1024):
        feasibility._LANE_TILE = tile  # read when traced
        fn = jax.jit(lambda q, need: lanes_feasible_where(ch, P, q, need, 0.0, 0.0))
        fns[tile] = fn.lower(q, np.ones((1, 4096), bool)).compile()  # traced with this tile
    feasibility._LANE_TILE = default
    out: dict = {"default_tile": default}
    for count in (3698, 1173, 520, 492):
        need = (rng.permutation(4096) < count)[None]
        calls = {t: functools.partial(_run_compiled, f, q, need) for t, f in fns.items()}
        times = _time_in_turns(calls, repeats)
        out[f"{count}_lanes_ms"] = {t: 1e3 * statistics.median(v) for t, v in times.items()}
    out["sum_ms"] = {t: sum(out[f"{c}_lanes_ms"][t] for c in (3698, 1173, 520, 492)) for t in fns}
    return out


def _run_compiled(f, *args):
    return jax.block_until_ready(f(*args))


def reseed_path(lib, repeats: int = 21) -> dict:
    """The first stage alone (one start, no second stage) on 4096 targets of feasible poses per
    number of re-seed rounds, against the paper's acceptance; then the targets the default
    solver misses of 6 x 8192 (target sets and keys of seeds 0..5) per (rounds, second-stage
    starts: at least that many per missed target)."""
    from modarm_jax.ik import IKParams, solve

    d, tasks = feasible_fk_tasks(lib, DESIGN6, 4096, 0, 0.01)
    ch = design_chain(lib, DESIGN6)
    tp, td = np.asarray(tasks.position, np.float32), np.asarray(tasks.direction, np.float32)
    key, prm = jax.random.PRNGKey(0), IKParams(eps_p=0.01, eps_n=0.01)
    cfgs = {"paper": with_constraints(IKConfig(stage2_restarts=0), "paper")}
    cfgs |= {
        f"{n} rounds": IKConfig(stage2_restarts=0, physical_reseeds=n) for n in (0, 1, 3, 5, 7)
    }
    fns = {
        k: jax.jit(lambda p, t, c=c: solve(ch, p, t, key, None, c, prm)) for k, c in cfgs.items()
    }
    reached = {k: float(np.mean(f(tp, td).reached)) for k, f in fns.items()}
    calls = {k: functools.partial(_run_compiled, f, tp, td) for k, f in fns.items()}
    times = _time_in_turns(calls, repeats)
    stage1 = {k: {"median_ms": 1e3 * statistics.median(times[k]), "reached_share": reached[k]}
              for k in fns}  # fmt: skip
    missed: dict = {}
    for seed in range(MISSED_SEEDS):
        d, tasks = feasible_fk_tasks(lib, DESIGN6, 8192, seed, 0.01)
        for n, s2 in ((0, 8), (0, 4), (3, 4), (3, 3), (3, 2)):
            cfg = dataclasses.replace(DEFAULT_IK, physical_reseeds=n, stage2_restarts=s2)
            ev = evaluate(lib, d, tasks, key=jax.random.PRNGKey(seed), ik_config=cfg)
            label = f"{n} rounds, stage 2 {s2}"
            missed[label] = missed.get(label, 0) + int((~ev.reached).sum())
    return {"stage1_4096": stage1, f"evaluate_{MISSED_SEEDS}x8192_missed": missed}


MISSED_SEEDS = 6  # target sets (seeds 0..5) of 8192 targets each for the missed counts


def table5_groups(lib, groups: int, budget: int) -> dict:
    """Per group: the paper-acceptance GA design and its physical re-check (payload 0, 1 kg),
    and GA searches with the physical checks (payload 0, 1 kg)."""
    rows = []
    for g, tasks in enumerate(make_groups(groups, seed=0)):
        key = 1000 + g
        paper = search(tasks, lib, method="ga", budget=budget, key=key, progress=False,
                       constraints="paper")  # fmt: skip
        row = {"group": g, "paper": bool(paper.feasible), "paper_design": list(paper.design)}
        for pay in (0.0, 1.0):
            t = tasks.replace(payload=np.full(len(tasks), pay))
            ev = evaluate(lib, paper.design, t, key=jax.random.PRNGKey(key))
            row[f"paper_design_physical_{pay:g}kg"] = bool(ev.reached.all())
            phys = search(t, lib, method="ga", budget=budget, key=key, progress=False)
            row[f"physical_search_{pay:g}kg"] = bool(phys.feasible)
        rows.append(row)
        print(row, flush=True)
    count = {k: sum(r[k] for r in rows) for k in rows[0] if k not in ("group", "paper_design")}
    return {"groups": groups, "budget": budget, "feasible_counts": count, "rows": rows}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--groups", type=int, default=10)
    ap.add_argument("--budget", type=int, default=300)
    ap.add_argument(
        "--out", default=str(ROOT / "experiments" / "results" / "feasibility_bench.json")
    )
    ap.add_argument("--parts", nargs="+", choices=PARTS, default=DEFAULT_PARTS)
    ap.add_argument("--old", type=Path, help="part versions: the checkout to compare with")
    args = ap.parse_args()
    if "versions" in args.parts and args.old is None:
        ap.error("--parts versions needs --old DIR (a checkout of the version to compare with)")
    lib = load_library(default_library_path())
    command = (
        f"python experiments/bench_feasibility.py --groups {args.groups} --budget {args.budget}"
    )
    if args.parts != DEFAULT_PARTS:
        out = Path(args.out).resolve()
        out = out.relative_to(ROOT) if out.is_relative_to(ROOT) else out
        command += f" --parts {' '.join(args.parts)} --out {out}"
    if "versions" in args.parts:
        command += f" --old <{_describe_checkout(args.old)}>"
    result = {"command": command, "machine": machine(), "load_average_1_5_15": os.getloadavg()}
    if "ik" in args.parts:
        result["ik_path"] = ik_path(lib)
    if "scorer" in args.parts:
        result["scorer_path"] = scorer_path(lib)
    if "table5" in args.parts:
        result["table5_groups"] = table5_groups(lib, args.groups, args.budget)
    if "reseeds" in args.parts:
        result["reseeds"] = reseed_path(lib)
    if "tiles" in args.parts:
        result["tiles"] = tile_path(lib)
    if "versions" in args.parts:
        result["versions"] = versions_path(args.old)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}\n")
    _print_tables(result)
    return 0


def _print_tables(result: dict) -> None:
    ik, sc, t5 = (result.get(k) for k in ("ik_path", "scorer_path", "table5_groups"))
    print("| path | paper | physical | cost |\n|---|---|---|---|")
    for label, r in (ik or {}).items():
        print(f"| evaluate ({label}), 8192 FK targets [targets/s] | "
              f"{r['paper']['targets_per_s']:,.0f} | {r['physical']['targets_per_s']:,.0f} | "
              f"{100 * r['throughput_cost']:.0f}% (rounds: "
              f"{100 * r['throughput_cost_median_of_round_ratios']:.0f}%) |")  # fmt: skip
        print(f"| evaluate ({label}) reached share | {100 * r['paper']['reached_share']:.1f}% | "
              f"{100 * r['physical']['reached_share']:.1f}% | |")  # fmt: skip
    if sc:
        print(f"| reach_batch, 64 designs x demo tasks [ms] | {sc['paper']['median_ms']:.0f} | "
              f"{sc['physical']['median_ms']:.0f} | {sc['slowdown']:.1f}x |")  # fmt: skip
        print(f"| reach_batch first call (compile) [s] | {sc['paper']['first_call_s']:.1f} | "
              f"{sc['physical']['first_call_s']:.1f} | |")  # fmt: skip
        r = sc["physical_reseeds"]
        print(f"\nscorer with 3 re-seed rounds: {r['median_ms']:.0f} ms "
              f"({sc['reseeds_slowdown']:.2f}x the physical checks without), "
              f"{r['design_task_pairs_reached']} design-task pairs reached "
              f"(without: {sc['physical']['design_task_pairs_reached']})")  # fmt: skip
    if t5:
        print(f"\nTable 5 groups ({t5['groups']}, GA budget {t5['budget']}): "
              f"{t5['feasible_counts']}")  # fmt: skip
    if "reseeds" in result:
        print("\n| first stage, 4096 targets | ms per call | reached |\n|---|---|---|")
        for k, r in result["reseeds"]["stage1_4096"].items():
            print(f"| {k} | {r['median_ms']:.1f} | {100 * r['reached_share']:.1f}% |")
        key = f"evaluate_{MISSED_SEEDS}x8192_missed"
        print(f"\nmissed of {MISSED_SEEDS} x 8192: {result['reseeds'][key]}")
    if "tiles" in result:
        print(
            "\n| lanes checked of 4096 | "
            + " | ".join(f"tile {t}" for t in result["tiles"]["sum_ms"])
            + " |"
        )
        print("|---|" + "---|" * len(result["tiles"]["sum_ms"]))
        for k, row in result["tiles"].items():
            if k.endswith("_ms"):
                print(
                    f"| {k[:-3].replace('_', ' ')} [ms] | "
                    + " | ".join(f"{v:.2f}" for v in row.values())
                    + " |"
                )
    if "versions" in result:
        vs = result["versions"]
        print("\n| version, 8192 feasible-pose targets | paper [targets/s] | physical | cost |")
        print("|---|---|---|---|")
        for v in ("this", "old"):
            r = vs[v]
            print(f"| {v} | {r['paper']['targets_per_s']:,.0f} | "
                  f"{r['physical']['targets_per_s']:,.0f} | {100 * r['throughput_cost']:.0f}% "
                  f"(rounds: {100 * r['throughput_cost_median_of_round_ratios']:.0f}%) |")  # fmt: skip
        print(
            f"\nphysical checks, this vs old: {vs['physical_speedup_median_of_round_ratios']:.2f}x"
        )


if __name__ == "__main__":
    sys.exit(main())
