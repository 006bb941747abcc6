"""pushrec_jax.jsonout: strict JSON, a null and its reason for every non-finite number."""

import json
import math

import numpy as np
import pytest

from pushrec_jax import jsonout

pytestmark = pytest.mark.unit


def test_non_finite_numbers_become_null_with_a_reason():
    obj = {"a": float("nan"), "b": [1.0, np.float32("inf"), -math.inf], "c": {"d": np.nan},
           "e": np.arange(2), "f": np.bool_(True), "g": np.int64(3), "h": "x"}
    text = jsonout.dumps(obj)
    out = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict token {c}"))
    assert out["a"] is None and out["b"] == [1.0, None, None] and out["c"]["d"] is None
    assert out["e"] == [0, 1] and out["f"] is True and out["g"] == 3 and out["h"] == "x"
    assert out["not_finite"] == {"a": "nan", "b[1]": "inf", "b[2]": "-inf", "c.d": "nan"}


def test_finite_objects_are_unchanged_and_get_no_reason_field():
    obj = {"area_ns2": 8.8476, "radii": [1.6, 1.8], "fell": False}
    assert json.loads(jsonout.dumps(obj)) == obj
