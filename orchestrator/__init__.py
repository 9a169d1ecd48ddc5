"""The orchestrator: runs the cell (process supervision) and the pick-and-place.

Modules:
- ``calls``      the deadline-carrying call handles the state machine polls and cancels;
- ``cell``       the ``Cell`` interface (arm, gripper, perception, predictor, sim judge)
                 and the plain data types that cross it;
- ``machine``    the pick-and-place state machine (one transition table);
- ``grasping``   grasp sources (predictor model or sim oracle) and pre-grasp geometry;
- ``grpc_cell``  the ``Cell`` over the services' gRPC contracts;
- ``trial``      ``run_trial(spec, cell) -> TrialResult`` (pure per-trial worker);
- ``supervisor`` start/stop/restart of the service processes;
- ``cli``        ``eyegrasp up/down/status/logs/demo/collect/eval``.
"""
