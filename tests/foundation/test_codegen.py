"""The generated code in eyegrasp/v1 is exactly what protoc makes of protos/."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from eyegrasp import codegen


def test_generated_code_is_fresh() -> None:
    assert codegen.stale_files() == []


def test_staleness_is_detected(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    root = tmp_path / "repo"
    shutil.copytree(codegen.ROOT / "protos", root / "protos")
    shutil.copytree(codegen.ROOT / "eyegrasp" / "v1", root / "eyegrasp" / "v1")
    monkeypatch.setattr(codegen, "ROOT", root)
    monkeypatch.setattr(codegen, "PROTO_ROOT", root / "protos")
    assert codegen.stale_files() == []
    common = root / "protos" / "eyegrasp" / "v1" / "common.proto"
    common.write_text(common.read_text() + "\nmessage Extra { double x = 1; }\n")
    stale = codegen.stale_files()
    assert "eyegrasp/v1/common_pb2.py" in stale and "eyegrasp/v1/common_pb2.pyi" in stale
    assert codegen.main(["--check"]) == 1


def test_every_service_of_the_design_has_a_contract() -> None:
    from eyegrasp.v1 import (
        arm_pb2,
        controller_pb2,
        gripper_pb2,
        perception_pb2,
        predictor_pb2,
        sim_pb2,
    )

    names = {
        s for m in (arm_pb2, controller_pb2, gripper_pb2, perception_pb2, predictor_pb2, sim_pb2)
        for s in m.DESCRIPTOR.services_by_name
    }
    assert names == {"ArmService", "ControllerService", "GripperService", "PerceptionService",
                     "PredictorService", "SimService"}
