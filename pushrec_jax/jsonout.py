"""Strict JSON for every `--json` line and summary file: no `NaN` or `Infinity` tokens.

A float that is not finite becomes `null`, and the object gains a `not_finite` field that
says, per JSON path, what the value was ("nan", "inf", "-inf"), so that a reader sees why a
number is missing. NumPy scalars and arrays become numbers and lists.

    >>> dumps({"final_height_m": float("nan"), "fell": True})
    '{"final_height_m": null, "fell": true, "not_finite": {"final_height_m": "nan"}}'
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np


def _name(x: float) -> str:
    return "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")


def finite(obj: Any, path: str = "", bad: dict | None = None) -> Any:
    """`obj` with every non-finite float replaced by None; `bad` collects path -> what."""
    if isinstance(obj, dict):
        return {k: finite(v, f"{path}.{k}" if path else str(k), bad) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite(v, f"{path}[{i}]", bad) for i, v in enumerate(obj)]
    if isinstance(obj, np.ndarray):
        return finite(obj.tolist(), path, bad)
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        x = float(obj)
        if not math.isfinite(x):
            if bad is not None:
                bad[path] = _name(x)
            return None
        return x
    return obj


def strict(obj: Any) -> Any:
    """`finite(obj)`, with a top-level `not_finite` field when anything was replaced."""
    bad: dict[str, str] = {}
    out = finite(obj, "", bad)
    if bad and isinstance(out, dict):
        out["not_finite"] = bad
    return out


def dumps(obj: Any, **kw) -> str:
    """`json.dumps` of `strict(obj)` that cannot emit NaN or Infinity (`allow_nan=False`)."""
    return json.dumps(strict(obj), allow_nan=False, **kw)
