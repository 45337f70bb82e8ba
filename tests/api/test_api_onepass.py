"""Requests and stream steps parsed and validated in one pass (pydantic's JSON parser: `api.models.validate_json`,
for requests and stream steps) against what they replace: json.loads, then the model's validation of the Python
value (what FastAPI's route does, and what the stream did for every step frame).

Independent facts used: Python's json module as the reference parser (its floats are correctly rounded),
and the old path's answer computed in this process (an Allocator chained as the stream's, the answer
written by the service's functions) for the bytes of the stream's answers.
"""

from __future__ import annotations

import json
import re
import struct

import httpx
import pytest
from apihelp import AUTH_MAX_BATCH, ROBOT, TOKEN
from hypothesis import given, settings
from hypothesis import strategies as st

from allocator import Allocator
from allocator.trajectory import trajectory_states
from api import service
from api.client import StreamClient
from api.models import AllocateRequest, BatchRequest, StreamConfig, StreamStep, validate_json
from api.settings import Settings

STEERING = "[0.1, 0.2, 0.3, 0.4]"
BASE = '{"robot": "paper-4pcw", "state": {"steering": ' + STEERING + '}, "wrench": %s%s}'
# bodies at the edges of what the two parsers could read differently; each is accepted by both as the
# same request, or refused by both
EDGES = {
    "ints for floats": BASE % ("[20, -10, 3]", ""),
    "float for an int": BASE % ("[1.0, 2.0, 3.0]", ', "options": {"max_iterations": 10.0}'),
    "int": BASE % ("[1.0, 2.0, 3.0]", ', "options": {"max_iterations": 10}'),
    "bool for a float": BASE % ("[true, 1, 2]", ""),
    "duplicate keys": BASE % ("[1.0, 2.0, 3.0]", ', "wrench": [4.0, 5.0, 6.0]'),
    "lone surrogate": '{"robot": "\\ud800", "state": {"steering": ' + STEERING + '}, "wrench": [1, 2, 3]}',
    "escaped key": '{"rob\\u006ft": "paper-4pcw", "state": {"steering": ' + STEERING + '}, "wrench": [1, 2, 3]}',
    "unicode name": '{"robot": "r\\u00f6bot \\ud83e\\udd16", "state": {"steering": ' + STEERING
                    + '}, "wrench": [1, 2, 3]}',
    "big int": BASE % ("[100000000000000000000000, 2, 3]", ""),
    "2**63 + 1": BASE % ("[9223372036854775809, 2, 3]", ""),
    "400 digits": BASE % ("[1" + "0" * 400 + ", 2, 3]", ""),
    "1e400": BASE % ("[1e400, 2, 3]", ""),
    "NaN": BASE % ("[NaN, 2, 3]", ""),
    "Infinity": BASE % ("[-Infinity, 2, 3]", ""),
    "long decimals": BASE % ("[0.1000000000000000055511151231257827021181583404541015625, 2.0000000000000001, "
                             "2.9999999999999999999e0]", ""),
    "negative zeros": BASE % ("[-0, -0.0, 0e5]", ""),
    "numeric string": BASE % ('["1.0", 2, 3]', ""),
    "null fields": BASE % ("[1, 2, 3]", ', "backend": null, "options": null, "warm_start": null'),
    "options": BASE % ("[1, 2, 3]", ', "options": {"delta": 0, "tolerance": 1e-9, "start": "warm_start", '
                                    '"saturation": "preserve_direction", "wrench_weights": [1, 2, 3]}'),
    "inline robot": '{"robot": {"wheels": [{"x": 0.3, "y": 0.2, "radius": 0.05, "offset": 0.04}, '
                    '{"x": -0.3, "y": -0.2, "radius": 0.05, "offset": 0.04, "mass": 1}], "platform": '
                    '{"mass": 40, "com": [0, 1e-3]}}, "state": {"steering": [0, 0], "twist": [1, 0, 0]}, '
                    '"wrench": [1, 2, 3]}',
    "inline robot, extra": '{"robot": {"wheels": [], "platform": {"mass": 1}, "x": 1}, "state": {"steering": [0, 0]}, '
                           '"wrench": [1, 2, 3]}',
    "robot as a number": BASE.replace('"paper-4pcw"', "3") % ("[1, 2, 3]", ""),
    "extra field": BASE % ("[1, 2, 3]", ', "extra": 1'),
    "failed joints": BASE % ("[1, 2, 3]", ', "failed_joints": [0, 7]'),
    "failed joint as float": BASE % ("[1, 2, 3]", ', "failed_joints": [1.0]'),
    "byte-order mark": "\ufeff" + BASE % ("[1, 2, 3]", ""),
    "trailing text": BASE % ("[1, 2, 3]", "") + " x",
    "whitespace": "\n\t " + BASE % ("[ 1 ,2 , 3 ]", "") + " \r\n",
    "not an object": "[1, 2, 3]",
    "empty": "",
    "deep": "[" * 5000 + "]" * 5000,
}


def _old(model, text: str | bytes):
    """What the route (and the stream before) made of a body: json.loads, then the model."""
    try:
        return model.model_validate(json.loads(text))
    except (ValueError, RecursionError):
        return None


def _bits(x):
    """A value with every float as its bit pattern (so that 0.0 and -0.0, and any last bit, differ)."""
    if isinstance(x, float):
        return ("float", struct.pack("<d", x))
    if isinstance(x, dict):
        return {k: _bits(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_bits(v) for v in x]
    return x


def _same(a, b) -> bool:
    if a is None or b is None:
        return a is b
    return type(a) is type(b) and _bits(a.model_dump()) == _bits(b.model_dump()) and repr(a) == repr(b)


def _agrees(new, old) -> bool:
    """The one pass gives the old path's request, or nothing (then the route reads the body: the answer is
    the route's); never a request where the old path had none, nor another one."""
    return new is None or _same(new, old)


ONLY_JSON_LOADS = {"byte-order mark"}  # JSON that json.loads reads and pydantic's parser does not


@pytest.mark.parametrize("name", list(EDGES))
def test_one_pass_reads_an_allocation_request_as_json_loads_and_the_model(name):
    text = EDGES[name]
    new, old = validate_json(AllocateRequest, text.encode()), _old(AllocateRequest, text.encode())
    assert _agrees(new, old)
    assert (new is None and old is not None) == (name in ONLY_JSON_LOADS)  # the fast path leaves only those


def test_the_edges_include_accepted_and_refused_bodies():
    accepted = [name for name, text in EDGES.items() if _old(AllocateRequest, text.encode()) is not None]
    assert "ints for floats" in accepted and "long decimals" in accepted and "inline robot" in accepted
    assert "NaN" not in accepted and "trailing text" not in accepted and len(accepted) < len(EDGES) / 2 + 5


def _batch(items: str) -> str:
    return '{"robot": "paper-4pcw", "backend": "osqp", "items": [' + items + "]}"


@pytest.mark.parametrize("text", [
    _batch('{"state": {"steering": ' + STEERING + '}, "wrench": [1, 2, 3]}, '
           '{"state": {"steering": [0, 0, 0, 0], "twist": [1, 0, 0.5]}, "wrench": [1e-300, -2, 3]}'),
    _batch(""),  # no items: refused by both
    _batch('{"state": {"steering": ' + STEERING + '}, "wrench": [1, 2]}'),
    _batch('{"state": {"steering": ' + STEERING + '}, "wrench": [1, 2, 3], "warm_start": [0]}'),
])
def test_one_pass_reads_a_batch_as_json_loads_and_the_model(text):
    assert _same(validate_json(BatchRequest, text.encode()), _old(BatchRequest, text))  # (none only json.loads reads)


def _step(wrench: str, extra: str = "", id_: str = "7") -> str:
    return '{"id": ' + id_ + ', "state": {"steering": ' + STEERING + ', "joint_velocity": [1, 0, 1, 0, 1, 0, 1, 0]}, ' \
           '"wrench": ' + wrench + extra + "}"


@pytest.mark.parametrize("text", [
    _step("[20, -10, 3]"), _step("[20.5, -10, 3]", id_='"a step"'), _step("[1, 2, 3]", id_="true"),
    _step("[1, 2, 3]", id_="1.0"), _step("[1, 2, 3]", ', "warm_start": [0, 0, 0, 0, 0, 0, 0, 0]'),
    _step("[1, 2, 3]", ', "config": {"robot": "paper-4pcw"}'),  # a configuration frame: never a step
    _step("[NaN, 2, 3]"), _step("[1, 2]"), '{"config": {"robot": "paper-4pcw"}}', "[1]", "not json",
    '{"id": 1, "id": 2, "state": {"steering": [0, 0, 0, 0]}, "wrench": [1, 2, 3]}',
])
def test_one_pass_reads_a_stream_step_as_json_loads_and_the_model(text):
    assert _same(validate_json(StreamStep, text), _old(StreamStep, text))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(allow_nan=False, allow_infinity=False, width=64), min_size=3, max_size=3),
       st.lists(st.sampled_from(["%r", "%.17g", "%.25g", "%.3e", "%.40f"]), min_size=3, max_size=3))
def test_one_pass_reads_every_number_to_the_same_bits(values, formats):
    wrench = "[" + ", ".join(f % v for f, v in zip(formats, values)) + "]"
    for text in (BASE % (wrench, ""), _step(wrench)):
        model = AllocateRequest if text.startswith('{"robot"') else StreamStep
        old = _old(model, text)
        new = validate_json(model, text.encode()) if model is AllocateRequest else validate_json(StreamStep, text)
        assert _same(new, old), text


# --- on a real server ---------------------------------------------------------------------------------
def _untimed(text: str) -> str:
    return re.sub(r'"solve_time_ms":[^,}]+', '"solve_time_ms":0', text)


def test_stream_answers_are_the_old_paths_byte_for_byte(server, robot):
    """Each answer's text is what the old path wrote (the frame read by json.loads and the model, an
    Allocator without the time limit set once, the time limit given to each step), but for the solve time."""
    traj = trajectory_states(robot, duration=8.0)
    settings_ = Settings()
    config = {"robot": ROBOT, "backend": "osqp", "options": {"delta": 0.02}}
    ref = Allocator(robot, "energy", "osqp", delta=0.02)  # the old build_allocator's Allocator
    frames = [json.dumps({"id": k, "state": {"steering": traj.steering[k].tolist(),
                                             "joint_velocity": traj.joint_velocity[k].tolist()},
                          "wrench": traj.wrench[k].tolist()}) for k in range(len(traj))]
    frames[5] = frames[5].replace('"wrench"', '"warm_start": [0.5, 0, 0.5, 0, 0.5, 0, 0.5, 0], "wrench"')
    with StreamClient(server.url, **config) as s:
        assert s._ws is not None
        for text in frames:
            s._ws.send(text)
            got = s._ws.recv(timeout=60)
            step = StreamStep.model_validate(json.loads(text))
            want = service.dumps({"id": step.id, **service.step_one(ref, step.state, step.wrench, None,
                                                                     step.warm_start, settings_)}).decode()
            assert _untimed(got) == _untimed(want)
    assert StreamConfig.model_validate(config).options is not None


def test_a_body_only_json_loads_reads_is_answered_by_the_route_as_before(client):
    body = {"robot": ROBOT, "state": {"steering": [0.1, 0.2, 0.3, 0.4]}, "wrench": [20.0, -10.0, 3.0],
            "backend": "clarabel"}
    plain = client.post("/v1/allocate", content=json.dumps(body), headers={"content-type": "application/json"})
    bom = client.post("/v1/allocate", content=b"\xef\xbb\xbf" + json.dumps(body).encode(),
                      headers={"content-type": "application/json"})
    assert plain.status_code == bom.status_code == 200
    assert _untimed(bom.text) == _untimed(plain.text)


def test_a_long_batch_is_refused_for_its_length_whether_or_not_its_items_are_valid(auth_server):
    headers = {"Authorization": f"Bearer {TOKEN}", "content-type": "application/json"}
    good = {"state": {"steering": [0.1, 0.2, 0.3, 0.4]}, "wrench": [1.0, 2.0, 3.0]}
    bad = {"state": {"steering": [0.1, 0.2]}, "wrench": ["x"]}
    answers = []
    with httpx.Client(base_url=auth_server.url, timeout=60, headers=headers) as c:
        for items in ([good] * (AUTH_MAX_BATCH + 1), [bad] * (AUTH_MAX_BATCH + 1), [good] * AUTH_MAX_BATCH + [bad]):
            for content_type in ("application/json", "text/plain"):
                r = c.post("/v1/allocate/batch", content=json.dumps({"robot": ROBOT, "items": items}),
                           headers={"content-type": content_type})
                answers.append((r.status_code, r.content))
        ok = c.post("/v1/allocate/batch", json={"robot": ROBOT, "items": [good] * AUTH_MAX_BATCH})
        assert ok.status_code == 200 and len(ok.json()["results"]) == AUTH_MAX_BATCH
        invalid = c.post("/v1/allocate/batch", json={"robot": ROBOT, "items": [bad]})
    assert {a for a in answers} == {answers[0]} and answers[0][0] == 422  # one answer, the length's
    assert json.loads(answers[0][1])["field"] == "items"
    assert invalid.status_code == 422 and invalid.json()["field"] != "items"
