"""A small client of the WebSocket `/v1/stream` (docs/spec.md section 8), on the `websockets` library.

```python
from api.client import StreamClient

with StreamClient("http://127.0.0.1:8000", robot="paper-4pcw", backend="osqp") as s:
    r = s.step({"steering": [0.1, 0.2, 0.3, 0.4]}, [20.0, -10.0, 3.0])   # the /v1/allocate response
    r["torques"], r["status"], r["joint_saturation"]
    s.configure(robot="paper-4pcw", criterion="min_norm", backend="clarabel")  # a new Allocator
```

An error frame raises `StreamError` (its `body` is the error body of docs/spec.md section 6, `kind` its `error`);
a stream the server closed raises `StreamClosed` with the close `code` and `reason` (1007 malformed frame,
1008 configuration error or refused token, 1009 frame too big). `submit()` and `receive()` pipeline steps
(the server answers in order). The client imports nothing of the service or the library: a controller can
use it alone, with `websockets` installed. Frames are written and read by pydantic_core's JSON (Rust) when it
is installed, as it is with the service (a step's frame in a tenth of `json.dumps`' time, its answer in a
quarter of `json.loads`'), else by the standard library's `json`: the same values either way.

The connection is websockets' sans-I/O protocol on a blocking socket that the thread waiting for an answer
reads itself (`_Connection`), not websockets' threaded client, whose reader thread hands every message
over to the waiting thread: one thread wake-up less per answer, and less CPU taken from a server on the
same machine. It is opened as websockets' client opens one (its `connect` does the TCP, proxy and TLS
set-up and follows redirects); a thread of its own answers the server's keepalive pings while nobody reads
(it looks every few seconds), so an idle stream stays open as before.
"""

from __future__ import annotations

import json
import selectors
import socket
import threading
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any
from urllib.parse import urlsplit, urlunsplit

from websockets.client import ClientProtocol
from websockets.exceptions import ConnectionClosed, InvalidStatus, SecurityError
from websockets.frames import Frame, Opcode
from websockets.http11 import USER_AGENT, Response
from websockets.protocol import CLOSED, OPEN
from websockets.sync.utils import Deadline
from websockets.uri import WebSocketURI, parse_uri

_to_json: Any
_from_json: Any
try:  # pydantic_core (the service's own dependency): ~20 us less per step than the json module, both ways
    from pydantic_core import from_json as _from_json
    from pydantic_core import to_json as _to_json
except ImportError:  # pragma: no cover - a controller with websockets alone
    _to_json = _from_json = None

_websockets_opener: Any
try:  # websockets with `reconnect` (17.4 is pinned): its threaded client's opening (TCP, proxies, TLS, redirects)
    from websockets.sync.client import reconnect as _websockets_opener
except ImportError:  # pragma: no cover - older websockets: _PlainOpener
    _websockets_opener = None

__all__ = ["StreamClient", "StreamClosed", "StreamError", "stream_url"]

STREAM_PATH = "/v1/stream"
MAX_REDIRECTS = 10  # as websockets' client
CLOSE_TIMEOUT = 10.0  # s to wait for the server's end of the closing handshake (websockets' default)
KEEPALIVE_POLL = 5.0  # s between looks at an idle connection (the server pings every 20 s, waits 20 s)
RECV_BYTES = 65536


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


def _dumps(obj: Any) -> bytes | str:
    """A frame's JSON text, numpy arrays and scalars as lists and numbers (`_plain`): UTF-8 bytes from
    pydantic_core, which hands `_plain` only what it cannot write itself; json.dumps's str of `_plain(obj)`
    without it, or for what pydantic_core cannot write even so. NaN and infinities are written as json.dumps
    writes them (NaN, Infinity), for the server to refuse with the field's name as before."""
    if _to_json is not None:
        try:
            return _to_json(obj, inf_nan_mode="constants", fallback=_plain)
        except Exception:  # noqa: BLE001 - not pydantic_core's to write: json.dumps decides (or raises)
            pass
    return json.dumps(_plain(obj))


def _loads(text: str | bytes) -> Any:
    """A received frame's value (pydantic_core's parser when installed: the same values as json.loads)."""
    if _from_json is not None:
        try:
            return _from_json(text)
        except ValueError:  # not JSON: json.loads raises its own error (or, for what it reads, answers)
            pass
    return json.loads(text)


def _config(robot, criterion, backend, options, limits, **extra) -> dict:
    cfg: dict = {"robot": robot}
    for key, value in (("criterion", criterion), ("backend", backend), ("options", options),
                       ("limits", limits), *extra.items()):
        if value is not None:
            cfg[key] = value
    return cfg


_PLAIN_TYPES = frozenset({float, int, str, bool, type(None)})


def _plain(x):
    """numpy arrays and scalars as JSON lists and numbers."""
    kind = type(x)
    if kind in _PLAIN_TYPES:  # what a frame mostly holds, returned as it is (as below, faster)
        return x
    if kind is list and all(type(v) in _PLAIN_TYPES for v in x):
        return list(x)
    tolist = getattr(x, "tolist", None)
    if tolist is not None:
        return tolist()
    if isinstance(x, Mapping):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


class _PlainOpener:
    """What `_Connection` uses of websockets' opener, without proxies or redirects (for a websockets without
    `reconnect`): a TCP connection to the URI's host and port, TLS for wss with the default context."""

    def __init__(self, url: str, additional_headers: Mapping[str, str] | None) -> None:
        self.uri = url
        self.ws_uri: WebSocketURI = parse_uri(url)
        self.additional_headers = additional_headers

    def open_socket(self, deadline: Deadline) -> socket.socket:
        sock = socket.create_connection((self.ws_uri.host, self.ws_uri.port), timeout=deadline.timeout())
        sock.settimeout(None)
        return sock

    def enable_tls(self, sock: socket.socket, deadline: Deadline) -> socket.socket:
        import ssl

        sock.settimeout(deadline.timeout())
        sock = ssl.create_default_context().wrap_socket(sock, server_hostname=self.ws_uri.host)
        sock.settimeout(None)
        return sock

    def process_redirect(self, exc: Exception) -> Exception:
        return exc


def _opener(url: str, headers: Mapping[str, str] | None, timeout: float | None) -> Any:
    if _websockets_opener is None:
        return _PlainOpener(url, headers)
    return _websockets_opener(url, additional_headers=headers, open_timeout=timeout, compression=None,
                              max_size=None)


class _Connection:
    """A WebSocket client connection: websockets' `ClientProtocol` (sans-I/O) on a blocking socket.

    `recv` reads the socket in the calling thread (its timeout a selector's wait before each read: the socket
    itself stays blocking, so that a `send` from another thread meanwhile is a plain blocking write, as in
    websockets' client); `_lock` guards the protocol; `_reading` is held by whoever reads the socket: the
    caller of `recv`, or the keepalive thread, which looks every KEEPALIVE_POLL s whether data waits while
    nobody reads (the server's pings, which the protocol answers) and keeps what it reads for `recv`. Raises
    what websockets' threaded connection raises: ConnectionClosed once the connection is closed,
    TimeoutError, and on opening InvalidStatus (a refused handshake) or the socket's errors."""

    def __init__(self, url: str, headers: Mapping[str, str] | None, timeout: float | None) -> None:
        self._lock = threading.Lock()
        self._reading = threading.Lock()
        self._messages: deque[str | bytes] = deque()
        self._fragments: list[bytes] = []
        self._text = True
        self._stop = threading.Event()
        self._poller: selectors.BaseSelector | None = None
        self._open(url, headers, timeout)
        self._keeper = threading.Thread(target=self._keep_alive, name="stream-client-keepalive", daemon=True)
        self._keeper.start()

    # --- opening ------------------------------------------------------------------------------------
    def _open(self, url: str, headers: Mapping[str, str] | None, timeout: float | None) -> None:
        """TCP (and proxy), TLS, the opening handshake; redirects followed as websockets' client does."""
        opener = _opener(url, headers, timeout)
        deadline = Deadline(timeout)
        for _ in range(MAX_REDIRECTS):
            try:
                self._handshake(opener, deadline)
                return
            except Exception as exc:
                target = opener.process_redirect(exc)
                if isinstance(target, Exception):
                    if target is exc:
                        raise
                    raise target from exc
                opener.uri, opener.ws_uri = target, parse_uri(target)
        raise SecurityError(f"more than {MAX_REDIRECTS} redirects")

    def _handshake(self, opener: Any, deadline: Deadline) -> None:
        sock = opener.open_socket(deadline)  # blocking (no timeout), as websockets leaves it
        try:
            if sock.family in (socket.AF_INET, socket.AF_INET6):
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, True)
            if opener.ws_uri.secure:
                sock = opener.enable_tls(sock, deadline)
            self.sock = sock
            if self._poller is not None:  # a redirect's earlier socket
                self._poller.close()
                self._poller = None
            self.protocol = protocol = ClientProtocol(opener.ws_uri, max_size=None)
            request = protocol.connect()
            if opener.additional_headers is not None:
                request.headers.update(opener.additional_headers)
            request.headers.setdefault("User-Agent", USER_AGENT)
            with self._lock:
                protocol.send_request(request)
                self._flush()
            with self._reading:
                answered = False
                while not answered:
                    for event in self._read(deadline.timeout()):
                        if isinstance(event, Response):
                            answered = True
                            if protocol.handshake_exc is not None:
                                raise protocol.handshake_exc
                        else:
                            self._take(event)  # a frame that came with the response
                    if not answered and protocol.state is CLOSED:  # the connection ended first
                        raise protocol.handshake_exc or ConnectionError("connection closed during the handshake")
        except BaseException:
            self._close_socket(sock)
            raise

    # --- the socket ---------------------------------------------------------------------------------
    def _flush(self) -> None:
        """Write what the protocol has to send (holding _lock); b"" is the end of our side of the stream."""
        for data in self.protocol.data_to_send():
            if data:
                self.sock.sendall(data)
            else:
                try:
                    self.sock.shutdown(socket.SHUT_WR)
                except OSError:
                    pass

    def _readable(self, timeout: float | None) -> bool:
        if self.sock.fileno() < 0:  # closed (by another thread): its read ends the stream
            return True
        pending = getattr(self.sock, "pending", None)  # TLS: bytes decrypted already, not in the socket
        if pending is not None and pending():
            return True
        if self._poller is None:  # a selector (epoll), not select(): no limit on the descriptor's number
            self._poller = selectors.DefaultSelector()
            self._poller.register(self.sock, selectors.EVENT_READ)
        return bool(self._poller.select(timeout))

    def _read(self, timeout: float | None) -> list:
        """One read of the socket (waiting at most `timeout` s: TimeoutError) fed to the protocol; the
        events. The end of the stream, or a socket error, closes the protocol (state CLOSED)."""
        try:
            data = self.sock.recv(RECV_BYTES) if self._readable(timeout) else None
        except (OSError, ValueError):  # the socket or its selector closed (by close() in another thread)
            data = b""
        if data is None:
            raise TimeoutError("timed out")
        with self._lock:
            if data:
                self.protocol.receive_data(data)
            else:
                self.protocol.receive_eof()
            events = self.protocol.events_received()
            try:
                self._flush()  # pongs, the reply to a close frame
            except OSError:
                self.protocol.receive_eof()
            if self.protocol.state is CLOSED:  # nothing more to read or write (every reader checks the state)
                self._stop.set()
                self._close_socket(self.sock)
        return events

    def _close_socket(self, sock: socket.socket) -> None:
        try:
            if self._poller is not None:
                self._poller.close()
                self._poller = None
            sock.close()
        except (OSError, KeyError, ValueError):
            pass

    def _take(self, event: Any) -> None:
        """A frame received (holding _reading): a whole message joins the queue (the protocol answers pings)."""
        if not isinstance(event, Frame) or event.opcode not in (Opcode.TEXT, Opcode.BINARY, Opcode.CONT):
            return
        if event.opcode is not Opcode.CONT:
            self._text = event.opcode is Opcode.TEXT
            self._fragments = []
        self._fragments.append(bytes(event.data))
        if not event.fin:
            return
        data = b"".join(self._fragments)
        self._fragments = []
        if not self._text:
            self._messages.append(data)
            return
        try:
            self._messages.append(data.decode())
        except UnicodeDecodeError:
            with self._lock:
                self.protocol.fail(1007, "invalid UTF-8")  # as websockets' connection does
                self._flush()

    # --- messages -----------------------------------------------------------------------------------
    def send(self, text: str | bytes) -> None:
        """A text message (str, or its UTF-8 bytes)."""
        with self._lock:
            if self.protocol.state is OPEN:
                self.protocol.send_text(text if isinstance(text, bytes) else text.encode())
                try:
                    self._flush()
                    return
                except OSError:
                    self.protocol.receive_eof()
        self._wait_closed()
        raise self.protocol.close_exc

    def recv(self, timeout: float | None = None) -> str | bytes:
        """The next message (text as str); TimeoutError when none arrives within `timeout` s."""
        deadline = Deadline(timeout)
        with self._reading:
            while not self._messages:
                if self.protocol.state is CLOSED:
                    raise self.protocol.close_exc
                for event in self._read(deadline.timeout()):
                    self._take(event)
            return self._messages.popleft()

    # --- closing ------------------------------------------------------------------------------------
    def _wait_closed(self, timeout: float = CLOSE_TIMEOUT) -> None:
        """Read (keeping nothing new) until the protocol is closed, at most `timeout` s; close the socket."""
        deadline = Deadline(timeout)
        if self._reading.acquire(timeout=timeout):  # another thread may be reading
            try:
                while self.protocol.state is not CLOSED:
                    self._read(deadline.timeout())
            except TimeoutError:
                pass
            finally:
                self._reading.release()
        self._stop.set()
        with self._lock:
            self._close_socket(self.sock)
            self.protocol.receive_eof()

    def close(self) -> None:
        """The closing handshake (code 1000), waited for at most CLOSE_TIMEOUT s; then the socket is closed."""
        with self._lock:
            if self.protocol.state is OPEN:
                self.protocol.send_close(1000)
                try:
                    self._flush()
                except OSError:
                    self.protocol.receive_eof()
        self._wait_closed()

    def _keep_alive(self) -> None:
        while not self._stop.wait(KEEPALIVE_POLL):
            if not self._reading.acquire(blocking=False):
                continue  # someone reads: pings are answered
            try:
                while self.protocol.state is not CLOSED and self._readable(0.0):
                    for event in self._read(0.0):
                        self._take(event)
                if self.protocol.state is CLOSED:
                    return
            except (OSError, ValueError, TimeoutError):  # the socket was closed meanwhile
                return
            finally:
                self._reading.release()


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
        self._ws: _Connection | None = None
        self._next_id = 0
        self._pending: list[Any] = []  # ids submitted and not yet received, in order

    # --- connection ---------------------------------------------------------------------------------
    def open(self) -> StreamClient:
        headers = {"Authorization": f"Bearer {self.token}"} if self.token is not None else None
        try:
            self._ws = _Connection(self.url, headers, self.timeout)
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
            self._ws.send(_dumps(obj))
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
        return _loads(text)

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
        frame = {"id": id, "state": state, "wrench": wrench}  # numpy values written as lists by _dumps
        if warm_start is not None:
            frame["warm_start"] = warm_start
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
