"""`pcw-allocator serve`: the HTTP service under uvicorn (binds 127.0.0.1 unless told otherwise).

Settings come from PCW_* environment variables (api/settings.py); every worker reads them.
"""

from __future__ import annotations


def configure(parser) -> None:
    parser.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    parser.add_argument("--workers", type=int, default=1,
                        help="uvicorn worker processes (default 1); the service is stateless, so any number")
    parser.add_argument("--log-level", default="info", choices=["critical", "error", "warning", "info", "debug"])
    parser.add_argument("--cpu-latency-us", type=int, metavar="US",
                        help="hold the CPU wake-up latency at US microseconds while serving (Linux PM QoS; "
                             "default: PCW_CPU_LATENCY_US, unset: leave the idle states alone)")


def run(args) -> int:
    import uvicorn

    if args.workers < 1:
        raise ValueError("--workers must be >= 1")
    from .settings import Settings

    # the WebSocket layer refuses frames far over the stream's cap before buffering them (with a close frame
    # that reaches the client: api.wsprotocol); frames just over it reach the application, which closes with
    # 1009 and a reason
    settings = Settings()
    ws_max_size = 2 * settings.stream_max_frame_bytes + 1024
    latency = settings.cpu_latency_us if args.cpu_latency_us is None else args.cpu_latency_us
    with _held_latency(latency):  # system-wide: it covers every worker process
        uvicorn.run("api.app:app", host=args.host, port=args.port, workers=args.workers, log_level=args.log_level,
                    ws_max_size=ws_max_size, ws="api.wsprotocol:DrainingWebSocketProtocol")
    return 0


def _held_latency(microseconds: int | None):
    """allocator.realtime.hold_cpu_latency(microseconds) for the server's lifetime, or nothing when unset."""
    import contextlib

    if microseconds is None:
        return contextlib.nullcontext()
    from allocator.realtime import hold_cpu_latency
    return hold_cpu_latency(microseconds)
