"""The [services.perception.options] table is parsed strictly."""

from __future__ import annotations

import numpy as np
import pytest

from eyegrasp.config import parse_options
from eyegrasp.errors import ConfigError
from services.perception.options import PerceptionOptions


def test_defaults_and_overrides() -> None:
    o = parse_options(PerceptionOptions, {"num_points": 1024, "sampler": "farthest",
                                          "chop_min": [0, -0.5, 0.01],
                                          "T_flange_camera": np.eye(4).tolist()})
    p = o.cloud_params()
    assert p.num_points == 1024 and p.sampler == "farthest" and p.chop.lo == (0, -0.5, 0.01)
    np.testing.assert_array_equal(o.flange_camera(), np.eye(4))
    assert PerceptionOptions().flange_camera() is None
    assert PerceptionOptions().cloud_params().num_points == 3000


@pytest.mark.parametrize("table, match", [
    ({"num_pointz": 3}, "unknown key"),
    ({"num_points": "many"}, "integer"),
    ({"num_points": 0}, "num_points"),
    ({"sampler": "nearest"}, "sampler"),
    ({"outlier_method": "median"}, "outlier"),
    ({"chop_min": [0, 0]}, "3 values"),
    ({"chop_min": [1, 1, 1], "chop_max": [0, 2, 2]}, "chop box"),
    ({"T_flange_camera": [[1, 0, 0]]}, "4 rows"),
    ({"T_flange_camera": (2 * np.eye(4)).tolist()}, "rigid"),
    ({"source": "webcam"}, "source"),
])
def test_bad_options_are_refused(table: dict, match: str) -> None:
    with pytest.raises((ConfigError, ValueError), match=match):
        o = parse_options(PerceptionOptions, table)
        o.flange_camera()
