"""The pose-prediction service: object cloud -> six UR5 grasp joint angles (paper sections 3.1-3.5).

Core modules (no grpc): ``dataset`` (sharded on-disk format), ``synthetic`` (test data),
``standardize`` (Table 2 ranges), ``networks`` (CNN, Min-PNet, OBB), ``checkpoint``,
``training``, ``validation``, ``registry``, ``engine``. ``server`` is the gRPC servicer.
"""
