"""eyegrasp: eye-in-hand RGB-D grasping for a UR5 as gRPC microservices.

The shared package: service chassis, configuration, Zenoh sessions, frames and
transforms, UR5 kinematics, and the generated protobuf code in ``eyegrasp.v1``.
"""

__version__ = "0.1.0"
