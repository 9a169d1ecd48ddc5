"""A geometric stand-in for the predictor service (served through the chassis): a
top-down grasp over the cloud's centroid, solved with the UR5 IK. Used where a test
needs *a* PredictorService and must not depend on trained weights."""

from __future__ import annotations

import numpy as np

from eyegrasp import convert, hands, kinematics
from eyegrasp.service import Bundle, ServiceContext, service_name
from eyegrasp.transforms import make_T
from eyegrasp.v1 import predictor_pb2, predictor_pb2_grpc
from orchestrator.options import HOME_Q

HAND = {1: "five_finger", 2: "two_finger"}


class CentroidPredictor(predictor_pb2_grpc.PredictorServiceServicer):
    def __init__(self) -> None:
        self.requests = 0

    def Predict(self, request, context):
        self.requests += 1
        xyz = convert.cloud_from_proto(request.cloud, expected_frame="base")
        c = xyz.mean(axis=0)
        top = float(np.percentile(xyz[:, 2], 95))
        hand = HAND[request.hand]
        T_tcp = make_T(np.diag([1.0, -1.0, -1.0]), [c[0], c[1], max(0.5 * top, 0.02)])
        ref = np.array(HOME_Q)  # a top-down branch, whatever the current joints
        q = kinematics.ik_closest(T_tcp, ref, hands.T_FLANGE_TCP[hand])
        return predictor_pb2.Prediction(
            joints=convert.joints_to_proto(q), tcp=convert.pose_to_proto(T_tcp),
            model_id="centroid-stub", model=request.model,
            validation=predictor_pb2.Validation(ok=True, tcp_height=float(T_tcp[2, 3])))


def build(ctx: ServiceContext) -> Bundle:
    ctx.health.set_serving(True)
    return Bundle([(predictor_pb2_grpc.add_PredictorServiceServicer_to_server,
                    CentroidPredictor())],
                  [service_name(predictor_pb2, "PredictorService")])
