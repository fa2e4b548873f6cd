"""titan_daemon.control.vectors: payload points and JSON-safe numbers."""

from __future__ import annotations

import json
import math

import numpy as np

from titan_daemon.control.vectors import finite, xyz


def test_xyz_from_a_vector_or_a_point():
    p = xyz(np.array([1, 2.5, -3], dtype=np.float32))
    assert p == {"x": 1.0, "y": 2.5, "z": -3.0}
    assert all(type(v) is float for v in p.values())  # JSON-ready, not numpy
    assert xyz({"x": 1, "y": 2, "z": 3, "w": 9}) == {"x": 1.0, "y": 2.0, "z": 3.0}
    assert xyz((0.5, 0.25, 0.125)) == {"x": 0.5, "y": 0.25, "z": 0.125}


def test_finite_replaces_nan_and_inf_with_none_everywhere():
    assert finite(math.nan) is None and finite(math.inf) is None and finite(-math.inf) is None
    assert finite(1.5) == 1.5 and finite(3) == 3 and finite("x") == "x"
    obj = {"a": [1.0, math.nan, (math.inf, 2)], 3: np.array([np.nan, 4.0]), "s": np.float64(5)}
    out = finite(obj)
    assert out == {"a": [1.0, None, [None, 2]], "3": [None, 4.0], "s": 5.0}
    json.dumps(out, allow_nan=False)  # carried by strict JSON
