"""uvicorn's WebSocket protocol (websockets' sans-I/O implementation) with a proper close for an oversized frame.

uvicorn refuses a frame over its `ws_max_size` by writing the close frame (1009) and closing the socket at once,
while the rest of the client's frame is still arriving. Closing a socket with unread data makes the kernel send
a reset instead of a FIN, and the reset discards, at the client, the close frame it had not read yet: the client
sees the connection dropped (1006), as measured with a 10 MB first frame against `pcw-allocator serve`. Here,
after the close frame, the server half-closes (FIN) and reads and discards what the client still sends, until
the client closes or DRAIN_TIMEOUT passes: the client reads the close frame and its reason. The discarded bytes
are never buffered, so the limit on memory stays `ws_max_size`.

`pcw-allocator serve` uses it (`api.server`); with uvicorn itself: `uvicorn api.app:app --ws
api.wsprotocol:DrainingWebSocketProtocol`.
"""

from __future__ import annotations

from uvicorn.protocols.websockets.websockets_sansio_impl import WebSocketsSansIOProtocol

DRAIN_TIMEOUT = 10.0  # s the rest of an oversized frame may take to arrive before the socket is closed anyway


class DrainingWebSocketProtocol(WebSocketsSansIOProtocol):
    """WebSocketsSansIOProtocol whose parser failures (a frame over ws_max_size) close the connection cleanly."""

    draining = False

    def data_received(self, data: bytes) -> None:
        if self.draining:  # after the close frame: the rest of the refused frame, and the client's close
            return
        super().data_received(data)

    def handle_parser_exception(self) -> None:
        assert self.conn.close_sent is not None
        self.queue.put_nowait({"type": "websocket.disconnect", "code": self.conn.close_sent.code,
                               "reason": self.conn.close_sent.reason})
        self.transport.write(b"".join(self.conn.data_to_send()))
        self.close_sent = True
        self.draining = True
        if self.transport.can_write_eof():
            self.transport.write_eof()
        self.close_timer = self.loop.call_later(DRAIN_TIMEOUT, self.transport.close)

    def eof_received(self) -> None:
        if self.draining:  # the client has closed too: now the socket closes without a reset
            self.transport.close()
