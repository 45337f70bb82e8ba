"""api.client writes and reads frames with pydantic_core's JSON when installed: the same values as the json
module's, and the json module when pydantic_core is absent or cannot write a value."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import api.client as client_module
from api.client import _dumps, _loads

FRAMES = [
    {"id": 3, "state": {"steering": [0.1, -0.2, 1e-300, 5e-324], "joint_velocity": [1.0, -2.5, 0.0, 1e16]},
     "wrench": [20.0, -10.0, 3.0]},
    {"robot": "paper-4pcw", "criterion": None, "options": {"delta": 0.01, "weights": (1, 2, 3)}},
    {"id": "k\u00e9", "state": {"steering": [0.1234567890123456789]}, "wrench": [123456789012345678901234567890]},
    {"config": {"robot": {"name": "x", "wheels": [{"x": 1.0}]}}, 1: True},
]


@pytest.mark.parametrize("frame", FRAMES)
def test_frames_read_back_as_the_json_module_writes_them(frame):
    assert json.loads(_dumps(frame)) == json.loads(json.dumps(frame))
    text = json.dumps(frame)
    assert _loads(text) == json.loads(text)


def test_non_finite_values_are_written_as_the_json_module_writes_them():
    out = json.loads(_dumps({"wrench": [math.nan, math.inf, -math.inf]}))["wrench"]
    assert math.isnan(out[0]) and out[1:] == [math.inf, -math.inf]


def test_numpy_values_are_written_as_lists_and_numbers_with_or_without_pydantic_core(monkeypatch):
    frame = {"id": 1, "state": {"steering": np.array([0.1, np.nan]), "joint_velocity": (np.float32(0.5), 2)},
             "wrench": np.arange(3.0), "flags": [np.int64(3), np.bool_(True)]}
    plain = {"id": 1, "state": {"steering": [0.1, math.nan], "joint_velocity": [0.5, 2]}, "wrench": [0.0, 1.0, 2.0],
             "flags": [3, True]}
    fast = json.loads(_dumps(frame))
    monkeypatch.setattr(client_module, "_to_json", None)
    slow = json.loads(_dumps(frame))
    for out in (fast, slow):
        assert math.isnan(out["state"]["steering"][1])
        out["state"]["steering"][1] = plain["state"]["steering"][1] = 0.0
        assert out == plain


def test_what_neither_can_write_raises_typeerror_as_before():
    with pytest.raises(TypeError):
        _dumps({"x": object()})


def test_without_pydantic_core(monkeypatch):
    monkeypatch.setattr(client_module, "_to_json", None)
    monkeypatch.setattr(client_module, "_from_json", None)
    assert _dumps(FRAMES[0]) == json.dumps(FRAMES[0])
    assert _loads('{"a": [1.5, NaN]}')["a"][0] == 1.5


def test_not_json_raises_the_json_modules_error():
    with pytest.raises(json.JSONDecodeError):
        _loads("{not json")
