"""Fixtures of the HTTP tests: real uvicorn processes on free loopback ports, started once per session.

- `server`: `python -m uvicorn api.app:app` with default settings (no token).
- `auth_server`: `python -m studies.cli serve` (the `pcw-allocator serve` path) with PCW_TOKEN set and
  small body and batch limits.
- `stream_server`: `python -m uvicorn api.app:app` with small /v1/stream caps (frame size, steps in flight).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest
from apihelp import AUTH_MAX_BATCH, AUTH_MAX_BODY, STREAM_MAX_FRAME, STREAM_MAX_IN_FLIGHT, TOKEN

from allocator import load_robot

REPO = Path(__file__).resolve().parents[2]


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Server:
    url: str
    proc: subprocess.Popen
    log: Path

    def client(self, **kw) -> httpx.Client:
        return httpx.Client(base_url=self.url, timeout=120.0, **kw)

    def log_text(self) -> str:
        return self.log.read_text(errors="replace") if self.log.exists() else ""


def _start(command, env_extra: dict, tag: str) -> Server:
    env = {k: v for k, v in os.environ.items() if not k.startswith("PCW_")}
    env.update(env_extra)
    env["PYTHONUNBUFFERED"] = "1"
    last = ""
    for _ in range(3):  # a free port can be taken between probing and binding: retry on another
        port = _free_port()
        log = Path(tempfile.mkstemp(prefix=f"pcw-api-{tag}-", suffix=".log")[1])
        with log.open("wb") as fh:
            proc = subprocess.Popen([*command, "--host", "127.0.0.1", "--port", str(port)], cwd=REPO, env=env,
                                    stdout=fh, stderr=subprocess.STDOUT)
        url = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                if httpx.get(url + "/healthz", timeout=2).status_code == 200:
                    return Server(url, proc, log)
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        last = log.read_text(errors="replace")
        _stop(proc)
    raise RuntimeError(f"server {tag} did not start:\n{last}")


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.fixture(scope="session")
def server():
    s = _start([sys.executable, "-m", "uvicorn", "api.app:app", "--log-level", "warning"], {}, "default")
    yield s
    _stop(s.proc)
    assert "Traceback" not in s.log_text(), s.log_text()[-5000:]


@pytest.fixture(scope="session")
def auth_server():
    env = {"PCW_TOKEN": TOKEN, "PCW_MAX_BODY_BYTES": str(AUTH_MAX_BODY), "PCW_MAX_BATCH": str(AUTH_MAX_BATCH)}
    s = _start([sys.executable, "-m", "studies.cli", "serve", "--log-level", "warning"], env, "auth")
    yield s
    _stop(s.proc)


@pytest.fixture
def start_server():
    """start_server(env, workers=1) -> Server: a dedicated uvicorn server, stopped after the test."""
    started: list[Server] = []

    def start(env: dict | None = None, workers: int = 1) -> Server:
        cmd = [sys.executable, "-m", "uvicorn", "api.app:app", "--log-level", "warning"]
        if workers > 1:
            cmd += ["--workers", str(workers)]
        s = _start(cmd, env or {}, "dedicated")
        started.append(s)
        return s

    yield start
    for s in started:
        _stop(s.proc)


@pytest.fixture(scope="session")
def stream_server():
    env = {"PCW_STREAM_MAX_FRAME_BYTES": str(STREAM_MAX_FRAME), "PCW_STREAM_MAX_IN_FLIGHT": str(STREAM_MAX_IN_FLIGHT)}
    s = _start([sys.executable, "-m", "uvicorn", "api.app:app", "--log-level", "warning"], env, "stream")
    yield s
    _stop(s.proc)
    assert "Traceback" not in s.log_text(), s.log_text()[-5000:]


@pytest.fixture(scope="session")
def client(server):
    with server.client() as c:
        yield c


@pytest.fixture(scope="session")
def robot():
    """The preset, built once in the test process (its solver caches reused, as the server does)."""
    return load_robot("paper-4pcw")


@pytest.fixture
def fake_backend_client(monkeypatch):
    """A factory of in-process clients (FastAPI's TestClient) of an app whose registry also knows the
    misbehaving backends of fakebackends.py as `fake:<kind>` (the real registry has none):
    `with fake_backend_client(solve_time_limit=0.5) as c: c.post(...)`; keyword arguments are Settings."""
    import contextlib
    import warnings

    from allocator import interface
    from allocator.backends import ALL_CRITERIA, BackendSpec, backend_spec
    from api.app import create_app
    from api.settings import Settings

    def spec(name):
        if isinstance(name, str) and name.startswith("fake:"):
            return BackendSpec(name, "fakebackends", "create", ALL_CRITERIA, True, ("numpy",), "test double")
        return backend_spec(name)

    monkeypatch.setattr(interface, "backend_spec", spec)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from fastapi.testclient import TestClient

    @contextlib.contextmanager
    def client(**settings):
        with TestClient(create_app(Settings(**settings)), raise_server_exceptions=False) as c:
            yield c

    return client
