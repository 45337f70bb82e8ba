"""Prometheus metrics of the service (docs/metrics.md), served at `GET /metrics` in the text format.

One `CollectorRegistry` per application (never prometheus_client's global default registry), so that apps
built side by side, in tests or in one process, count apart. `PCW_METRICS=0` builds none: no middleware, no
`/metrics` route, nothing measured. The metrics are per worker process (`--workers N` gives N registries,
each scrape sees the worker that answers it).

| metric | type | labels |
|---|---|---|
| pcw_http_requests_total | counter | route (the path template), method, status |
| pcw_http_request_duration_seconds | histogram | route, method, status |
| pcw_solve_duration_seconds | histogram | backend, criterion (per result; a batch counts each item) |
| pcw_solve_failures_total | counter | backend, criterion, kind (backend_failure, backend_unavailable, time_limit) |
| pcw_saturated_results_total | counter | backend, criterion |
| pcw_time_limit_hits_total | counter | backend, criterion |
| pcw_load_shed_total | counter | route (requests refused unsolved because the service was overloaded) |
| pcw_allocators_cached | gauge | (built Allocators kept in the pool) |
| pcw_stream_connections | gauge | (open /v1/stream connections) |
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram
from prometheus_client.exposition import choose_encoder
from starlette.routing import compile_path

from .errors import BackendError, Overloaded, TimeLimitError

__all__ = ["Metrics", "MetricsMiddleware", "observing"]

HTTP_BUCKETS = (0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)
SOLVE_BUCKETS = (1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)
UNMATCHED = "unmatched"  # the route label of requests no route matched (keeps the label set bounded)


class Metrics:
    """The service's collectors in a registry of their own."""

    def __init__(self, pool=None) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        r = self.registry
        self.requests = Counter("pcw_http_requests", "HTTP requests by route template, method and status",
                                ["route", "method", "status"], registry=r)
        self.latency = Histogram("pcw_http_request_duration_seconds", "HTTP request latency (s), from the "
                                 "first byte in to the last byte out", ["route", "method", "status"],
                                 buckets=HTTP_BUCKETS, registry=r)
        self.solve = Histogram("pcw_solve_duration_seconds", "time in the backend and the shared checks per "
                               "result (s)", ["backend", "criterion"], buckets=SOLVE_BUCKETS, registry=r)
        self.failures = Counter("pcw_solve_failures", "allocations a backend failed (502) or that hit the "
                                "solve-time cap (503)", ["backend", "criterion", "kind"], registry=r)
        self.saturated = Counter("pcw_saturated_results", "results with status saturated (no in-limit "
                                 "torques meet the wrench)", ["backend", "criterion"], registry=r)
        self.time_limit = Counter("pcw_time_limit_hits", "requests that used up the solve-time cap",
                                  ["backend", "criterion"], registry=r)
        self.load_shed = Counter("pcw_load_shed", "requests refused unsolved because the service was "
                                 "overloaded", ["route"], registry=r)
        self.allocators = Gauge("pcw_allocators_cached", "built Allocators kept between requests (this "
                                "worker)", registry=r)
        if pool is not None:
            self.allocators.set_function(lambda: len(pool))
        self.streams = Gauge("pcw_stream_connections", "open /v1/stream connections", registry=r)

    # --- what the endpoints report ---------------------------------------------------------------------
    def results(self, responses: Iterable) -> None:
        """Solve times and saturation of answered results (responses as `api.service.to_response` gives
        them)."""
        solve: dict[tuple, Histogram] = {}  # each label set looked up once per call (a batch has one)
        for resp in responses:
            labels = (resp["backend"], resp["criterion"])
            child = solve.get(labels)
            if child is None:
                child = solve[labels] = self.solve.labels(*labels)
            child.observe(resp["solve_time_ms"] / 1e3)
            if resp["status"] == "saturated":
                self.saturated.labels(*labels).inc()

    def failure(self, exc: Exception, backend: str, criterion: str) -> None:
        if isinstance(exc, TimeLimitError):
            self.failures.labels(backend, criterion, "time_limit").inc()
            self.time_limit.labels(backend, criterion).inc()
        elif isinstance(exc, BackendError):
            self.failures.labels(backend, criterion, exc.kind).inc()

    def shed(self, route: str) -> None:
        """Count a request refused for load (for the load shedding that refuses it)."""
        self.load_shed.labels(route).inc()

    def exposition(self, accept: str | None = None) -> tuple[bytes, str]:
        """The registry in the format the `Accept` header asks for, and its content type."""
        encoder, content_type = choose_encoder(accept or "")
        return encoder(self.registry), content_type


@contextmanager
def observing(metrics: Metrics | None, backend: str, criterion: str, route: str = "") -> Iterator[None]:
    """Count a backend failure, time-limit hit or load shed raised inside (and re-raise it)."""
    if metrics is None:
        yield
        return
    try:
        yield
    except Overloaded:
        metrics.shed(route)
        raise
    except (BackendError, TimeLimitError) as e:
        metrics.failure(e, backend, criterion)
        raise


class MetricsMiddleware:
    """ASGI middleware: request count and latency per route template, method and status. Outermost, so it
    sees every answer (413s of the body limit and error handlers' bodies included)."""

    def __init__(self, app, metrics: Metrics, routes: Iterable[str] = ()) -> None:
        self.app = app
        self.metrics = metrics
        routes = list(routes)
        self.exact = {r: r for r in routes if "{" not in r}
        self.templated = [(compile_path(r)[0], r) for r in routes if "{" in r]

    def route(self, path: str) -> str:
        """The route template of a request path (the label), or `unmatched`."""
        hit = self.exact.get(path)
        if hit is not None:
            return hit
        for regex, template in self.templated:
            if regex.match(path):
                return template
        return UNMATCHED

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        status = [500]

        async def send_wrapper(message):
            if message["type"] == "http.response.start":
                status[0] = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_wrapper)
        finally:
            labels = (self.route(scope.get("path", "")), scope.get("method", ""), str(status[0]))
            self.metrics.requests.labels(*labels).inc()
            self.metrics.latency.labels(*labels).observe(time.perf_counter() - start)
