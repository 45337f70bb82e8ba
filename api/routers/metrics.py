"""GET /metrics: the service's Prometheus metrics in the text exposition format (api/metrics.py). Behind
the bearer token when PCW_TOKEN is set; absent when PCW_METRICS=0."""

from __future__ import annotations

from fastapi import APIRouter, Request, Response
from prometheus_client.exposition import CONTENT_TYPE_PLAIN_0_0_4

router = APIRouter(tags=["metrics"])


@router.get("/metrics", response_class=Response, summary="Prometheus metrics (text format)",
            responses={200: {"content": {CONTENT_TYPE_PLAIN_0_0_4: {}}, "description": "Prometheus text format"},
                       401: {"description": "missing or wrong bearer token (when the server sets PCW_TOKEN)"}})
async def metrics(request: Request) -> Response:
    """The text format Prometheus asks for in `Accept` (OpenMetrics or text 0.0.4 / 1.0.0; default 0.0.4)."""
    body, content_type = request.app.state.metrics.exposition(request.headers.get("accept"))
    return Response(body, headers={"Content-Type": content_type})
