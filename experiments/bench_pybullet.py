"""IK side by side: modarm_jax's batched DLS vs pybullet's calculateInverseKinematics.

Both solve the same FK-generated targets of one 6-joint design of the bundled library, pybullet on
the exported URDF. Success is re-checked for both with MuJoCo C (float64) on the exported MJCF:
position error <= 1 cm, 1 - n.n_ee <= 0.01, joints within limits (and, for modarm_jax, no
obstacle: there are none here). Also times the paper's per-design loop (loadURDF + one IK +
removeBody). Writes experiments/results/ik_vs_pybullet.json and prints a markdown table.

    python experiments/bench_pybullet.py [--targets 2000] [--batch 4096]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from benchutil import cpu_model

from modarm_jax import load_library
from modarm_jax.compiler import compile_chain, design_mjcf, write_urdf
from modarm_jax.ik import IKConfig, IKParams, solve, solve_two_stage
from modarm_jax.kinematics import trim_spheres

ROOT = Path(__file__).resolve().parent.parent
DESIGN = ["base_pedestal", "shoulder", "elbow", "link_350", "elbow", "link_350", "wrist",
          "elbow", "wrist", "gripper"]  # fmt: skip
EPS_P, EPS_N = 0.01, 0.01


class MjCheck:
    """Float64 success check with MuJoCo C on the full MJCF."""

    def __init__(self, design):
        self.m = mujoco.MjModel.from_xml_string(design_mjcf(design))
        self.d = mujoco.MjData(self.m)

    def pose(self, q):
        self.d.qpos[:] = q
        mujoco.mj_kinematics(self.m, self.d)
        return self.d.site_xpos[0].copy(), self.d.site_xmat[0].reshape(3, 3).copy()

    def success(self, q, p, n):
        pe, Re = self.pose(q)
        lo, hi = self.m.jnt_range[:, 0], self.m.jnt_range[:, 1]
        within = bool(np.all(q >= lo - 1e-9) & np.all(q <= hi + 1e-9))
        ok = np.linalg.norm(pe - p) <= EPS_P and 1 - Re[:, 2] @ n <= EPS_N
        return bool(ok), within


def targets(check: MjCheck, n: int, rng) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    lo, hi = check.m.jnt_range[:, 0], check.m.jnt_range[:, 1]
    P, N, Q = [], [], []
    for _ in range(n):
        q = rng.uniform(lo, hi)
        p, R = check.pose(q)
        P.append(p)
        N.append(R[:, 2])
        Q.append(mujoco_quat_xyzw(R))
    return np.array(P), np.array(N), np.array(Q)


def mujoco_quat_xyzw(R) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R).ravel())
    return np.array([q[1], q[2], q[3], q[0]])


def run_pybullet(urdf: Path, P, Qxyzw, check, nullspace: bool, damping: float):
    import pybullet as pb

    cid = pb.connect(pb.DIRECT)
    body = pb.loadURDF(str(urdf), useFixedBase=True, physicsClientId=cid)
    movable, tool = [], None
    for j in range(pb.getNumJoints(body, physicsClientId=cid)):
        info = pb.getJointInfo(body, j, physicsClientId=cid)
        if info[2] == pb.JOINT_REVOLUTE:
            movable.append(j)
        if info[12].decode() == "tool":
            tool = j
    lo = check.m.jnt_range[:, 0].tolist()
    hi = check.m.jnt_range[:, 1].tolist()
    kw = dict(maxNumIterations=100, residualThreshold=1e-4, jointDamping=[damping] * len(movable))
    if nullspace:
        kw.update(lowerLimits=lo, upperLimits=hi, jointRanges=[h - lo_ for lo_, h in zip(lo, hi, strict=True)],
                  restPoses=[0.0] * len(movable))  # fmt: skip
    sols = []
    t0 = time.perf_counter()
    for p, q in zip(P, Qxyzw, strict=True):
        for j in movable:  # every solve starts from zero, like a freshly loaded design
            pb.resetJointState(body, j, 0.0, physicsClientId=cid)
        sols.append(
            pb.calculateInverseKinematics(
                body, tool, p.tolist(), q.tolist(), physicsClientId=cid, **kw
            )
        )
    dt = time.perf_counter() - t0
    pb.disconnect(cid)
    return np.array(sols), dt


def per_design_loop(urdf: Path, P, Qxyzw, n: int) -> float:
    """The paper's pipeline per candidate design: loadURDF + one IK + removeBody [designs/s]."""
    import pybullet as pb

    cid = pb.connect(pb.DIRECT)
    t0 = time.perf_counter()
    for i in range(n):
        body = pb.loadURDF(str(urdf), useFixedBase=True, physicsClientId=cid)
        tool = pb.getNumJoints(body, physicsClientId=cid) - 1
        pb.calculateInverseKinematics(body, tool, P[i % len(P)].tolist(), Qxyzw[i % len(P)].tolist(),
                                      maxNumIterations=100, residualThreshold=1e-4, physicsClientId=cid)  # fmt: skip
        pb.removeBody(body, physicsClientId=cid)
    dt = time.perf_counter() - t0
    pb.disconnect(cid)
    return n / dt


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--targets", type=int, default=2000, help="targets for pybullet")
    ap.add_argument("--batch", type=int, default=4096, help="targets for modarm_jax")
    ap.add_argument("--out", default=str(ROOT / "experiments/results/ik_vs_pybullet.json"))
    args = ap.parse_args()

    lib = load_library(ROOT / "library")
    design = lib.design(DESIGN)
    check = MjCheck(design)
    rng = np.random.default_rng(0)
    P, N, Qxyzw = targets(check, max(args.targets, args.batch), rng)
    tmp = Path(tempfile.mkdtemp())
    urdf = write_urdf(design, tmp / "arm.urdf")
    rows = []

    # --- pybullet
    for nullspace in (False, True):
        best = None
        for damping in (0.001, 0.01, 0.1):  # jointDamping tuned on the same targets
            sols, dt = run_pybullet(
                urdf, P[: args.targets], Qxyzw[: args.targets], check, nullspace, damping
            )
            flags = [check.success(q, p, n) for q, p, n in zip(sols, P, N, strict=False)]
            raw = np.mean([f[0] for f in flags])
            lim = np.mean([f[0] and f[1] for f in flags])
            row = {
                "tool": "pybullet "
                + ("(null-space limits)" if nullspace else "calculateInverseKinematics"),
                "jointDamping": damping,
                "targets": args.targets,
                "solves_per_s": args.targets / dt,
                "success_raw": float(raw),
                "success_within_limits": float(lim),
            }
            if best is None or row["success_within_limits"] > best["success_within_limits"]:
                best = row
        rows.append(best)
    designs_per_s = per_design_loop(urdf, P, Qxyzw, 300)

    # --- modarm_jax on the same design and the same targets (first `batch`)
    chain = jax.tree.map(jnp.asarray, trim_spheres([compile_chain(design, num_slots=8)])[0])
    prm = IKParams(eps_p=EPS_P, eps_n=EPS_N)
    B = args.batch
    tp, td = jnp.asarray(P[:B], jnp.float32), jnp.asarray(N[:B], jnp.float32)
    for cfg, name in ((IKConfig(restarts=1), "1 start"), (IKConfig(restarts=4), "4 starts")):
        t0 = time.perf_counter()
        jax.block_until_ready(solve(chain, tp, td, jax.random.PRNGKey(0), None, cfg, prm))
        compile_s = time.perf_counter() - t0
        times = []
        for r in range(3):
            t0 = time.perf_counter()
            res = jax.block_until_ready(
                solve(chain, tp, td, jax.random.PRNGKey(r + 1), None, cfg, prm)
            )
            times.append(time.perf_counter() - t0)
        solve_two_stage(chain, tp, td, jax.random.PRNGKey(8), None, cfg, prm)  # compile stage 2
        t0 = time.perf_counter()
        res2 = solve_two_stage(chain, tp, td, jax.random.PRNGKey(9), None, cfg, prm)
        t2 = time.perf_counter() - t0
        for label, r_, dt in (
            (name, res, float(np.median(times))),
            (name + " + stage 2", res2, t2),
        ):
            q = np.asarray(r_.q)[:, : design.num_joints]
            flags = [check.success(qq, p, n) for qq, p, n in zip(q, P[:B], N[:B], strict=True)]
            rows.append(
                {
                    "tool": f"modarm_jax DLS ({label})",
                    "targets": B,
                    "solves_per_s": B / dt,
                    "success_raw": float(np.mean([f[0] for f in flags])),
                    "success_within_limits": float(np.mean([f[0] and f[1] for f in flags])),
                    "compile_s": compile_s,
                }
            )

    out = {
        "command": "python experiments/bench_pybullet.py "
        + f"--targets {args.targets} --batch {args.batch}",
        "design": DESIGN,
        "num_joints": design.num_joints,
        "criteria": {
            "eps_p_m": EPS_P,
            "eps_n": EPS_N,
            "within_limits": True,
            "checked_with": "MuJoCo C float64",
        },
        "pybullet_settings": {
            "maxNumIterations": 100,
            "residualThreshold": 1e-4,
            "start": "q = 0",
            "target": "full pose (position + quaternion) from FK",
        },  # fmt: skip
        "paper_per_design_loop_designs_per_s": designs_per_s,
        "rows": rows,
        "machine": {
            "cpu": cpu_model(),
            "cores": __import__("os").cpu_count(),
            "jax": jax.__version__,
        },
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print("| tool | solves/s | success | success within limits |")
    print("|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['tool']} | {r['solves_per_s']:,.0f} | {100 * r['success_raw']:.1f}% | {100 * r['success_within_limits']:.1f}% |"
        )
    print(f"paper's per-design loop (loadURDF + IK + removeBody): {designs_per_s:,.0f} designs/s")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
