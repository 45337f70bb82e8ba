"""Property-based run over the OpenAPI schema (schemathesis 4.x) against the real server: no 5xx from any
generated input, and every response (status code, content type, body) matches the schema."""

from __future__ import annotations

from collections import Counter

import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    negative_data_rejection,
    response_schema_conformance,
    status_code_conformance,
)

CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance, response_schema_conformance,
          negative_data_rejection]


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
