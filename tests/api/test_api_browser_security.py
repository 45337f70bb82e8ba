"""Browser-grade security of the service (issue 31): the Origin check of every request and WebSocket
handshake (cross-site WebSocket hijacking), the stream's token carried as a subprotocol, the CORS policy.
Real uvicorn servers, real WebSocket clients (websockets) sending the headers a browser would."""

from __future__ import annotations

import json

import httpx
import pytest
from apihelp import ROBOT, TOKEN
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from api.subprotocols import bearer_subprotocol

EVIL = "http://evil.example"
STEP = {"id": 1, "state": {"steering": [0.1, 0.2, 0.3, 0.4]}, "wrench": [20.0, -10.0, 3.0]}
BODY = {"robot": ROBOT, "state": STEP["state"], "wrench": STEP["wrench"], "backend": "clarabel"}


def ws_url(server) -> str:
    return server.url.replace("http://", "ws://") + "/v1/stream"


def one_step(ws) -> dict:
    ws.send(json.dumps({"robot": ROBOT, "backend": "clarabel"}))
    assert json.loads(ws.recv())["ready"] is True
    ws.send(json.dumps(STEP))
    return json.loads(ws.recv())


def refused(url: str, **kw) -> InvalidStatus:
    with pytest.raises(InvalidStatus) as e:
        with connect(url, open_timeout=20, **kw):
            pass
    return e.value


@pytest.mark.parametrize("origin", [EVIL, "null", "http://127.0.0.1.evil.example", "https://127.0.0.1"])
def test_a_hostile_origin_cannot_open_the_stream(server, origin):
    e = refused(ws_url(server), origin=origin)
    assert e.response.status_code == 403
    assert json.loads(e.response.body)["error"] == "forbidden_origin"


def test_same_origin_and_no_origin_open_the_stream(server):
    with connect(ws_url(server), origin=server.url, open_timeout=20) as ws:  # a page served by this server
        assert one_step(ws)["status"] == "optimal"
    with connect(ws_url(server), open_timeout=20) as ws:  # a controller (no Origin)
        assert one_step(ws)["status"] == "optimal"


def test_a_hostile_origin_cannot_post_and_gets_no_cors_headers(server):
    r = httpx.post(server.url + "/v1/allocate", json=BODY, headers={"Origin": EVIL}, timeout=30)
    assert r.status_code == 403 and r.json()["error"] == "forbidden_origin"
    assert "access-control-allow-origin" not in r.headers
    pre = httpx.options(server.url + "/v1/allocate", timeout=30, headers={
        "Origin": EVIL, "Access-Control-Request-Method": "POST", "Access-Control-Request-Headers": "content-type"})
    assert pre.status_code == 403 and "access-control-allow-origin" not in pre.headers
    same = httpx.post(server.url + "/v1/allocate", json=BODY, headers={"Origin": server.url}, timeout=30)
    assert same.status_code == 200 and "access-control-allow-origin" not in same.headers  # same origin: no CORS


@pytest.mark.slow  # a server of its own (PCW_ALLOWED_ORIGINS)
def test_the_allow_list_admits_its_origins_and_only_them(start_server):
    good = "http://good.example:8080"
    s = start_server({"PCW_ALLOWED_ORIGINS": f" {good}, https://other.example "})
    with connect(ws_url(s), origin=good, open_timeout=20) as ws:
        assert one_step(ws)["status"] == "optimal"
    assert refused(ws_url(s), origin=EVIL).response.status_code == 403
    pre = httpx.options(s.url + "/v1/allocate", timeout=30, headers={
        "Origin": good, "Access-Control-Request-Method": "POST",
        "Access-Control-Request-Headers": "authorization, content-type"})
    assert pre.status_code == 200 and pre.headers["access-control-allow-origin"] == good
    r = httpx.post(s.url + "/v1/allocate", json=BODY, headers={"Origin": good}, timeout=30)
    assert r.status_code == 200 and r.headers["access-control-allow-origin"] == good
    assert httpx.post(s.url + "/v1/allocate", json=BODY, headers={"Origin": EVIL}, timeout=30).status_code == 403


def test_the_token_as_a_subprotocol_opens_the_stream_and_is_not_echoed(auth_server):
    with connect(ws_url(auth_server), subprotocols=["pcw.v1", bearer_subprotocol(TOKEN)], origin=auth_server.url,
                 open_timeout=20) as ws:
        assert ws.subprotocol == "pcw.v1"
        assert TOKEN not in str(ws.response.headers) and bearer_subprotocol(TOKEN) not in str(ws.response.headers)
        assert one_step(ws)["status"] == "optimal"
    with connect(ws_url(auth_server), additional_headers={"Authorization": f"Bearer {TOKEN}"},
                 open_timeout=20) as ws:  # the header still works (no subprotocol offered: none chosen)
        assert ws.subprotocol is None
        assert one_step(ws)["status"] == "optimal"


@pytest.mark.parametrize("protocols", [["pcw.v1"], ["pcw.v1", bearer_subprotocol("wrong")],
                                       [bearer_subprotocol(TOKEN)],  # without pcw.v1 the server could only echo it
                                       ["pcw.v1", "pcw.bearer.!!!"], ["pcw.v1", bearer_subprotocol(TOKEN + "x")]])
def test_a_wrong_or_incomplete_subprotocol_token_is_refused(auth_server, protocols):
    e = refused(ws_url(auth_server), subprotocols=protocols)
    assert e.response.status_code == 401


def test_the_token_is_never_read_from_the_url(auth_server):
    for query in (f"?token={TOKEN}", f"?access_token={TOKEN}", f"?authorization=Bearer%20{TOKEN}"):
        assert refused(ws_url(auth_server) + query).response.status_code == 401
        r = httpx.get(auth_server.url + "/v1/robots" + query, timeout=30)
        assert r.status_code == 401


def test_the_origin_is_checked_before_the_token(auth_server):
    """A foreign page that somehow holds the token still cannot use the stream."""
    e = refused(ws_url(auth_server), origin=EVIL, subprotocols=["pcw.v1", bearer_subprotocol(TOKEN)])
    assert e.response.status_code == 403


def test_allowed_origins_setting_is_validated():
    from pydantic import ValidationError

    from api.settings import Settings

    with pytest.raises(ValidationError, match="not an origin"):
        Settings(allowed_origins="http://good.example/path")
    assert Settings(allowed_origins="HTTP://Good.Example:80,*").allowed_origin_set == {"http://good.example", "*"}
