"""Parametric object instances: many bottles, bowls and balls (and the clutter's boxes,
cans and mugs), seeded, with a fixed split into training and held-out instances.

The catalogue (``objects.py``) has one instance per class, the paper's household
items. Here each class has a generator whose parameters stay within the ranges of
real objects *that the cell's hands can hold*:

- bottle: body radius 26-35 mm (the two-finger aperture is 42-74 mm), body 120-190 mm,
  a shoulder 15-30 mm at 60-85 % of the body radius and a neck of 11-16 mm radius and
  15-30 mm; 150-400 g (a PET bottle a third to full); any colour.
- bowl: rim radius 60-80 mm, 50-70 mm high, floor radius 36-42 mm (the two-finger
  inside grasp opens against the wall just above the floor: the inner floor diameter
  must lie within the jaws' 42-74 mm reach of the fingers' outer faces), side wall 4-6
  mm, the catalogue bowl's foot ring and 5 mm floor (the floor top is 13 mm above the
  table for every bowl); 150-350 g.
- ball: radius 28-36 mm (a squash ball to a small baseball), 40-150 g, a sphere or a
  slightly squashed ellipsoid (up to 6 %: a worn ball, a rolled object).
- box, can, mug: the clutter's ``other`` objects (never a target of a paper class):
  boxes 40-90 mm x 40-90 mm x 40-100 mm, cans radius 30-40 mm and 60-120 mm high, mugs
  (a can with a handle).

Instance ``k`` of class ``c`` is a function of ``(c, k)`` only (``numpy`` seeded by
both). The split is fixed: instances 1-40 are for training (:data:`TRAIN_INSTANCES`),
1001-1020 are held out (:data:`HELDOUT_INSTANCES`) and appear in no training data.
Instance 0 is the catalogue's reference object. An instance is named ``"bottle@17"``:
``services.sim.objects.make_object`` and the sim's ``Reset`` take the name wherever a
catalogue name is accepted (``ResetRequest.object``, ``ObjectSpec.name``).
"""

from __future__ import annotations

import colorsys
import math

import numpy as np

from eyegrasp.errors import InvalidArgument
from eyegrasp.v1 import common_pb2

from .objects import CATALOGUE, Geom, ObjectModel, make_object, qmul, quat_axis_angle

__all__ = ["CLUTTER_KINDS", "GENERATORS", "HELDOUT_INSTANCES", "SPLITS", "TRAIN_INSTANCES",
           "distractor_pool", "draw_distractor", "instance_name", "is_known", "make_instance", "parse_instance",
           "resolve_object", "split_instances"]

#: Instances the shipped models are trained on.
TRAIN_INSTANCES = tuple(range(1, 41))
#: Instances kept out of every training set (the tables are measured on these).
HELDOUT_INSTANCES = tuple(range(1001, 1021))
#: The named splits of ``--instances``: "reference" is the catalogue object (instance 0).
SPLITS = {"reference": (0,), "train": TRAIN_INSTANCES, "heldout": HELDOUT_INSTANCES}
_CLASS_INDEX = {"bottle": 1, "bowl": 2, "ball": 3, "box": 11, "can": 12, "mug": 13}
#: The ``other`` objects of clutter.
CLUTTER_KINDS = ("box", "can", "mug")


def _colour(rng: np.random.Generator) -> tuple[float, float, float, float]:
    h, s, v = rng.uniform(0, 1), rng.uniform(0.15, 0.9), rng.uniform(0.35, 0.95)
    return (*colorsys.hsv_to_rgb(h, s, v), 1.0)


def _bottle(rng: np.random.Generator, name: str) -> ObjectModel:
    r = rng.uniform(0.026, 0.035)
    h_body = rng.uniform(0.120, 0.190)
    h_sh = rng.uniform(0.015, 0.030)
    r_sh = r * rng.uniform(0.60, 0.85)
    r_neck = min(rng.uniform(0.011, 0.016), r_sh - 0.003)
    h_neck = rng.uniform(0.015, 0.030)
    body, cap = _colour(rng), _colour(rng)
    geoms = (
        Geom("cylinder", (r, h_body / 2), (0.0, 0.0, h_body / 2), rgba=body),
        Geom("cylinder", (r_sh, h_sh / 2), (0.0, 0.0, h_body + h_sh / 2), rgba=body),
        Geom("cylinder", (r_neck, h_neck / 2), (0.0, 0.0, h_body + h_sh + h_neck / 2), rgba=cap),
    )
    h = h_body + h_sh + h_neck
    return ObjectModel(name, common_pb2.OBJECT_CLASS_BOTTLE, float(rng.uniform(0.15, 0.40)),
                       geoms, (2 * r, 2 * r, h), radius=r, height=h)


def _bowl(rng: np.random.Generator, name: str) -> ObjectModel:
    r_top = rng.uniform(0.060, 0.080)
    r_bottom = rng.uniform(0.036, 0.042)
    height = rng.uniform(0.050, 0.070)
    wall = rng.uniform(0.004, 0.006)
    colour = _colour(rng)
    n = 32
    geoms: list[Geom] = [
        Geom("cylinder", (0.032, 0.004), (0.0, 0.0, 0.004), rgba=colour),  # foot ring
        Geom("cylinder", (r_bottom, 0.0025), (0.0, 0.0, 0.0105), rgba=colour),  # floor, top 13 mm
    ]
    z0, z1 = 0.008, height
    slant = math.hypot(r_top - r_bottom, z1 - z0)
    tilt = math.atan2(r_top - r_bottom, z1 - z0)
    half_w = math.pi * r_top / n * 1.05
    rc, zc = 0.5 * (r_top + r_bottom), 0.5 * (z0 + z1)
    for i in range(n):
        phi = 2 * math.pi * i / n
        q = qmul(quat_axis_angle((0, 0, 1), phi), quat_axis_angle((0, 1, 0), tilt))
        geoms.append(Geom("box", (wall / 2, half_w, slant / 2),
                          (rc * math.cos(phi), rc * math.sin(phi), zc), q, rgba=colour))
    return ObjectModel(name, common_pb2.OBJECT_CLASS_BOWL, float(rng.uniform(0.15, 0.35)),
                       tuple(geoms), (2 * r_top, 2 * r_top, height), radius=r_top, height=height)


def _ball(rng: np.random.Generator, name: str) -> ObjectModel:
    r = rng.uniform(0.028, 0.036)
    mass = float(rng.uniform(0.040, 0.150))
    colour = _colour(rng)
    if rng.uniform() < 0.3:  # a slightly squashed ball
        c = r * rng.uniform(0.94, 1.0)
        b = r * rng.uniform(0.97, 1.0)
        return ObjectModel(name, common_pb2.OBJECT_CLASS_BALL, mass,
                           (Geom("ellipsoid", (r, b, c), (0.0, 0.0, c), rgba=colour),),
                           (2 * r, 2 * b, 2 * c), radius=b, height=2 * c)
    return ObjectModel(name, common_pb2.OBJECT_CLASS_BALL, mass,
                       (Geom("sphere", (r,), (0.0, 0.0, r), rgba=colour),),
                       (2 * r, 2 * r, 2 * r), radius=r, height=2 * r)


def _box(rng: np.random.Generator, name: str) -> ObjectModel:
    sx, sy, sz = rng.uniform(0.040, 0.090), rng.uniform(0.040, 0.090), rng.uniform(0.040, 0.100)
    return ObjectModel(name, common_pb2.OBJECT_CLASS_OTHER, float(rng.uniform(0.05, 0.3)),
                       (Geom("box", (sx / 2, sy / 2, sz / 2), (0.0, 0.0, sz / 2), rgba=_colour(rng)),),
                       (sx, sy, sz), radius=min(sx, sy) / 2, height=sz)


def _can(rng: np.random.Generator, name: str, handle: bool = False) -> ObjectModel:
    r, h = rng.uniform(0.030, 0.040), rng.uniform(0.060, 0.120)
    colour = _colour(rng)
    geoms = [Geom("cylinder", (r, h / 2), (0.0, 0.0, h / 2), rgba=colour)]
    sx = 2 * r
    if handle:
        geoms.append(Geom("box", (0.008, 0.005, 0.3 * h), (r + 0.008, 0.0, 0.5 * h), rgba=colour))
        sx = 2 * r + 0.016
    return ObjectModel(name, common_pb2.OBJECT_CLASS_OTHER, float(rng.uniform(0.08, 0.35)),
                       tuple(geoms), (sx, 2 * r, h), radius=r, height=h)


GENERATORS = {
    "bottle": _bottle, "bowl": _bowl, "ball": _ball, "box": _box, "can": _can,
    "mug": lambda rng, name: _can(rng, name, handle=True),
}


def instance_name(kind: str, k: int) -> str:
    """``"bottle@17"`` (instance 0 is the catalogue's name itself)."""
    return kind if k == 0 else f"{kind}@{k}"


def parse_instance(name: str) -> tuple[str, int] | None:
    """``("bottle", 17)`` for ``"bottle@17"``; None for a name without ``@``.
    Raises InvalidArgument for a malformed or unknown instance name."""
    if "@" not in name:
        return None
    kind, _, num = name.partition("@")
    if kind not in GENERATORS:
        raise InvalidArgument(f"unknown instance class {kind!r} in {name!r}: expected one of "
                              f"{sorted(GENERATORS)} (as 'bottle@17')")
    if not num.isdigit() or not (1 <= int(num) < 10**6):
        raise InvalidArgument(f"instance number in {name!r} must be an integer 1..999999")
    return kind, int(num)


def make_instance(kind: str, k: int) -> ObjectModel:
    """Instance ``k >= 1`` of ``kind`` (a function of both only)."""
    if kind not in GENERATORS:
        raise InvalidArgument(f"unknown instance class {kind!r}: expected one of {sorted(GENERATORS)}")
    if not 1 <= int(k) < 10**6:
        raise InvalidArgument(f"instance number must be 1..999999, got {k}")
    rng = np.random.default_rng([_CLASS_INDEX[kind], int(k)])
    return GENERATORS[kind](rng, instance_name(kind, int(k)))


def split_instances(split: str) -> tuple[int, ...]:
    """The instance numbers of a named split ("reference", "train", "heldout")."""
    try:
        return SPLITS[split]
    except KeyError:
        raise InvalidArgument(f"unknown instance split {split!r}: expected one of "
                              f"{sorted(SPLITS)}") from None


def resolve_object(name: str) -> ObjectModel:
    """A catalogue object (``"bottle"``) or an instance (``"bottle@17"``)."""
    parsed = parse_instance(name)
    if parsed is None:
        return make_object(name)
    return make_instance(*parsed)


def is_known(name: str) -> bool:
    """Whether ``name`` is a catalogue object or a well-formed instance name."""
    if name in CATALOGUE:
        return True
    try:
        return parse_instance(name) is not None
    except InvalidArgument:
        return False


#: Clutter instances are drawn from these numbers (instances of other classes than the
#: target's, and the ``other`` objects): never a held-out target instance.
_CLUTTER_RANGE = (2001, 3000)


def distractor_pool(target: ObjectModel) -> list[str]:
    """What a random scene's distractors are drawn from for ``target``: instances of the
    paper's classes other than the target's, the ``other`` objects (box, can, mug; not
    next to an ``other`` target) and the catalogue's doll (an ``other`` to the
    detector; a ball in the sim, so not next to a ball). Never an object of the target's
    class: the pipeline is asked for a class, and a second bottle would make "the bottle"
    ambiguous (a scene with two of a class is an explicit ``spec``)."""
    cls = target.object_class
    pool = [k for k, c in (("bottle", common_pb2.OBJECT_CLASS_BOTTLE),
                            ("bowl", common_pb2.OBJECT_CLASS_BOWL),
                            ("ball", common_pb2.OBJECT_CLASS_BALL)) if c != cls]
    if cls != common_pb2.OBJECT_CLASS_OTHER:
        pool += list(CLUTTER_KINDS)  # boxes, cans and mugs are `other`
    if target.catalogue != "doll" and cls not in (common_pb2.OBJECT_CLASS_BALL,
                                                   common_pb2.OBJECT_CLASS_OTHER):
        pool.append("doll")  # the sim catalogues the doll as a ball
    return pool


def draw_distractor(rng: np.random.Generator, pool: list[str]) -> ObjectModel:
    """One distractor: a kind from ``pool``, a random instance of it (the doll as is)."""
    kind = pool[int(rng.integers(len(pool)))]
    if kind not in GENERATORS:
        return make_object(kind)
    return make_instance(kind, int(rng.integers(*_CLUTTER_RANGE)))
