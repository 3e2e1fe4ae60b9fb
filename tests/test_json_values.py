"""Plain JSON values: NumPy scalars and arrays become Python ones, NaN and ±inf become null."""
from __future__ import annotations

import json
import math

import numpy as np

from forcectl.util.jsonable import jsonable


def test_nan_and_inf_are_null_and_finite_floats_are_kept_as_python_floats():
    out = jsonable({"a": float("nan"), "b": np.float32(np.inf), "c": -math.inf, "d": np.float64(2.5), "e": 0.1})
    assert out == {"a": None, "b": None, "c": None, "d": 2.5, "e": 0.1}
    assert type(out["d"]) is float
    assert json.dumps(out, allow_nan=False) == '{"a": null, "b": null, "c": null, "d": 2.5, "e": 0.1}'


def test_keys_become_strings_and_numpy_integers_and_bools_python_ones():
    out = jsonable({1: np.int64(3), (1, 2): np.bool_(True), "x": [np.int32(-1), (np.bool_(False), None, "s")]})
    assert out == {"1": 3, "(1, 2)": True, "x": [-1, [False, None, "s"]]}
    assert type(out["1"]) is int and type(out["(1, 2)"]) is bool and type(out["x"][0]) is int
    assert type(out["x"][1][0]) is bool


def test_arrays_become_nested_lists_with_non_finite_entries_null():
    out = jsonable(np.array([[1.0, np.nan], [np.inf, -2.0]]))
    assert out == [[1.0, None], [None, -2.0]]
    assert jsonable(np.array([1, 2], dtype=np.int16)) == [1, 2]


def test_the_array_encoder_gets_every_float_array_and_only_those():
    seen = []

    def enc(a):
        seen.append(a.dtype)
        return f"<{a.size} floats>"

    out = jsonable({"f": np.zeros(3, np.float32), "i": np.arange(2), "nested": [{"g": np.ones((2, 2))}]}, enc)
    assert out == {"f": "<3 floats>", "i": [0, 1], "nested": [{"g": "<4 floats>"}]}
    assert seen == [np.float32, np.float64]
    assert jsonable(np.array([True, False]), enc) == [True, False]
    boxed = np.empty(2, dtype=object)  # an object array holding a float array: that one is encoded too
    boxed[0], boxed[1] = np.ones(5), None
    assert jsonable(boxed, enc) == ["<5 floats>", None]
