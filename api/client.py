"""A small client of the WebSocket `/v1/stream` (SPEC section 8), on the `websockets` library (sync API).

```python
from api.client import StreamClient

with StreamClient("http://127.0.0.1:8000", robot="paper-4pcw", backend="osqp") as s:
    r = s.step({"steering": [0.1, 0.2, 0.3, 0.4]}, [20.0, -10.0, 3.0])   # the /v1/allocate response
    r["torques"], r["status"], r["joint_saturation"]
    s.configure(robot="paper-4pcw", criterion="min_norm", backend="clarabel")  # a new Allocator
```

An error frame raises `StreamError` (its `body` is the error body of SPEC section 6, `kind` its `error`);
a stream the server closed raises `StreamClosed` with the close `code` and `reason` (1007 malformed frame,
1008 configuration error or refused token, 1009 frame too big). `submit()` and `receive()` pipeline steps
(the server answers in order). The client imports nothing of the service or the library: a controller can
use it alone, with `websockets` installed.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any
from urllib.parse import urlsplit, urlunsplit

from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import ClientConnection, connect

__all__ = ["StreamClient", "StreamClosed", "StreamError", "stream_url"]

STREAM_PATH = "/v1/stream"


class StreamError(Exception):
    """The server answered a frame with an error (an error frame, or a configuration it refused)."""

    def __init__(self, body: Mapping, id: Any = None) -> None:
        self.body = dict(body)
        self.kind = self.body.get("error")
        self.field = self.body.get("field")
        self.id = id
        super().__init__(f"{self.kind}: {self.body.get('message')}" + ("" if id is None else f" (step {id!r})"))


class StreamClosed(StreamError):
    """The stream is closed (by the server, with `code` and `reason`; or the handshake was refused, with
    the HTTP `status`)."""

    def __init__(self, code: int | None, reason: str, body: Mapping | None = None, status: int | None = None) -> None:
        self.code, self.reason, self.status = code, reason, status
        body = dict(body or {"error": "closed", "message": reason or f"stream closed ({code})"})
        super().__init__(body)
        self.args = (f"stream closed ({'HTTP ' + str(status) if status else code}): {reason or body.get('message')}",)


def stream_url(url: str) -> str:
    """http(s)://host:port[/] -> ws(s)://host:port/v1/stream; ws(s) URLs with a path are kept as given."""
    parts = urlsplit(url)
    scheme = {"http": "ws", "https": "wss"}.get(parts.scheme, parts.scheme)
    if scheme not in ("ws", "wss"):
        raise ValueError(f"not an http(s) or ws(s) URL: {url!r}")
    if parts.query or "token" in parts.path:
        raise ValueError("tokens never travel in URLs: pass token= (sent as Authorization: Bearer)")
    path = parts.path if parts.path not in ("", "/") else STREAM_PATH
    return urlunsplit((scheme, parts.netloc, path, "", ""))


def _config(robot, criterion, backend, options, limits, **extra) -> dict:
    cfg: dict = {"robot": robot}
    for key, value in (("criterion", criterion), ("backend", backend), ("options", options),
                       ("limits", limits), *extra.items()):
        if value is not None:
            cfg[key] = value
    return cfg


def _plain(x):
    """numpy arrays and scalars as JSON lists and numbers."""
    tolist = getattr(x, "tolist", None)
    if tolist is not None:
        return tolist()
    if isinstance(x, Mapping):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


class StreamClient:
    """One /v1/stream connection: configured on entry, stepped, closed on exit.

    url: the server (`http://127.0.0.1:8000`) or the stream's `ws://` URL. robot: a preset name or an inline
    robot object; criterion, backend, options (a dict), limits ({"lower": [...], "upper": [...]}): as in a
    /v1/allocate request (None: the server's default). token: sent as `Authorization: Bearer` when given.
    timeout: seconds to wait for each answer.
    """

    def __init__(self, url: str, robot: str | Mapping = "paper-4pcw", criterion: str | None = None,
                 backend: str | None = None, options: Mapping | None = None, limits: Mapping | None = None,
                 token: str | None = None, timeout: float = 60.0, **extra: Any) -> None:
        self.url = stream_url(url)
        self.config = _config(robot, criterion, backend, options, limits, **extra)
        self.token = token
        self.timeout = timeout
        self.ready: dict | None = None
        self._ws: ClientConnection | None = None
        self._next_id = 0
        self._pending: list[Any] = []  # ids submitted and not yet received, in order

    # --- connection ---------------------------------------------------------------------------------
    def open(self) -> StreamClient:
        headers = {"Authorization": f"Bearer {self.token}"} if self.token is not None else None
        try:
            # entered as a context manager (websockets >= 17.1 wants it; earlier ones return themselves)
            self._ws = connect(self.url, additional_headers=headers, open_timeout=self.timeout,
                               max_size=None, compression=None).__enter__()
        except InvalidStatus as e:
            status = e.response.status_code
            try:
                body = json.loads(e.response.body or b"{}") or None
            except ValueError:
                body = None
            raise StreamClosed(None, f"handshake refused: HTTP {status}", body, status=status) from None
        self._send(self.config)
        self.ready = self._expect_ready(self.config)
        return self

    def close(self) -> None:
        if self._ws is not None:
            self._ws.close()
            self._ws = None

    def __enter__(self) -> StreamClient:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    # --- messages -----------------------------------------------------------------------------------
    def _send(self, obj: Mapping) -> None:
        if self._ws is None:
            raise StreamClosed(None, "the stream is not open")
        try:
            self._ws.send(json.dumps(obj))
        except ConnectionClosed as e:
            raise self._closed(e) from None

    def _recv(self) -> dict:
        if self._ws is None:
            raise StreamClosed(None, "the stream is not open")
        try:
            text = self._ws.recv(timeout=self.timeout)
        except ConnectionClosed as e:
            raise self._closed(e) from None
        except TimeoutError:
            raise TimeoutError(f"no answer from {self.url} within {self.timeout} s") from None
        return json.loads(text)

    def _closed(self, e: ConnectionClosed) -> StreamClosed:
        rcvd = e.rcvd
        self._ws = None
        return StreamClosed(rcvd.code if rcvd else None, rcvd.reason if rcvd else "connection lost")

    def _expect_ready(self, config: Mapping) -> dict:
        answer = self._recv()
        if answer.get("ready") is True:
            return answer
        # a refused configuration: an error frame, then the close (1008)
        error = answer.get("error", answer)
        code, reason = None, ""
        try:
            if self._ws is not None:
                self._ws.recv(timeout=self.timeout)
        except ConnectionClosed as e:
            code, reason = (e.rcvd.code, e.rcvd.reason) if e.rcvd else (None, "")
        except TimeoutError:
            pass
        self._ws = None
        raise StreamClosed(code, reason or str(error.get("message")), error)

    def configure(self, robot: str | Mapping | None = None, criterion: str | None = None,
                  backend: str | None = None, options: Mapping | None = None, limits: Mapping | None = None,
                  **extra: Any) -> dict:
        """Replace the configuration (every field given anew; None: the server's default); returns the
        server's `ready` answer. Receive the answers of the steps submitted before first. A configuration
        the server refuses closes the stream (StreamClosed, code 1008)."""
        if self._pending:
            raise RuntimeError(f"{len(self._pending)} submitted steps not received yet: receive() them first")
        config = _config(robot if robot is not None else self.config["robot"], criterion, backend, options,
                         limits, **extra)
        self._send({"config": config})
        self.config = config
        self.ready = self._expect_ready(config)
        return self.ready

    def submit(self, state: Mapping, wrench: Sequence[float], *, warm_start: Sequence[float] | None = None,
               id: Any = None) -> Any:
        """Send a step without waiting for its answer; returns its id (answers come back in order)."""
        if id is None:
            id = self._next_id
            self._next_id += 1
        frame = {"id": id, "state": _plain(state), "wrench": _plain(wrench)}
        if warm_start is not None:
            frame["warm_start"] = _plain(warm_start)
        self._send(frame)
        self._pending.append(id)
        return id

    def receive(self, raise_errors: bool = True) -> dict:
        """The answer to the oldest step submitted (raises StreamError on an error frame)."""
        answer = self._recv()
        expected = self._pending.pop(0) if self._pending else None
        if answer.get("id") != expected and answer.get("id") is not None:
            raise RuntimeError(f"answer to step {answer.get('id')!r} while waiting for {expected!r}")
        if raise_errors and "error" in answer:
            raise StreamError(answer["error"], id=answer.get("id", expected))
        return answer

    def step(self, state: Mapping, wrench: Sequence[float], *, warm_start: Sequence[float] | None = None) -> dict:
        """One step: the /v1/allocate response of the connection's Allocator (warm-started from the previous
        step), with the step's `id`. Raises StreamError on an error frame (the stream goes on)."""
        if self._pending:
            raise RuntimeError(f"{len(self._pending)} submitted steps not received yet: receive() them first")
        self.submit(state, wrench, warm_start=warm_start)
        return self.receive()
