"""Tool and camera mounts on the UR5 flange: the single source of truth.

Every frame here is expressed in the UR5 **flange** frame (DH frame 6: z out of the
flange face). The simulator's MJCF generator (``services/sim/mjcf.py``), the arm
driver (TCP offset), perception (``T_flange_camera``) and the predictor all read
these constants; change them here and only here.

TCP convention, shared by both hands so that a grasp planner can treat them alike:
the TCP **z axis is the approach direction** (the direction the hand moves to reach
the object: out of the jaws for the two-finger gripper, out of the palm for the
five-finger hand), the TCP origin is the point that should coincide with the grasp
centre of the object, and for the two-finger gripper the jaws close along TCP **y**.

Camera convention: OpenCV optical frame (x right, y down, z forward). The camera sits
on the flange side opposite the five-finger palm, looks along the flange z axis
tilted 10 deg outward (away from the hand, so that the fingers stay out of view),
and the observe pose of the cell tilts the tool so that the optical axis meets the
table at about 45 deg (paper, section 5.3 and Figure 24).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from eyegrasp import vocabulary
from eyegrasp.v1 import common_pb2

__all__ = [
    "CAMERA_DEPTH_RANGE",
    "CAMERA_FOVY_DEG",
    "CAMERA_HEIGHT",
    "CAMERA_WIDTH",
    "FIVE_FINGER",
    "FIVE_FINGER_FINGERS",
    "HAND_NAMES",
    "TWO_FINGER",
    "T_FLANGE_CAMERA_DEFAULT",
    "T_FLANGE_TCP",
    "FiveFingerSpec",
    "HandShape",
    "TwoFingerSpec",
    "camera_intrinsics",
    "hand_kind",
    "hand_name",
    "open_hand_shapes",
    "points_in_shapes",
]


def _T(R: np.ndarray, p: tuple[float, float, float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@dataclass(frozen=True)
class TwoFingerSpec:
    """Parallel-jaw gripper modelled on the HIWIN XEG-32 (datasheet values).

    The XEG-32 moves its two jaws symmetrically over a total stroke of 32 mm (16 mm
    per jaw). Custom fingers are mounted with an inward offset so that the aperture
    (distance between the pad faces) runs from ``aperture_min`` (jaws closed) to
    ``aperture_min + stroke``; the default fits the paper's bottle and ball
    (about 65 mm). Grip force is adjustable 40-100 % of ``max_force``.
    """

    model: str = "xeg32"
    stroke: float = 0.032  # m, total jaw travel (both jaws together)
    aperture_min: float = 0.042  # m, pad-to-pad distance with the jaws closed
    max_speed: float = 0.080  # m/s, jaw speed (datasheet 0-80 mm/s)
    max_force: float = 50.0  # N, continuous grip force per jaw pair at 100 %
    min_force_fraction: float = 0.4  # the XEG accepts 40-100 %
    default_force_fraction: float = 0.8
    body_length: float = 0.095  # m, flange face to the jaw guide
    finger_length: float = 0.060  # m, jaw guide to the fingertip
    pad_length: float = 0.040  # m, pad extent along the approach axis
    pad_width: float = 0.022  # m, pad extent across (x of the TCP)

    @property
    def aperture_max(self) -> float:
        return self.aperture_min + self.stroke

    @property
    def tcp_depth(self) -> float:
        """Distance from the flange face to the TCP (centre of the pads)."""
        return self.body_length + self.finger_length - 0.5 * self.pad_length


@dataclass(frozen=True)
class FiveFingerSpec:
    """Single-motor underactuated five-finger soft hand modelled on the qbSoftHand.

    One motor drives a tendon that flexes all 19 finger joints (synergy); joints
    are sprung, so a blocked finger stops while the others keep closing. Closure
    is normalised 0 (open) .. 1 (fully closed); the real device reports motor
    ticks 0 .. about 19000 (read the limit from the device). Grip force up to
    62 N (qbSoftHand Research datasheet), closing time about 1 s.
    """

    model: str = "qbsofthand"
    closure_min: float = 0.0
    closure_max: float = 1.0
    ticks_closed: int = 19000
    max_force: float = 62.0  # N
    default_force_fraction: float = 0.8
    close_time: float = 1.0  # s, open -> closed
    wrist_length: float = 0.035  # m, flange face to the palm's lower edge
    palm_length: float = 0.095  # m, along the flange z (wrist -> knuckles)
    palm_width: float = 0.085  # m, across the four fingers
    palm_thickness: float = 0.030  # m, along the palm normal
    finger_length: float = 0.095  # m, knuckle to tip (3 phalanges)
    tcp_standoff: float = 0.045  # m, TCP in front of the palm centre line
    # The rim grasp of a bowl (services/sim/oracle.py, services/predictor/refine.py): the
    # knuckles this far outside the rim, and the hand this much further in over the bowl.
    # More rim in the hand holds a narrow tall bowl upright instead of letting it hang
    # from the rim like a pivot (62-68 deg, then set down on its side). Measured with
    # the oracle on the 20 held-out bowls (seeds 100-119, one trial each): inset 0 mm
    # 18/20 placed (1009, 1011 tilted), 4 mm 18/20, 8 mm 19/20, 12 mm 20/20, 16 mm 19/20.
    rim_knuckle_clearance: float = 0.014  # m
    rim_inset: float = 0.012  # m
    # The side-wrap of a bottle is not planned (services/sim/oracle.py) or turned to
    # (services/predictor/clearance.py) with its approach further clockwise, seen from
    # above, of the radial from the robot's base than this, rad: the soft hand holds a
    # bottle approached so 8-20 deg tilted after the lift and it topples when released.
    # The oracle forced to one approach on 20 held-out bottles (scripts/side_wrap_turns.py,
    # docs/predictor.md): -80 deg 10/18 placed, -60 deg 10/20, -40 deg 20/20.
    side_min_offset: float = -0.75

    @property
    def tcp_position(self) -> tuple[float, float, float]:
        # palm normal = flange +x; TCP in front of the palm at 60 % of its length
        return (self.tcp_standoff, 0.0, self.wrist_length + 0.62 * self.palm_length)

    @property
    def palm_face_to_tcp(self) -> float:
        """Palm face -> TCP along the palm normal (the approach), m."""
        return self.tcp_standoff - self.palm_thickness / 2

    @property
    def rim_tcp_inside(self) -> float:
        """The rim grasp: the TCP this far inside the rim circle, along the fingers, m."""
        knuckle = self.wrist_length + self.palm_length - self.tcp_position[2]
        return knuckle - self.rim_knuckle_clearance + self.rim_inset


TWO_FINGER = TwoFingerSpec()
FIVE_FINGER = FiveFingerSpec()

#: The five-finger hand's fingers: (name, y of the knuckle in the flange frame, m, the
#: three phalanx lengths, m); the knuckles at the palm's top edge (services/sim/mjcf.py
#: builds them, :func:`open_hand_shapes` bounds them).
FIVE_FINGER_FINGERS: tuple[tuple[str, float, tuple[float, float, float]], ...] = (
    ("index", 0.0315, (0.040, 0.028, 0.024)),
    ("middle", 0.0105, (0.043, 0.030, 0.024)),
    ("ring", -0.0105, (0.040, 0.028, 0.023)),
    ("little", -0.0315, (0.034, 0.024, 0.021)),
)

#: T_flange_tcp of each hand model (4x4). Keys are :data:`HAND_NAMES` values.
T_FLANGE_TCP: dict[str, np.ndarray] = {
    # jaws along the flange z; close along flange y (= TCP y)
    "two_finger": _T(np.eye(3), (0.0, 0.0, TWO_FINGER.tcp_depth)),
    # palm normal = flange +x is the approach axis (TCP z); TCP x points along the
    # fingers (flange z), TCP y = z cross x = -flange y.
    "five_finger": _T(
        np.array([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]]),
        FIVE_FINGER.tcp_position,
    ),
}
for _T_tcp in T_FLANGE_TCP.values():
    _T_tcp.setflags(write=False)

# Wrist RGB-D camera (D435-like, colour stream 640x480: fy ~ 611 px -> fovy 42.9 deg).
CAMERA_WIDTH = 640
CAMERA_HEIGHT = 480
CAMERA_FOVY_DEG = 42.5
#: Depth returns outside this range (m) read as 0 (no return), like the D435.
CAMERA_DEPTH_RANGE = (0.17, 3.0)

#: Camera optical frame on the flange: 90 mm off the tool axis on the flange -x side
#: (opposite the five-finger palm), 30 mm up the flange z, optical axis along flange
#: z tilted 10 deg away from the tool axis. Image x = flange y, image y (down) points
#: away from the tool axis.
T_FLANGE_CAMERA_DEFAULT: np.ndarray = _T(
    _rot_y(np.deg2rad(-10.0))
    @ np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
    (-0.090, 0.0, 0.030),
)
T_FLANGE_CAMERA_DEFAULT.setflags(write=False)

#: Name (:data:`eyegrasp.vocabulary.HANDS`) of each ``GripperKind`` value, and back.
HAND_NAMES: dict[int, str] = {
    common_pb2.GRIPPER_KIND_FIVE_FINGER: vocabulary.FIVE_FINGER,
    common_pb2.GRIPPER_KIND_TWO_FINGER: vocabulary.TWO_FINGER,
}
HAND_TO_PROTO: dict[str, int] = {v: k for k, v in HAND_NAMES.items()}


def hand_name(kind: int) -> str:
    """``"five_finger"`` or ``"two_finger"`` for a ``GripperKind`` value.

    Raises ValueError for GRIPPER_KIND_UNSPECIFIED or an unknown value.
    """
    try:
        return HAND_NAMES[int(kind)]
    except (KeyError, TypeError, ValueError):
        raise ValueError(
            f"unknown or unspecified GripperKind {kind!r}: use GRIPPER_KIND_FIVE_FINGER "
            f"({common_pb2.GRIPPER_KIND_FIVE_FINGER}) or GRIPPER_KIND_TWO_FINGER "
            f"({common_pb2.GRIPPER_KIND_TWO_FINGER})"
        ) from None


def hand_kind(name: str) -> int:
    """Inverse of :func:`hand_name`."""
    if name in HAND_TO_PROTO:
        return HAND_TO_PROTO[name]
    raise ValueError(f"unknown hand {name!r}: expected one of {sorted(HAND_NAMES.values())}")


def camera_intrinsics(
    width: int = CAMERA_WIDTH, height: int = CAMERA_HEIGHT, fovy_deg: float = CAMERA_FOVY_DEG
) -> np.ndarray:
    """3x3 pinhole matrix K of the simulated wrist camera.

    MuJoCo's camera model: ``fx = fy = (H/2) / tan(fovy/2)``, principal point at the
    image centre ``((W-1)/2, (H-1)/2)`` in OpenCV pixel-centre convention.
    """
    f = 0.5 * height / np.tan(0.5 * np.deg2rad(fovy_deg))
    return np.array([[f, 0.0, 0.5 * (width - 1)], [0.0, f, 0.5 * (height - 1)], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class HandShape:
    """A solid of the open hand in the flange frame: a box (``centre``, ``half``
    extents, axes along the flange's) or a capsule (the points within ``radius`` of the
    segment ``a``-``b``)."""

    name: str
    kind: str  # "box" or "capsule"
    centre: tuple[float, float, float] = (0.0, 0.0, 0.0)
    half: tuple[float, float, float] = (0.0, 0.0, 0.0)
    a: tuple[float, float, float] = (0.0, 0.0, 0.0)
    b: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius: float = 0.0


def _box(name: str, lo: tuple[float, float, float], hi: tuple[float, float, float]) -> HandShape:
    lo_, hi_ = np.asarray(lo), np.asarray(hi)
    return HandShape(name, "box", tuple((lo_ + hi_) / 2), tuple((hi_ - lo_) / 2))


def open_hand_shapes(hand: str) -> tuple[HandShape, ...]:
    """The open hand, the camera housing beside it and the wrist-3 link it is mounted
    on, as boxes and capsules in the flange frame, from the dimensions the simulator's
    MJCF is built from (``services/sim/mjcf.py``; tests/sim/test_hand_volume.py checks
    that every collision geom of the open hand lies inside, to 1 mm). What a grasp's
    clearance from neighbouring objects is measured against
    (services/predictor/clearance.py).

    ``"two_finger"``: the body (42 x 72 mm, flange to the jaw guide) and the two fingers
    with the jaws open (their inner pad faces ``aperture_max`` apart). ``"five_finger"``:
    the wrist, the palm, the four open fingers as one slab (knuckles to tips) and the
    thumb's two phalanges resting 30 deg out of the palm plane (their capsules 2 mm
    thicker than the MJCF's: the sprung thumb sags a few degrees at rest)."""
    wrist3 = HandShape("wrist_3", "capsule", a=(0.0, 0.0, -0.062), b=(0.0, 0.0, -0.002), radius=0.042)
    camera = _box("camera", (-0.103, -0.046, 0.001), (-0.072, 0.046, 0.031))
    if hand == "two_finger":
        s = TWO_FINGER
        L, fl = s.body_length, s.finger_length
        inner = s.aperture_max / 2
        out = inner + 0.004 + 0.008  # pad and finger thickness (mjcf: pad_t, fing_t)
        w = s.pad_width / 2
        return (wrist3, camera,
                _box("body", (-0.021, -0.036, 0.0), (0.021, 0.036, L)),
                _box("finger_left", (-w, inner, L), (w, out, L + fl)),
                _box("finger_right", (-w, -out, L), (w, -inner, L + fl)))
    if hand == "five_finger":
        f = FIVE_FINGER
        w0, pl, pw, pt = f.wrist_length, f.palm_length, f.palm_width, f.palm_thickness
        knuckle = w0 + pl
        r = 0.0095  # finger capsule radius (mjcf)
        beta = np.radians(30.0)
        d0 = np.array([np.sin(beta), 0.0, -np.cos(beta)])  # the thumb's rest direction
        base = np.array([pt / 2, 0.012, w0 + 0.022])
        return (wrist3, camera,
                _box("wrist", (-0.032, -0.032, 0.0), (0.032, 0.032, w0)),
                _box("palm", (-pt / 2, -pw / 2, w0), (pt / 2, pw / 2, knuckle)),
                # each finger straight from its knuckle (4 mm in front of the palm's
                # mid-plane), 4 mm thicker: the sprung fingers sag towards the palm at rest
                *(HandShape(f"finger_{name}", "capsule", a=(0.004, y, knuckle),
                            b=(0.004, y, knuckle + sum(lengths) - 0.6 * r), radius=r + 0.004)
                  for name, y, lengths in FIVE_FINGER_FINGERS),
                HandShape("thumb_0", "capsule", a=tuple(base), b=tuple(base + 0.036 * d0), radius=0.0125),
                HandShape("thumb_1", "capsule", a=tuple(base + 0.042 * d0), b=tuple(base + 0.070 * d0),
                          radius=0.0125))
    raise ValueError(f"unknown hand {hand!r}: expected 'two_finger' or 'five_finger'")


def points_in_shapes(points: np.ndarray, shapes: tuple[HandShape, ...], margin: float = 0.0) -> np.ndarray:
    """Boolean mask (N,) of the ``points`` (N, 3, flange frame) inside any of the
    ``shapes`` grown by ``margin``."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    inside = np.zeros(len(p), dtype=bool)
    for sh in shapes:
        if sh.kind == "box":
            inside |= np.all(np.abs(p - np.asarray(sh.centre)) <= np.asarray(sh.half) + margin, axis=1)
        elif sh.kind == "capsule":
            a, b = np.asarray(sh.a), np.asarray(sh.b)
            ab = b - a
            t = np.clip((p - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
            d = np.linalg.norm(p - (a + t[:, None] * ab), axis=1)
            inside |= d <= sh.radius + margin
        else:
            raise ValueError(f"unknown shape kind {sh.kind!r}")
    return inside
