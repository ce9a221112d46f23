"""Benchmark of the batched DLS IK solver: targets/s, DLS iterations/s, success, compile time.

Writes experiments/results/ik_bench.json and prints a markdown table. Targets are forward
kinematics of random in-limit joint angles; success (1 cm, 0.01, within limits) is re-checked in
float64 numpy FK. Run: python experiments/bench_ik.py [--quick]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from benchutil import cpu_model

from modarm_jax import ik
from modarm_jax.kinematics import reference_6dof, serial_chain

EPS_P, EPS_N = 0.01, 0.01


def chain_12dof(num_slots: int = 15):
    """A 12-joint arm (alternating z / y axes, 0.12 m links, 1.4 m reach) for redundancy tests."""
    d = np.deg2rad
    return serial_chain(
        axes=[(0, 0, 1), (0, 1, 0)] * 6,
        offsets=[(0, 0, 0)] + [(0, 0, 0.12)] * 11,
        limits=[(-d(160), d(160)), (-d(120), d(120))] * 6,
        tool_offset=(0, 0, 0.08),
        num_slots=num_slots,
    )


def numpy_fk(chain, q):
    """float64 batched FK: q [N,S] -> tool position [N,3], tool z-axis [N,3]."""
    N = q.shape[0]
    R = np.tile(np.eye(3), (N, 1, 1))
    p = np.zeros((N, 3))
    for k in range(chain.lower.shape[0]):
        c, s = np.cos(q[:, k]), np.sin(q[:, k])
        Rz = np.zeros((N, 3, 3))
        Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = c, -s, s, c, 1
        p = p + R @ np.asarray(chain.pos[k], np.float64)
        R = R @ np.asarray(chain.rot[k], np.float64) @ Rz
    pt = p + R @ np.asarray(chain.tool_pos, np.float64)
    return pt, (R @ np.asarray(chain.tool_rot, np.float64))[:, :, 2]


def success_float64(chain, q, p, n):
    pt, nt = numpy_fk(chain, np.asarray(q, np.float64))
    lo, hi = np.asarray(chain.lower), np.asarray(chain.upper)
    within = np.all((q >= lo) & (q <= hi), axis=1)
    ok = (np.linalg.norm(pt - p, axis=1) <= EPS_P) & (1 - np.sum(nt * n, 1) <= EPS_N)
    return float(np.mean(ok & within))


def bench_case(name, chain, batch, config, params, repeats, rng, per_lane=False, two_stage=True):
    S = chain.lower.shape[0]
    q_true = rng.uniform(chain.lower, chain.upper, size=(batch, S))
    p, n = numpy_fk(chain, q_true)
    chain_j = jax.tree.map(jnp.asarray, ik.as_f32_chain(chain))
    if per_lane:  # the same chain copied into every lane (as when each target has its design)
        chain_j = jax.tree.map(lambda x: jnp.broadcast_to(x, (batch, *x.shape)) + 0, chain_j)
    p_j, n_j = jnp.asarray(p, jnp.float32), jnp.asarray(n, jnp.float32)
    t0 = time.perf_counter()
    r = ik.solve(chain_j, p_j, n_j, jax.random.key(0), config=config, params=params)
    r.q.block_until_ready()
    compile_s = time.perf_counter() - t0
    times = []
    for i in range(repeats):
        t0 = time.perf_counter()
        r = ik.solve(chain_j, p_j, n_j, jax.random.key(i + 1), config=config, params=params)
        r.q.block_until_ready()
        times.append(time.perf_counter() - t0)
    t = float(np.median(times))
    rounds = -(-config.iterations // config.reseed_every) if config.reseed_every > 0 else 1
    iters = rounds * config.reseed_every if config.reseed_every > 0 else config.iterations
    row = {
        "chain": name,
        "slots": S,
        "batch": batch,
        "iterations": iters,
        "restarts": config.restarts,
        "reseed_every": config.reseed_every,
        "compile_plus_first_call_s": compile_s,
        "median_s": t,
        "times_s": times,
        "targets_per_s": batch / t,
        "dls_iterations_per_s": batch * config.restarts * iters / t,
        "success_1stage": success_float64(chain, np.asarray(r.q), p, n),
        "reported_reached_1stage": float(np.mean(r.reached)),
    }
    if (
        two_stage and batch >= 256
    ):  # two-stage: re-solve the failures with more starts (host-side step)
        ik.solve_two_stage(chain_j, p_j, n_j, jax.random.key(99), config=config, params=params)
        times2 = []
        for i in range(repeats):
            t0 = time.perf_counter()
            r2 = ik.solve_two_stage(
                chain_j, p_j, n_j, jax.random.key(100 + i), config=config, params=params
            )
            times2.append(time.perf_counter() - t0)
        t2 = float(np.median(times2))
        row.update(
            two_stage_median_s=t2,
            two_stage_targets_per_s=batch / t2,
            success_2stage=success_float64(chain, np.asarray(r2.q), p, n),
        )
    return row


def xla_settings_ab(config, params, repeats) -> list[dict]:
    """The 15-slot chain at batch 4096, shared and copied per lane, in fresh processes with and
    without modarm_jax's XLA settings (_xla.configure_xla), side by side in this run."""
    import subprocess
    import sys

    rows = []
    for per_lane in (False, True):
        for on in (True, False):
            env = dict(os.environ)
            env.pop("MODARM_NO_XLA_FLAGS", None)
            env["XLA_FLAGS"] = ""  # this process's XLA_FLAGS already hold the settings
            if not on:
                env["MODARM_NO_XLA_FLAGS"] = "1"
            cmd = [sys.executable, __file__, "--ab-case", "per_lane" if per_lane else "shared"]
            cmd += ["--repeats", str(repeats)]
            out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True)
            row = json.loads(out.stdout.strip().splitlines()[-1])
            row.update(xla_settings=on, per_lane_chain=per_lane)
            rows.append(row)
            print(json.dumps({k: v for k, v in row.items() if k != "times_s"}), flush=True)
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="small batches, one repeat")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--reseed-every", type=int, default=None, help="override IKConfig.reseed_every")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "ik_bench.json"))
    ap.add_argument("--ab-case", choices=["shared", "per_lane"], help=argparse.SUPPRESS)
    args = ap.parse_args()
    config = ik.IKConfig(floor=False)  # synthetic chains have no collision geometry
    if args.reseed_every is not None:
        config = dataclasses.replace(config, reseed_every=args.reseed_every)
    params = ik.IKParams(eps_p=EPS_P, eps_n=EPS_N)
    if args.ab_case:  # one row of xla_settings_ab, in this (fresh) process
        row = bench_case(
            "6dof-padded", reference_6dof(15), 4096, config, params, args.repeats,
            np.random.default_rng(0), per_lane=args.ab_case == "per_lane", two_stage=False,
        )  # fmt: skip
        row["XLA_FLAGS"] = os.environ.get("XLA_FLAGS", "")
        print(json.dumps(row))
        return
    batches = [1, 256] if args.quick else [1, 256, 4096, 16384]
    repeats = 1 if args.quick else args.repeats
    chains = [
        ("6dof", reference_6dof(6)),
        ("6dof-padded", reference_6dof(15)),
        ("12dof", chain_12dof(15)),
    ]
    rng = np.random.default_rng(0)
    rows = []
    for name, chain in chains:
        for b in batches:
            row = bench_case(name, chain, b, config, params, repeats, rng)
            rows.append(row)
            print(json.dumps({k: v for k, v in row.items() if k != "times_s"}), flush=True)
    ab = [] if args.quick else xla_settings_ab(config, params, repeats)
    result = {
        "jax_version": jax.__version__,
        "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(),
        "tolerance": {"eps_p_m": EPS_P, "eps_n": EPS_N},
        "config": config.__dict__,
        "params": {k: float(v) for k, v in params.__dict__.items()},
        "note": "median over repeats; machine shared with other jobs, expect 15-30% noise",
        "results": rows,
        "xla_settings_ab": ab,
        "pybullet": None,  # filled in by the pybullet comparison script
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2))
    print()
    print(
        "| chain | slots | batch | targets/s | M DLS iter/s | success 1-stage | 2-stage t/s | "
        "success 2-stage | compile s |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['chain']} | {r['slots']} | {r['batch']} | {r['targets_per_s']:,.0f} | "
            f"{r['dls_iterations_per_s'] / 1e6:.1f} | {r['success_1stage']:.4f} | "
            f"{r.get('two_stage_targets_per_s', float('nan')):,.0f} | "
            f"{r.get('success_2stage', float('nan')):.4f} | {r['compile_plus_first_call_s']:.1f} |"
        )

    if ab:
        print()
        print("| 15 slots, batch 4096 | XLA settings | M DLS iter/s | targets/s |")
        print("|---|---|---|---|")
        for r in ab:
            kind = "chain per lane" if r["per_lane_chain"] else "shared chain"
            print(
                f"| {kind} | {'on' if r['xla_settings'] else 'off'} | "
                f"{r['dls_iterations_per_s'] / 1e6:.1f} | {r['targets_per_s']:,.0f} |"
            )


if __name__ == "__main__":
    main()
