"""Real uvicorn servers for the benchmarks: started as subprocesses on free 127.0.0.1 ports, stopped by their
PID (never by name)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start(env: dict | None = None, workers: int = 1) -> tuple[subprocess.Popen, str]:
    """A uvicorn server of api.app:app with these PCW_* settings; returns (process, base URL)."""
    import httpx

    full = {k: v for k, v in os.environ.items() if not k.startswith("PCW_")}
    full.update(env or {})
    full["PYTHONUNBUFFERED"] = "1"
    last = ""
    for _ in range(3):  # a probed port can be taken before the server binds it
        port = free_port()
        cmd = [sys.executable, "-m", "uvicorn", "api.app:app", "--host", "127.0.0.1", "--port", str(port),
               "--log-level", "warning", "--no-access-log"] + (["--workers", str(workers)] if workers > 1 else [])
        proc = subprocess.Popen(cmd, cwd=ROOT, env=full, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        url = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                if httpx.get(url + "/healthz", timeout=2).status_code == 200:
                    return proc, url
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        last = proc.stderr.read().decode(errors="replace") if proc.poll() is not None and proc.stderr else "timed out"
        stop(proc)
    raise RuntimeError(f"the server did not start: {last}")


def stop(proc: subprocess.Popen) -> None:
    """Stop a server this process started, by its PID."""
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()


@contextmanager
def running(env: dict | None = None, workers: int = 1) -> Iterator[str]:
    proc, url = start(env, workers)
    try:
        yield url
    finally:
        stop(proc)
