"""The arm-driver service: a UR5 behind a fake, simulated or real (CB3) controller."""
