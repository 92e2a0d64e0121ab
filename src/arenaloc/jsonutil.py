"""JSON output that is valid JSON: non-finite floats become null, numpy scalars plain numbers."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np


def json_ready(obj: Any) -> Any:
    """A copy of ``obj`` with NaN/Inf replaced by None and numpy types made plain."""
    if isinstance(obj, dict):
        return {str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_ready(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def dumps(obj: Any) -> str:
    """Strict JSON text of ``obj`` (see :func:`json_ready`)."""
    return json.dumps(json_ready(obj), indent=2, allow_nan=False)
