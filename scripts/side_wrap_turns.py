"""How well the five-finger side-wrap places a bottle when its approach is turned about the
bottle's axis (services/predictor/clearance.py ``ClearanceConfig.five_side_min_offset``).

The oracle's side-wrap forced to one approach, turned by each angle from the radial
(from the robot's base through the bottle; negative = clockwise seen from above), on
held-out bottles (instance 1001 + seed mod 20), one isolated bottle per scene:

    MUJOCO_GL=egl python scripts/side_wrap_turns.py [--trials 20] [--turns=-80,-60,...]

Prints, per turn, the bottles placed of those the turn could plan, and the bottle's
tilt in the hand after the lift (median).
"""

from __future__ import annotations

import argparse
import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--turns", default="-80,-60,-40,-20,0,20,40,60,80", help="degrees")
    a = ap.parse_args(argv)
    from services.sim import oracle
    from services.sim.core import World
    from services.sim.evaluate_oracle import pick_and_place

    w = World()
    real = oracle._side_approaches
    oracle.SIDE_MIN_OFFSET = -math.inf  # measure every turn, the limit's own too
    print("| turn (deg) | placed | planned | tilt in the hand after the lift (median, deg) |")
    print("|---:|---:|---:|---:|")
    try:
        for deg in (float(t) for t in a.turns.split(",")):
            turn = math.radians(deg)

            def forced(T, radial, z, tier, turn=turn):  # type: ignore[no-untyped-def]
                p, _ = real(T, radial, z, 0)[0]  # the first tier's height, radial
                return [(p, oracle._rz(turn) @ radial)]

            oracle._side_approaches = forced
            placed, planned, tilts = 0, 0, []
            for seed in range(a.trials):
                scene = w.reset(seed=seed, object=f"bottle@{1001 + seed % 20}", hand="five_finger")
                w.movej(scene.observe_q, speed=1.4, acceleration=2.0)
                try:
                    plan = oracle.plan_grasp(w, "target", "five_finger")
                except Exception:  # no reachable grasp at this turn
                    continue
                planned += 1
                b = w._obj_body["target"]
                lifted = {}
                real_movel = w.movel

                def movel(T, speed=0.25, _T_lift=plan.T_lift, _movel=real_movel, _out=lifted, _b=b,
                          **kw):  # type: ignore[no-untyped-def]
                    r = _movel(T, speed=speed, **kw)
                    if np.allclose(T, _T_lift):  # the bottle's tilt in the hand after the lift
                        _out["tilt"] = math.degrees(math.acos(np.clip(w.data.xmat[_b].reshape(3, 3)[2, 2], -1, 1)))
                    return r

                w.movel = movel  # type: ignore[method-assign]
                try:
                    pick_and_place(w, plan)
                finally:
                    w.movel = real_movel  # type: ignore[method-assign]
                placed += bool(w.judge().place_success)
                if "tilt" in lifted:
                    tilts.append(lifted["tilt"])
            med = f"{np.median(tilts):.1f}" if tilts else "-"
            print(f"| {deg:+.0f} | {placed} | {planned} | {med} |", flush=True)
    finally:
        oracle._side_approaches = real
        w.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
