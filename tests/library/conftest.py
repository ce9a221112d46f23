"""Fixtures of the Timor import tests: the fixture modules.json (tests/data/timor_modules.json,
written by tests/data/make_timor_modules.py), its import and the imported library, and the
rotation and tool-pose helpers the checks chain by hand.

The fixture holds a massless base, a one-joint and a two-joint (PowerBall-like) module, a passive
link with an STL mesh, an 80->50 mm flange adapter, two end-effectors (80 and 50 mm) and two
unsupported modules (a prismatic axis and a three-connector hub).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import DATA

from modarm_jax.library import import_timor

FIXTURE = DATA / "timor_modules.json"


@pytest.fixture(scope="session")
def timor_json():
    """The path of the fixture modules.json."""
    return FIXTURE


@pytest.fixture(scope="session")
def timor_data() -> dict:
    return json.loads(FIXTURE.read_text())


@pytest.fixture(scope="session")
def report(tmp_path_factory):
    return import_timor(FIXTURE, tmp_path_factory.mktemp("timor") / "lib", skip_unsupported=True)


@pytest.fixture(scope="session")
def lib(report):
    return report.library


def _rot(axis, q):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + np.sin(q) * K + (1 - np.cos(q)) * K @ K
    return T


def _our_tool_pose(lib, names, q) -> np.ndarray:
    T, k = np.eye(4), 0
    for n in names:
        m = lib[n]
        for pj in m.joints:
            T = T @ pj.T_seg_joint @ _rot(pj.axis, q[k])
            k += 1
        T = T @ m.T_seg_out
    return T


@pytest.fixture(scope="session")
def rot():
    """rot(axis, q): the 4x4 rotation by q [rad] about axis (Rodrigues)."""
    return _rot


@pytest.fixture(scope="session")
def tool_pose():
    """tool_pose(lib, names, q): the tool pose of a design chained from the library's module
    data (path joints and output frames), in float64."""
    return _our_tool_pose
