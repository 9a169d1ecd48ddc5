"""MJCF generator for the simulated cell (mujoco_menagerie-like, written as strings).

``robot_xml(hand)`` is the UR5 built from its DH parameters with the hand and the
wrist camera on the flange; ``scene_xml(robot, objects, ...)`` is the cell around it
(table, place area, objects, lights, overview camera). Both follow menagerie habits:
``visual``/``collision`` default classes, named joints, actuators, sites and cameras,
and a ``home`` keyframe. The numbers that other services must agree with
(``T_flange_tcp``, ``T_flange_camera``, gripper stroke, camera intrinsics) come from
:mod:`eyegrasp.hands`; the DH parameters from :mod:`eyegrasp.kinematics`.

Frames: the MuJoCo world frame is the UR5 DH ``base`` frame (the robot stands on the
table at the origin; the table top is z = 0). Body ``link<i>`` sits at DH frame i-1
and turns about its z axis, so ``T_base_flange`` of the simulated arm equals DH
forward kinematics (checked to 1e-9 in the tests).

Contact settings follow shared/notes/simulation.md (what made grasps hold):
timestep 2 ms, implicitfast, elliptic cone, impratio 10, pads and objects condim 4
with friction 1 / 0.005 / 0.0001, solref 0.01 1, solimp 0.95 0.99 0.001 0.5 2,
pads priority 1.

Collision bits: 1 static (table), 2 arm, 4 hand (and camera), 8 objects. The arm and
the hand do not collide with themselves or with each other (the links are coarse
capsules; UR's own controller does not check self-collision either) but everything
collides with the table and the objects.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from eyegrasp import hands
from eyegrasp import kinematics as kin

from .objects import Geom, ObjectModel

__all__ = [
    "ARM_JOINTS",
    "HOME_Q",
    "PLACE_CENTRE",
    "PLACE_HALF_EXTENTS",
    "TABLE_HEIGHT",
    "WORKSPACE_MAX",
    "WORKSPACE_MIN",
    "SceneObjectSpec",
    "robot_xml",
    "scene_xml",
]

ARM_JOINTS = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
#: Home: elbow up, tool pointing down over the table in front of the robot (DH -x,
#: which is +x of the UR base_link frame).
HOME_Q = np.array([0.0, -1.9, 1.9, -1.571, -1.571, 0.0])
TABLE_HEIGHT = 0.0
#: Box (base frame) in which objects are placed (footprint centre) and the TCP may move.
WORKSPACE_MIN = np.array([-0.62, -0.22, TABLE_HEIGHT])
WORKSPACE_MAX = np.array([-0.30, 0.22, TABLE_HEIGHT + 0.60])
#: Where the TCP may go at all (a bigger box: place area, observe and home poses).
TCP_BOUNDS_MIN = np.array([-0.90, -0.80, TABLE_HEIGHT - 0.02])
TCP_BOUNDS_MAX = np.array([0.30, 0.80, TABLE_HEIGHT + 0.90])
PLACE_CENTRE = np.array([-0.05, -0.50, TABLE_HEIGHT])
PLACE_HALF_EXTENTS = np.array([0.14, 0.12, 0.12])

ARM_KP = (3000.0, 3000.0, 3000.0, 800.0, 800.0, 800.0)
LINK_MASS = (3.7, 8.393, 2.275, 1.219, 1.219, 0.1879)

_PAD = 'condim="4" friction="1 0.005 0.0001" solref="0.01 1" solimp="0.95 0.99 0.001 0.5 2"'


def _f(x: Sequence[float] | np.ndarray) -> str:
    return " ".join(f"{float(v):.10g}" for v in np.ravel(x))


def _quat_from_R(R: np.ndarray) -> np.ndarray:
    """(w, x, y, z) of a rotation matrix (Shepperd's method)."""
    m = np.asarray(R, dtype=float)
    tr = np.trace(m)
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    return q / np.linalg.norm(q)


def _pose_attr(T: np.ndarray) -> str:
    return f'pos="{_f(T[:3, 3])}" quat="{_f(_quat_from_R(T[:3, :3]))}"'


def _dh_fixed(i: int) -> np.ndarray:
    """Fixed part Tz(d) Tx(a) Rx(alpha) of DH link i (0-based)."""
    d, a, al = kin.DH_D[i], kin.DH_A[i], kin.DH_ALPHA[i]
    ca, sa = math.cos(al), math.sin(al)
    return np.array([[1, 0, 0, a], [0, ca, -sa, 0], [0, sa, ca, d], [0, 0, 0, 1.0]])


def _cyl_inertia(m: float, r: float, L: float) -> str:
    """Diagonal inertia of a solid cylinder along x (links) — approximate, for dynamics."""
    ix = 0.5 * m * r * r
    iyz = m * (3 * r * r + L * L) / 12
    return _f([ix, iyz, iyz])


# ------------------------------------------------------------------ hands
def _two_finger_xml() -> tuple[str, str, str, str]:
    """Body XML, actuator XML, equality XML and tendon XML of the XEG-32-like gripper."""
    s = hands.TWO_FINGER
    half_open = s.aperture_max / 2
    L = s.body_length
    fl = s.finger_length
    pad_t = 0.004
    fing_t = 0.008
    body = f"""
        <body name="hand" gravcomp="1">
          <inertial pos="0 0 {L / 2:.4f}" mass="0.55" diaginertia="0.0006 0.0006 0.0003"/>
          <geom name="hand_body" class="hand_collision" type="box" size="0.021 0.036 {L / 2:.4f}" pos="0 0 {L / 2:.4f}"/>
          <geom class="hand_visual" type="box" size="0.021 0.036 {L / 2:.4f}" pos="0 0 {L / 2:.4f}" rgba="0.25 0.25 0.28 1"/>"""
    for side, sign in (("left", 1.0), ("right", -1.0)):
        y_pad = sign * (half_open + pad_t / 2)
        y_fing = sign * (half_open + pad_t + fing_t / 2)
        body += f"""
          <body name="finger_{side}" pos="0 0 {L:.4f}" gravcomp="1">
            <inertial pos="0 {y_fing:.4f} {fl / 2:.4f}" mass="0.03" diaginertia="1e-5 1e-5 4e-6"/>
            <joint name="finger_{side}" type="slide" axis="0 {-sign:.0f} 0" range="0 {s.stroke / 2:.4f}" damping="5" armature="0.2" solreflimit="0.004 1" solimplimit="0.95 0.99 0.001"/>
            <geom name="finger_{side}" class="hand_collision" type="box" size="{s.pad_width / 2:.4f} {fing_t / 2:.4f} {fl / 2:.4f}" pos="0 {y_fing:.4f} {fl / 2:.4f}"/>
            <geom name="pad_{side}" class="pad" type="box" size="{s.pad_width / 2:.4f} {pad_t / 2:.4f} {s.pad_length / 2:.4f}" pos="0 {y_pad:.4f} {fl - s.pad_length / 2:.4f}"/>
            <geom class="hand_visual" type="box" size="{s.pad_width / 2:.4f} {(fing_t + pad_t) / 2:.4f} {fl / 2:.4f}" pos="0 {sign * (half_open + (fing_t + pad_t) / 2):.4f} {fl / 2:.4f}" rgba="0.6 0.6 0.62 1"/>
          </body>"""
    body += "\n        </body>"
    act = f"""
    <position name="gripper" joint="finger_left" kp="4000" dampratio="1" ctrlrange="-0.02 0.05" forcelimited="true" forcerange="-{s.max_force:.1f} {s.max_force:.1f}"/>"""
    eq = """
    <joint name="finger_coupling" joint1="finger_right" joint2="finger_left" polycoef="0 1 0 0 0" solref="0.005 1"/>"""
    return body, act, eq, ""


#: Finger layout of the five-finger hand: (name, y of the knuckle, phalanx lengths).
_FINGERS = hands.FIVE_FINGER_FINGERS
_FINGER_RANGES = (1.55, 1.65, 1.35)
_THUMB_RANGES = (1.9, 1.2)
FIVE_FINGER_STIFFNESS = 0.25  # N m / rad per joint (sprung towards open)
FIVE_FINGER_TENDON_FORCE = 1.5  # actuator force at 100 % (tendon "N" = N m per joint)


def five_finger_tendon_max() -> float:
    return 4 * sum(_FINGER_RANGES) + sum(_THUMB_RANGES)


def _five_finger_xml() -> tuple[str, str, str, str]:
    s = hands.FIVE_FINGER
    w0 = s.wrist_length
    pl, pw, pt = s.palm_length, s.palm_width, s.palm_thickness
    knuckle_z = w0 + pl
    rad = 0.0095
    body = f"""
        <body name="hand" gravcomp="1">
          <inertial pos="0 0 {w0 + pl / 2:.4f}" mass="0.45" diaginertia="0.0008 0.0007 0.0003"/>
          <geom name="hand_wrist" class="hand_collision" type="cylinder" size="0.032 {w0 / 2:.4f}" pos="0 0 {w0 / 2:.4f}"/>
          <geom class="hand_visual" type="cylinder" size="0.032 {w0 / 2:.4f}" pos="0 0 {w0 / 2:.4f}" rgba="0.2 0.2 0.22 1"/>
          <geom name="palm" class="palm" type="box" size="{pt / 2:.4f} {pw / 2:.4f} {pl / 2:.4f}" pos="0 0 {w0 + pl / 2:.4f}"/>
          <geom class="hand_visual" type="box" size="{pt / 2:.4f} {pw / 2:.4f} {pl / 2:.4f}" pos="0 0 {w0 + pl / 2:.4f}" rgba="0.15 0.15 0.17 1"/>"""
    joints: list[str] = []
    for name, y, lengths in _FINGERS:
        # knuckle slightly in front of the palm mid-plane
        body += f"""
          <body name="{name}_0" pos="0.004 {y:.4f} {knuckle_z:.4f}" gravcomp="1">"""
        depth = 0
        for k, (Lk, rng) in enumerate(zip(lengths, _FINGER_RANGES, strict=True)):
            jn = f"{name}_{k}"
            joints.append(jn)
            if k > 0:
                body += f"""
          {'  ' * k}<body name="{name}_{k}" pos="0 0 {lengths[k - 1]:.4f}" gravcomp="1">"""
                depth += 1
            body += f"""
          {'  ' * k}  <joint name="{jn}" class="finger_joint" range="0 {rng:.3f}"/>
          {'  ' * k}  <geom name="{jn}" class="finger" type="capsule" fromto="0 0 0 0 0 {Lk - rad * 0.6:.4f}" size="{rad:.4f}"/>
          {'  ' * k}  <geom class="hand_visual" type="capsule" fromto="0 0 0 0 0 {Lk - rad * 0.6:.4f}" size="{rad:.4f}" rgba="0.1 0.1 0.1 1"/>"""
        for k in range(depth, -1, -1):
            body += f"""
          {'  ' * k}</body>"""
    # thumb: base at the lower front of the palm, resting along (+x, -z) 30 deg out of
    # the palm plane; flexion about -y sweeps it up towards the fingers.
    beta = math.radians(30.0)
    d0 = np.array([math.sin(beta), 0.0, -math.cos(beta)])
    # orient the thumb body so that its local z is d0: rotation about y by (pi - beta)
    ang = math.pi - beta
    quat = (math.cos(ang / 2), 0.0, math.sin(ang / 2), 0.0)
    assert np.allclose(
        np.array([math.sin(ang), 0, math.cos(ang)]), d0, atol=1e-12
    )
    t_len = (0.042, 0.034)
    body += f"""
          <body name="thumb_0" pos="{pt / 2:.4f} 0.012 {w0 + 0.022:.4f}" quat="{_f(quat)}" gravcomp="1">
            <joint name="thumb_0" class="finger_joint" axis="0 -1 0" range="0 {_THUMB_RANGES[0]:.3f}"/>
            <geom name="thumb_0" class="finger" type="capsule" fromto="0 0 0 0 0 {t_len[0] - 0.006:.4f}" size="0.0105"/>
            <geom class="hand_visual" type="capsule" fromto="0 0 0 0 0 {t_len[0] - 0.006:.4f}" size="0.0105" rgba="0.1 0.1 0.1 1"/>
            <body name="thumb_1" pos="0 0 {t_len[0]:.4f}" gravcomp="1">
              <joint name="thumb_1" class="finger_joint" axis="0 -1 0" range="0 {_THUMB_RANGES[1]:.3f}"/>
              <geom name="thumb_1" class="finger" type="capsule" fromto="0 0 0 0 0 {t_len[1] - 0.006:.4f}" size="0.0100"/>
              <geom class="hand_visual" type="capsule" fromto="0 0 0 0 0 {t_len[1] - 0.006:.4f}" size="0.0100" rgba="0.1 0.1 0.1 1"/>
            </body>
          </body>
        </body>"""
    # Rotation about local +y of the thumb body: local z = d0 rotates towards ... check
    # in the tests (the thumb tip must move towards the fingers when it flexes).
    joints += ["thumb_0", "thumb_1"]
    tendon = "\n    <fixed name=\"synergy\">" + "".join(
        f'\n      <joint joint="{j}" coef="1"/>' for j in joints) + "\n    </fixed>"
    Lmax = five_finger_tendon_max()
    act = f"""
    <position name="gripper" tendon="synergy" kp="8" dampratio="1" ctrlrange="-1 {Lmax + 6:.3f}" forcelimited="true" forcerange="-{FIVE_FINGER_TENDON_FORCE:.3f} {FIVE_FINGER_TENDON_FORCE:.3f}"/>"""
    return body, act, "", tendon


# ------------------------------------------------------------------ robot
def robot_xml(hand: str, T_flange_camera: np.ndarray | None = None) -> dict[str, str]:
    """Pieces of the robot MJCF: ``defaults``, ``body`` (worldbody content), ``actuator``,
    ``equality``, ``tendon``. ``hand`` is ``"two_finger"`` or ``"five_finger"``."""
    if hand not in hands.T_FLANGE_TCP:
        raise ValueError(f"unknown hand {hand!r}")
    T_fc = hands.T_FLANGE_CAMERA_DEFAULT if T_flange_camera is None else np.asarray(T_flange_camera)
    # per-link capsules (body frame = DH frame i-1 turned by theta_i), see module doc
    link_geoms = {
        1: [("cylinder", "0.06 0.045", "0 0 0.045", None),
            ("cylinder", "0.06 0.065", f"0 0 {kin.DH_D[0]:.6f}", "0.7071068 0.7071068 0 0")],
        2: [("capsule", None, None, "0 0 0.136 -0.425 0 0.136", 0.055),
            ("cylinder", "0.06 0.07", "0 0 0.07", None)],
        3: [("capsule", None, None, "0 0 0.016 -0.392 0 0.016", 0.042),
            ("cylinder", "0.05 0.065", "0 0 0.06", None)],
        4: [("cylinder", "0.045 0.05", "0 0 0.10", None)],
        5: [("cylinder", "0.045 0.045", "0 0 0.075", None)],
        6: [("cylinder", "0.042 0.03", "0 0 0.05", None)],
    }
    body = """
    <body name="base" pos="0 0 0">
      <geom name="base" class="arm_collision" type="cylinder" size="0.075 0.04" pos="0 0 0.04"/>
      <geom class="visual" type="cylinder" size="0.075 0.04" pos="0 0 0.04"/>"""
    indent = "      "
    for i in range(1, 7):
        T_parent = np.eye(4) if i == 1 else _dh_fixed(i - 2)
        m = LINK_MASS[i - 1]
        L = abs(kin.DH_A[i - 1]) if i in (2, 3) else 0.1
        com = f"{kin.DH_A[i - 1] / 2:.4f} 0 0" if i in (2, 3) else "0 0 0.05"
        body += f"""
{indent}<body name="link{i}" {_pose_attr(T_parent)} gravcomp="1">
{indent}  <inertial pos="{com}" mass="{m}" diaginertia="{_cyl_inertia(m, 0.05, L)}"/>
{indent}  <joint name="{ARM_JOINTS[i - 1]}" class="arm_joint" range="{-2 * math.pi if i != 3 else -math.pi:.6f} {2 * math.pi if i != 3 else math.pi:.6f}"/>"""
        for g in link_geoms[i]:
            if g[0] == "capsule":
                attrs = f'type="capsule" fromto="{g[3]}" size="{g[4]}"'
            else:
                attrs = f'type="cylinder" size="{g[1]}" pos="{g[2]}"' + (
                    f' quat="{g[3]}"' if g[3] else "")
            body += f"""
{indent}  <geom name="link{i}_{link_geoms[i].index(g)}" class="arm_collision" {attrs}/>
{indent}  <geom class="visual" {attrs}/>"""
        indent += "  "
    # flange, tcp, camera
    T_l6_flange = _dh_fixed(5)
    T_tcp = T_l6_flange @ hands.T_FLANGE_TCP[hand]
    # MuJoCo cameras look along -z with y up: R_mj = R_cv diag(1, -1, -1)
    T_cam = T_l6_flange @ T_fc @ np.diag([1.0, -1.0, -1.0, 1.0])
    T_cam_box = T_l6_flange @ T_fc
    body += f"""
{indent}<site name="flange" {_pose_attr(T_l6_flange)} size="0.005"/>
{indent}<site name="tcp" {_pose_attr(T_tcp)} size="0.004" rgba="1 0 0 1"/>
{indent}<camera name="wrist" {_pose_attr(T_cam)} fovy="{hands.CAMERA_FOVY_DEG}"/>
{indent}<body name="camera_housing" {_pose_attr(T_cam_box)}>
{indent}  <geom name="camera_housing" class="hand_collision" type="box" size="0.045 0.0125 0.0125" pos="0 0 -0.014"/>
{indent}  <geom class="hand_visual" type="box" size="0.045 0.0125 0.0125" pos="0 0 -0.014" rgba="0.1 0.1 0.1 1"/>
{indent}</body>
{indent}<body name="hand_mount" {_pose_attr(T_l6_flange)}>"""
    hb, act, eq, tendon = _two_finger_xml() if hand == "two_finger" else _five_finger_xml()
    body += "\n".join(indent + "  " + line.strip() if line.strip() else "" for line in hb.split("\n"))
    body += f"\n{indent}</body>"
    for _i in range(6, 0, -1):
        indent = indent[:-2]
        body += f"\n{indent}</body>"
    body += "\n    </body>"
    arm_act = "".join(
        f'\n    <position name="{j}" joint="{j}" class="arm_servo" kp="{ARM_KP[k]:.0f}" '
        f'forcerange="{-kin.MAX_JOINT_TORQUE[k]:.0f} {kin.MAX_JOINT_TORQUE[k]:.0f}"/>'
        for k, j in enumerate(ARM_JOINTS))
    return {"body": body, "actuator": arm_act + act, "equality": eq, "tendon": tendon}


# ------------------------------------------------------------------ scene
@dataclass(frozen=True)
class SceneObjectSpec:
    name: str  # unique body name suffix, e.g. "target"
    model: ObjectModel
    T_base_object: np.ndarray  # resting pose (4x4)


def _geom_volume(g: Geom, meshes: dict[str, tuple[np.ndarray, np.ndarray]]) -> float:
    s = g.size
    if g.type == "sphere":
        return 4 / 3 * math.pi * s[0] ** 3
    if g.type == "cylinder":
        return math.pi * s[0] ** 2 * 2 * s[1]
    if g.type == "box":
        return 8 * s[0] * s[1] * s[2]
    if g.type == "capsule":
        return math.pi * s[0] ** 2 * 2 * s[1] + 4 / 3 * math.pi * s[0] ** 3
    if g.type == "ellipsoid":
        return 4 / 3 * math.pi * s[0] * s[1] * s[2]
    if g.type == "mesh":
        v, f = meshes[g.mesh]
        tri = v[f]
        return abs(float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum()) / 6)
    raise ValueError(g.type)


def _object_xml(spec: SceneObjectSpec) -> tuple[str, str]:
    """(body XML, asset XML) of one object with a free joint."""
    m = spec.model
    vols = [_geom_volume(g, m.meshes) for g in m.geoms]
    total = sum(vols)
    cls = "object_soft" if m.soft else "object"
    out = f"""
    <body name="obj_{spec.name}" {_pose_attr(spec.T_base_object)}>
      <freejoint name="obj_{spec.name}"/>"""
    for k, (g, v) in enumerate(zip(m.geoms, vols, strict=True)):
        mass = max(m.mass * v / total, 1e-4)
        if g.type == "mesh":
            shape = f'type="mesh" mesh="{g.mesh}"'
        else:
            shape = f'type="{g.type}" size="{_f(g.size)}" pos="{_f(g.pos)}" quat="{_f(g.quat)}"'
        out += f"""
      <geom name="obj_{spec.name}_{k}" class="{cls}" {shape} mass="{mass:.6g}" rgba="{_f(g.rgba)}"/>"""
    out += "\n    </body>"
    assets = "".join(
        f'\n    <mesh name="{name}" vertex="{_f(v)}" face="{" ".join(str(int(i)) for i in np.ravel(f))}"/>'
        for name, (v, f) in m.meshes.items())
    return out, assets


def scene_xml(hand: str, objects: Sequence[SceneObjectSpec], *,
              T_flange_camera: np.ndarray | None = None, home_q: np.ndarray = HOME_Q) -> str:
    """The complete cell MJCF (robot + scene) as one string."""
    r = robot_xml(hand, T_flange_camera)
    obj_bodies, obj_assets = "", ""
    for o in objects:
        b, a = _object_xml(o)
        obj_bodies += b
        obj_assets += a
    soft = 0.02
    n_hand = 2 if hand == "two_finger" else 4 * len(_FINGER_RANGES) + len(_THUMB_RANGES)
    key_qpos = list(home_q) + [0.0] * n_hand
    for o in objects:
        key_qpos += list(o.T_base_object[:3, 3]) + list(_quat_from_R(o.T_base_object[:3, :3]))
    key_ctrl = [*home_q, 0.0]
    pc, ph = PLACE_CENTRE, PLACE_HALF_EXTENTS
    # the place area is a shallow tray: a 15 mm lip stops a released ball rolling away
    lip_h, lip_t = 0.0075, 0.004
    tray = ""
    for k, (dx, dy, sx, sy) in enumerate((
            (ph[0] + lip_t, 0.0, lip_t, ph[1] + 2 * lip_t), (-ph[0] - lip_t, 0.0, lip_t, ph[1] + 2 * lip_t),
            (0.0, ph[1] + lip_t, ph[0], lip_t), (0.0, -ph[1] - lip_t, ph[0], lip_t))):
        tray += (f'\n    <geom name="tray_{k}" type="box" size="{sx:.4f} {sy:.4f} {lip_h:.4f}" '
                 f'pos="{pc[0] + dx:.4f} {pc[1] + dy:.4f} {TABLE_HEIGHT + lip_h:.4f}" class="static" '
                 f'rgba="0.15 0.45 0.22 1"/>')
    return f"""<mujoco model="eyegrasp_cell">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10" jacobian="sparse"/>
  <visual>
    <global offwidth="1280" offheight="960"/>
    <quality shadowsize="0" offsamples="0"/>
    <map znear="0.01" zfar="20"/>
  </visual>
  <statistic extent="2" center="-0.3 0 0.3"/>
  <default>
    <default class="visual"><geom contype="0" conaffinity="0" group="2" density="0" rgba="0.7 0.72 0.75 1"/></default>
    <default class="hand_visual"><geom contype="0" conaffinity="0" group="2" density="0"/></default>
    <default class="arm_collision"><geom contype="2" conaffinity="9" group="3" density="0"/></default>
    <default class="hand_collision"><geom contype="4" conaffinity="9" group="3" density="0"/></default>
    <default class="pad"><geom contype="4" conaffinity="9" group="3" density="0" priority="1" {_PAD}/></default>
    <default class="palm"><geom contype="4" conaffinity="9" group="3" density="0" priority="1" {_PAD}/></default>
    <default class="finger"><geom contype="4" conaffinity="9" group="3" density="900" priority="1" {_PAD}/></default>
    <default class="object"><geom contype="8" conaffinity="15" group="1" {_PAD}/></default>
    <default class="object_soft"><geom contype="8" conaffinity="15" group="1" condim="4" friction="1 0.005 0.0001" solref="{soft} 1" solimp="0.9 0.97 0.004 0.5 2"/></default>
    <default class="static"><geom contype="1" conaffinity="14" group="1" condim="6" friction="1 0.005 0.001"/></default>
    <default class="arm_joint"><joint axis="0 0 1" armature="0.1" damping="1"/></default>
    <default class="finger_joint"><joint axis="0 1 0" stiffness="{FIVE_FINGER_STIFFNESS}" springref="0" damping="0.02" armature="0.0005"/></default>
    <default class="arm_servo"><position dampratio="1" forcelimited="true"/></default>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.55 0.5 0.45" rgb2="0.5 0.46 0.42" width="256" height="256"/>
    <material name="table" texture="grid" texrepeat="6 6" reflectance="0"/>{obj_assets}
  </asset>
  <worldbody>
    <light name="sun" pos="0.3 0.2 2.5" dir="0 0 -1" directional="true" diffuse="0.7 0.7 0.7" ambient="0.3 0.3 0.3" castshadow="false"/>
    <light name="fill" pos="1.5 -1 1.5" dir="-1 0.6 -1" diffuse="0.3 0.3 0.3" castshadow="false"/>
    <geom name="floor" type="plane" size="3 3 0.1" pos="0 0 -0.75" class="static" rgba="0.3 0.3 0.32 1"/>
    <geom name="table" type="box" size="0.65 0.85 0.02" pos="-0.30 0 {TABLE_HEIGHT - 0.02}" class="static" material="table"/>
    <geom name="place_area" type="box" size="{ph[0]:.4f} {ph[1]:.4f} 0.0005" pos="{pc[0]:.4f} {pc[1]:.4f} {TABLE_HEIGHT + 0.0005:.4f}" class="visual" rgba="0.2 0.6 0.3 1"/>{tray}
    <camera name="overview" pos="-1.45 -0.95 0.95" xyaxes="0.55 -0.835 0 0.38 0.25 0.89" fovy="50"/>{r['body']}{obj_bodies}
  </worldbody>
  <tendon>{r['tendon']}
  </tendon>
  <equality>{r['equality']}
  </equality>
  <actuator>{r['actuator']}
  </actuator>
  <keyframe>
    <key name="home" qpos="{_f(key_qpos)}" ctrl="{_f(key_ctrl)}"/>
  </keyframe>
</mujoco>
"""
