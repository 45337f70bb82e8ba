"""Settings come from PCW_* environment variables through one object (api.settings.Settings)."""

from __future__ import annotations

import warnings

import pytest
from apihelp import ROBOT
from pydantic import ValidationError

from api.settings import Settings


def test_from_environment(monkeypatch):
    monkeypatch.setenv("PCW_DEFAULT_BACKEND", "gpm")
    monkeypatch.setenv("PCW_DEFAULT_CRITERION", "min_norm")
    monkeypatch.setenv("PCW_TOKEN", "t")
    monkeypatch.setenv("PCW_MAX_BODY_BYTES", "1234")
    monkeypatch.setenv("PCW_MAX_BATCH", "7")
    monkeypatch.setenv("PCW_SOLVE_TIME_LIMIT", "0.5")
    s = Settings()
    assert (s.default_backend, s.default_criterion, s.token, s.max_body_bytes, s.max_batch, s.solve_time_limit) == \
        ("gpm", "min_norm", "t", 1234, 7, 0.5)


@pytest.mark.parametrize("var,value", [("PCW_DEFAULT_CRITERION", "cheapest"), ("PCW_MAX_BATCH", "0"),
                                       ("PCW_SOLVE_TIME_LIMIT", "-1"), ("PCW_MAX_BODY_BYTES", "lots")])
def test_bad_settings_refused(monkeypatch, var, value):
    monkeypatch.setenv(var, value)
    with pytest.raises(ValidationError):
        Settings()


def test_defaults_apply_to_requests():
    from api.app import create_app

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from fastapi.testclient import TestClient
    with TestClient(create_app(Settings(default_backend="gpm", default_criterion="min_norm"))) as c:
        res = c.post("/v1/allocate", json={"robot": ROBOT, "state": {"steering": [0, 0, 0, 0]},
                                           "wrench": [10.0, 0.0, 0.0]}).json()
        assert (res["backend"], res["criterion"]) == ("gpm", "min_norm")
        listing = c.get("/v1/backends").json()
        assert (listing["default_backend"], listing["default_criterion"]) == ("gpm", "min_norm")


def test_cpu_latency_from_environment_and_flag(monkeypatch, tmp_path):
    """PCW_CPU_LATENCY_US (or serve --cpu-latency-us, which wins) is held for the server's lifetime; unset,
    nothing is held."""
    import argparse
    import struct

    from api import server
    assert Settings().cpu_latency_us is None
    monkeypatch.setenv("PCW_CPU_LATENCY_US", "-1")
    with pytest.raises(ValidationError):
        Settings()
    monkeypatch.setenv("PCW_CPU_LATENCY_US", "20")
    assert Settings().cpu_latency_us == 20
    qos = tmp_path / "qos"
    qos.write_bytes(b"")
    seen = []
    monkeypatch.setattr("allocator.realtime.CPU_DMA_LATENCY", str(qos))

    def fake_uvicorn_run(*_, **__):
        seen.append(qos.read_bytes())

    monkeypatch.setattr("uvicorn.run", fake_uvicorn_run)
    parser = argparse.ArgumentParser()
    server.configure(parser)
    assert server.run(parser.parse_args([])) == 0  # from the environment
    assert server.run(parser.parse_args(["--cpu-latency-us", "7"])) == 0  # the flag wins
    monkeypatch.delenv("PCW_CPU_LATENCY_US")
    qos.write_bytes(b"")
    assert server.run(parser.parse_args([])) == 0  # unset: nothing written
    assert seen == [struct.pack("i", 20), struct.pack("i", 7), b""]
