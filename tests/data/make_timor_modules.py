"""Write timor_modules.json, the Timor-format test library of tests/test_timor_import.py.

Run from the repository root: python tests/data/make_timor_modules.py (deterministic). The
modules follow the layout of timor-python's sample libraries (IMPROV, geometric primitives):
proximal connectors female and turned by Rx(pi) (z out of the body), distal ones male.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def rot(axis: str, a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    T = np.eye(4)
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    T[i, i], T[i, j], T[j, i], T[j, j] = c, -s, s, c
    return T


def tr(x: float, y: float, z: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def pose(T: np.ndarray) -> list:
    return [[float(v) for v in row] for row in T]


def header(mid: str, name: str) -> dict:
    return {"ID": mid, "name": name, "date": "2024-01-01", "author": ["modarm_jax tests"],
            "email": ["none"], "affiliation": ["none"], "cost": 0.0}  # fmt: skip


def conn(cid, T, gender, ctype="flange", size=(0.08,)) -> dict:
    return {"ID": cid, "pose": pose(T), "gender": gender, "type": ctype, "size": list(size)}


def geo(kind: str, T: np.ndarray, **par) -> dict:
    return {"type": kind, "parameters": par, "pose": pose(T)}


def body(bid, mass, com, inertia, connectors=(), collision=()) -> dict:
    I = np.diag(inertia) if np.ndim(inertia) == 1 else np.asarray(inertia)
    return {"ID": bid, "mass": mass, "inertia": I.tolist(), "r_com": list(com),
            "connectors": list(connectors), "collision": list(collision),
            "visual": list(collision)}  # fmt: skip


def joint(jid, parent, child, T_parent, T_child, lower, upper, jtype="revolute", torque=30.0,
          velocity=2.0) -> dict:  # fmt: skip
    return {"ID": jid, "parent": parent, "child": child, "type": jtype, "passive": False,
            "poseParent": pose(T_parent), "poseChild": pose(T_child),
            "limits": {"positionLower": lower, "positionUpper": upper, "peakTorque": torque,
                       "velocity": velocity, "acceleration": float("inf")},
            "gearRatio": 100.0, "motorInertia": 1e-5, "frictionCoulomb": 0.0,
            "frictionViscous": 0.0}  # fmt: skip


PROX = rot("x", np.pi)  # a proximal connector: z out of the body, towards the base

MODULES = [
    {  # massless base (like IMPROV's): world connector + a 30 deg twisted output flange
        "header": header("100", "Pedestal Base"),
        "bodies": [
            body(
                "100_body",
                0.0,
                (0, 0, 0),
                (0, 0, 0),
                [
                    conn("100_base", PROX, "f", "base", ()),
                    conn("100_out", tr(0, 0, 0.25) @ rot("z", np.pi / 6), "m"),
                ],
                [geo("box", tr(0, 0, 0.125), x=0.1, y=0.1, z=0.25)],
            )
        ],  # fmt: skip
        "joints": [],
    },
    {  # one pitch joint between two bodies (joint axis = proximal body y)
        "header": header("200", "Revolute Joint"),
        "bodies": [
            body(
                "200_proximal",
                0.4,
                (0, 0, -0.02),
                (1e-3, 1e-3, 5e-4),
                [conn("200_in", tr(0, 0, -0.075) @ PROX, "f")],
                [geo("cylinder", np.eye(4), r=0.04, z=0.15)],
            ),  # fmt: skip
            body(
                "200_distal",
                0.35,
                (0.0, 0.0, 0.03),
                [[1e-3, 1e-5, 0.0], [1e-5, 9e-4, 0.0], [0.0, 0.0, 4e-4]],
                [conn("200_out", tr(0, 0, 0.075), "m")],
                [
                    geo("cylinder", np.eye(4), r=0.04, z=0.15),
                    geo("sphere", tr(0, 0, -0.075), r=0.04),
                ],
            ),  # fmt: skip
        ],
        "joints": [
            joint(
                "200_joint",
                "200_proximal",
                "200_distal",
                tr(0, 0, 0.075) @ rot("x", -np.pi / 2),
                rot("x", np.pi / 2) @ tr(0, 0, 0.075),
                -2.0,
                2.2,
            )
        ],  # fmt: skip
    },
    {  # two joints (the layout of IMPROV's PowerBall PB21)
        "header": header("300", "PowerBall PB"),
        "bodies": [
            body(
                "300_body_1",
                0.0,
                (0, 0, 0),
                (0, 0, 0),
                [conn("300_proximal_connector", PROX, "f")],
                [geo("cylinder", tr(0, 0, 0.0225), r=0.045, z=0.045)],
            ),  # fmt: skip
            body(
                "300_body_2",
                3.9,
                (0.0, 0.018, -0.082),
                (0.042799, 0.037801, 0.010997),
                [],
                [geo("sphere", tr(0, 0, -0.1163), r=0.09)],
            ),  # fmt: skip
            body(
                "300_body_3",
                0.1,
                (0, 0, 0.01),
                (3.07e-5, 3.07e-5, 3.31e-5),
                [conn("300_distal_connector", np.eye(4), "m")],
                [geo("cylinder", tr(0, 0, -0.0225), r=0.045, z=0.045)],
            ),  # fmt: skip
        ],
        "joints": [
            joint(
                "300_joint_1",
                "300_body_1",
                "300_body_2",
                np.eye(4),
                [[1, 0, 0, 0], [0, 0, 1, 0.1013], [0, -1, 0, 0.1013], [0, 0, 0, 1]],
                -2.9,
                2.9,
                torque=75.5,
                velocity=0.0,
            ),  # fmt: skip
            joint(
                "300_joint_2",
                "300_body_2",
                "300_body_3",
                np.eye(4),
                np.eye(4),
                -2.0,
                2.5,
                torque=75.5,
                velocity=0.0,
            ),  # fmt: skip
        ],
    },
    {  # passive link with a mesh collision (meshes/link_300.stl, a 0.08 x 0.08 x 0.3 box)
        "header": header("400", "Straight Link 300"),
        "bodies": [
            body(
                "400",
                0.8,
                (0, 0, 0),
                (6e-3, 6e-3, 1e-3),
                [
                    conn("400_proximal", tr(0, 0, -0.15) @ PROX, "f"),
                    conn("400_distal", tr(0, 0, 0.15), "m"),
                ],
                [
                    {
                        "type": "mesh",
                        "pose": pose(np.eye(4)),
                        "parameters": {"file": "meshes/link_300.stl", "scale": [1.0, 1.0, 1.0]},
                    }
                ],
            )
        ],  # fmt: skip
        "joints": [],
    },
    {  # 80 mm -> 50 mm flange adapter: only the small gripper fits after it
        "header": header("450", "Adapter 80-50"),
        "bodies": [
            body(
                "450",
                0.1,
                (0, 0, 0.015),
                (2e-5, 2e-5, 3e-5),
                [conn("450_in", PROX, "f"), conn("450_out", tr(0, 0, 0.03), "m", size=(0.05,))],
                [geo("cylinder", tr(0, 0, 0.015), r=0.04, z=0.03)],
            )
        ],  # fmt: skip
        "joints": [],
    },
    {  # end-effector: eef connector = TCP; its finger mesh file is missing (fallback box)
        "header": header("500", "Gripper"),
        "bodies": [
            body(
                "500",
                0.3,
                (0, 0, 0.05),
                (4e-4, 4e-4, 1e-4),
                [
                    conn("500_in", PROX, "f"),
                    conn("500_tcp", tr(0, 0, 0.12) @ rot("z", np.pi / 2), "m", "eef", ()),
                ],
                [
                    geo("box", tr(0, 0, 0.05), x=0.04, y=0.06, z=0.1),
                    {
                        "type": "mesh",
                        "pose": pose(tr(0, 0, 0.11)),
                        "parameters": {"file": "meshes/finger.stl", "scale": [1, 1, 1]},
                    },
                ],
            )
        ],  # fmt: skip
        "joints": [],
    },
    {
        "header": header("550", "Small Gripper"),
        "bodies": [
            body(
                "550",
                0.1,
                (0, 0, 0.02),
                (1e-5, 1e-5, 1e-5),
                [
                    conn("550_in", PROX, "f", size=(0.05,)),
                    conn("550_tcp", tr(0, 0, 0.05), "m", "eef", ()),
                ],
                [geo("sphere", tr(0, 0, 0.02), r=0.02)],
            )
        ],  # fmt: skip
        "joints": [],
    },
    {  # unsupported: a prismatic joint (geometric_primitive_modules' "Prismatic Joint")
        "header": header("600", "Linear Axis"),
        "bodies": [
            body(
                "600_proximal",
                0.26,
                (0, 0, 0),
                (4e-4, 4e-4, 3e-4),
                [conn("600_in", tr(0, 0, -0.05) @ PROX, "f")],
                [geo("cylinder", np.eye(4), r=0.04, z=0.1)],
            ),  # fmt: skip
            body(
                "600_distal",
                0.34,
                (0, 0, 0),
                (1e-3, 1e-3, 3e-4),
                [conn("600_out", tr(0, 0, 0.08), "m")],
                [geo("cylinder", np.eye(4), r=0.032, z=0.16)],
            ),  # fmt: skip
        ],
        "joints": [
            joint(
                "600_slide",
                "600_proximal",
                "600_distal",
                tr(0, 0, 0.05),
                tr(0, 0, 0.02),
                0.0,
                0.06,
                jtype="prismatic",
            )
        ],  # fmt: skip
    },
    {  # unsupported: three connectors (a branching T piece)
        "header": header("700", "T Hub"),
        "bodies": [
            body(
                "700",
                0.2,
                (0, 0, 0),
                (1e-4, 1e-4, 1e-4),
                [
                    conn("700_in", PROX, "f"),
                    conn("700_a", tr(0, 0, 0.05), "m"),
                    conn("700_b", tr(0.05, 0, 0) @ rot("y", np.pi / 2), "m"),
                ],
                [geo("box", np.eye(4), x=0.1, y=0.05, z=0.05)],
            )
        ],  # fmt: skip
        "joints": [],
    },
]


def stl_box(sx: float, sy: float, sz: float) -> str:
    """ASCII STL of an origin-centred box (12 triangles)."""
    c = np.array([[x, y, z] for x in (-sx / 2, sx / 2) for y in (-sy / 2, sy / 2)
                  for z in (-sz / 2, sz / 2)])  # fmt: skip
    faces = [(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1),
             (2, 3, 7), (2, 7, 6), (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)]  # fmt: skip
    out = ["solid box"]
    for f in faces:
        out += ["  facet normal 0 0 0", "    outer loop"]
        out += [f"      vertex {c[i][0]:g} {c[i][1]:g} {c[i][2]:g}" for i in f]
        out += ["    endloop", "  endfacet"]
    return "\n".join(out + ["endsolid box"]) + "\n"


def main() -> None:
    data = {"ignore_collisions": "rigid_via_joint", "modules": MODULES}
    (HERE / "timor_modules.json").write_text(json.dumps(data, indent=1) + "\n")
    (HERE / "meshes").mkdir(exist_ok=True)
    (HERE / "meshes" / "link_300.stl").write_text(stl_box(0.08, 0.08, 0.3))


if __name__ == "__main__":
    main()
