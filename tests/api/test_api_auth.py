"""Bearer token (PCW_TOKEN): every /v1 call without it is 401; /healthz and the docs stay open.
The auth server is started through the `pcw-allocator serve` command line (studies.cli)."""

from __future__ import annotations

import pytest
from apihelp import ROBOT, TOKEN

from studies.cli import build_parser

BODY = {"robot": ROBOT, "state": {"steering": [0.1, 0.2, 0.3, 0.4]}, "wrench": [20.0, -10.0, 3.0],
        "backend": "gpm"}
CALLS = [("POST", "/v1/allocate", BODY),
         ("POST", "/v1/allocate/batch", {"robot": ROBOT, "backend": "gpm",
                                         "items": [{"state": BODY["state"], "wrench": BODY["wrench"]}]}),
         ("GET", "/v1/backends", None), ("GET", "/v1/robots", None), ("GET", "/v1/robots/paper-4pcw", None)]
BAD_HEADERS = [{}, {"Authorization": "Bearer wrong"}, {"Authorization": f"Basic {TOKEN}"},
               {"Authorization": TOKEN}, {"Authorization": f"Bearer {TOKEN}x"}, {"Authorization": "Bearer"}]


@pytest.mark.parametrize("method,path,body", CALLS, ids=[c[1] for c in CALLS])
def test_v1_needs_the_token(auth_server, method, path, body):
    with auth_server.client() as c:
        for headers in BAD_HEADERS:
            r = c.request(method, path, json=body, headers=headers)
            assert r.status_code == 401, (headers, r.text)
            assert r.json()["error"] == "unauthorized"
            assert r.headers.get("www-authenticate") == "Bearer"
        r = c.request(method, path, json=body, headers={"Authorization": f"Bearer {TOKEN}"})
        assert r.status_code == 200, r.text


def test_invalid_input_without_token_is_still_401(auth_server):
    with auth_server.client() as c:
        assert c.post("/v1/allocate", json={"robot": 1}).status_code == 401
        assert c.get("/v1/robots/nope").status_code == 401


def test_open_endpoints(auth_server):
    with auth_server.client() as c:
        assert c.get("/healthz").status_code == 200
        assert c.get("/openapi.json").status_code == 200
        assert c.get("/docs").status_code == 200


def test_no_token_server_is_open(client):
    assert client.get("/v1/robots").status_code == 200


def test_serve_defaults():
    args = build_parser().parse_args(["serve"])
    assert (args.host, args.port, args.workers) == ("127.0.0.1", 8000, 1)
    args = build_parser().parse_args(["serve", "--host", "0.0.0.0", "--port", "9000", "--workers", "3"])
    assert (args.host, args.port, args.workers) == ("0.0.0.0", 9000, 3)
