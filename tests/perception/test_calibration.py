"""Hand-eye calibration: AX = XB on exact poses, board detection on rendered images,
the whole loop against ground truth, and writing the result into a cell config."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from eyegrasp import transforms as tf
from eyegrasp.config import parse_options
from eyegrasp.errors import FailedPrecondition, InvalidArgument
from eyegrasp.hands import T_FLANGE_CAMERA_DEFAULT
from eyegrasp.kinematics import fk
from services.perception.calibration import (
    Board,
    calibrate,
    detect_board,
    observation_poses,
    pose_error,
    solve_hand_eye,
    write_flange_camera,
)
from services.perception.options import PerceptionOptions
from services.perception.synthetic import d435_intrinsics, render_board

X_TRUE = T_FLANGE_CAMERA_DEFAULT @ tf.make_T(tf.rotvec_to_R([0.01, -0.02, 0.015]),
                                             [0.003, -0.002, 0.004])
BOARD = Board(9, 6, 0.03)
T_BASE_BOARD = tf.make_T(tf.rot_z(0.3), [0.5, 0.1, 0.0])
Q_REF = np.array([0.0, -1.6, 1.6, -1.6, -1.57, 0.0])


def _joints(n: int, seed: int = 0) -> list[np.ndarray]:
    T_target = T_BASE_BOARD.copy()
    T_target[:3, 3] = T_BASE_BOARD[:3, :3] @ BOARD.centre + T_BASE_BOARD[:3, 3]
    return observation_poses(T_target, n, T_FLANGE_CAMERA_DEFAULT, Q_REF, 0.45, seed=seed)


@pytest.mark.parametrize("method", ["park", "tsai", "daniilidis"])
def test_solver_exact_on_synthetic_poses(method: str) -> None:
    A = [fk(q) for q in _joints(8)]
    B = [np.linalg.inv(a @ X_TRUE) @ T_BASE_BOARD for a in A]   # exact T_camera_board
    X = solve_hand_eye(A, B, method)
    dt, dr = pose_error(X, X_TRUE)
    assert dt < 1e-6 and dr < 1e-6


def test_solver_rejects_bad_input() -> None:
    with pytest.raises(InvalidArgument, match=">= 3"):
        solve_hand_eye([np.eye(4)] * 2, [np.eye(4)] * 2)
    with pytest.raises(InvalidArgument, match="method"):
        solve_hand_eye([np.eye(4)] * 3, [np.eye(4)] * 3, "magic")
    with pytest.raises(InvalidArgument):
        Board(6, 6, 0.03)


def test_detect_board_pose_on_rendered_image() -> None:
    K = d435_intrinsics()
    q = _joints(1, seed=3)[0]
    T_bc = fk(q) @ X_TRUE
    img = render_board(9, 6, 0.03, T_BASE_BOARD, T_bc, K, supersample=2)
    T = detect_board(img, BOARD, K)
    assert T is not None
    dt, dr = pose_error(T, np.linalg.inv(T_bc) @ T_BASE_BOARD)
    assert dt < 1e-3 and np.rad2deg(dr) < 0.2
    assert detect_board(np.full_like(img, 200), BOARD, K) is None


@pytest.mark.slow
def test_calibration_loop_against_ground_truth() -> None:
    """Rendered views from FK poses: target < 2 mm and < 0.2 deg (issue 4)."""
    K = d435_intrinsics()
    state: dict[str, np.ndarray] = {}

    def move_to(q: np.ndarray) -> np.ndarray:
        state["q"] = q
        return q

    def grab():  # type: ignore[no-untyped-def]
        return render_board(9, 6, 0.03, T_BASE_BOARD, fk(state["q"]) @ X_TRUE, K, 2), K

    res = calibrate(move_to, grab, _joints(8), BOARD, "park")
    dt, dr = pose_error(res.T_flange_camera, X_TRUE)
    assert res.used >= 6
    assert dt < 2e-3 and np.rad2deg(dr) < 0.2
    assert res.spread_m < 1e-3


def test_calibration_without_board_fails_clearly() -> None:
    K = d435_intrinsics(160, 120)
    with pytest.raises(FailedPrecondition, match="found in only 0"):
        calibrate(lambda q: q, lambda: (np.zeros((120, 160, 3), np.uint8), K),
                  [Q_REF] * 3, BOARD)


def test_write_flange_camera_into_config(tmp_path: Path) -> None:
    cfg = tmp_path / "cell.toml"
    cfg.write_text('# my cell\n[cell]\nname = "lab"\n\n[services.perception]\nbackend = "realsense"\n'
                   '\n[services.perception.options]\ndetector = "geometric"  # keep me\n'
                   '\n[services.arm]\nbackend = "ur"\n')
    write_flange_camera(cfg, X_TRUE)
    data = tomllib.loads(cfg.read_text())
    opts = parse_options(PerceptionOptions, data["services"]["perception"]["options"])
    np.testing.assert_allclose(opts.flange_camera(), X_TRUE, atol=1e-11)
    assert opts.detector == "geometric" and "# keep me" in cfg.read_text()
    assert data["services"]["arm"]["backend"] == "ur"
    X2 = X_TRUE.copy()
    X2[0, 3] += 0.01
    write_flange_camera(cfg, X2)   # replaces, does not duplicate
    assert cfg.read_text().count("T_flange_camera") == 1
    np.testing.assert_allclose(
        tomllib.loads(cfg.read_text())["services"]["perception"]["options"]["T_flange_camera"],
        X2, atol=1e-11)
    bare = tmp_path / "bare.toml"
    bare.write_text('[cell]\nname = "x"\n')
    write_flange_camera(bare, X_TRUE)
    assert "T_flange_camera" in tomllib.loads(bare.read_text())["services"]["perception"]["options"]


@pytest.mark.slow
def test_calibrate_cli_against_arm_and_camera_services(tmp_path: Path) -> None:
    """`eyegrasp calibrate --write` over real gRPC: an ArmService stand-in that moves
    instantly, and a SimService stand-in whose wrist camera renders the board from the
    arm's current pose with a known T_flange_camera."""
    from eyegrasp import convert
    from eyegrasp.service import Bundle, create_server, service_name
    from eyegrasp.v1 import arm_pb2, arm_pb2_grpc, sim_pb2, sim_pb2_grpc
    from services.perception.cli import calibrate_main
    from services.perception.frame import Frame
    from services.perception.frame_proto import frame_to_proto

    K = d435_intrinsics()
    state = {"q": Q_REF.copy()}
    # the CLI aims at where the nominal camera's optical axis meets the table (z = 0)
    T_bc0 = fk(Q_REF) @ T_FLANGE_CAMERA_DEFAULT
    z = T_bc0[:3, 2]
    hit = T_bc0[:3, 3] + (-T_bc0[2, 3] / z[2]) * z
    T_board = tf.make_T(tf.rot_z(0.2), hit - tf.rot_z(0.2) @ BOARD.centre)

    class Arm(arm_pb2_grpc.ArmServiceServicer):
        def GetState(self, request, context):  # type: ignore[no-untyped-def]
            return arm_pb2.ArmState(joints=convert.joints_to_proto(state["q"]))

        def MoveJ(self, request, context):  # type: ignore[no-untyped-def]
            state["q"] = np.array(request.q)
            return arm_pb2.MotionResult(state=self.GetState(None, None), reached=True)

    class Sim(sim_pb2_grpc.SimServiceServicer):
        def GetScene(self, request, context):  # type: ignore[no-untyped-def]
            return sim_pb2.SceneInfo()

        def Capture(self, request, context):  # type: ignore[no-untyped-def]
            T = fk(state["q"]) @ X_TRUE
            rgb = render_board(9, 6, 0.03, T_board, T, K, supersample=2)
            f = Frame(rgb=rgb, depth=np.ones((480, 640), np.float32), intrinsics=K,
                      joints=state["q"], T_base_camera=T, source="sim")
            return frame_to_proto(f)

    servers = []
    try:
        addrs = {}
        for name, add, svc, pb2, sname in (
                ("arm", arm_pb2_grpc.add_ArmServiceServicer_to_server, Arm(), arm_pb2,
                 "ArmService"),
                ("sim", sim_pb2_grpc.add_SimServiceServicer_to_server, Sim(), sim_pb2,
                 "SimService")):
            server, port, health = create_server(
                "127.0.0.1:0", Bundle([(add, svc)], [service_name(pb2, sname)]))
            health.set_serving(True)
            servers.append(server)
            addrs[name] = f"127.0.0.1:{port}"
        cfg = tmp_path / "cell.toml"
        cfg.write_text(f'[cell]\nname = "cal"\n\n[services.sim]\naddress = "{addrs["sim"]}"\n'
                       f'\n[services.arm]\naddress = "{addrs["arm"]}"\n'
                       '\n[services.perception]\nbackend = "sim"\n')
        rc = calibrate_main(["--config", str(cfg), "--poses", "8", "--write"])
        assert rc == 0
        data = tomllib.loads(cfg.read_text())
        X = np.array(data["services"]["perception"]["options"]["T_flange_camera"])
        dt, dr = pose_error(X, X_TRUE)
        assert dt < 2e-3 and np.rad2deg(dr) < 0.2
        np.testing.assert_allclose(state["q"], Q_REF)   # the arm went back where it was
    finally:
        for s in servers:
            s.stop(None)
