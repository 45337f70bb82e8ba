"""Property-based run over the OpenAPI schema (schemathesis 4.x) against the real server: no 5xx from any
generated input, every response (status code, content type, body) matches the schema, invalid data is rejected,
and valid data is accepted, but for the documented exceptions (docs/api.md, "What the schema cannot say"): what
depends on the robot (lengths, joint indices) or on the pair of fields (a backend that cannot solve a criterion,
lower > upper), each a 422 naming its field, and a backend's failure or the deadline (502, 503)."""

from __future__ import annotations

import re
from collections import Counter

import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    negative_data_rejection,
    response_schema_conformance,
    status_code_conformance,
)

# schema-valid data the service may refuse (422), by the field it names (docs/api.md, "What the schema cannot say"):
# lengths and joint indices fixed by the robot, and what depends on two fields at once
NOT_IN_THE_SCHEMA = re.compile(r"""(items\[\d+\]\.)?(
    state\.(steering|joint_velocity|twist|acceleration)(\[\d+\])?   # lengths per robot; joint_velocity or twist
  | warm_start | options\.weights | failed_joints(\[\d+\])?        # lengths, joints per robot
  | limits\.(lower|upper)(\[\d+\])?                                # lengths per robot; lower <= upper
  | criterion | options\.(delta|solver|start|preconditioner|zone_weight|weights)   # what this backend solves or takes
  | robot(\..+)?                                                   # an inline robot's own consistency
)""", re.X)


@schemathesis.check
def no_internal_error(ctx, response, case) -> bool | None:
    """schemathesis' not_a_server_error, but for the documented 5xx answers: 502 (a backend failed on the
    problem) and 503 (the deadline, load shed, a backend not installed), whose bodies the schema checks."""
    if response.status_code >= 500 and response.status_code not in (502, 503):
        raise AssertionError(f"server error: {response.status_code} {response.text[:300]}")
    return None


@schemathesis.check
def valid_data_accepted_but_for_the_documented_exceptions(ctx, response, case) -> bool | None:
    """schemathesis' positive_data_acceptance with the exception list above: a 4xx for schema-valid data is a 422
    naming one of NOT_IN_THE_SCHEMA's fields, the 404 of a name that is no preset or mission, or a 422 of
    POST /v1/robots/urdf (the URDF's own content); 502 and 503 (a backend's failure, the deadline) are answers."""
    meta = case.meta
    if meta is None or not meta.generation.mode.is_positive or response.status_code < 400:
        return None
    if response.status_code in (502, 503):
        return None
    if response.status_code == 404 and "{name}" in case.path:  # any string is a name; few are presets, missions
        return None
    if response.status_code == 422 and case.path == "/v1/robots/urdf":  # a URDF document is a string to the schema
        return None
    body = response.json() if "json" in response.headers.get("content-type", [""])[0] else {}
    if response.status_code == 422 and NOT_IN_THE_SCHEMA.fullmatch(str(body.get("field"))):
        return None
    raise AssertionError(f"valid data refused: {response.status_code} {response.text[:300]}")


CHECKS = [no_internal_error, status_code_conformance, content_type_conformance, response_schema_conformance,
          negative_data_rejection, valid_data_accepted_but_for_the_documented_exceptions]


def _app_schema():
    # The schema of the application the server runs (api.app:app), loaded at collection time: the lazy
    # fixture loader of schemathesis 4.32 does not work with pytest 9 (Function._nodeid). The generated
    # requests go to the real uvicorn process (base_url), not to this in-process app.
    from api.app import app

    return schemathesis.openapi.from_dict(app.openapi())


schema = _app_schema()
SEEN: Counter = Counter()  # (method, path, status) of every generated call


@schema.parametrize()
@settings(max_examples=30, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
def test_openapi_contract(case, server):
    response = case.call(base_url=server.url, timeout=60)
    assert response.request.url.startswith(server.url)  # the real server answered
    # a 5xx other than a structured backend error would be a bug; 500 is never acceptable
    assert response.status_code != 500, response.text
    SEEN[(case.method.upper(), case.path, response.status_code)] += 1
    case.validate_response(response, checks=CHECKS)


def test_generated_requests_reached_the_solvers():
    """The run above is not only 422s: generated allocations were solved (runs after it, in file order)."""
    if not SEEN:
        pytest.skip("run together with test_openapi_contract")
    print(dict(SEEN))
    assert SEEN[("POST", "/v1/allocate", 200)] > 0
    assert SEEN[("POST", "/v1/allocate", 422)] > 0
