"""Small helpers for points and numbers leaving the controller for JSON payloads.

:func:`xyz` makes the ``{"x", "y", "z"}`` objects of the telemetry payloads and of the
Foxglove messages; :func:`finite` makes a structure JSON can carry (JSON has no NaN or
infinity, and numpy values are not JSON types).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

__all__ = ["finite", "xyz"]


def xyz(p: Any) -> dict[str, float]:
    """``{"x": ..., "y": ..., "z": ...}`` as floats, from a sequence ``(x, y, z)`` (e.g. a
    numpy vector) or from a mapping with those keys (e.g. a payload's point)."""
    if isinstance(p, Mapping):
        return {"x": float(p["x"]), "y": float(p["y"]), "z": float(p["z"])}
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def finite(obj: Any) -> Any:
    """A copy of ``obj`` with NaN and infinite floats as None, numpy values and arrays as
    Python ones, tuples as lists and mapping keys as strings (a bare float works too)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {str(k): finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite(v) for v in obj]
    if hasattr(obj, "tolist"):  # numpy scalars and arrays
        return finite(obj.tolist())
    return obj
