"""GET /metrics (api/metrics.py): Prometheus text from real uvicorn servers, counting what the test sent."""

from __future__ import annotations

import sys

import pytest
from apihelp import TOKEN
from fastapi.testclient import TestClient
from prometheus_client.parser import text_string_to_metric_families

from api.app import create_app
from api.settings import Settings
from conftest import _start, _stop

ALLOCATE = {"robot": "paper-4pcw", "state": {"steering": [0.1, 0.2, 0.3, 0.4]}, "wrench": [20.0, -10.0, 3.0],
            "criterion": "min_norm", "backend": "clarabel"}
# 1000 N forward: beyond what four wheels can push (4 x 5.3 N m / 0.05 m = 424 N), so saturated
SATURATED = {**ALLOCATE, "wrench": [1000.0, 0.0, 0.0]}


def scrape(client, **kw) -> dict:
    """{(sample name, sorted labels): value} of one scrape."""
    r = client.get("/metrics", **kw)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("text/plain; version=0.0.4")
    out = {}
    for family in text_string_to_metric_families(r.text):
        for s in family.samples:
            out[(s.name, tuple(sorted(s.labels.items())))] = s.value
    return out


def value(samples, name, **labels) -> float:
    return samples.get((name, tuple(sorted(labels.items()))), 0.0)


def test_metrics_count_what_was_sent(client):
    before = scrape(client)
    for _ in range(3):
        assert client.post("/v1/allocate", json=ALLOCATE).json()["status"] == "optimal"
    assert client.post("/v1/allocate", json=SATURATED).json()["status"] == "saturated"
    batch = {"robot": "paper-4pcw", "criterion": "min_norm", "backend": "clarabel",
             "items": [{"state": ALLOCATE["state"], "wrench": ALLOCATE["wrench"]}] * 2}
    assert client.post("/v1/allocate/batch", json=batch).status_code == 200
    assert client.post("/v1/allocate", json={**ALLOCATE, "wrench": [1.0, 2.0]}).status_code == 422
    assert client.get("/v1/robots/paper-4pcw").status_code == 200
    assert client.get("/no/such/path").status_code == 404
    after = scrape(client)

    def delta(name, **labels):
        return value(after, name, **labels) - value(before, name, **labels)

    req = "pcw_http_requests_total"
    assert delta(req, route="/v1/allocate", method="POST", status="200") == 4
    assert delta(req, route="/v1/allocate", method="POST", status="422") == 1
    assert delta(req, route="/v1/allocate/batch", method="POST", status="200") == 1
    assert delta(req, route="/v1/robots/{name}", method="GET", status="200") == 1  # the template, not the path
    assert delta(req, route="unmatched", method="GET", status="404") == 1
    lat = "pcw_http_request_duration_seconds"
    assert delta(f"{lat}_count", route="/v1/allocate", method="POST", status="200") == 4
    assert delta(f"{lat}_bucket", route="/v1/allocate", method="POST", status="200", le="+Inf") == 4
    # 4 single results and 2 batch items, one of them saturated
    solve = {"backend": "clarabel", "criterion": "min_norm"}
    assert delta("pcw_solve_duration_seconds_count", **solve) == 6
    assert delta("pcw_solve_duration_seconds_sum", **solve) > 0
    assert delta("pcw_saturated_results_total", **solve) == 1
    assert value(after, "pcw_stream_connections") == 0
    families = {f.name for f in text_string_to_metric_families(client.get("/metrics").text)}
    assert {"pcw_load_shed", "pcw_time_limit_hits", "pcw_solve_failures", "pcw_allocators_cached"} <= families


@pytest.fixture(scope="module")
def small_pool_server():
    """A server that keeps at most 2 built Allocators."""
    s = _start([sys.executable, "-m", "uvicorn", "api.app:app", "--log-level", "warning"],
               {"PCW_ALLOCATOR_CACHE": "2"}, "small-pool")
    yield s
    _stop(s.proc)


def test_allocator_cache_gauge_follows_the_pool(small_pool_server):
    with small_pool_server.client() as c:
        assert value(scrape(c), "pcw_allocators_cached") == 0  # nothing built yet
        seen = []
        for tol in (1e-7, 1e-7, 2e-7, 3e-7):  # a new options key builds one more
            assert c.post("/v1/allocate", json={**ALLOCATE, "options": {"tolerance": tol}}).status_code == 200
            seen.append(value(scrape(c), "pcw_allocators_cached"))
        assert seen == [1, 1, 2, 2]  # the same key reuses its Allocator; PCW_ALLOCATOR_CACHE=2 caps the pool


def test_metrics_behind_the_token(auth_server):
    with auth_server.client() as c:
        assert c.get("/metrics").status_code == 401
        assert c.get("/metrics", headers={"Authorization": "Bearer wrong"}).status_code == 401
        samples = scrape(c, headers={"Authorization": f"Bearer {TOKEN}"})
        # the two refused scrapes were counted
        assert value(samples, "pcw_http_requests_total", route="/metrics", method="GET", status="401") >= 2
        assert c.get("/healthz").status_code == 200  # liveness stays open


@pytest.fixture(scope="module")
def tight_server():
    """A server whose solve-time cap no solve can meet: every allocation is a time-limit hit (503)."""
    s = _start([sys.executable, "-m", "uvicorn", "api.app:app", "--log-level", "warning"],
               {"PCW_SOLVE_TIME_LIMIT": "1e-9"}, "tight")
    yield s
    _stop(s.proc)


def test_time_limit_hits_and_failures(tight_server):
    with tight_server.client() as c:
        for _ in range(2):
            r = c.post("/v1/allocate", json=ALLOCATE)
            assert r.status_code == 503 and r.json()["error"] == "time_limit", r.text
        samples = scrape(c)
    labels = {"backend": "clarabel", "criterion": "min_norm"}
    assert value(samples, "pcw_time_limit_hits_total", **labels) == 2
    assert value(samples, "pcw_solve_failures_total", kind="time_limit", **labels) == 2
    assert value(samples, "pcw_solve_duration_seconds_count", **labels) == 0  # no result was answered
    assert value(samples, "pcw_http_requests_total", route="/v1/allocate", method="POST", status="503") == 2


def test_metrics_off_and_apps_count_apart():
    off = TestClient(create_app(Settings(metrics=False)))
    assert off.get("/metrics").status_code == 404
    assert off.post("/v1/allocate", json=ALLOCATE).status_code == 200  # the service itself is unchanged
    assert "/metrics" not in off.get("/openapi.json").json()["paths"]
    a, b = TestClient(create_app(Settings())), TestClient(create_app(Settings()))  # no duplicate-metric error
    assert a.post("/v1/allocate", json=ALLOCATE).status_code == 200
    ra = value(scrape(a), "pcw_http_requests_total", route="/v1/allocate", method="POST", status="200")
    rb = value(scrape(b), "pcw_http_requests_total", route="/v1/allocate", method="POST", status="200")
    assert (ra, rb) == (1, 0)


def test_setting_from_the_environment(monkeypatch):
    monkeypatch.setenv("PCW_METRICS", "0")
    assert Settings().metrics is False
    monkeypatch.setenv("PCW_METRICS", "1")
    assert Settings().metrics is True
