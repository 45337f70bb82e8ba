"""api.client.StreamClient's connection (websockets' sans-I/O protocol read by the waiting thread, a
keepalive thread for idle times) on real uvicorn servers: what websockets' threaded client did and the
tests of test_api_stream.py do not reach (idle connections and the server's pings, a send while another
thread waits, the closing handshake, a server that goes away, timeouts, the opener without websockets').

Independent facts used: uvicorn's keepalive (it pings every --ws-ping-interval s and closes with 1011
when no pong comes within --ws-ping-timeout s), the open-stream gauge of /metrics, and wall-clock time.
"""

from __future__ import annotations

import threading
import time

import pytest
from apihelp import ROBOT

import api.client as client_module
from api.client import StreamClient, StreamClosed

STATE = {"steering": [0.1, 0.2, 0.3, 0.4], "joint_velocity": [1, 0, 1, 0, 1, 0, 1, 0]}
WRENCH = [20.0, -10.0, 3.0]
PING = 0.2  # s: the keepalive server's ping interval and pong timeout


@pytest.mark.parametrize("poll, stays_open", [(0.05, True), (60.0, False)])
def test_an_idle_stream_answers_the_servers_pings(start_server, monkeypatch, poll, stays_open):
    """Idle for many ping intervals, the stream stays open because the keepalive thread answers the pings;
    without it (a poll longer than the idle time) the server closes it (1011), as the second case shows."""
    srv = start_server({"UVICORN_WS_PING_INTERVAL": str(PING), "UVICORN_WS_PING_TIMEOUT": str(PING)})
    monkeypatch.setattr(client_module, "KEEPALIVE_POLL", poll)
    with StreamClient(srv.url, robot=ROBOT, backend="osqp") as s:
        assert "torques" in s.step(STATE, WRENCH)
        time.sleep(12 * PING)
        if stays_open:
            for _ in range(3):
                assert "torques" in s.step(STATE, WRENCH)
        else:
            with pytest.raises(StreamClosed) as err:
                s.step(STATE, WRENCH)
            assert err.value.code == 1011


def test_a_step_sent_while_another_thread_waits_for_an_answer(server):
    with StreamClient(server.url, robot=ROBOT, backend="osqp") as s:
        got: list = []
        reader = threading.Thread(target=lambda: got.extend(s.receive() for _ in range(3)))
        reader.start()
        time.sleep(0.2)  # the reader waits in the socket; the sends must not wait for it
        ids = [s.submit(STATE, WRENCH) for _ in range(3)]
        reader.join(30)
        assert not reader.is_alive() and [a["id"] for a in got] == ids


def _open_streams(server) -> float:
    import httpx
    text = httpx.get(server.url + "/metrics", timeout=30).text
    return float(next(line.split()[-1] for line in text.splitlines() if line.startswith("pcw_stream_connections ")))


def test_close_ends_the_connection_on_both_sides(server):
    before = _open_streams(server)
    s = StreamClient(server.url, robot=ROBOT, backend="osqp").open()
    assert _open_streams(server) == before + 1
    t0 = time.perf_counter()
    s.close()
    assert time.perf_counter() - t0 < 5  # the closing handshake, not its timeout
    deadline = time.monotonic() + 10
    while _open_streams(server) != before and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _open_streams(server) == before
    with pytest.raises(StreamClosed):
        s.step(STATE, WRENCH)  # not open any more
    s.close()  # twice: nothing happens


def test_a_server_that_goes_away_closes_the_stream(start_server):
    srv = start_server()
    with StreamClient(srv.url, robot=ROBOT, backend="osqp") as s:
        assert "torques" in s.step(STATE, WRENCH)
        srv.proc.terminate()  # uvicorn closes its streams (1012) as it shuts down
        srv.proc.wait(30)
        with pytest.raises(StreamClosed) as err:
            for _ in range(3):
                s.step(STATE, WRENCH)
        assert err.value.code in (1012, 1006, None)


def test_no_answer_within_the_timeout_raises_timeout_error(server):
    slow = {"backend": "gpm", "options": {"start": "all_ones", "tolerance": 1e-300, "max_iterations": 1_000_000,
                                          "time_limit": 1.0, "preconditioner": "none"}}
    with StreamClient(server.url, robot=ROBOT, **slow) as s:
        t0 = time.perf_counter()
        first = s.step(STATE, WRENCH)
        took = time.perf_counter() - t0  # tens of ms: plain steepest descent from all ones, until it stalls
        assert first["iterations"] > 100
        s.timeout = took / 20
        ids = [s.submit(STATE, [w + 1.0 for w in WRENCH]) for _ in range(3)]
        t0 = time.perf_counter()
        with pytest.raises(TimeoutError, match="no answer"):
            s.receive()
        assert time.perf_counter() - t0 < took / 2  # at the timeout, not when the answer came
        s.timeout = 60
        assert [s.receive()["id"] for _ in ids] == ids  # the answers, late: the stream goes on


def test_the_opener_without_websockets_reconnect(server, monkeypatch):
    """A websockets without `reconnect` (older versions): a plain TCP connection, the same stream."""
    monkeypatch.setattr(client_module, "_websockets_opener", None)
    opened = []
    plain = client_module._PlainOpener.open_socket
    monkeypatch.setattr(client_module._PlainOpener, "open_socket", lambda self, d: opened.append(1) or plain(self, d))
    with StreamClient(server.url, robot=ROBOT, backend="osqp") as s:
        assert "torques" in s.step(STATE, WRENCH)
    assert opened == [1]


def test_close_from_another_thread_ends_a_waiting_receive(server):
    s = StreamClient(server.url, robot=ROBOT, backend="osqp").open()
    got: list = []

    def wait():
        try:
            s.receive()
        except StreamClosed as e:
            got.append(e)

    reader = threading.Thread(target=wait)
    reader.start()
    time.sleep(0.2)  # the reader waits in the socket
    t0 = time.perf_counter()
    s.close()
    reader.join(30)
    assert time.perf_counter() - t0 < 5 and not reader.is_alive()
    assert len(got) == 1 and got[0].code == 1000


def test_a_process_with_many_open_descriptors(server):
    """The socket's number may be over 1024 (what select() can watch): the client waits on a selector."""
    import os
    import resource

    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    want = 1300
    if soft < want:
        if hard != resource.RLIM_INFINITY and hard < want:
            pytest.skip(f"at most {hard} open files here")
        resource.setrlimit(resource.RLIMIT_NOFILE, (want, hard))
    fds: list[int] = []
    try:
        while len(fds) < 1100:
            fds.extend(os.pipe())
        with StreamClient(server.url, robot=ROBOT, backend="osqp") as s:
            assert s._ws is not None and s._ws.sock.fileno() > 1024
            assert "torques" in s.step(STATE, WRENCH)
    finally:
        for fd in fds:
            os.close(fd)
        resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))
