"""The service's one serialisation (api.service.to_response + dumps) and the allocation fast path (the gate
answering well-formed /v1/allocate and /v1/allocate/batch requests itself) against what they replace: the
pydantic response model's JSON, and FastAPI's route."""

from __future__ import annotations

import dataclasses
import json
import warnings

import pytest

from allocator import Allocator, load_robot
from api.app import create_app
from api.models import AllocateResponse, BatchResponse
from api.service import dumps, to_response
from api.settings import Settings

STEERING = [0.1, 0.2, 0.3, 0.4]
QDOT = [1, 0, 1, 0, 1, 0, 1, 0]


def _circle_robot() -> dict:
    d = load_robot("paper-4pcw").to_description()
    d.pop("limits")
    d["traction"] = {k: v for k, v in d["traction"].items() if v is not None}
    d["traction"].update(model="circle", mu=0.8)
    d["platform"] = dict(d["platform"], com_height=0.6)
    return d


def _results():
    yield "optimal", Allocator("paper-4pcw", "energy", "osqp").step(STEERING, [20.0, -10.0, 3.0], QDOT)
    yield "saturated", Allocator("paper-4pcw", "energy", "osqp").step(STEERING, [2000.0, -10.0, 3.0], QDOT)
    yield "no velocities", Allocator("paper-4pcw", "min_norm", "clarabel").step(STEERING, [5.0, 1.0, 0.0])
    yield "failed", Allocator("paper-4pcw", "energy", "newton", failed_joints=[1]).step(STEERING, [20.0, 0, 0])
    yield "lost directions", Allocator("paper-4pcw", "energy", "osqp", failed_joints=[0, 1, 2, 3, 4, 5]).step(
        STEERING, [20.0, -10.0, 3.0])
    yield "circle", Allocator(_circle_robot(), "energy", "clarabel").step(STEERING, [20.0, -10.0, 3.0], QDOT)
    yield "polygon", Allocator(_circle_robot(), "energy", "osqp").step(STEERING, [20.0, -10.0, 3.0], QDOT)
    base = Allocator("paper-4pcw", "energy", "osqp").step(STEERING, [20.0, -10.0, 3.0], QDOT)
    yield "non-finite objective", dataclasses.replace(base, objective_measure=float("inf"), message="a note")


@pytest.mark.parametrize("case", [name for name, _ in _results()])
def test_the_serialisation_is_the_response_models(case):
    result = dict(_results())[case]
    d = to_response(result, result.lower.tolist(), result.upper.tolist())
    model = AllocateResponse(**d)
    assert dumps(d) == model.model_dump_json(exclude_unset=True).encode()  # the same text, byte for byte
    batch = {"results": [d, d], "solve_time_ms": 1.5}
    assert dumps(batch) == BatchResponse(results=[model, model], solve_time_ms=1.5).model_dump_json(
        exclude_unset=True).encode()


def test_non_finite_numbers_are_written_as_null():
    assert json.loads(dumps({"a": float("nan"), "b": [1.0, float("inf"), -float("inf")]})) == {
        "a": None, "b": [1.0, None, None]}


@pytest.fixture(scope="module")
def app_client():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from fastapi.testclient import TestClient
    with TestClient(create_app(Settings()), raise_server_exceptions=False) as c:
        yield c


FAST = {"content-type": "application/json"}  # the fast path
ROUTE = {"content-type": "application/json; charset=utf-8"}  # left to FastAPI's route

GOOD = {"robot": "paper-4pcw", "state": {"steering": STEERING, "joint_velocity": QDOT}, "wrench": [20.0, -10.0, 3.0],
        "criterion": "energy", "backend": "osqp"}
BATCH = {"robot": "paper-4pcw", "backend": "osqp", "items": [
    {"state": {"steering": STEERING, "joint_velocity": QDOT}, "wrench": [20.0, -10.0, 3.0]},
    {"state": {"steering": [0.12, 0.21, 0.3, 0.41], "twist": [0.2, 0.0, 0.1]}, "wrench": [21.0, -9.0, 3.1]}]}


def _without_times(body: dict) -> dict:
    body = dict(body)
    body.pop("solve_time_ms", None)
    if "results" in body:
        body["results"] = [_without_times(r) for r in body["results"]]
    return body


@pytest.mark.parametrize("path, body", [
    ("/v1/allocate", GOOD),
    ("/v1/allocate", {**GOOD, "wrench": [2000.0, 0.0, 0.0]}),  # saturated
    ("/v1/allocate", {**GOOD, "state": {"steering": STEERING, "joint_velocity": [1, 0]}}),  # 422 of the library
    ("/v1/allocate", {**GOOD, "backend": "nope"}),  # 422 naming the backend
    ("/v1/allocate", {**GOOD, "wrench": [1.0, "x", 2.0]}),  # 422 of the model (the fast path leaves it)
    ("/v1/allocate", {**GOOD, "extra": 1}),
    ("/v1/allocate/batch", BATCH),
    ("/v1/allocate/batch", {**BATCH, "items": [{"state": {"steering": [0, 0]}, "wrench": [0, 0, 0]}]}),
])
def test_the_fast_path_answers_as_the_route(app_client, path, body):
    text = json.dumps(body)
    fast = app_client.post(path, content=text, headers=FAST)
    route = app_client.post(path, content=text, headers=ROUTE)
    assert fast.status_code == route.status_code
    assert fast.headers["content-type"] == route.headers["content-type"]
    # the same fields and values (a pooled Allocator's OSQP workspace is reused: last bits may differ)
    assert _close(_without_times(fast.json()), _without_times(route.json()))


def _close(a, b) -> bool:
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), (a, b)
        return all(_close(a[k], b[k]) for k in a)
    if isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), (a, b)
        return all(_close(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float):
        assert a == pytest.approx(b, rel=1e-9, abs=1e-12)
        return True
    assert a == b
    return True


@pytest.mark.parametrize("raw", [b"", b"{", b"NaN", b"[1, 2]", b"\xff\xfe", b'{"robot": "paper-4pcw"}'])
def test_malformed_bodies_get_the_routes_errors(app_client, raw):
    fast = app_client.post("/v1/allocate", content=raw, headers=FAST)
    route = app_client.post("/v1/allocate", content=raw, headers=ROUTE)
    assert fast.status_code == route.status_code == 422
    assert fast.json() == route.json()


def test_which_requests_take_the_fast_path(app_client, monkeypatch):
    from api.routers import allocate

    taken: list[bool] = []
    serve = allocate.serve_fast

    async def spy(*args, **kwargs):
        taken.append(await serve(*args, **kwargs))
        return taken[-1]

    monkeypatch.setattr(allocate, "serve_fast", spy)
    assert app_client.post("/v1/allocate", content=json.dumps(GOOD), headers=FAST).status_code == 200
    assert app_client.post("/v1/allocate/batch", content=json.dumps(BATCH), headers=FAST).status_code == 200
    assert app_client.post("/v1/allocate", content=json.dumps({**GOOD, "backend": "nope"}),
                           headers=FAST).status_code == 422  # the service's own error, after validation
    assert taken == [True, True, True]
    assert app_client.post("/v1/allocate", content=json.dumps(GOOD), headers=ROUTE).status_code == 200
    assert app_client.post("/v1/allocate", content=b"{", headers=FAST).status_code == 422
    assert app_client.get("/healthz").status_code == 200
    assert taken[3:] == [False, False, False]
