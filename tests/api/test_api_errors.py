"""Every error case: 422 naming the field, 200 saturated, 404, 413, structured backend failures, no 500."""

from __future__ import annotations

import json
import warnings

import httpx
import numpy as np
import pytest
from apihelp import AUTH_MAX_BATCH, AUTH_MAX_BODY, ROBOT, TOKEN, assert_within_limits, criteria_of, installed_backends

GOOD = {"robot": ROBOT, "state": {"steering": [0.1, 0.2, 0.3, 0.4], "joint_velocity": [1, 0, 1, 0, 1, 0, 1, 0]},
        "wrench": [20.0, -10.0, 3.0], "criterion": "energy", "backend": "gpm"}
WHEEL = {"x": 0.3, "y": 0.2, "radius": 0.05, "offset": 0.04, "mass": 4.0}
INLINE = {"wheels": [WHEEL, {**WHEEL, "x": -0.3}, {**WHEEL, "x": -0.3, "y": -0.2}, {**WHEEL, "y": -0.2}],
          "platform": {"mass": 40.0}}
BODIES = {"caster": {"mass": 2.5, "com": [-0.01, 0.0], "yaw_inertia": 0.004}, "wheel": {"mass": 1.5},
          "rotor": {"rolling": 0.001}}
RIGID = {**INLINE, "wheels": [{k: v for k, v in w.items() if k != "mass"} | {"bodies": BODIES}
                              for w in INLINE["wheels"]]}


def patch(body: dict, path: str, value):
    """A deep copy of body with path ('state.steering', 'robot.wheels[1].offset') set (or deleted)."""
    body = json.loads(json.dumps(body))
    keys = []
    for part in path.split("."):
        name, *idx = part.replace("]", "").split("[")
        keys.append(name)
        keys.extend(int(i) for i in idx)
    node = body
    for k in keys[:-1]:
        node = node[k]
    if value is _DELETE:
        del node[keys[-1]]
    else:
        node[keys[-1]] = value
    return body


_DELETE = object()

INVALID = [
    # (case, patched path, value, field the error must name)
    ("steering too short", "state.steering", [0.1, 0.2, 0.3], "state.steering"),
    ("steering too long", "state.steering", [0.1] * 5, "state.steering"),
    ("joint_velocity length", "state.joint_velocity", [1.0] * 7, "state.joint_velocity"),
    ("twist length", "state.twist", [1.0, 2.0], "state.twist"),
    ("wrench length", "wrench", [1.0, 2.0], "wrench"),
    ("warm_start length", "warm_start", [0.0] * 7, "warm_start"),
    ("limits length", "limits", {"lower": [-1.0] * 7, "upper": [1.0] * 8}, "limits.lower"),
    ("limits order", "limits", {"lower": [1.0] * 8, "upper": [-1.0] * 8}, "limits.lower[0]"),
    ("weights length", "options", {"weights": [1.0] * 3}, "options.weights"),
    ("weights sign", "options", {"weights": [-1.0] * 8}, "options.weights"),
    ("string number", "wrench", ["1", 2.0, 3.0], "wrench[0]"),
    ("bool number", "state.steering", [True, 0.0, 0.0, 0.0], "state.steering[0]"),
    ("huge integer", "wrench", [10**400, 0, 0], "wrench[0]"),
    ("missing state", "state", _DELETE, "state"),
    ("missing steering", "state.steering", _DELETE, "state.steering"),
    ("both velocities", "state.twist", [0.1, 0.0, 0.0], "state.twist"),
    ("unknown field", "colour", "red", "colour"),
    ("unknown state field", "state.jerk", [0, 0, 0], "state.jerk"),
    ("unknown robot", "robot", "nope-9pcw", "robot"),
    ("robot wrong type", "robot", 42, "robot"),
    ("unknown backend", "backend", "nope", "backend"),
    ("unknown qpsolvers solver", "backend", "qpsolvers:nope", "backend"),
    ("unknown criterion", "criterion", "cheapest", "criterion"),
    ("gpm exact energy", "options", {"delta": 0.0}, "options.delta"),
    ("unknown option", "options", {"speed": 3}, "options.speed"),
    ("bad option", "options", {"max_iterations": 0}, "options.max_iterations"),
    ("bad start", "options", {"start": "anywhere"}, "options.start"),
    ("warm start missing", "options", {"start": "warm_start"}, "warm_start"),
    ("cvxpy solver", "backend", "cvxpy", None),  # with options.solver below
    ("negative delta", "options", {"delta": -1.0}, "options.delta"),
    ("inline offset 0", "robot", patch(INLINE, "wheels[1].offset", 0.0), "robot.wheels[1].offset"),
    ("inline radius < 0", "robot", patch(INLINE, "wheels[2].radius", -0.05), "robot.wheels[2].radius"),
    ("inline coincident", "robot", patch(INLINE, "wheels[1]", dict(WHEEL)), "robot.wheels[1]"),
    ("inline one wheel", "robot", {**INLINE, "wheels": [WHEEL]}, "robot.wheels"),
    ("inline unknown field", "robot", patch(INLINE, "wheels[0].colour", "red"), "robot.wheels[0].colour"),
    ("inline no platform", "robot", {"wheels": INLINE["wheels"]}, "robot.platform"),
    ("inline no load", "robot", {**INLINE, "platform": {"mass": 40.0, "com": [5.0, 0.0]}}, "robot.wheels"),
    ("inline limits", "robot", {**INLINE, "limits": {"lower": [1.0] * 8, "upper": [2.0] * 8}},
     "robot.limits.lower"),
    ("caster mass < 0", "robot", patch(RIGID, "wheels[2].bodies.caster.mass", -1.0),
     "robot.wheels[2].bodies.caster.mass"),
    ("caster com length", "robot", patch(RIGID, "wheels[1].bodies.caster.com", [0.1]),
     "robot.wheels[1].bodies.caster.com"),
    ("unknown body", "robot", patch(RIGID, "wheels[0].bodies.motor", {}), "robot.wheels[0].bodies.motor"),
    ("wheel axle inertia string", "robot", patch(RIGID, "wheels[3].bodies.wheel.axle_inertia", "0.1"),
     "robot.wheels[3].bodies.wheel.axle_inertia"),
    ("mass against bodies", "robot", patch(RIGID, "wheels[1].mass", 9.0), "robot.wheels[1].mass"),
    ("unknown dynamics", "robot", {**RIGID, "dynamics": "newton"}, "robot.dynamics"),
    ("rigid without bodies", "robot", {**INLINE, "dynamics": "rigid"}, "robot.wheels[0].bodies"),
]


def _assert_error(r: httpx.Response, status: int, field: str | None = None):
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith("application/json")
    body = r.json()
    assert body["message"]
    if field is not None:
        assert body["field"].startswith(field), body
        assert field in body["message"]
    return body


@pytest.mark.parametrize("case,path,value,field", INVALID, ids=[c[0] for c in INVALID])
def test_invalid_input_is_422_naming_the_field(client, case, path, value, field):
    body = patch(GOOD, path, value)
    if case == "cvxpy solver":
        if "cvxpy" not in installed_backends():
            pytest.skip("cvxpy not installed")
        body["options"] = {"solver": "NOPE"}
        field = "options.solver"
    if case == "both velocities":
        assert "joint_velocity" in body["state"]
    if case == "huge integer":  # json.dumps writes the integer; the server must refuse it cleanly
        r = client.post("/v1/allocate", content=json.dumps(body), headers={"content-type": "application/json"})
    else:
        r = client.post("/v1/allocate", json=body)
    err = _assert_error(r, 422, field)
    assert err["error"] == "invalid_input"


@pytest.mark.parametrize("literal,field", [("NaN", "wrench[0]"), ("Infinity", "wrench[0]"),
                                           ("-Infinity", "wrench[0]"), ("1e999", "wrench[0]")])
def test_non_finite_numbers_are_422(client, literal, field):
    raw = json.dumps(GOOD).replace("[20.0, -10.0, 3.0]", f"[{literal}, -10.0, 3.0]")
    assert literal in raw
    r = client.post("/v1/allocate", content=raw, headers={"content-type": "application/json"})
    _assert_error(r, 422, field)
    raw = json.dumps(GOOD).replace("[0.1, 0.2, 0.3, 0.4]", f"[0.1, {literal}, 0.3, 0.4]")
    r = client.post("/v1/allocate", content=raw, headers={"content-type": "application/json"})
    _assert_error(r, 422, "state.steering[1]")


@pytest.mark.parametrize("content", [b"", b"{", b"not json", b"[1, 2]", b"null", b'"paper-4pcw"',
                                     b"\xff\xfe", b"u\xffsN@T]\xfe\xfeu", b"[" * 100_000 + b"]" * 100_000,
                                     b'{"robot": "paper-4pcw"}'])
def test_malformed_bodies_are_422(client, content):
    r = client.post("/v1/allocate", content=content, headers={"content-type": "application/json"})
    _assert_error(r, 422)
    r = client.post("/v1/allocate/batch", content=content, headers={"content-type": "application/json"})
    _assert_error(r, 422)


def test_backend_that_cannot_solve_the_criterion(client):
    for backend in installed_backends():
        missing = sorted({"energy", "feasible_zone", "energy_zone", "paper", "min_norm"} - set(criteria_of(backend)))
        for criterion in missing:
            r = client.post("/v1/allocate", json={**GOOD, "backend": backend, "criterion": criterion})
            body = _assert_error(r, 422, "criterion")
            assert backend in body["message"]


def test_infeasible_wrench_is_200_saturated(client, robot):
    for backend in installed_backends():
        for criterion in criteria_of(backend):
            body = {**GOOD, "wrench": [0.0, 0.0, 500.0], "backend": backend, "criterion": criterion}
            r = client.post("/v1/allocate", json=body)
            assert r.status_code == 200, r.text
            res = r.json()
            assert res["status"] == "saturated"
            assert len(res["unallocated_wrench"]) == 3 and abs(res["unallocated_wrench"][2]) > 1
            assert_within_limits(robot, body, res)
            json.dumps(res, allow_nan=False)  # strict JSON: a non-finite objective is null


def test_batch_errors_name_the_item(client):
    items = [{"state": GOOD["state"], "wrench": GOOD["wrench"]}] * 3
    bad = json.loads(json.dumps(items))
    bad[2]["state"]["steering"] = [0.0, 0.0]
    r = client.post("/v1/allocate/batch", json={"robot": ROBOT, "backend": "gpm", "items": bad})
    body = _assert_error(r, 422, "items[2].state.steering")
    assert body["item"] == 2
    r = client.post("/v1/allocate/batch", json={"robot": ROBOT, "backend": "gpm", "items": []})
    _assert_error(r, 422, "items")
    r = client.post("/v1/allocate/batch", json={"robot": ROBOT, "backend": "gpm", "items": items,
                                                "warm_start": [0.0]})
    _assert_error(r, 422, "warm_start")


def test_not_found(client):
    _assert_error(client.get("/v1/robots/nope"), 404)
    _assert_error(client.get("/v2/anything"), 404)
    assert client.get("/v1/robots/paper-4pcw").status_code == 200


def test_body_too_large_is_413(auth_server):
    auth = {"Authorization": f"Bearer {TOKEN}"}
    with auth_server.client(headers=auth) as c:
        big = {**GOOD, "robot": {**INLINE, "description": "x" * 1900}}
        items = [{"state": GOOD["state"], "wrench": GOOD["wrench"]}] * 200
        payload = json.dumps({"robot": ROBOT, "backend": "gpm", "items": items}).encode()
        assert len(payload) > AUTH_MAX_BODY
        _assert_error(c.post("/v1/allocate/batch", content=payload,
                             headers={"content-type": "application/json"}), 413)

        def chunks():  # no Content-Length: the limit applies as the body streams
            for k in range(0, len(payload), 4096):
                yield payload[k:k + 4096]

        _assert_error(c.post("/v1/allocate/batch", content=chunks(), headers={"content-type": "application/json"}),
                      413)
        assert c.post("/v1/allocate", json=big).status_code == 200  # under the limit


def test_batch_too_large_is_422(auth_server):
    with auth_server.client(headers={"Authorization": f"Bearer {TOKEN}"}) as c:
        items = [{"state": GOOD["state"], "wrench": GOOD["wrench"]}] * (AUTH_MAX_BATCH + 1)
        _assert_error(c.post("/v1/allocate/batch", json={"robot": ROBOT, "backend": "gpm", "items": items}), 422,
                      "items")
        ok = c.post("/v1/allocate/batch", json={"robot": ROBOT, "backend": "gpm", "items": items[:-1]})
        assert ok.status_code == 200 and len(ok.json()["results"]) == AUTH_MAX_BATCH


# --- backend failures: misbehaving backends injected in-process (the registry has none) -----------------

@pytest.fixture
def fake_app(fake_backend_client):
    with fake_backend_client(solve_time_limit=0.12, default_backend="gpm") as c:
        yield c


@pytest.mark.parametrize("kind", ["fail", "nan", "outside"])
def test_a_failing_backend_is_answered_by_a_certified_fallback(fake_app, robot, kind):
    """A backend that fails, answers NaN or answers outside the limits: the allocator recovers through its
    fallbacks (allocator/postprocess.py, issue 26) and says so; the answer meets the wrench (C^T tau = F, with C
    from the robot) and the limits, and is labelled with the backend asked for."""
    name = f"fake:{kind}"
    r = fake_app.post("/v1/allocate", json={**GOOD, "backend": name})
    assert r.status_code == 200, r.text
    res = r.json()
    assert res["backend"] == name and res["certified"] and res["status"] == "optimal"
    assert name in res["message"] and "answered by clarabel" in res["message"]
    C = robot.constraint_matrix(GOOD["state"]["steering"])
    assert np.allclose(C.T @ np.asarray(res["torques"]), GOOD["wrench"], atol=1e-6)
    assert_within_limits(robot, GOOD, res)


@pytest.mark.parametrize("kind,status,error", [("fail", 502, "backend_failure"), ("nan", 502, "backend_failure"),
                                               ("outside", 502, "backend_failure")])
def test_backend_failure_is_structured(fake_app, monkeypatch, kind, status, error):
    """When no fallback can answer either (here: none configured), the backend's failure is the structured
    502 of docs/api.md, for a single allocation and for a batch item."""
    from allocator import postprocess

    monkeypatch.setattr(postprocess, "FALLBACKS", ())
    name = f"fake:{kind}"
    r = fake_app.post("/v1/allocate", json={**GOOD, "backend": name})
    assert r.status_code == status, r.text
    body = r.json()
    assert body["error"] == error and body["backend"] == name and name in body["message"]
    items = [{"state": GOOD["state"], "wrench": GOOD["wrench"]}] * 2
    r = fake_app.post("/v1/allocate/batch", json={"robot": ROBOT, "backend": name, "items": items})
    assert r.status_code == status and r.json()["backend"] == name and r.json()["item"] == 0


@pytest.mark.internal_error
def test_a_bug_inside_a_backend_is_not_relabelled_a_solver_failure(fake_app, caplog):
    """A backend that raises something other than its solver's errors has a bug: the service answers a JSON
    500 that leaks nothing of it (not a 502 blaming the solver), logs it, and answers the next request."""
    r = fake_app.post("/v1/allocate", json={**GOOD, "backend": "fake:crash"})
    assert r.status_code == 500 and r.json()["error"] == "internal_error"
    assert "segfault" not in r.text and "RuntimeError" not in r.text
    assert any("unexpected error" in rec.getMessage() for rec in caplog.records)
    assert fake_app.post("/v1/allocate", json=GOOD).status_code == 200


def test_batch_solve_time_cap(fake_app):
    items = [{"state": GOOD["state"], "wrench": GOOD["wrench"]}] * 10  # 10 x 50 ms > 0.12 s
    r = fake_app.post("/v1/allocate/batch", json={"robot": ROBOT, "backend": "fake:slow", "items": items})
    assert r.status_code == 503, r.text
    body = r.json()
    assert body["error"] == "time_limit" and body["backend"] == "fake:slow" and 0 < body["item"] < 9
    r = fake_app.post("/v1/allocate/batch", json={"robot": ROBOT, "backend": "fake:slow", "items": items[:1]})
    assert r.status_code == 200
    assert fake_app.post("/v1/allocate", json={**GOOD, "backend": "fake:slow"}).status_code == 200


def test_single_solve_time_cap(fake_backend_client):
    with fake_backend_client(solve_time_limit=0.01) as c:
        r = c.post("/v1/allocate", json={**GOOD, "backend": "fake:slow"})  # 50 ms > 10 ms
    assert r.status_code == 503 and r.json()["error"] == "time_limit" and "item" not in r.json()


def test_a_backend_that_uses_its_whole_time_limit_stays_within_the_cap(fake_backend_client):
    """Regression (load test, gpm on `paper` beyond reach): a backend ending at its time limit plus a few
    per cent (within the documented + 10 %) got the whole remaining cap as its limit and so overran the cap
    the service enforces: 503 time_limit. The service now hands it what is left / 1.1."""
    with fake_backend_client(solve_time_limit=0.2) as c:
        r = c.post("/v1/allocate", json={**GOOD, "backend": "fake:deadline"})
        assert r.status_code == 200, r.text
        assert 0.2 / 1.1 * 1e3 <= r.json()["solve_time_ms"] < 200.0
        items = [{"state": GOOD["state"], "wrench": GOOD["wrench"]}]
        r = c.post("/v1/allocate/batch", json={"robot": ROBOT, "backend": "fake:deadline", "items": items})
        assert r.status_code == 200, r.text


def test_outside_limits_backend_never_leaks(fake_app):
    """A backend answering outside the limits is clipped (allocate) or refused: never returned outside."""
    r = fake_app.post("/v1/allocate", json={**GOOD, "backend": "fake:outside"})
    assert r.status_code in (200, 502)
    if r.status_code == 200:
        lo, up = np.array(r.json()["limits"]["lower"]), np.array(r.json()["limits"]["upper"])
        tau = np.array(r.json()["torques"])
        assert np.all(tau >= lo) and np.all(tau <= up)


@pytest.mark.internal_error
def test_unexpected_error_is_a_json_500_that_leaks_nothing(monkeypatch):
    """The catch-all: a bug outside any backend still answers JSON: a 500 without the exception's text."""
    from api import service
    from api.app import create_app

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from fastapi.testclient import TestClient

    def boom(*a, **k):
        raise RuntimeError("a bug")

    from api.settings import Settings

    # without solve processes gpm is solved in this process too (a bug in a solve process: test_api_processes)
    monkeypatch.setattr(service, "allocate_one", boom)
    with TestClient(create_app(Settings(solve_processes=0)), raise_server_exceptions=False) as c:
        r = c.post("/v1/allocate", json=GOOD)
    assert r.status_code == 500 and r.json()["error"] == "internal_error" and "a bug" not in r.text


def test_schema_examples_are_valid_requests(client, robot):
    """Every request example in the OpenAPI schema is accepted and answered within the limits."""
    schema = client.get("/openapi.json").json()
    assert client.get("/docs").status_code == 200
    comps = schema["components"]["schemas"]
    bodies = [("/v1/allocate", ex["value"]) for ex in
              schema["paths"]["/v1/allocate"]["post"]["requestBody"]["content"]["application/json"]["examples"].values()]
    bodies += [("/v1/allocate", ex) for ex in comps["AllocateRequest"]["examples"]]
    bodies += [("/v1/allocate/batch", ex) for ex in comps["BatchRequest"]["examples"]]
    assert len(bodies) >= 4
    for path, body in bodies:
        r = client.post(path, json=body)
        assert r.status_code == 200, (body, r.text)
        if path == "/v1/allocate" and body["robot"] == ROBOT:
            assert_within_limits(robot, body, r.json())
    for name in ("AllocateResponse", "BackendsResponse", "RobotsResponse", "ErrorResponse", "InlineRobot", "State"):
        assert comps[name].get("examples"), name


@pytest.mark.parametrize("backend", ["osqp", "clarabel"])
def test_request_time_limit_reached_is_503_naming_the_backend(client, backend):
    """options.time_limit reaches the solver (OSQP's and Clarabel's own settings): a limit too short for any
    solve is a 503 time_limit naming the backend, and the next request, without it, is answered. The wrench
    is one no other test sends: OSQP warm-started at a problem's solution stops at iteration 0, in time."""
    r = client.post("/v1/allocate", json={**GOOD, "wrench": [17.3, -4.1, 1.7], "backend": backend,
                                          "options": {"time_limit": 1e-9}})
    assert r.status_code == 503, r.text
    body = r.json()
    assert body["error"] == "time_limit" and body["backend"] == backend
    r = client.post("/v1/allocate", json={**GOOD, "backend": backend})
    assert r.status_code == 200 and r.json()["status"] == "optimal"


def test_a_whole_number_written_as_a_float_is_an_integer(client):
    """JSON Schema's integer includes 2.0 (schemathesis sends it as valid data): accepted as 2; 2.5, true and
    "3" are still refused, naming the field."""
    for value in (2.0, 1e3):
        r = client.post("/v1/allocate", json={**GOOD, "options": {"max_iterations": value}})
        assert r.status_code == 200, r.text
    for value in (2.5, True, "3"):
        r = client.post("/v1/allocate", json={**GOOD, "options": {"max_iterations": value}})
        _assert_error(r, 422, "options.max_iterations")
