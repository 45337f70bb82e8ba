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


def run(args) -> int:
    import uvicorn

    if args.workers < 1:
        raise ValueError("--workers must be >= 1")
    from .settings import Settings

    # the WebSocket layer refuses frames far over the stream's cap before buffering them; frames just over
    # it reach the application, which closes with 1009 and a reason
    ws_max_size = 2 * Settings().stream_max_frame_bytes + 1024
    uvicorn.run("api.app:app", host=args.host, port=args.port, workers=args.workers, log_level=args.log_level,
                ws_max_size=ws_max_size)
    return 0
