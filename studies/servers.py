"""Real uvicorn servers for the benchmarks: started as subprocesses on free 127.0.0.1 ports, stopped by their
PID (never by name).

`Server` is the one way the benchmarks start a server (`bench_http`, `bench_stream`, `bench_metrics`,
`bench_service`): `uvicorn api.app:app` with one worker (or `workers`), `--no-access-log`, warnings only,
the service's default settings plus the `PCW_*` given (the caller's own `PCW_*` variables are left out, so
that a run measures what it says), this checkout first on the import path, optionally under pyinstrument
(`profile_path`: its JSON report, written when the server is stopped with SIGINT). The server's stderr goes
to a temporary file (read back when it fails to start), never to a pipe that nobody drains.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Self

ROOT = Path(__file__).resolve().parents[1]
START_TIMEOUT = 90.0  # seconds for a server to answer /healthz


class ServerError(RuntimeError):
    """The server did not start, or answered a benchmark request with an error."""


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """A uvicorn server of api.app:app as a subprocess; `url`, `pid`, `cpu_seconds`; stopped by its PID on
    exit (SIGINT: uvicorn shuts down gracefully, pyinstrument writes its report)."""

    def __init__(self, env: dict | None = None, workers: int = 1, profile_path: str | None = None,
                 app: str = "api.app:app") -> None:
        self.app = app  # the ASGI application uvicorn serves (a benchmark's reference app: studies.naive_app)
        self.env = dict(env or {})
        self.workers = workers
        self.profile_path = profile_path
        self.proc: subprocess.Popen | None = None
        self.port = 0
        self.url = ""
        self._log: IO[bytes] | None = None

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    def _command(self, port: int) -> list[str]:
        cmd = [sys.executable]
        if self.profile_path:
            cmd += ["-m", "pyinstrument", "-r", "json", "-o", self.profile_path, "--interval", "0.0002",
                    "--use-timing-thread"]
        cmd += ["-m", "uvicorn", self.app, "--host", "127.0.0.1", "--port", str(port), "--workers",
                str(self.workers), "--log-level", "warning", "--no-access-log"]
        return cmd

    def _environment(self) -> dict:
        full = {k: v for k, v in os.environ.items() if not k.startswith("PCW_")}
        full.update(self.env)
        full["PYTHONUNBUFFERED"] = "1"
        full["PYTHONPATH"] = str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")  # this checkout's api
        return full

    def __enter__(self) -> Self:
        import httpx

        last = ""
        for _ in range(3):  # a probed port can be taken before the server binds it
            self.port = free_port()
            self.url = f"http://127.0.0.1:{self.port}"
            self._log = tempfile.TemporaryFile()
            self.proc = subprocess.Popen(self._command(self.port), cwd=ROOT, env=self._environment(),
                                         stdout=subprocess.DEVNULL, stderr=self._log)
            deadline = time.monotonic() + START_TIMEOUT
            while time.monotonic() < deadline and self.proc.poll() is None:
                try:
                    if httpx.get(self.url + "/healthz", timeout=2).status_code == 200:
                        return self
                except httpx.HTTPError:
                    pass
                time.sleep(0.1)
            last = (f"exited with code {self.proc.returncode}: {self.log_tail()}" if self.proc.poll() is not None
                    else f"did not answer /healthz within {START_TIMEOUT:.0f} s")
            self.__exit__()
        raise ServerError(f"uvicorn {last}")

    def log_tail(self, size: int = 500) -> str:
        if self._log is None or self._log.closed:
            return ""
        self._log.seek(0)
        return self._log.read().decode(errors="replace")[-size:]

    @property
    def cpu_seconds(self) -> float | None:
        """User + system CPU time of the server process (all its threads), from /proc."""
        try:
            fields = Path(f"/proc/{self.pid}/stat").read_text().rsplit(")", 1)[1].split()
            return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        except (OSError, ValueError, IndexError):
            return None

    def __exit__(self, *exc: object) -> bool:
        if self.proc is not None:
            stop(self.proc, signal.SIGINT)
        if self._log is not None:
            self._log.close()
        return False


def start(env: dict | None = None, workers: int = 1) -> tuple[subprocess.Popen, str]:
    """A uvicorn server of api.app:app with these PCW_* settings; returns (process, base URL)."""
    server = Server(env, workers)
    try:
        server.__enter__()
    except ServerError as e:
        raise RuntimeError(f"the server did not start: {e}") from None
    assert server.proc is not None
    return server.proc, server.url


def stop(proc: subprocess.Popen, sig: int = signal.SIGTERM) -> None:
    """Stop a server this process started, by its PID (SIGKILL after 20 s)."""
    if proc.poll() is None:
        os.kill(proc.pid, sig)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()


@contextmanager
def running(env: dict | None = None, workers: int = 1) -> Iterator[str]:
    with Server(env, workers) as server:
        yield server.url
