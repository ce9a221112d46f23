"""Shared test helpers: repository paths, random designs and a MuJoCo forward-kinematics
reference for the tiny library of urdfs.py."""

from __future__ import annotations

from pathlib import Path

import mujoco

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "tests" / "data"

# a design of the tiny library that reaches known poses, and the search shapes used with it
KNOWN = ("base", "roll", "pitch", "link_300", "gripper")
MAXM = 5
BATCH = (64,)


def random_designs(lib, rng, n, max_len=10):
    bases = [m.name for m in lib.modules if m.kind == "base"]
    mids = [m.name for m in lib.modules if m.kind != "base" and not m.end_effector]
    ees = [m.name for m in lib.modules if m.end_effector]
    out = []
    for _ in range(n):
        k = int(rng.integers(1, max_len - 1))
        names = [rng.choice(bases), *rng.choice(mids, size=k), rng.choice(ees)]
        out.append(lib.design([str(x) for x in names]))
    return out


def mujoco_fk(library, names, q):
    """Tool position and z-axis of a design at q from MuJoCo C (the full MJCF)."""
    from modarm_jax.compiler import design_mjcf

    m = mujoco.MjModel.from_xml_string(design_mjcf(library.design(names)))
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    return d.site_xpos[0].copy(), d.site_xmat[0].reshape(3, 3)[:, 2].copy()
