"""Lateral and height error of the two-finger inside (bowl) grasp with and without the
rim refinement, of the bottle's side grasp (both hands) with and without the axis
refinement, and of the five-finger rim grasp of bowls with and without its refinement
(docs/predictor.md "Rim refinement of inside grasps").

    python scripts/rim_refinement.py [--data data/sim_v3_heldout] [--registry models/registry.json]

For each network kind: the shipped model's prediction on every successful sample of the
(class, hand) in the dataset, against the oracle's label TCP. The five-finger rim grasp
is compared with where the oracle holds the rim now: the label moved
``FIVE_FINGER.rim_inset`` further in along its fingers (the datasets' labels are from
before the inset).
"""

from __future__ import annotations

import argparse
import collections
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from eyegrasp.dataset import load_dataset  # noqa: E402
from eyegrasp.hands import FIVE_FINGER  # noqa: E402
from eyegrasp.runtime import limit_threads  # noqa: E402
from services.predictor.core import Predictor  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default=str(ROOT / "data" / "sim_v3_heldout"))
    ap.add_argument("--registry", default=str(ROOT / "models" / "registry.json"))
    a = ap.parse_args(argv)
    limit_threads(1)
    p = Predictor.from_registry(a.registry)  # loaded once; the switches are attributes
    data = load_dataset(a.data)
    cells = (("bowl", "two_finger", "refine_inside", ("min_pnet", "obb", "cnn")),
             ("bottle", "two_finger", "refine_side", ("min_pnet", "obb", "cnn")),
             ("bottle", "five_finger", "refine_side", ("cnn", "obb", "min_pnet")),
             ("bowl", "five_finger", "refine_rim", ("cnn", "obb", "min_pnet")))
    print("| class | hand | model | refinement | n | lateral mm mean | median | max | > 4 mm | "
          "height mm mean | refinement outcomes |")
    print("|---|---|---|---|---:|---:|---:|---:|---:|---:|---|")
    for cls, hand, switch, kinds in cells:
        ds = data.filter(object_class=cls, hand=hand).filter(success=True)
        for kind in kinds:
            for on in (False, True):
                p.refine_inside, p.refine_side, p.refine_rim = True, True, True
                setattr(p, switch, on)
                d, why = [], collections.Counter()
                for cloud, tcp in zip(ds.cloud, ds.tcp, strict=True):
                    r = p.predict(cloud, cls, hand, kind)
                    ref = tcp[:3, 3].copy()
                    if switch == "refine_rim":  # where the oracle holds the rim now
                        f = tcp[:2, 0] / np.linalg.norm(tcp[:2, 0])
                        ref[:2] -= f * FIVE_FINGER.rim_inset
                    d.append(1000 * (r.tcp[:3, 3] - ref))
                    why[r.refinement.split(" ")[0] if r.refinement else "-"] += 1
                e = np.array(d)
                lat = np.hypot(e[:, 0], e[:, 1])
                name = switch.removeprefix("refine_")
                print(f"| {cls} | {hand} | {kind} | {name} {'on' if on else 'off'} | {len(ds)} | "
                      f"{lat.mean():.1f} | {np.median(lat):.1f} | {lat.max():.1f} | "
                      f"{int((lat > 4).sum())} | {np.abs(e[:, 2]).mean():.1f} | {dict(why)} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
