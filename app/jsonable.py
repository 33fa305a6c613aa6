"""Plain JSON values from the project's results (dataclasses, dicts, numpy arrays and scalars)."""

from __future__ import annotations

import dataclasses

import numpy as np


def jsonable(x, digits: int | None = None):
    """Dataclasses, dicts (keys as str), lists, tuples, numpy arrays and scalars -> plain Python
    values, recursively. With `digits`, floats are rounded to that many digits and non-finite
    ones become None (strict JSON); without, floats pass unchanged."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return {k: jsonable(v, digits) for k, v in dataclasses.asdict(x).items()}
    if isinstance(x, dict):
        return {str(k): jsonable(v, digits) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v, digits) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist(), digits)
    if isinstance(x, np.generic):
        x = x.item()
    if digits is not None and isinstance(x, float):
        return round(x, digits) if np.isfinite(x) else None
    return x
