"""Service settings: one object, read from environment variables (prefix PCW_), handed to the endpoints
through the `get_settings` dependency.

| variable | default | meaning |
|---|---|---|
| PCW_DEFAULT_BACKEND | osqp | backend used when a request names none |
| PCW_DEFAULT_CRITERION | energy | criterion used when a request names none |
| PCW_TOKEN | (unset) | when set, every /v1 call must send `Authorization: Bearer <token>` (else 401) |
| PCW_MAX_BODY_BYTES | 1000000 | larger request bodies get 413 |
| PCW_MAX_BATCH | 1000 | most items in one POST /v1/allocate/batch |
| PCW_SOLVE_TIME_LIMIT | 10.0 | seconds of solving one request may use (a batch: all its items together) |
| PCW_ALLOCATOR_CACHE | 64 | most built Allocators (robot, criterion, backend, options) kept between requests |
| PCW_SOLVE_THREADS | 2 | solve threads per backend |
| PCW_SOLVE_PROCESSES | cores | worker processes for the CPU-heavy solves (api/processes.py); 0: they run in threads |
| PCW_SOLVE_PROCESS_NICE | 10 | scheduling priority the solve processes lower themselves by (0-19) |
| PCW_MAX_QUEUED | 16 | requests that may wait for one backend's threads; more get 503 + Retry-After at once |
| PCW_BODY_TIMEOUT | 10 | seconds a request body may take to arrive (else 408) |
| PCW_DEADLINE_GRACE | 0.25 | seconds past the cap before a still-running solve is abandoned (503) |
| PCW_METRICS | 1 | serve Prometheus metrics at GET /metrics (behind the token when one is set); 0 turns them off |
| PCW_STREAM_MAX_FRAME_BYTES | 65536 | larger /v1/stream frames close the stream (1009) |
| PCW_STREAM_MAX_IN_FLIGHT | 32 | most steps of a /v1/stream connection received, unanswered (more: error frames) |
| PCW_ALLOWED_ORIGINS | (unset) | origins (scheme://host[:port], comma-separated) besides its own that may use it |
"""

from __future__ import annotations

import os

from fastapi import Request
from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Settings of the HTTP service."""

    model_config = SettingsConfigDict(env_prefix="PCW_", extra="ignore", frozen=True)

    default_backend: str = Field("osqp", description="backend used when a request names none")
    default_criterion: str = Field("energy", description="criterion used when a request names none")
    token: str | None = Field(None, description="bearer token every /v1 call must carry (unset: no auth)")
    max_body_bytes: int = Field(1_000_000, gt=0, description="largest accepted request body (bytes)")
    max_batch: int = Field(1000, gt=0, description="most items in one batch request")
    solve_time_limit: float = Field(10.0, gt=0, description="solve-time cap per request (s), passed to the "
                                    "backends as options.time_limit; a batch shares it across its items")
    allocator_cache: int = Field(64, gt=0, le=100_000, description="most built Allocators kept between "
                                 "requests (per worker process)")
    solve_threads: int = Field(2, gt=0, le=64, description="solve threads per backend (api/admission.py)")
    solve_processes: int = Field(default_factory=lambda: os.cpu_count() or 1, ge=0, le=256, description="worker "
                                 "processes for the CPU-heavy solves (a Python loop: gpm, newton, the SQP of the "
                                 "barrier criteria, cvxpy; api/processes.py), one solve each at a time; 0 runs "
                                 "them in the backends' threads. Default: the number of cores")
    solve_process_nice: int = Field(10, ge=0, le=19, description="how much the solve processes lower their "
                                    "scheduling priority (nice), so that the event loop and the fast solves "
                                    "get the CPU first")
    max_queued: int = Field(16, ge=0, le=10_000, description="requests that may wait for a backend's solve "
                            "threads; more are shed with 503 and Retry-After")
    body_timeout: float = Field(10.0, gt=0, description="seconds a request body may take to arrive (else 408)")
    deadline_grace: float = Field(0.25, ge=0, description="seconds past the solve-time cap before a running "
                                  "solve is abandoned (a backend that honours its time limit stops before)")
    metrics: bool = Field(True, description="measure the service and serve GET /metrics (Prometheus)")
    stream_max_frame_bytes: int = Field(65536, gt=0, le=16 * 1024 * 1024, description="largest /v1/stream "
                                        "frame (bytes); a larger one closes the stream with code 1009")
    cpu_latency_us: int | None = Field(None, ge=0, le=2_000_000_000, description="hold the CPU wake-up latency "
                                       "at this many microseconds while `pcw-allocator serve` runs (Linux PM "
                                       "QoS, /dev/cpu_dma_latency; allocator/realtime.py): idle cores then "
                                       "skip the deep sleep states that double a request's solve time after "
                                       "an idle gap, at a cost in power. Unset: the system's idle states")
    stream_max_in_flight: int = Field(32, gt=0, le=100_000, description="most steps of one /v1/stream "
                                      "connection received and not yet answered; a step beyond gets a "
                                      "too_many_in_flight error frame")

    allowed_origins: str = Field("", description="comma-separated origins (scheme://host[:port]) whose web "
                                 "pages may call /v1 and open /v1/stream, besides the server's own origin; '*' "
                                 "allows every origin (api/origin.py)")

    @property
    def allowed_origin_set(self) -> frozenset[str]:
        """PCW_ALLOWED_ORIGINS normalised (api.origin.normal_origin)."""
        from .origin import parse_allowed

        return parse_allowed(self.allowed_origins.split(","))

    @field_validator("allowed_origins")
    @classmethod
    def _origins(cls, v: str) -> str:
        from .origin import parse_allowed

        parse_allowed(v.split(","))  # a ValueError names the entry that is not an origin
        return v

    @field_validator("default_criterion")
    @classmethod
    def _known_criterion(cls, v: str) -> str:
        from allocator.criteria import CRITERIA

        if v not in CRITERIA:
            raise ValueError(f"unknown criterion {v!r}; criteria: {sorted(CRITERIA)}")
        return v

    @field_validator("token")
    @classmethod
    def _token(cls, v: str | None) -> str | None:
        if v and not (v.isascii() and v.isprintable()):
            # HTTP headers are Latin-1 on the wire, the token would be UTF-8: such a token could never match
            raise ValueError("PCW_TOKEN must be printable ASCII (a token with other characters could never "
                             "match an Authorization header)")
        return v or None  # PCW_TOKEN= (empty) means no token


async def get_settings(request: Request) -> Settings:
    """FastAPI dependency: the settings of the application serving this request (async: FastAPI would run a
    plain function in its thread pool)."""
    return request.app.state.settings
