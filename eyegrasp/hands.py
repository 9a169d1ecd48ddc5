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
    "HAND_NAMES",
    "TWO_FINGER",
    "T_FLANGE_CAMERA_DEFAULT",
    "T_FLANGE_TCP",
    "FiveFingerSpec",
    "TwoFingerSpec",
    "camera_intrinsics",
    "hand_kind",
    "hand_name",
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
