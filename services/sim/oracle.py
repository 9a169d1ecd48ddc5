"""The oracle: a scripted grasp planner on ground truth (object pose, class, size).

It is the label source for data collection (the joint angles of a successful grasp
are what the paper's networks regress: section 3, Table 3 "the output ... is the UR5
arm joint angle") and the upper bound in every success table. For each class and hand
it chooses the grasp a careful engineer would:

two-finger (XEG-32, jaws close along TCP y, approach along TCP z)
  ball/sock/doll  top-down, TCP at the centre of mass height, yaw of least wrist motion
  bottle          side grasp at 45 % of the body height, approach radial from the base
  bowl            inside (expansion) grasp: closed fingers lowered into the bowl next to
                  its floor, then opened against the inner wall (the stroke cannot pinch
                  a 5 mm rim: the closed aperture is 42 mm)
five-finger (qbSoftHand-like, palm normal = TCP z, fingers along TCP x)
  ball/sock/doll  palm down over the object, fingers pointing away from the robot
  bottle          side power grasp at mid-body, fingers wrapping horizontally, approach
                  radial from the base, else turned up to +-60 deg about the bottle axis,
                  never more than 43 deg clockwise seen from above
                  (``FiveFingerSpec.side_min_offset``: further round the held bottle
                  tilts and topples at the place)
  bowl            rim grasp: palm down across the far rim, fingers curled round the
                  outer wall, thumb inside the bowl

Place: the grasp is carried to the place area rotated about the base z axis, and the
object released 2 cm above where it was picked from (a side grasp of a tall object:
``PLACE_DROP``, its bottom 5 mm above the table), the hand holding still while it opens;
a side grasp then backs out along its approach before it rises (rising straight up
drags the open hand along a tall object and tips or lifts it).

Where none of a strategy's grasps is reachable and collision-free (a neighbour in the
way, the edge of the arm's reach), side grasps are tried again at 0.7 and 1.35 x their
height (not at the first tier's), each turned up to +-80 deg about the object's axis,
five-finger top-down grasps at more yaws (``FALLBACK_*``); a scene the first tier plans is planned as before.
A grasp whose open hand touches a neighbouring object on the last half of its approach,
at the grasp or on the lift ranks after every grasp that does not (in clutter the
fingers reach round the target into its neighbours); where each first-tier grasp does,
the fallback tier is tried, and a first-tier grasp is kept unless a fallback one is clear.

Joint angles are by closed-form IK (:func:`eyegrasp.kinematics.ik_closest`), each
pose closest to the previous one, starting from the arm's current configuration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from eyegrasp import hands
from eyegrasp import kinematics as kin
from eyegrasp.errors import FailedPrecondition, InvalidArgument
from eyegrasp.transforms import angle_xy
from eyegrasp.v1 import common_pb2

from . import mjcf

__all__ = ["PLACE_DROP", "PLACE_DROP_TOP", "RELEASE_BACKOFF", "RETREAT_RISE", "GraspPlanResult", "plan_grasp"]

#: the release pose of a side grasp (a tall object: bottles) holds the object this far
#: above where it was picked from (its bottom a few mm above the table): released from
#: 2 cm it lands on an edge and can topple
PLACE_DROP = 0.005
#: the release pose of a top-down grasp: the closed fingers reach below the object
#: (the five-finger thumb under a ball), lower would press them into the table
PLACE_DROP_TOP = 0.02
#: the two-finger top-down grasp of a low object (centre of mass below the pads' half
#: length) keeps the fingertips this far above the table: 3 mm more than the predictor's
#: validation demands of the hand's capsules (eyegrasp/safety.py ``link_margin``, 5 mm),
#: so that a network's grasp a millimetre lower than its label is not refused (at 4 mm
#: the labels sat on that limit: docs/new_object.md). Balls, lemons and dolls are higher.
TOP_TIP_CLEARANCE = 0.008
#: after a side grasp's release the hand backs out along its approach axis this far,
#: then rises ``RETREAT_RISE`` above the pose above the place area (the machine's retreat
#: does the same, then goes home over the object): rising straight up drags the open jaws or fingers
#: along the object and catches an overhang (a spray bottle's trigger head), which
#: lifts or tips it
RELEASE_BACKOFF = 0.10
RETREAT_RISE = 0.10


@dataclass
class GraspPlanResult:
    object: str
    object_class: int
    strategy: str
    T_pregrasp: np.ndarray
    T_grasp: np.ndarray
    T_lift: np.ndarray
    T_place_above: np.ndarray
    T_place: np.ndarray
    pregrasp_q: np.ndarray
    grasp_q: np.ndarray
    lift_q: np.ndarray
    place_above_q: np.ndarray
    place_q: np.ndarray
    close_force: float
    grip_by_opening: bool = False  # inside grasp: "close" means open the jaws
    # after the release: the hand backs out along the approach to T_release_back (side
    # grasps; top-down ones: T_place_above), then rises to T_retreat
    T_release_back: np.ndarray | None = None
    T_retreat: np.ndarray | None = None


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _frame(z: np.ndarray, x_hint: np.ndarray) -> np.ndarray:
    """Rotation with z axis ``z`` and x axis as close as possible to ``x_hint``."""
    z = z / np.linalg.norm(z)
    x = x_hint - np.dot(x_hint, z) * z
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def _T(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


#: Fallback candidates (tier 1), planned only when none of the first tier's is reachable
#: and collision-free (a neighbour in the way, the edge of the arm's reach): side grasps
#: at two other heights (0.7 and 1.35 x the first tier's), each turned up to +-80 deg
#: about the object's axis; five-finger top-down grasps at more yaws. A scene the first tier plans is planned as before.
FALLBACK_TURNS = (0.0, 0.35, -0.35, 0.7, -0.7, 1.05, -1.05, 1.4, -1.4)
#: five-finger side-wraps with the approach turned further clockwise than this from the
#: radial are not planned (``FiveFingerSpec.side_min_offset``; scripts/side_wrap_turns.py
#: sets it to -inf to measure them)
SIDE_MIN_OFFSET = hands.FIVE_FINGER.side_min_offset
FALLBACK_SIDE_HEIGHTS = (0.7, 1.35)   # x the first tier's grasp height
FALLBACK_TOP_YAWS = (0.8, -0.8, 1.2, -1.2, 1.57, -1.57, math.pi)


def _side_approaches(T_base_object: np.ndarray, radial: np.ndarray, z: float, tier: int
                     ) -> list[tuple[np.ndarray, np.ndarray]]:
    """(point on the object's axis, approach) of side grasps at height ``z``: radially
    from the robot's base, else turned up to +-60 deg about the axis; ``tier`` 1 (the
    fallback): up to +-80 deg, at 0.7 and 1.35 x the height above the table."""
    turns, heights = (0.0, 0.35, -0.35, 0.7, -0.7, 1.05, -1.05), (1.0,)
    if tier:
        turns, heights = FALLBACK_TURNS, FALLBACK_SIDE_HEIGHTS
    table = mjcf.TABLE_HEIGHT
    return [(np.array([T_base_object[0, 3], T_base_object[1, 3], table + k * (z - table)]),
             _rz(turn) @ radial) for k in heights for turn in turns]


def _candidates(world, name: str, hand: str, tier: int = 0
                ) -> tuple[str, list[tuple[np.ndarray, np.ndarray]], float, bool]:
    """(strategy, [(T_grasp, approach)], close force, grip_by_opening). ``tier`` 1: the
    fallback candidates (:data:`FALLBACK_TURNS` ...; an empty list where a strategy has
    none)."""
    st = {o.name: o for o in world.object_states()}
    if name not in st:
        raise InvalidArgument(f"no object {name!r} in the scene: have {sorted(st)}")
    o = st[name]
    m = world.object_model(name)
    com = world.data.xipos[world._obj_body[name]].copy()
    T_base_object = o.T_base_object
    up = T_base_object[:3, 2]
    if up[2] < 0.9 and o.object_class in (common_pb2.OBJECT_CLASS_BOTTLE, common_pb2.OBJECT_CLASS_BOWL):
        raise FailedPrecondition(f"object {name!r} is not upright (tilted "
                                 f"{math.degrees(math.acos(np.clip(up[2], -1, 1))):.0f} deg); "
                                 "the oracle plans upright bottles and bowls only")
    base_xy = T_base_object[:2, 3]
    radial = np.array([base_xy[0], base_xy[1], 0.0])
    radial /= max(np.linalg.norm(radial), 1e-9)  # from the robot base outwards
    down = np.array([0.0, 0.0, -1.0])
    cands: list[tuple[np.ndarray, np.ndarray]] = []
    cls = o.object_class
    table = mjcf.TABLE_HEIGHT
    if hand == "two_finger":
        s = hands.TWO_FINGER
        if cls == common_pb2.OBJECT_CLASS_BOTTLE:
            # the jaws at 45 % of the body height (the reachable, collision-free
            # approach of least joint travel wins)
            for p, approach in _side_approaches(T_base_object, radial,
                                                table + 0.45 * min(m.height, 0.17), tier):
                R = _frame(approach, np.array([0.0, 0.0, -1.0]))
                cands.append((_T(R, p), approach))
            return "side", cands, 0.9, False
        if cls == common_pb2.OBJECT_CLASS_BOWL:
            # fingers closed (outer faces 66 mm apart) down next to the floor, then opened
            floor_top = table + 0.013
            tip_clear = 0.006
            p = np.array([T_base_object[0, 3], T_base_object[1, 3], floor_top + tip_clear + s.pad_length / 2])
            for yaw in np.linspace(0, math.pi, 6, endpoint=False):
                R = _frame(down, _rz(yaw) @ radial)
                cands.append((_T(R, p), down))
            return "inside", [] if tier else cands, 1.0, True
        # ball-like: top-down at the centre of mass height (pads centred on it), but keep
        # the fingertips TOP_TIP_CLEARANCE above the table
        zc = max(com[2], table + TOP_TIP_CLEARANCE + s.pad_length / 2)
        if o.catalogue == "doll":
            # the torso front to back (48 mm), pads between the arms and above the legs
            zc = table + 0.044
        p = np.array([com[0], com[1], zc])
        sx, sy = o.size[0], o.size[1]
        if o.catalogue == "doll" or abs(sx - sy) > 0.002:
            # close across the narrow horizontal axis (the doll: across its torso, x)
            close_x = o.catalogue == "doll" or sx < sy
            hint = T_base_object[:3, 1] if close_x else T_base_object[:3, 0]
            yaws = (0.0, math.pi, 0.25, -0.25, math.pi + 0.25, math.pi - 0.25)
            for yaw in yaws:
                cands.append((_T(_frame(down, _rz(yaw) @ hint), p), down))
        else:
            for yaw in np.linspace(0, math.pi, 8, endpoint=False):
                cands.append((_T(_frame(down, _rz(yaw) @ radial), p), down))
        return "top-down", [] if tier else cands, 0.6, False
    # five-finger
    f = hands.FIVE_FINGER
    palm_to_tcp = f.palm_face_to_tcp  # palm face -> TCP along approach
    if cls == common_pb2.OBJECT_CLASS_BOTTLE:
        r = m.radius
        cands_out = []
        # at mid-body, as the two-finger side grasp, fingers wrapping either way round
        for centre, approach in _side_approaches(T_base_object, radial,
                                                 table + 0.5 * min(m.height, 0.16), tier):
            if angle_xy(radial, approach) < SIDE_MIN_OFFSET - 1e-9:
                continue  # FiveFingerSpec.side_min_offset: the bottle topples at the place
            # palm face 3 mm off the bottle surface
            p = centre - approach * (r + 0.003 - palm_to_tcp)
            for side in (1.0, -1.0):
                tangent = side * np.cross(np.array([0.0, 0.0, 1.0]), approach)
                R = _frame(approach, tangent)
                cands_out.append((_T(R, p), approach))
        return "side-wrap", cands_out, 0.9, False
    if cls == common_pb2.OBJECT_CLASS_BOWL:
        rim_z = table + m.height
        centre_xy = np.array([T_base_object[0, 3], T_base_object[1, 3], 0.0])
        # palm down across the rim, fingers pointing away from the bowl (and the robot):
        # the knuckles sit just outside the rim so the fingers curl down around the
        # outer wall (which narrows towards the foot, so the grip cups it from below),
        # and the thumb (behind the TCP) sweeps down inside the bowl.
        # (the hand f.rim_inset further in than the knuckles just outside the rim: held
        # upright, a narrow tall bowl does not hang from the rim; eyegrasp/hands.py)
        cands_out = []
        # far rim first, then rims turned towards the robot until one is reachable
        for turn in (0.0, 0.5, -0.5, 1.0, -1.0, 1.57, -1.57):
            d = _rz(turn) @ radial
            outer = centre_xy + d * m.radius
            p = outer - d * f.rim_tcp_inside
            p[2] = rim_z + 0.004 - palm_to_tcp  # palm face 4 mm above the rim
            cands_out.append((_T(_frame(down, d), p), down))
        return "rim", [] if tier else cands_out, 1.0, False
    # ball-like: palm down, palm face 2 mm above the top of the object
    top = table + o.size[2]
    # TCP = palm face + palm_to_tcp along the approach (down)
    p = np.array([com[0], com[1], top + 0.002 - palm_to_tcp])
    cands = []
    for yaw in FALLBACK_TOP_YAWS if tier else (0.0, 0.4, -0.4):
        R = _frame(down, _rz(yaw) @ radial)
        cands.append((_T(R, p), down))
    return "top-down", cands, 0.8, False


def _ik_chain(Ts: list[np.ndarray], q_ref: np.ndarray, T_flange_tcp: np.ndarray) -> list[np.ndarray] | None:
    from .core import ik_closest_fast  # same answer as kinematics.ik_closest (tested), 40x faster

    out = []
    q = q_ref
    for T in Ts:
        try:
            q = ik_closest_fast(T, q, T_flange_tcp)
        except InvalidArgument:
            return None
        out.append(q)
    return out


def _free(world, q: np.ndarray) -> bool:
    """The configuration is inside the cell bounds and does not touch the table."""
    try:
        world._check_target(q)
    except InvalidArgument:
        return False
    return True


def _path_clear(world, qa: np.ndarray, qb: np.ndarray, n: int = 16, upto: float = 1.0,
                neighbours_of: str | None = None) -> bool:
    """The joint-space path qa -> qb (what MoveJ follows) keeps the robot off the table
    and off every object up to fraction ``upto`` of the way (sampled at n points).
    ``neighbours_of`` a name: off every object but that one (not the table): the hand
    closes in on its own target, so only the neighbours count."""
    import mujoco

    m = world.model
    sd = world._scratch
    robot, static = world._robot_geom, world._static_geom
    obj = world._obj_geom_owner >= 0
    if neighbours_of is not None:
        static = np.zeros_like(static)
        obj = obj & (world._obj_geom_owner != world._obj_names.index(neighbours_of))
        if not obj.any():
            return True  # no neighbours
    for u in np.linspace(0.0, upto, n):
        sd.qpos[:] = world.data.qpos
        sd.qpos[world._arm_qadr] = qa + (qb - qa) * u
        mujoco.mj_kinematics(m, sd)
        mujoco.mj_collision(m, sd)
        k = sd.ncon
        if not k:
            continue
        g = sd.contact.geom[:k]
        dist = sd.contact.dist[:k]
        other = static | obj
        hit = ((robot[g[:, 0]] & other[g[:, 1]]) | (robot[g[:, 1]] & other[g[:, 0]])) & (dist < 0.0)
        if hit.any():
            return False
    return True


def plan_grasp(world, name: str = "target", hand: str | None = None) -> GraspPlanResult:
    """Plan a grasp of object ``name`` for ``hand`` (default: the scene's hand)."""
    world._require_built()
    hand = hand or world.built.hand
    if hand not in hands.T_FLANGE_TCP:
        raise InvalidArgument(f"unknown hand {hand!r}")
    strategy, cands, force, by_opening = _candidates(world, name, hand)
    best = _best_plan(world, name, hand, cands)
    if best is None or best[0]:
        # none of the first tier, or each touches a neighbour: the fallback candidates
        # (a first-tier grasp still wins over a fallback one that is no clearer)
        fallback = _best_plan(world, name, hand, _candidates(world, name, hand, tier=1)[1])
        if fallback is not None and (best is None or not fallback[0]):
            best = fallback
    if best is None:
        raise FailedPrecondition(f"no reachable {strategy} grasp of {name!r} for the {hand} hand")
    o = {s.name: s for s in world.object_states()}[name]
    _, _, T_base_pregrasp, T_base_grasp, T_lift, T_pa, T_place, T_back, T_ret, qs, qp = best
    return GraspPlanResult(name, o.object_class, strategy, T_base_pregrasp, T_base_grasp, T_lift, T_pa, T_place,
                           qs[0], qs[1], qs[2], qp[0], qp[1], force, by_opening, T_back, T_ret)


def _best_plan(world, name: str, hand: str, cands: list[tuple[np.ndarray, np.ndarray]]
               ) -> tuple | None:
    """The candidate of least joint travel whose whole chain (pre-grasp, grasp, lift,
    above the place, place, back-out) is reachable, within the limits, off the table
    and collision-free on the way in, as ``(blocked, cost, ...)``; ``blocked``: the open
    hand touches a neighbour (any object but ``name``) somewhere from the pre-grasp to
    the lift, and such a candidate wins only where every candidate is blocked. None
    when there is none."""
    T_flange_tcp = hands.T_FLANGE_TCP[hand]
    q0 = world._q_hold.copy()
    o = {s.name: s for s in world.object_states()}[name]
    obj_xy = o.T_base_object[:2, 3]
    best = None
    for T_base_grasp, approach in cands:
        # pre-grasp 10 cm back along the approach; for side approaches also 6 cm up, so
        # that the MoveJ there does not sweep the hand through a tall object
        T_base_pregrasp = T_base_grasp.copy()
        T_base_pregrasp[:3, 3] = T_base_grasp[:3, 3] - approach * 0.10
        if abs(approach[2]) < 0.5:
            T_base_pregrasp[2, 3] += 0.06
        T_lift = T_base_grasp.copy()
        T_lift[2, 3] += 0.15
        # place: rotate the grasp about the base z axis to the place area's azimuth
        az_o = math.atan2(obj_xy[1], obj_xy[0])
        pc = mjcf.PLACE_CENTRE
        az_p = math.atan2(pc[1], pc[0])
        Rz = _rz(az_p - az_o)
        off = T_base_grasp[:3, 3] - np.array([obj_xy[0], obj_xy[1], mjcf.TABLE_HEIGHT])
        T_place = _T(Rz @ T_base_grasp[:3, :3], np.array([pc[0], pc[1], mjcf.TABLE_HEIGHT]) + Rz @ off)
        side = abs(approach[2]) < 0.5
        T_place[2, 3] += PLACE_DROP if side else PLACE_DROP_TOP
        T_pa = T_place.copy()
        T_pa[2, 3] += 0.13
        # after the release: a side grasp backs out along its approach, then rises; a
        # top-down one rises straight back to T_pa
        T_back: np.ndarray | None = None
        T_ret = T_pa
        if side:
            T_back = T_place.copy()
            T_back[:3, 3] -= RELEASE_BACKOFF * T_place[:3, 2]
            T_ret = T_back.copy()
            T_ret[2, 3] = T_pa[2, 3] + RETREAT_RISE  # clear of the object for the way home
        qs = _ik_chain([T_base_pregrasp, T_base_grasp, T_lift], q0, T_flange_tcp)
        if qs is None:
            continue
        qp = _ik_chain([T_pa, T_place] + ([T_back, T_ret] if T_back is not None else []), qs[2],
                       T_flange_tcp)
        if qp is None:
            continue
        if not all(np.all(kin.in_limits(q)) for q in qs + qp):
            continue
        if not all(_free(world, q) for q in qs + qp):
            continue
        # no contact on the way to the pre-grasp, nor on the first half of the approach
        if not (_path_clear(world, q0, qs[0]) and _path_clear(world, qs[0], qs[1], 8, 0.5)):
            continue
        # cost: joint travel; a grasp whose open hand touches a neighbour on the rest
        # of the approach, at the grasp or on the lift (the soft hand's fingers, the
        # jaws: "grasp pose not reached: blocked") ranks after every one that does not
        cost = float(np.linalg.norm(qs[0] - q0) + np.linalg.norm(qp[0] - qs[2]))
        blocked = not (_path_clear(world, qs[0], qs[1], 8, 1.0, neighbours_of=name)
                       and _path_clear(world, qs[1], qs[2], 8, 1.0, neighbours_of=name))
        if best is None or (blocked, cost) < (best[0], best[1]):
            best = (blocked, cost, T_base_pregrasp, T_base_grasp, T_lift, T_pa, T_place, T_back, T_ret, qs, qp)
    return best
