"""WebSocket /v1/stream (docs/spec.md section 8): a control loop's allocations over one connection, in order.

Protocol (docs/api.md):

- The first message is a configuration, the fields of /v1/allocate other than the state, the wrench and
  the warm start (`api.models.StreamConfig`); it is answered with `{"ready": true, ...}`
  (`api.models.StreamReady`). `{"config": {...}}` later replaces it (a new Allocator: the warm start
  starts afresh).
- Each later message `{"id": k, "state": {...}, "wrench": [...]}` (`api.models.StreamStep`) is answered, in
  the order received, by `{"id": k, <the /v1/allocate response>}` (with `baselines`, the paper's Scheme 1
  and 2 at the step's state, when the configuration asks for them) or `{"id": k, "error": <error body of
  docs/spec.md section 6>}`; the stream goes on after an error frame.
- A frame that is not JSON, or not a JSON object, closes the stream with 1007; a configuration that cannot
  be used sends `{"error": <body>}` and closes with 1008; a frame over PCW_STREAM_MAX_FRAME_BYTES closes
  with 1009. Each close carries a reason.
- When PCW_TOKEN is set the handshake needs `Authorization: Bearer <token>`, or, from a browser (which
  cannot set that header on a WebSocket), the subprotocols `pcw.v1` and `pcw.bearer.<base64url(token)>`
  (api/subprotocols.py; the server answers `pcw.v1`, never the token); without either the handshake is
  refused with an HTTP 401 (a JSON error body), or, where the server cannot send one, closed with 1008
  before it is accepted. A token is never read from the URL. The handshake's Origin is checked before
  (api/origin.py).

Each connection owns one Allocator, built for it (not from the pool), so the warm start is carried from
step to step. Steps are solved one after the other in a worker thread (threads of their own,
api/workers.py, so that streams never take the threads that the HTTP endpoints' solves run in): a slow backend on one
connection stalls neither the event loop nor other connections. At most PCW_STREAM_MAX_IN_FLIGHT steps of
a connection are received and not yet answered; a step beyond that is answered (in its turn) by an error
frame of kind `too_many_in_flight`, without being solved. A client that keeps sending without reading
its answers is closed (1008) once 4 x PCW_STREAM_MAX_IN_FLIGHT frames wait to be answered.
"""

from __future__ import annotations

import asyncio
import json
import logging
import secrets
from collections import deque
from collections.abc import Mapping
from functools import partial
from typing import Any

from fastapi import APIRouter, WebSocket
from fastapi.responses import JSONResponse
from pydantic import ValidationError
from starlette.websockets import WebSocketDisconnect, WebSocketState

from allocator import Allocator

from .. import explain, service, subprotocols
from ..errors import InputError, ServiceError, error_body, validation_body
from ..models import StreamConfig, StreamReady, StreamStep, validate_json
from ..settings import Settings
from ..workers import Workers, run_in, start_in

log = logging.getLogger("api")

router = APIRouter(tags=["stream"])

# close codes (RFC 6455, section 7.4.1)
CLOSE_NORMAL = 1000
CLOSE_INVALID_DATA = 1007  # a frame that is not JSON / not a JSON object
CLOSE_POLICY = 1008  # a configuration error, an unauthorised handshake, a client that does not read
CLOSE_TOO_BIG = 1009  # a frame over PCW_STREAM_MAX_FRAME_BYTES
MAX_REASON_BYTES = 123  # a close frame's reason is at most 123 bytes of UTF-8
STREAM_THREADS = 32  # worker threads the streams share (their own: never the HTTP endpoints' pool)
UNREAD_FACTOR = 4  # frames waiting to be answered beyond which a client is taken not to read its answers


def _reason(text: str) -> str:
    raw = text.encode()
    if len(raw) <= MAX_REASON_BYTES:
        return text
    return raw[:MAX_REASON_BYTES - 3].decode(errors="ignore") + "..."


def _authorised(ws: WebSocket, settings: Settings) -> bool:
    """The handshake carries the token: `Authorization: Bearer <token>`, or (a browser, which cannot set
    that header on a WebSocket) the subprotocol `pcw.bearer.<base64url(token)>` offered beside `pcw.v1`."""
    if settings.token is None:
        return True
    scheme, _, credentials = ws.headers.get("authorization", "").partition(" ")
    if scheme.lower() == "bearer" and secrets.compare_digest(credentials.strip().encode(), settings.token.encode()):
        return True
    offered = subprotocols.offered(ws.scope)
    given = subprotocols.bearer_token(offered)
    return given is not None and subprotocols.PROTOCOL in offered and secrets.compare_digest(
        given, settings.token.encode())


def _threads(app) -> Workers:
    threads = getattr(app.state, "stream_threads", None)
    if threads is None:
        threads = app.state.stream_threads = Workers(STREAM_THREADS, "stream")
    return threads


class _Close(Exception):
    """Close the stream with this code and reason (after sending `frame`, if any)."""

    def __init__(self, code: int, reason: str, frame: dict | None = None) -> None:
        super().__init__(reason)
        self.code, self.reason, self.frame = code, reason, frame


def _frame_id(obj: dict) -> Any:
    k = obj.get("id")
    return k if isinstance(k, (int, str)) and not isinstance(k, bool) else None


def _error_frame(k: Any, body: dict) -> str:
    return json.dumps({"id": k, "error": body})


class Session:
    """One connection: a reader (frames in, checked, queued in order) and a worker (each queued frame
    handled and answered in turn, solves in a worker thread)."""

    def __init__(self, ws: WebSocket, settings: Settings) -> None:
        self.ws = ws
        self.settings = settings
        self.robots = ws.app.state.robots
        self.threads = _threads(ws.app)
        self.queue: deque[tuple[str, Any]] = deque()
        self.wake = asyncio.Event()
        self.idle = False  # the worker waits for a frame (nothing queued, nothing being handled)
        self.in_flight = 0  # steps received and not yet answered
        self.configured = False  # a configuration has been received (not necessarily applied yet)
        self.alloc: Allocator | None = None
        self.config: StreamConfig | None = None
        self.limits: tuple | None = None
        self.lock = asyncio.Lock()  # one send (or close) at a time
        self.closed = False

    # --- the connection ---------------------------------------------------------------------------------
    async def run(self) -> None:
        reader = asyncio.ensure_future(self._read())
        worker = asyncio.ensure_future(self._work())
        try:
            done, _ = await asyncio.wait({reader, worker}, return_when=asyncio.FIRST_COMPLETED)
            for task in done:
                exc = task.exception()
                if isinstance(exc, _Close):
                    await self._close(exc.code, exc.reason, exc.frame)
                elif exc is not None and not isinstance(exc, WebSocketDisconnect):
                    log.error("stream: unexpected error", exc_info=exc)
                    await self._close(1011, "internal error")
        finally:
            for task in (reader, worker):
                task.cancel()
            await asyncio.gather(reader, worker, return_exceptions=True)

    async def _send(self, text: str) -> None:
        async with self.lock:
            if not self.closed:
                await self.ws.send_text(text)

    async def _close(self, code: int, reason: str, frame: dict | None = None) -> None:
        async with self.lock:
            if self.closed or self.ws.application_state != WebSocketState.CONNECTED:
                return
            self.closed = True
            try:
                if frame is not None:
                    await self.ws.send_text(json.dumps(frame))
                await self.ws.close(code=code, reason=_reason(reason))
            except (WebSocketDisconnect, RuntimeError, OSError):
                pass  # the client went first

    # --- frames in ------------------------------------------------------------------------------------
    def _text(self, message: Mapping[str, Any]) -> str:
        """The frame's text (a binary frame's UTF-8), after the size check."""
        text = message.get("text")
        if text is None:
            data = message.get("bytes") or b""
            if len(data) > self.settings.stream_max_frame_bytes:
                raise self._too_big(len(data))
            try:
                text = data.decode("utf-8")
            except UnicodeDecodeError:
                raise _Close(CLOSE_INVALID_DATA, "frame is not UTF-8 JSON") from None
        elif len(text) * 4 > self.settings.stream_max_frame_bytes:  # only encode when it may be too big
            size = len(text.encode())
            if size > self.settings.stream_max_frame_bytes:
                raise self._too_big(size)
        return text

    @staticmethod
    def _loads(text: str) -> dict:
        try:
            obj = json.loads(text)
        except (ValueError, RecursionError) as e:
            raise _Close(CLOSE_INVALID_DATA, f"frame is not JSON: {e}") from None
        if not isinstance(obj, dict):
            raise _Close(CLOSE_INVALID_DATA, f"frame is not a JSON object (got {type(obj).__name__})")
        return obj

    def _too_big(self, size: int) -> _Close:
        return _Close(CLOSE_TOO_BIG, f"frame of {size} bytes, over {self.settings.stream_max_frame_bytes} "
                      f"(PCW_STREAM_MAX_FRAME_BYTES)")

    async def _read(self) -> None:
        cap = self.settings.stream_max_in_flight
        while True:
            message = await self.ws.receive()
            if message["type"] == "websocket.disconnect":
                return
            text = self._text(message)
            entry: tuple[str, Any]
            # a step (the common frame) is parsed and validated in one pass; any other frame, and a step
            # that does not validate, is read as before (json.loads), its step validated in its turn, which
            # gives the same step or its error frame (a configuration frame never validates as a step: it
            # has no `config` field)
            step = validate_json(StreamStep, text) if self.configured and self.in_flight < cap else None
            if step is not None:
                self.in_flight += 1
                if self.idle and not self.queue:
                    # nothing ahead of it and the worker waits: the solve starts now, from here, and its answer
                    # wakes the worker (when it is delivered), which sends it; waking the worker first would
                    # delay the solve by a task switch of the event loop (the solve thread waits for the GIL)
                    self.queue.append(("solving", start_in(self.threads, partial(self._solve, step), self.wake.set)))
                else:
                    self._queue(("step", step), cap)
                continue
            obj = self._loads(text)
            if not self.configured:
                self.configured = True
                entry = ("config", obj)
            elif "config" in obj:
                entry = ("config", obj["config"] if set(obj) == {"config"} else obj)
            elif self.in_flight >= cap:
                entry = ("reject", _frame_id(obj))
            else:
                self.in_flight += 1
                entry = ("step", obj)
            self._queue(entry, cap)

    def _queue(self, entry: tuple[str, Any], cap: int) -> None:
        if len(self.queue) >= UNREAD_FACTOR * cap:
            raise _Close(CLOSE_POLICY, f"more than {UNREAD_FACTOR * cap} frames wait to be answered: "
                         f"read the answers")
        self.queue.append(entry)
        self.wake.set()

    # --- frames handled, in order ---------------------------------------------------------------------
    async def _work(self) -> None:
        while True:
            while not self.queue:
                self.wake.clear()
                self.idle = True
                try:
                    await self.wake.wait()
                finally:
                    self.idle = False
            kind, obj = self.queue.popleft()
            if kind == "solving":  # a step whose solve the reader started (obj: its future, usually done)
                try:
                    text = await obj
                finally:
                    self.in_flight -= 1
                await self._send(text)
            elif kind == "config":
                await self._send(await self._configure(obj))
            elif kind == "reject":
                await self._send(_error_frame(obj, error_body(
                    "too_many_in_flight", f"more than {self.settings.stream_max_in_flight} steps in flight "
                    f"(PCW_STREAM_MAX_IN_FLIGHT): read the answers before sending more")))
            else:
                try:
                    text = await self._step(obj)
                finally:
                    self.in_flight -= 1
                await self._send(text)

    async def _configure(self, obj: Any) -> str:
        try:
            if not isinstance(obj, dict):
                raise InputError("config", f"must be an object, got {type(obj).__name__}")
            try:
                config = StreamConfig.model_validate(obj)
            except ValidationError as e:
                body = validation_body(e.errors())
                raise _Close(CLOSE_POLICY, "configuration: " + body["message"], {"error": body}) from None
            alloc = await run_in(self.threads, lambda: service.build_allocator(config, self.robots, self.settings))
        except ServiceError as e:
            raise _Close(CLOSE_POLICY, "configuration: " + e.message, {"error": e.body()}) from None
        self.alloc, self.config = alloc, config
        self.limits = service._limits(config)
        robot = config.robot if isinstance(config.robot, str) else (config.robot.name or "inline")
        return StreamReady(robot=robot, criterion=alloc.criterion, backend=alloc.backend, wheels=alloc.robot.n,
                           joints=alloc.robot.m, max_frame_bytes=self.settings.stream_max_frame_bytes,
                           max_in_flight=self.settings.stream_max_in_flight).model_dump_json()

    async def _step(self, obj: StreamStep | dict) -> str:
        if isinstance(obj, StreamStep):
            step = obj
        else:
            try:
                step = StreamStep.model_validate(obj)
            except ValidationError as e:
                return _error_frame(_frame_id(obj), validation_body(e.errors()))
        return await run_in(self.threads, lambda: self._solve(step))

    def _solve(self, step: StreamStep) -> str:
        """In a worker thread: the step through the connection's Allocator, as the answer's text."""
        if self.alloc is None:  # rebuilt after an unexpected error (never carried over a broken state)
            assert self.config is not None  # steps are queued behind the configuration
            self.alloc = service.build_allocator(self.config, self.robots, self.settings)
        try:
            response = service.step_one(self.alloc, step.state, step.wrench, self.limits, step.warm_start,
                                        self.settings)
            if self.config is not None and self.config.baselines:  # the paper's baselines beside it, if asked
                response["baselines"] = explain.schemes_at(self.alloc.robot, step.state, step.wrench, "state",
                                                           tuple(self.config.baselines))
        except ServiceError as e:
            return _error_frame(step.id, e.body())
        except Exception:  # a bug of ours: logged; the client gets an error frame that leaks nothing
            log.exception("stream: unexpected error in a step")
            self.alloc = None
            return _error_frame(step.id, error_body("internal_error", "internal error; please report it"))
        return service.dumps({"id": step.id, **response}).decode()


@router.websocket("/v1/stream")
async def stream(ws: WebSocket) -> None:
    settings: Settings = ws.app.state.settings
    if not _authorised(ws, settings):
        body = error_body("unauthorized", "missing or wrong bearer token (Authorization: Bearer <token> on "
                          "the handshake, or the subprotocols pcw.v1 and pcw.bearer.<base64url token>)")
        if "websocket.http.response" in ws.scope.get("extensions", {}):
            await ws.send_denial_response(JSONResponse(body, status_code=401,
                                                       headers={"WWW-Authenticate": "Bearer"}))
        else:
            await ws.close(code=CLOSE_POLICY, reason=_reason(body["message"]))
        return
    await ws.accept(subprotocol=subprotocols.chosen(subprotocols.offered(ws.scope)))
    metrics = getattr(ws.app.state, "metrics", None)
    if metrics is not None:
        metrics.streams.inc()
    try:
        await Session(ws, settings).run()
    finally:
        if metrics is not None:
            metrics.streams.dec()
