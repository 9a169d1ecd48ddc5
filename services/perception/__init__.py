"""Perception service: wrist RGB-D frame -> detections -> the paper's 3000 x 3 object
clouds in the UR5 base frame (section 3.3), over gRPC and Zenoh. See docs/perception.md."""
