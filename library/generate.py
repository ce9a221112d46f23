"""Generate the 13 bundled module URDFs of modarm_jax (run: python library/generate.py).

Deterministic: the same script always writes byte-identical files. Masses and inertias follow
from the geometry (aluminium 2700 kg/m^3 for tubes and housings, steel 7850 kg/m^3 for bases)
plus a lumped motor+gearbox mass in each active module (inertia: a solid cylinder). The
interface convention is described in library/README.md.

Every module is built from "parts": simple solids (tube, cylinder, hollow box) with a mass, a
centre of mass and an inertia tensor in the frame of the link they belong to, plus an optional
collision/visual shape (cylinder, box or sphere). A link's inertial is the sum of its parts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ALUMINIUM = 2700.0  # kg/m^3, link tubes, housings, connectors, gripper
STEEL = 7850.0  # kg/m^3, bases
PI = math.pi
HERE = Path(__file__).resolve().parent

# Axis orientations for parts: the rotation taking a part's own z-axis onto the link-frame axis.
ALONG_Z = np.eye(3)
ALONG_X = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # Ry(+90 deg)
ALONG_Y = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # Rx(-90 deg)


# ----------------------------------------------------------------------------------------------
# Inertia helpers (all about the part's own centre of mass, part axis = z)
# ----------------------------------------------------------------------------------------------


@dataclass
class Part:
    mass: float  # kg
    com: np.ndarray  # centre of mass in the link frame [m]
    inertia: np.ndarray  # 3x3 about the com, axes of the link frame [kg m^2]
    shape: tuple | None = None  # ("cylinder", r, h) | ("box", sx, sy, sz) | ("sphere", r)
    # orientation of the shape's z-axis in the link frame
    shape_rot: np.ndarray = field(default_factory=lambda: ALONG_Z)


def _place(mass, I_local, com, rot, shape):
    return Part(mass, np.asarray(com, float), rot @ I_local @ rot.T, shape, rot)


def cylinder(r, h, com, rho=ALUMINIUM, rot=ALONG_Z, collide=True, mass=None):
    """Solid cylinder of radius r and height h (axis: rot @ z); `mass` overrides rho."""
    m = rho * PI * r**2 * h if mass is None else mass
    I = np.diag([m * (3 * r**2 + h**2) / 12, m * (3 * r**2 + h**2) / 12, m * r**2 / 2])
    return _place(m, I, com, rot, ("cylinder", r, h) if collide else None)


def tube(r_out, r_in, h, com, rho=ALUMINIUM, rot=ALONG_Z, collide=True):
    """Hollow cylinder (tube) with outer/inner radius and length h; collides as a solid cylinder."""
    m = rho * PI * (r_out**2 - r_in**2) * h
    ixx = m * (3 * (r_out**2 + r_in**2) + h**2) / 12
    I = np.diag([ixx, ixx, m * (r_out**2 + r_in**2) / 2])
    return _place(m, I, com, rot, ("cylinder", r_out, h) if collide else None)


def box(sx, sy, sz, com, wall=None, rho=ALUMINIUM):
    """Box (hollow with wall thickness `wall` if given); collides as the solid outer box."""

    def solid(a, b, c):
        m = rho * a * b * c
        return m, np.diag([m * (b**2 + c**2), m * (a**2 + c**2), m * (a**2 + b**2)]) / 12

    m, I = solid(sx, sy, sz)
    if wall is not None:
        mi, Ii = solid(sx - 2 * wall, sy - 2 * wall, sz - 2 * wall)
        m, I = m - mi, I - Ii
    return _place(m, I, com, ALONG_Z, ("box", sx, sy, sz))


def envelope(shape, com, rot=ALONG_Z):
    """Massless collision/visual shape covering several parts (e.g. a housing with its caps)."""
    return Part(0.0, np.asarray(com, float), np.zeros((3, 3)), shape, rot)


def combine(parts):
    """Total mass, centre of mass and inertia about that centre (parallel-axis theorem)."""
    parts = [p for p in parts if p.mass > 0]
    m = sum(p.mass for p in parts)
    c = sum(p.mass * p.com for p in parts) / m
    I = np.zeros((3, 3))
    for p in parts:
        d = p.com - c
        I += p.inertia + p.mass * (d @ d * np.eye(3) - np.outer(d, d))
    return m, c, I


# ----------------------------------------------------------------------------------------------
# XML emitters
# ----------------------------------------------------------------------------------------------


def f(x: float) -> str:
    """Short, deterministic number formatting (6 significant digits, no '-0')."""
    s = f"{float(x):.6g}"
    return "0" if s in ("-0", "0") else s


def rpy_of(R: np.ndarray) -> tuple[float, float, float]:
    """URDF roll-pitch-yaw (R = Rz(yaw) Ry(pitch) Rx(roll)) of a rotation matrix."""
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    if abs(math.cos(pitch)) > 1e-9:
        roll = math.atan2(R[2, 1], R[2, 2])
        yaw = math.atan2(R[1, 0], R[0, 0])
    else:  # gimbal lock: put everything into yaw
        roll = 0.0
        yaw = math.atan2(-R[0, 1], R[1, 1])
    return roll, pitch, yaw


def origin_xml(xyz=(0, 0, 0), R=ALONG_Z) -> str:
    xyz_s = " ".join(f(v) for v in xyz)
    rpy = rpy_of(np.asarray(R, float))
    if all(abs(a) < 1e-12 for a in rpy):
        return f'<origin xyz="{xyz_s}" rpy="0 0 0"/>'
    return f'<origin xyz="{xyz_s}" rpy="{" ".join(f"{a:.10g}" for a in rpy)}"/>'


def geometry_xml(shape) -> str:
    if shape[0] == "cylinder":
        return f'<cylinder radius="{f(shape[1])}" length="{f(shape[2])}"/>'
    if shape[0] == "box":
        return f'<box size="{f(shape[1])} {f(shape[2])} {f(shape[3])}"/>'
    return f'<sphere radius="{f(shape[1])}"/>'


def link_xml(name: str, parts=(), comment: str = "", material: str = "grey") -> str:
    """A link; with parts it gets a summed <inertial> plus one visual+collision per shape.
    Without parts it is a virtual (massless, geometry-free) link."""
    head = f"  <!-- {comment} -->\n" if comment else ""
    if not parts:
        return f'{head}  <link name="{name}"/>\n'
    m, c, I = combine(parts)
    lines = [f'{head}  <link name="{name}">', "    <inertial>", f"      {origin_xml(c)}"]
    lines.append(f'      <mass value="{f(m)}"/>')
    lines.append(
        f'      <inertia ixx="{f(I[0, 0])}" ixy="{f(I[0, 1])}" ixz="{f(I[0, 2])}"'
        f' iyy="{f(I[1, 1])}" iyz="{f(I[1, 2])}" izz="{f(I[2, 2])}"/>'
    )
    lines.append("    </inertial>")
    for p in parts:
        if p.shape is None:
            continue
        o = origin_xml(p.com, p.shape_rot)
        g = geometry_xml(p.shape)
        lines += ["    <visual>", f"      {o}", f"      <geometry>{g}</geometry>"]
        lines += [f'      <material name="{material}"/>', "    </visual>"]
        lines += ["    <collision>", f"      {o}", f"      <geometry>{g}</geometry>"]
        lines += ["    </collision>"]
    lines.append("  </link>")
    return "\n".join(lines) + "\n"


def joint_xml(name, parent, child, xyz=(0, 0, 0), R=ALONG_Z, axis=None, limit=None) -> str:
    """A fixed joint, or a revolute joint when `limit` = (lower, upper, effort, velocity)."""
    kind = "fixed" if limit is None else "revolute"
    lines = [f'  <joint name="{name}" type="{kind}">', f'    <parent link="{parent}"/>']
    lines += [f'    <child link="{child}"/>', f"    {origin_xml(xyz, R)}"]
    if limit is not None:
        lo, hi, effort, vel = limit
        lines.append(f'    <axis xyz="{" ".join(f(a) for a in axis)}"/>')
        lines.append(
            f'    <limit lower="{lo:.6f}" upper="{hi:.6f}" effort="{f(effort)}"'
            f' velocity="{f(vel)}"/>'
        )
    lines.append("  </joint>")
    return "\n".join(lines) + "\n"


MATERIALS = """  <material name="grey"><color rgba="0.6 0.6 0.62 1"/></material>
  <material name="steel"><color rgba="0.3 0.3 0.33 1"/></material>
  <material name="blue"><color rgba="0.15 0.35 0.75 1"/></material>
  <material name="orange"><color rgba="0.95 0.5 0.1 1"/></material>
"""


def robot_xml(name: str, description: str, body: str) -> str:
    return (
        '<?xml version="1.0"?>\n'
        "<!-- Generated by library/generate.py; do not edit by hand. -->\n"
        f"<!-- {description} -->\n"
        f'<robot name="{name}">\n{MATERIALS}{body}</robot>\n'
    )


# ----------------------------------------------------------------------------------------------
# Module builders (one per kind); dimensions in metres, angles in degrees in the table
# ----------------------------------------------------------------------------------------------

WALL = 0.003  # housing / tube wall and cap thickness
TUBE_R = 0.020  # straight links and connectors: 40 mm tube
FLANGE_R, FLANGE_T = 0.022, 0.004  # interface flange plates at tube ends


def build_base(m):
    """Steel base; root link `base` is the world frame (z up), interface_out on top."""
    parts = [cylinder(m["r"], m["t"], (0, 0, m["t"] / 2), rho=STEEL)]
    h = m["t"]
    if "column_h" in m:  # pedestal: tube column + top plate
        ro, ch = m["column_r"], m["column_h"]
        parts.append(tube(ro, ro - m["column_wall"], ch, (0, 0, h + ch / 2), rho=STEEL))
        h += ch
        parts.append(cylinder(m["top_r"], m["top_t"], (0, 0, h + m["top_t"] / 2), rho=STEEL))
        h += m["top_t"]
    body = link_xml("base", parts, "root link: world frame at the origin, z up", "steel")
    body += link_xml("interface_out", comment="output interface (virtual, massless)")
    body += joint_xml("base_to_out", "base", "interface_out", (0, 0, h))
    return body, parts


def build_link(m):
    """Straight tube of length L with flange plates at both ends; in/out coaxial."""
    L = m["length"]
    parts = [
        cylinder(FLANGE_R, FLANGE_T, (0, 0, FLANGE_T / 2)),
        tube(TUBE_R, TUBE_R - WALL, L - 2 * FLANGE_T, (0, 0, L / 2)),
        cylinder(FLANGE_R, FLANGE_T, (0, 0, L - FLANGE_T / 2)),
    ]
    body = link_xml("interface_in", comment="input interface (virtual, massless, root)")
    body += link_xml("tube", parts)
    body += link_xml("interface_out", comment="output interface (virtual, massless)")
    body += joint_xml("in_to_tube", "interface_in", "tube")
    body += joint_xml("tube_to_out", "tube", "interface_out", (0, 0, L))
    return body, parts


def build_active(m):
    """Cylindrical actuator of diameter D and height H: `housing` (fixed to interface_in, holds
    the lumped motor+gearbox) and `rotor` (carries interface_out) joined by one revolute joint
    at height zj. roll: axis = interface normal (z); pitch: axis = interface y, perpendicular."""
    r, H, zj = m["diameter"] / 2, m["height"], m["joint_z"]
    ri = r - WALL
    housing = [
        envelope(("cylinder", r, zj), (0, 0, zj / 2)),
        cylinder(r, WALL, (0, 0, WALL / 2), collide=False),  # bottom cap (input flange)
        tube(r, ri, zj - WALL, (0, 0, WALL + (zj - WALL) / 2), collide=False),
    ]
    top = H - zj  # rotor height above the joint frame
    if m["axis"] == "roll":
        axis = (0, 0, 1)
        lump_h = zj - WALL  # motor+gearbox fills the housing
        housing.append(
            cylinder(ri, lump_h, (0, 0, WALL + lump_h / 2), mass=m["lump"], collide=False)
        )
        rotor = [cylinder(r, top, (0, 0, top / 2))]  # solid output flange
    else:  # pitch: hinge about y at the split plane, motor axis along the joint axis
        axis = (0, 1, 0)
        housing.append(cylinder(ri, 2 * ri, (0, 0, zj), rot=ALONG_Y, mass=m["lump"], collide=False))
        rotor = [
            envelope(("cylinder", r, top), (0, 0, top / 2)),
            tube(r, ri, top - WALL, (0, 0, (top - WALL) / 2), collide=False),
            cylinder(r, WALL, (0, 0, top - WALL / 2), collide=False),  # top cap (output flange)
        ]
    lo, hi = -math.radians(m["range_deg"]), math.radians(m["range_deg"])
    name = m["name"]
    body = link_xml("interface_in", comment="input interface (virtual, massless, root)")
    body += link_xml("housing", housing, "stator: housing + lumped motor/gearbox", "blue")
    body += link_xml("rotor", rotor, "output side of the joint", "blue")
    body += link_xml("interface_out", comment="output interface (virtual, massless)")
    body += joint_xml("in_to_housing", "interface_in", "housing")
    body += joint_xml(
        f"{name}_joint",
        "housing",
        "rotor",
        (0, 0, zj),
        axis=axis,
        limit=(lo, hi, m["effort"], m["velocity"]),
    )
    body += joint_xml("rotor_to_out", "rotor", "interface_out", (0, 0, top))
    return body, housing + rotor


def build_connector(m):
    """Passive connectors built from tubes and a hollow corner box.

    bend_90:          L shape; up `rise`, then along +x for `reach`; out z = in x, out y = in y.
    t_connector:      T shape; stem up `rise`, crossbar along x (length 2*reach), output at the
                      +x end; out z = in x, out y = in z (twisted: bend plane is out y-z).
    offset_connector: Z shape; parallel output shifted by `reach` along +x, height `rise`.
    """
    a, b, c = m["rise"], m["reach"], 2 * TUBE_R  # c: corner-box edge = tube diameter
    ri = TUBE_R - WALL
    shape = m["shape"]
    parts = [cylinder(FLANGE_R, FLANGE_T, (0, 0, FLANGE_T / 2))]  # input flange
    stem = a - c / 2 - FLANGE_T
    parts.append(tube(TUBE_R, ri, stem, (0, 0, FLANGE_T + stem / 2)))
    parts.append(box(c, c, c, (0, 0, a), wall=WALL))
    arm = b - c / 2 - FLANGE_T  # horizontal tube from the corner box to the output flange
    if shape in ("bend_90", "t_connector"):
        parts.append(tube(TUBE_R, ri, arm, (c / 2 + arm / 2, 0, a), rot=ALONG_X))
        parts.append(cylinder(FLANGE_R, FLANGE_T, (b - FLANGE_T / 2, 0, a), rot=ALONG_X))
        out_xyz = (b, 0, a)
        if shape == "bend_90":
            R_out = ALONG_X  # columns: x_out = -z_in, y_out = y_in, z_out = x_in
        else:
            # closed stub on the -x side makes the T; output frame twisted about its normal
            parts.append(tube(TUBE_R, ri, arm, (-c / 2 - arm / 2, 0, a), rot=ALONG_X))
            parts.append(cylinder(TUBE_R, WALL, (-b + WALL / 2, 0, a), rot=ALONG_X))
            R_out = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    else:  # offset: horizontal bar, second corner box, then up to the output
        h2 = m["height"]
        bar = b - c
        parts.append(tube(TUBE_R, ri, bar, (b / 2, 0, a), rot=ALONG_X))
        parts.append(box(c, c, c, (b, 0, a), wall=WALL))
        up = h2 - a - c / 2 - FLANGE_T
        parts.append(tube(TUBE_R, ri, up, (b, 0, a + c / 2 + up / 2)))
        parts.append(cylinder(FLANGE_R, FLANGE_T, (b, 0, h2 - FLANGE_T / 2)))
        out_xyz, R_out = (b, 0, h2), ALONG_Z
    body = link_xml("interface_in", comment="input interface (virtual, massless, root)")
    body += link_xml("body", parts)
    body += link_xml("interface_out", comment="output interface (virtual, massless)")
    body += joint_xml("in_to_body", "interface_in", "body")
    body += joint_xml("body_to_out", "body", "interface_out", out_xyz, R_out)
    return body, parts


def build_gripper(m):
    """Two-finger gripper: `palm` cylinder (with a lumped finger drive), two fingers on revolute
    branch joints (0 = closed, upper = open), massless `tool` link at the TCP, z = approach."""
    r, h = m["diameter"] / 2, m["height"]
    ri = r - WALL
    palm = [
        envelope(("cylinder", r, h), (0, 0, h / 2)),
        cylinder(r, WALL, (0, 0, WALL / 2), collide=False),
        tube(r, ri, h - 2 * WALL, (0, 0, h / 2), collide=False),
        cylinder(r, WALL, (0, 0, h - WALL / 2), collide=False),
        cylinder(ri, h - 2 * WALL, (0, 0, h / 2), mass=m["lump"], collide=False),
    ]
    fl, fw, ft = m["finger_length"], m["finger_width"], m["finger_thickness"]
    finger = [box(ft, fw, fl, (0, 0, fl / 2))]
    x0 = m["finger_gap"] / 2 + ft / 2
    lim = (0.0, math.radians(m["open_deg"]), m["finger_effort"], m["finger_velocity"])
    body = link_xml("interface_in", comment="input interface (virtual, massless, root)")
    body += link_xml("palm", palm, "gripper housing + lumped finger drive", "orange")
    body += link_xml("finger_left", finger, "finger on a branch (not on the path to tool)")
    body += link_xml("finger_right", finger, "finger on a branch (not on the path to tool)")
    body += link_xml("tool", comment="tool frame: TCP between the fingertips, z = approach")
    body += joint_xml("in_to_palm", "interface_in", "palm")
    body += joint_xml(
        "finger_left_joint", "palm", "finger_left", (x0, 0, h), axis=(0, 1, 0), limit=lim
    )
    body += joint_xml(
        "finger_right_joint", "palm", "finger_right", (-x0, 0, h), axis=(0, -1, 0), limit=lim
    )
    body += joint_xml("palm_to_tool", "palm", "tool", (0, 0, h + m["tcp_depth"]))
    return body, palm + 2 * finger


BUILDERS = {
    "base": build_base,
    "link": build_link,
    "active": build_active,
    "connector": build_connector,
    "gripper": build_gripper,
}

# ----------------------------------------------------------------------------------------------
# The library: 2 bases, 3 active modules, 8 passive modules (one is the gripper end-effector)
# ----------------------------------------------------------------------------------------------

MODULES = [
    dict(
        name="base_flange",
        kind="base",
        r=0.060,
        t=0.020,
        doc="low steel floor flange, output 20 mm above the floor",
    ),
    dict(
        name="base_pedestal",
        kind="base",
        r=0.080,
        t=0.012,
        column_r=0.030,
        column_wall=0.003,
        column_h=0.278,
        top_r=0.040,
        top_t=0.010,
        doc="steel pedestal: foot plate, 60 mm column, top plate; output 0.3 m up",
    ),
    dict(
        name="shoulder",
        kind="active",
        diameter=0.040,
        height=0.060,
        joint_z=0.045,
        axis="roll",
        range_deg=160,
        lump=1.50,
        effort=30.0,
        velocity=2.0,
        doc="shoulder joint (40 mm x 60 mm), roll about the interface normal, +/-160 deg",
    ),
    dict(
        name="elbow",
        kind="active",
        diameter=0.036,
        height=0.052,
        joint_z=0.026,
        axis="pitch",
        range_deg=145,
        lump=1.00,
        effort=15.0,
        velocity=2.5,
        doc="elbow joint (36 mm x 52 mm), pitch hinge about interface y at mid height, +/-145 deg",
    ),
    dict(
        name="wrist",
        kind="active",
        diameter=0.032,
        height=0.042,
        joint_z=0.032,
        axis="roll",
        range_deg=120,
        lump=0.60,
        effort=5.0,
        velocity=3.0,
        doc="wrist joint (32 mm x 42 mm), roll about the interface normal, +/-120 deg",
    ),
    dict(name="link_100", kind="link", length=0.100, doc="straight 40 mm tube, 0.1 m"),
    dict(name="link_200", kind="link", length=0.200, doc="straight 40 mm tube, 0.2 m"),
    dict(name="link_350", kind="link", length=0.350, doc="straight 40 mm tube, 0.35 m"),
    dict(name="link_500", kind="link", length=0.500, doc="straight 40 mm tube, 0.5 m"),
    dict(
        name="bend_90",
        kind="connector",
        shape="bend_90",
        rise=0.060,
        reach=0.060,
        doc="90 deg L bend: turns the chain from z to x, keeps y",
    ),
    dict(
        name="t_connector",
        kind="connector",
        shape="t_connector",
        rise=0.060,
        reach=0.060,
        doc="T connector: turns the chain from z to x and twists it (out y = in z)",
    ),
    dict(
        name="offset_connector",
        kind="connector",
        shape="offset",
        rise=0.040,
        reach=0.100,
        height=0.080,
        doc="Z-shaped parallel offset: 0.1 m along x, 0.08 m along z",
    ),
    dict(
        name="gripper",
        kind="gripper",
        diameter=0.040,
        height=0.050,
        lump=0.20,
        finger_length=0.050,
        finger_width=0.016,
        finger_thickness=0.008,
        finger_gap=0.016,
        tcp_depth=0.040,
        open_deg=90,
        finger_effort=2.0,
        finger_velocity=2.0,
        doc="two-finger gripper end-effector; fingers open 0-90 deg; TCP 90 mm from input",
    ),
]


def main() -> None:
    for m in MODULES:
        body, parts = BUILDERS[m["kind"]](m)
        total = sum(p.mass for p in parts)
        text = robot_xml(m["name"], f"{m['doc']}; total mass {total:.3f} kg", body)
        (HERE / f"{m['name']}.urdf").write_text(text)
        print(f"{m['name']:18s} {m['kind']:9s} {total:7.3f} kg")


if __name__ == "__main__":
    main()
