"""``eyegrasp record`` and ``eyegrasp calibrate``.

``eyegrasp record --out DIR [--frames N] [--source sim|fake|realsense|recorded]``
grabs frames from the cell's perception source and writes the recorded-frame
format (docs/perception.md). ``eyegrasp calibrate`` runs the hand-eye calibration
(see ``services/perception/calibration.py``).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from eyegrasp.errors import EyegraspError


def arm_joints_fn(channel: Any, timeout: float = 2.0) -> Callable[[], np.ndarray]:
    """Callable returning the arm's actual joint positions (ArmService.GetState)."""
    import grpc

    from eyegrasp import convert
    from eyegrasp.errors import Unavailable
    from eyegrasp.v1 import arm_pb2, arm_pb2_grpc

    stub = arm_pb2_grpc.ArmServiceStub(channel)

    def joints() -> np.ndarray:
        try:
            st = stub.GetState(arm_pb2.GetArmStateRequest(), timeout=timeout)
        except grpc.RpcError as e:
            raise Unavailable(f"arm service unreachable for the joint state: {e.code()}") from None
        return convert.joints_from_proto(st.joints)

    return joints


def _source_from_cell(cell: Any, kind: str | None, overrides: dict[str, Any]) -> Any:
    from eyegrasp.config import parse_options
    from eyegrasp.service import channel
    from services.perception.factory import make_source
    from services.perception.options import PerceptionOptions

    svc = cell.service("perception")
    opts = parse_options(PerceptionOptions, {**svc.options, **overrides},
                         where=f"{cell.path}: [services.perception.options]")
    kind = kind or opts.source or svc.backend
    sim_ch = channel(cell.address_of("sim"), cell) if kind == "sim" else None
    arm = (arm_joints_fn(channel(cell.address_of("arm"), cell), opts.timeout_s)
           if kind == "realsense" else None)
    return make_source(kind, opts, sim_channel=sim_ch,
                       sim_address=cell.address_of("sim") if kind == "sim" else "",
                       arm_joints=arm), opts


def record_main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="eyegrasp record",
                                description="Record RGB-D frames to a folder (docs/perception.md).")
    p.add_argument("--config", help="cell config (default: $EYEGRASP_CONFIG or configs/sim_cell.toml)")
    p.add_argument("--source", choices=("sim", "fake", "realsense", "recorded"),
                   help="frame source (default: the perception service's)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--frames", type=int, default=1, help="number of frames (default 1)")
    p.add_argument("--depth", choices=("png16", "npy"), default="png16",
                   help="depth format: 16-bit PNG in mm units (default) or float32 .npy metres")
    p.add_argument("--depth-scale", type=float, default=0.001, help="m per 16-bit unit")
    p.add_argument("--recorded-path", default="", help="input folder for --source recorded")
    args = p.parse_args(argv)
    from eyegrasp.config import load_config
    from services.perception.recording import RecordingWriter

    try:
        if args.frames < 1:
            raise EyegraspError("--frames must be >= 1")
        cell = load_config(args.config)
        over = {"recorded_path": args.recorded_path} if args.recorded_path else {}
        source, opts = _source_from_cell(cell, args.source, over)
        try:
            writer = None
            for _ in range(args.frames):
                frame = source.grab().validate()
                if writer is None:
                    writer = RecordingWriter(args.out, frame.intrinsics, args.depth,
                                             args.depth_scale, opts.flange_camera())
                stem = writer.write(frame)
                print(f"{args.out}/{stem}  stamp={frame.stamp:.3f}  source={frame.source}")
        finally:
            source.close()
    except EyegraspError as e:
        print(f"eyegrasp record: {e}", file=sys.stderr)
        return 2
    return 0


def calibrate_main(argv: Sequence[str] | None = None) -> int:
    from services.perception.calibration import calibrate_cli

    return calibrate_cli(argv)


__all__ = ["arm_joints_fn", "calibrate_main", "record_main"]
