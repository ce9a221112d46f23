"""Shared test helpers: repository paths, random designs and a MuJoCo forward-kinematics
reference for the tiny library of urdfs.py."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "tests" / "data"

# a design of the tiny library that reaches known poses, and the search shapes used with it
KNOWN = ("base", "roll", "pitch", "link_300", "gripper")
MAXM = 5
BATCH = (64,)


def designs_with_joints(lib, first, n: int, seed: int, max_joints: int):
    """The design `first` (module names), then random designs of lib (up to 12 modules) with
    2..max_joints joints: n designs in all."""
    from modarm_jax.design_search.space import random_design

    rng = np.random.default_rng(seed)
    designs = [lib.design(first)]
    while len(designs) < n:
        d = lib.design(random_design(rng, lib, 12))
        if 2 <= d.num_joints <= max_joints:
            designs.append(d)
    return designs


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
