"""Trial recordings: MCAP files of ROS 2 messages (CDR) that Foxglove opens and
``ros2 bag play`` replays (docs/recording.md says why MCAP and not Rerun).

One file per trial. Topics (frame ids: ``base``, ``tcp``, ``camera``)::

    /camera/color/image_raw     sensor_msgs/Image rgb8        each capture
    /camera/depth/image_raw     sensor_msgs/Image 32FC1 (m)    each capture
    /camera/color/camera_info   sensor_msgs/CameraInfo         each capture
    /perception/detections      visualization_msgs/ImageMarker one per detection (box)
    /perception/object_cloud    sensor_msgs/PointCloud2        the picked object's cloud,
                                (x, y, z, rgb packed float32; base frame)
    /grasp/tcp                  geometry_msgs/PoseStamped      the predicted grasp pose
    /grasp/gripper              sensor_msgs/JointState         hand + planned closure
    /arm/joint_states           sensor_msgs/JointState         the arm's joints (stream)
    /arm/tcp                    geometry_msgs/PoseStamped      the TCP path (stream)
    /tf                         tf2_msgs/TFMessage             base->tcp, base->camera
    /gripper/state              sensor_msgs/JointState         closure after each command
    /machine/state              std_msgs/String                each state-machine state
    /rosout                     rcl_interfaces/Log             states, outcome, notes
    /trial/outcome              std_msgs/String                JSON of the result

The message definitions and encoders are in orchestrator/ros_messages.py, the live
Foxglove view in orchestrator/live_view.py.
"""

from __future__ import annotations

import atexit
import json
import logging
import sys
import threading
import time
from pathlib import Path
from typing import Any

import grpc
import numpy as np

from eyegrasp import convert, hands
from eyegrasp import kinematics as kin
from eyegrasp.convert import CLASS_FROM_PROTO, CLASS_TO_PROTO
from eyegrasp.v1 import arm_pb2, common_pb2, perception_pb2
from orchestrator.calls import FutureCall
from orchestrator.grpc_cell import _checked, _cloud, map_error
from orchestrator.live_view import LiveView
from orchestrator.realcell import ObservedCall
from orchestrator.ros_messages import (
    CLASS_RGB,
    JOINT_NAMES,
    MSGDEFS,
    cloud_msg,
    header_msg,
    pose_msg,
    quat_xyzw,
    stamp_msg,
)

log = logging.getLogger("orchestrator.recording")


class TrialRecorder:
    """Writes one trial to ``path`` (MCAP, zstd chunks). Thread-safe; ``close()`` once."""

    def __init__(self, path: str | Path | None, *, cell_name: str = "",
                 stream_rate_hz: float = 25.0, T_flange_tcp: np.ndarray | None = None,
                 live: LiveView | None = None) -> None:
        """``path`` None: no file, only the ``live`` view (``--live`` without ``--record``)."""
        self.live = live
        self.path = Path(path) if path is not None else None
        self._writer: Any = None
        self._schemas: dict[str, Any] = {}
        if self.path is not None:
            from mcap_ros2.writer import Writer

            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._tmp = self.path.with_name(self.path.name + ".part")
            self._file = open(self._tmp, "wb")  # closed in close()
            self._writer = Writer(self._file)
            # the full "pkg/msg/Type" name, as rosbag2 writes it: Rerun's ROS 2 decoder
            # maps only these names to its archetypes (docs/recording.md, "Rerun")
            self._schemas = {k: self._writer.register_msgdef(k, v) for k, v in MSGDEFS.items()}
        self._lock = threading.Lock()
        self.cell_name = cell_name
        self.counts: dict[str, int] = {}
        self.stream_rate_hz = stream_rate_hz
        self.T_flange_tcp = T_flange_tcp
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0_ns = time.time_ns()
        self._closed = False
        self.log(f"recording trial of cell {cell_name!r}")

    # --- low level ----------------------------------------------------------------
    def write(self, topic: str, schema: str, msg: dict[str, Any], ns: int | None = None) -> None:
        ns = time.time_ns() if ns is None else ns
        with self._lock:
            if self._closed:
                return
            if self._writer is not None:
                self._writer.write_message(topic, self._schemas[schema], msg, log_time=ns,
                                           publish_time=ns)
            if self.live is not None:
                self.live.publish(topic, schema, msg, ns)
            self.counts[topic] = self.counts.get(topic, 0) + 1

    def log(self, text: str, level: int = 20, ns: int | None = None, name: str = "trial") -> None:
        ns = time.time_ns() if ns is None else ns
        self.write("/rosout", "rcl_interfaces/msg/Log",
                   {"stamp": stamp_msg(ns), "level": level, "name": name, "msg": text, "file": "",
                    "function": "", "line": 0}, ns)

    # --- what a trial produces --------------------------------------------------------
    def joints(self, q: np.ndarray, ns: int | None = None, T_base_tcp: np.ndarray | None = None,
               qd: np.ndarray | None = None) -> None:
        ns = time.time_ns() if ns is None else ns
        self.write("/arm/joint_states", "sensor_msgs/msg/JointState",
                   {"header": header_msg(ns, "base"), "name": JOINT_NAMES,
                    "position": [float(v) for v in q],
                    "velocity": [] if qd is None else [float(v) for v in qd], "effort": []}, ns)
        if T_base_tcp is None and self.T_flange_tcp is not None:
            T_base_tcp = kin.fk(np.asarray(q, float), self.T_flange_tcp)
        if T_base_tcp is not None:
            self.write("/arm/tcp", "geometry_msgs/msg/PoseStamped",
                       {"header": header_msg(ns, "base"), "pose": pose_msg(T_base_tcp)}, ns)
            self.tf("tcp", T_base_tcp, ns)

    def tf(self, child: str, T: np.ndarray, ns: int) -> None:
        x, y, z, w = quat_xyzw(T[:3, :3])
        self.write("/tf", "tf2_msgs/msg/TFMessage", {"transforms": [{
            "header": header_msg(ns, "base"), "child_frame_id": child,
            "transform": {"translation": {"x": float(T[0, 3]), "y": float(T[1, 3]),
                                          "z": float(T[2, 3])},
                          "rotation": {"x": x, "y": y, "z": z, "w": w}}}]}, ns)

    def frame(self, rgb: np.ndarray | None, depth: np.ndarray | None, K: np.ndarray | None,
              T_base_camera: np.ndarray | None, ns: int | None = None) -> None:
        ns = time.time_ns() if ns is None else ns
        if rgb is not None:
            h, w = rgb.shape[:2]
            self.write("/camera/color/image_raw", "sensor_msgs/msg/Image",
                       {"header": header_msg(ns, "camera"), "height": h, "width": w,
                        "encoding": "rgb8", "is_bigendian": 0, "step": 3 * w,
                        "data": np.ascontiguousarray(rgb, np.uint8).tobytes()}, ns)
        if depth is not None:
            d = np.ascontiguousarray(depth, np.float32)
            h, w = d.shape
            self.write("/camera/depth/image_raw", "sensor_msgs/msg/Image",
                       {"header": header_msg(ns, "camera"), "height": h, "width": w,
                        "encoding": "32FC1", "is_bigendian": 0, "step": 4 * w,
                        "data": d.tobytes()}, ns)
        if K is not None and (rgb is not None or depth is not None):
            h, w = (rgb if rgb is not None else depth).shape[:2]  # type: ignore[union-attr]
            k = np.asarray(K, float).reshape(3, 3)
            P = np.hstack([k, np.zeros((3, 1))])
            self.write("/camera/color/camera_info", "sensor_msgs/msg/CameraInfo",
                       {"header": header_msg(ns, "camera"), "height": h, "width": w,
                        "distortion_model": "plumb_bob", "d": [0.0] * 5,
                        "k": k.reshape(-1).tolist(), "r": np.eye(3).reshape(-1).tolist(),
                        "p": P.reshape(-1).tolist(), "binning_x": 0, "binning_y": 0,
                        "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0,
                                "do_rectify": False}}, ns)
        if T_base_camera is not None:
            self.tf("camera", np.asarray(T_base_camera, float), ns)

    def detection(self, i: int, object_class: str, score: float, box: tuple[float, ...],
                  ns: int | None = None) -> None:
        ns = time.time_ns() if ns is None else ns
        x0, y0, x1, y1 = box
        r, g, b = CLASS_RGB.get(object_class, CLASS_RGB["other"])
        col = {"r": r, "g": g, "b": b, "a": 1.0}
        pts = [{"x": float(x), "y": float(y), "z": 0.0}
               for x, y in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))]
        self.write("/perception/detections", "visualization_msgs/msg/ImageMarker",
                   {"header": header_msg(ns, "camera"), "ns": f"{object_class} {score:.2f}", "id": i,
                    "type": 3, "action": 0, "position": {"x": 0.0, "y": 0.0, "z": 0.0},
                    "scale": 2.0, "outline_color": col, "filled": 0,
                    "fill_color": {"r": 0.0, "g": 0.0, "b": 0.0, "a": 0.0},
                    "lifetime": {"sec": 0, "nanosec": 0}, "points": pts,
                    "outline_colors": []}, ns)

    def cloud(self, xyz: np.ndarray, object_class: str, ns: int | None = None) -> None:
        ns = time.time_ns() if ns is None else ns
        self.write("/perception/object_cloud", "sensor_msgs/msg/PointCloud2",
                   cloud_msg(xyz, CLASS_RGB.get(object_class, CLASS_RGB["other"]), ns), ns)

    def grasp(self, proposal: Any, hand: str, T_base_tcp: np.ndarray | None,
              ns: int | None = None) -> None:
        ns = time.time_ns() if ns is None else ns
        if T_base_tcp is None and self.T_flange_tcp is not None:
            T_base_tcp = kin.fk(np.asarray(proposal.grasp, float), self.T_flange_tcp)
        if T_base_tcp is not None:
            self.write("/grasp/tcp", "geometry_msgs/msg/PoseStamped",
                       {"header": header_msg(ns, "base"), "pose": pose_msg(T_base_tcp)}, ns)
            self.tf("grasp", T_base_tcp, ns)
        mode = "open" if proposal.grip_by_opening else "close"
        self.write("/grasp/gripper", "sensor_msgs/msg/JointState",
                   {"header": header_msg(ns, "tcp"), "name": [f"{hand}:{mode}"],
                    "position": [0.0 if proposal.grip_by_opening else 1.0],
                    "velocity": [], "effort": [float(proposal.close_force)]}, ns)
        self.log(f"grasp from {proposal.source}: joints "
                 f"{np.round(np.asarray(proposal.grasp), 4).tolist()} ({mode}; ok={proposal.ok}"
                 f"{'; ' + '; '.join(proposal.reasons) if proposal.reasons else ''})", ns=ns)

    def gripper(self, reading: Any, ns: int | None = None) -> None:
        ns = time.time_ns() if ns is None else ns
        self.write("/gripper/state", "sensor_msgs/msg/JointState",
                   {"header": header_msg(ns, "tcp"), "name": ["closure"],
                    "position": [float(reading.position)], "velocity": [],
                    "effort": [1.0 if reading.holding else 0.0]}, ns)

    def state(self, name: str, ns: int, trigger: str = "", reason: str = "") -> None:
        self.write("/machine/state", "std_msgs/msg/String", {"data": name}, ns)
        self.log(f"state {name}" + (f" -> {trigger}" if trigger else "")
                 + (f": {reason}" if reason else ""), ns=ns, name="machine")

    def record_steps(self, steps: Any, result: Any = None) -> None:
        """The machine's states (StepRecord: start relative to the trial start)."""
        for s in steps:
            ns = self._t0_ns + int(s.started * 1e9)
            self.state(s.state, ns, s.trigger, s.reason)

    def outcome(self, r: Any, judgement: Any = None) -> None:
        ns = time.time_ns()
        data = {"final_state": r.final_state, "failed_state": r.failed_state,
                "reason": r.reason, "grasp_success": bool(r.grasp_success),
                "place_success": bool(r.place_success), "judged_by_sim": bool(r.judged),
                "attempts": r.attempts, "source": r.source, "wall_s": round(r.wall, 3),
                "judge": "sim" if r.judged else "real: holding after the lift + object absent "
                                                "from the pick area"}
        if judgement is not None:
            data["pick_area_clear"] = judgement.absent
            data["judge_detections"] = [{"class": c, "centroid": np.round(p, 4).tolist(),
                                         "score": round(float(s), 3)}
                                        for c, p, s in judgement.detections]
        self.write("/trial/outcome", "std_msgs/msg/String", {"data": json.dumps(data)}, ns)
        self.log(f"outcome: grasp {'ok' if r.grasp_success else 'FAILED'}, place "
                 f"{'ok' if r.place_success else 'FAILED'} ({r.final_state}"
                 f"{': ' + r.reason if r.reason else ''})", level=20 if r.place_success else 30,
                 ns=ns)

    # --- hooks ------------------------------------------------------------------------
    def wrap(self, cell: Any) -> RecordingCell:
        self._t0_ns = time.time_ns()
        self._start_stream(cell)
        return RecordingCell(cell, self)

    def attach(self, machine: Any) -> None:
        """Called with the machine just before ``run()``: its clock is the trial's."""
        self._t0_ns = time.time_ns()
        self.hand = machine.hand
        if self.T_flange_tcp is None:
            self.T_flange_tcp = np.asarray(machine.poses.T_flange_tcp, float)

    def _start_stream(self, cell: Any) -> None:
        """The arm's joints and TCP from ArmService.StreamState, in the background."""
        inner = cell
        while "inner" in vars(inner):
            inner = inner.inner
        stub = getattr(inner, "arm", None)
        if stub is None or self._thread is not None:
            return
        def run() -> None:
            try:
                stream = stub.StreamState(arm_pb2.StreamArmStateRequest(
                    rate_hz=self.stream_rate_hz), timeout=3600)
                self._stream = stream
                for st in stream:
                    if self._stop.is_set():
                        break
                    q = convert.joints_from_proto(st.joints)
                    T = convert.pose_from_proto(st.tcp) if st.HasField("tcp") else None
                    self.joints(q, T_base_tcp=T)
            except grpc.RpcError as exc:
                if not self._stop.is_set():
                    log.warning("arm state stream ended: %s", exc.code().name)
            except Exception:
                log.exception("arm state stream failed")

        self._thread = threading.Thread(target=run, name="recorder-arm-stream", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        s = getattr(self, "_stream", None)
        if s is not None:
            s.cancel()
        if self._thread is not None:
            self._thread.join(timeout=5)
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if self._writer is None:
                return
            self._writer.finish()
            self._file.close()
        assert self.path is not None
        self._tmp.replace(self.path)  # atomic: a reader never sees half a file


class RecordingCell:
    """A ``Cell`` that hands what passes through it to a :class:`TrialRecorder`:
    motions (joints), captures (with the RGB-D frame and every detection when the
    cell is a GrpcCell), proposals (grasp pose and gripper), gripper readings."""

    def __init__(self, inner: Any, recorder: TrialRecorder) -> None:
        self.inner = inner
        self.rec = recorder
        self.hand = ""

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def _observe(self, call: Any, fn: Any) -> Any:
        return ObservedCall(call, fn)

    def move_j(self, q: np.ndarray, *, timeout: float) -> Any:
        return self._observe(self.inner.move_j(q, timeout=timeout), self._motion)

    def move_l(self, T: np.ndarray, *, timeout: float) -> Any:
        return self._observe(self.inner.move_l(T, timeout=timeout), self._motion)

    def _motion(self, m: Any) -> None:
        if np.all(np.isfinite(m.q)) and self.rec._thread is None:  # no stream: endpoints
            self.rec.joints(m.q)
        if not m.reached:
            self.rec.log(f"motion not reached: {m.reason}", level=30)

    def gripper_open(self, *, timeout: float) -> Any:
        return self._observe(self.inner.gripper_open(timeout=timeout), self.rec.gripper)

    def gripper_close(self, force: float, *, timeout: float) -> Any:
        return self._observe(self.inner.gripper_close(force, timeout=timeout), self.rec.gripper)

    def gripper_state(self, *, timeout: float) -> Any:
        return self._observe(self.inner.gripper_state(timeout=timeout), self.rec.gripper)

    def predict(self, cloud: Any, object_class: str, hand: str, model: str, current: Any, *,
                timeout: float, **kw: Any) -> Any:
        self.hand = hand
        call = self.inner.predict(cloud, object_class, hand, model, current, timeout=timeout, **kw)
        return self._observe(call, lambda p: self.rec.grasp(p, hand, p.tcp))

    def plan_grasp(self, *, timeout: float) -> Any:
        return self._observe(self.inner.plan_grasp(timeout=timeout),
                             lambda p: self.rec.grasp(p, self.hand or "?", p.tcp))

    def capture(self, object_class: str | None, *, timeout: float, object_name: str = "") -> Any:
        grpc_cell = self.inner
        while "inner" in vars(grpc_cell):  # the innermost cell (wrappers forward attributes)
            grpc_cell = grpc_cell.inner
        stub = getattr(grpc_cell, "perception", None)
        if stub is None or not hasattr(stub, "Capture"):
            call = self.inner.capture(object_class, timeout=timeout, object_name=object_name)
            return self._observe(call, lambda c: self.rec.cloud(c.xyz, c.object_class))
        return self._grpc_capture(grpc_cell, stub, object_class, timeout, object_name)

    def _grpc_capture(self, gc: Any, stub: Any, object_class: str | None, timeout: float,
                      object_name: str) -> Any:
        """GrpcCell.capture with ``include_frame``: the same request (class, object name,
        the trial's sampling seed), the frame and every detection recorded."""
        req = perception_pb2.CaptureRequest(
            object_class=CLASS_TO_PROTO[object_class] if object_class is not None
            else common_pb2.OBJECT_CLASS_UNSPECIFIED, include_frame=True)
        if object_name:
            req.object_name = object_name
        if getattr(gc, "_trial_seed", None) is not None:
            req.seed = gc._trial_seed * 1000 + gc._captures
            gc._captures += 1
        name = "perception.Capture"
        conv = _cloud(name, object_class)

        def convert_reply(r: Any) -> Any:
            ns = time.time_ns()
            try:
                if r.HasField("frame"):
                    f = r.frame
                    rgb = convert.image_from_proto(f.rgb) if f.rgb.data else None
                    depth = convert.image_from_proto(f.depth) if f.depth.data else None
                    if depth is not None and depth.dtype != np.float32:
                        scale = f.depth.depth_scale or 0.001
                        depth = depth.astype(np.float32) * np.float32(scale)
                    i = f.intrinsics
                    K = np.array([[i.fx, 0, i.cx], [0, i.fy, i.cy], [0, 0, 1]], float) \
                        if f.HasField("intrinsics") else None
                    T = convert.pose_from_proto(f.T_base_camera) if f.HasField("T_base_camera") \
                        else None
                    self.rec.frame(rgb, depth, K, T, ns)
                for k, o in enumerate(r.objects):
                    b = o.detection.box
                    self.rec.detection(k, CLASS_FROM_PROTO.get(o.detection.object_class, "other"),
                                       float(o.detection.score),
                                       (b.x_min, b.y_min, b.x_max, b.y_max), ns)
            except Exception:  # the recording never breaks the trial
                log.exception("recording the capture failed")
            c = conv(r)
            self.rec.cloud(c.xyz, c.object_class, ns)
            return c

        fut = stub.Capture.future(req, timeout=max(0.001, timeout))
        return FutureCall(name, fut, _checked(name, convert_reply), map_error)


def read_summary(path: str | Path) -> dict[str, Any]:
    """Topics, schema names and message counts of a recording (mcap's own reader)."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        out: dict[str, Any] = {}
        for cid, ch in summary.channels.items():
            out[ch.topic] = {"schema": summary.schemas[ch.schema_id].name,
                             "count": summary.statistics.channel_message_counts.get(cid, 0)
                             if summary.statistics else 0}
        return out


class SeriesRecorder:
    """``--record DIR`` of ``eyegrasp demo`` / ``eval``: one MCAP file per trial,
    ``DIR/trial-NNNN.mcap``. :meth:`wrap` gives the cell the series runs on: its
    ``reset`` (the start of every sim trial) opens the next trial's file; ``on_trial``
    (the series' per-trial callback) adds the machine's states and the outcome and
    closes it."""

    def __init__(self, folder: str | Path | None, cell_name: str = "",
                 live: LiveView | None = None) -> None:
        """``folder`` None: no files, only the ``live`` view."""
        self.folder = Path(folder) if folder is not None else None
        self.live = live
        if self.folder is not None:
            self.folder.mkdir(parents=True, exist_ok=True)
        self.cell_name = cell_name
        self.current: TrialRecorder | None = None
        self._cell: RecordingCell | None = None
        self.files: list[Path] = []

    @classmethod
    def from_args(cls, args: Any, cell_name: str = "") -> SeriesRecorder | None:
        """``--record DIR`` and / or ``--live [PORT]`` of ``demo`` / ``eval``; None for
        neither. The live view closes at exit; a live view that cannot start (port in
        use, foxglove-sdk missing) ends the command with status 2 and a message."""
        folder = getattr(args, "record", None) or None
        port = getattr(args, "live", None)
        if folder is None and port is None:
            return None
        live = None
        if port is not None:
            try:
                live = LiveView(port)
            except Exception as exc:
                print(f"eyegrasp: --live: {exc}", file=sys.stderr)
                raise SystemExit(2) from exc
            atexit.register(live.close)
            print(f"eyegrasp: live view on {live.url} (Foxglove: Open connection -> "
                  "Foxglove WebSocket)", file=sys.stderr)
        return cls(folder, cell_name, live=live)

    def wrap(self, cell: Any) -> Any:
        series = self

        class _SeriesCell(RecordingCell):
            def reset(self, spec: Any, *, timeout: float) -> Any:
                series._open(spec, self)
                return self.inner.reset(spec, timeout=timeout)

        self._cell = _SeriesCell(cell, None)  # type: ignore[arg-type]
        return self._cell

    def _open(self, spec: Any, cell: RecordingCell) -> None:
        if self.current is not None:
            self.current.close()
        path = self.folder / f"trial-{spec.index:04d}.mcap" if self.folder is not None else None
        self.current = TrialRecorder(path, cell_name=self.cell_name,
                                     T_flange_tcp=np.asarray(hands.T_FLANGE_TCP[spec.hand]),
                                     live=self.live)
        self.current.log(f"trial {spec.index}: {spec.object} ({spec.hand}, {spec.model}, "
                         f"seed {spec.seed})")
        cell.rec = self.current
        self.current.wrap(cell.inner)  # starts the arm state stream
        if path is not None:
            self.files.append(path)

    def on_trial(self, r: Any) -> None:
        if self.current is None:
            return
        self.current.record_steps(r.steps)
        self.current.outcome(r)
        self.current.close()
        self.current = None

    def close(self) -> None:
        if self.current is not None:
            self.current.close()
            self.current = None
        if self.live is not None:
            self.live.close()
