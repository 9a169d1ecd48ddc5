"""RGBDFrame (common.proto) <-> :class:`Frame`, and ObjectCloud encoding.

Protobuf only (no grpc): the sim source, the servicer, the recorder and the Zenoh
publisher share these conversions.
"""

from __future__ import annotations

import numpy as np

from eyegrasp import convert
from eyegrasp.errors import InvalidArgument
from eyegrasp.v1 import common_pb2, perception_pb2
from services.perception.frame import Frame, Intrinsics, SegLabel

CLASS_TO_PROTO = {
    "bottle": common_pb2.OBJECT_CLASS_BOTTLE,
    "bowl": common_pb2.OBJECT_CLASS_BOWL,
    "ball": common_pb2.OBJECT_CLASS_BALL,
    "other": common_pb2.OBJECT_CLASS_OTHER,
}
PROTO_TO_CLASS: dict[int, str] = {int(v): k for k, v in CLASS_TO_PROTO.items()}


def class_from_proto(value: int) -> str | None:
    """Our class name of an ObjectClass value; None for UNSPECIFIED."""
    if value == common_pb2.OBJECT_CLASS_UNSPECIFIED:
        return None
    try:
        return PROTO_TO_CLASS[value]
    except KeyError:
        raise InvalidArgument(f"unknown ObjectClass value {value}") from None


def intrinsics_from_proto(msg: common_pb2.CameraIntrinsics) -> Intrinsics:
    return Intrinsics(int(msg.width), int(msg.height), msg.fx, msg.fy, msg.cx, msg.cy,
                      tuple(msg.distortion))


def intrinsics_to_proto(k: Intrinsics) -> common_pb2.CameraIntrinsics:
    return common_pb2.CameraIntrinsics(width=k.width, height=k.height, fx=k.fx, fy=k.fy,
                                       cx=k.cx, cy=k.cy, distortion=list(k.distortion))


def _pose_is_set(p: common_pb2.Pose) -> bool:
    o = p.orientation
    return (o.w, o.x, o.y, o.z) != (0.0, 0.0, 0.0, 0.0)


def depth_from_proto(img: common_pb2.Image) -> np.ndarray:
    a = convert.image_from_proto(img)
    if img.encoding == "32FC1":
        return a.astype(np.float32, copy=False)
    if img.encoding == "16UC1":
        if not img.depth_scale > 0:
            raise InvalidArgument("16UC1 depth needs depth_scale > 0 (metres per unit)")
        return (a.astype(np.float32) * np.float32(img.depth_scale))
    raise InvalidArgument(f"depth encoding must be 32FC1 or 16UC1, got {img.encoding!r}")


def frame_from_proto(msg: common_pb2.RGBDFrame, T_flange_camera: np.ndarray | None = None,
                     seg_labels: dict[int, SegLabel] | None = None) -> Frame:
    """Frame of an RGBDFrame. ``T_base_camera`` comes from the message; when unset it
    is ``fk(q) @ T_flange_camera`` (needs joints and ``T_flange_camera``)."""
    K = intrinsics_from_proto(msg.intrinsics)
    depth = depth_from_proto(msg.depth)
    if msg.rgb.data:
        rgb = convert.image_from_proto(msg.rgb)
        if rgb.ndim != 3:
            raise InvalidArgument(f"rgb must be rgb8, got {msg.rgb.encoding}")
    else:  # depth-only capture
        rgb = np.zeros((*depth.shape, 3), np.uint8)
    seg = None
    if msg.segmentation.data:
        seg = convert.image_from_proto(msg.segmentation).astype(np.int32, copy=False)
    q = convert.joints_from_proto(msg.joints) if len(msg.joints.position) else None
    T = None
    if _pose_is_set(msg.T_base_camera):
        T = convert.pose_from_proto(msg.T_base_camera)
    if T_flange_camera is not None and q is not None:
        from eyegrasp.kinematics import fk

        T = fk(q) @ T_flange_camera
    return Frame(rgb=rgb, depth=depth, intrinsics=K, stamp=msg.header.stamp, joints=q,
                 T_base_camera=T, segmentation=seg, seg_labels=dict(seg_labels or {}),
                 source=msg.source, seq=msg.header.seq)


def frame_to_proto(f: Frame) -> common_pb2.RGBDFrame:
    msg = common_pb2.RGBDFrame(
        header=convert.header("camera", f.stamp, f.seq),
        rgb=convert.image_to_proto(f.rgb, "rgb8"),
        depth=convert.image_to_proto(f.depth, "32FC1"),
        intrinsics=intrinsics_to_proto(f.intrinsics), source=f.source)
    if f.joints is not None:
        msg.joints.CopyFrom(convert.joints_to_proto(f.joints, stamp=f.stamp))
    if f.T_base_camera is not None:
        msg.T_base_camera.CopyFrom(convert.pose_to_proto(f.T_base_camera))
    if f.segmentation is not None:
        msg.segmentation.CopyFrom(convert.image_to_proto(f.segmentation, "32SC1"))
    return msg


def detection_to_proto(d) -> perception_pb2.Detection:  # type: ignore[no-untyped-def]
    x0, y0, x1, y1 = d.box
    return perception_pb2.Detection(
        box=common_pb2.Box2D(x_min=x0, y_min=y0, x_max=x1, y_max=y1),
        object_class=CLASS_TO_PROTO[d.object_class], score=float(d.score), label=d.label,
        detector=d.detector, object_name=d.name)


def object_cloud_to_proto(obj) -> perception_pb2.ObjectCloud:  # type: ignore[no-untyped-def]
    """ObjectCloud of a :class:`services.perception.core.ObjectCloudResult`."""
    msg = perception_pb2.ObjectCloud(
        cloud_id=obj.cloud_id, detection=detection_to_proto(obj.detection),
        cloud=convert.cloud_to_proto(obj.xyz, "base", obj.stamp),
        centroid=convert.vector_to_proto(obj.centroid), raw_points=int(obj.raw_points))
    msg.cloud.header.seq = int(obj.seq)
    if obj.joints is not None:
        msg.joints.CopyFrom(convert.joints_to_proto(obj.joints, stamp=obj.stamp))
    return msg
