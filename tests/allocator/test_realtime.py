"""allocator.realtime.hold_cpu_latency: the PM QoS request is written while the block runs and withdrawn
(the file closed) after it; a system that refuses it runs the block anyway and says so."""

from __future__ import annotations

import logging
import os
import struct

import pytest

from allocator.realtime import CPU_DMA_LATENCY, hold_cpu_latency


def _open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def test_writes_the_request_and_closes_the_file(tmp_path):
    path = tmp_path / "qos"
    path.write_bytes(b"")
    before = _open_fds()
    with hold_cpu_latency(25, path=str(path)) as held:
        assert held is True
        assert path.read_bytes() == struct.pack("i", 25)  # the kernel's format: one native int32, in us
        assert _open_fds() == before + 1  # held open: the request lasts as long as the file
    assert _open_fds() == before  # closed: the kernel drops the request


def test_closes_the_file_when_the_block_raises(tmp_path):
    path = tmp_path / "qos"
    path.write_bytes(b"")
    before = _open_fds()
    with pytest.raises(RuntimeError, match="inside"), hold_cpu_latency(0, path=str(path)):
        raise RuntimeError("inside")
    assert _open_fds() == before


def test_refused_request_runs_the_block_and_warns(tmp_path, caplog):
    ran = []
    with caplog.at_level(logging.WARNING, logger="pcw_allocator.realtime"):
        with hold_cpu_latency(0, path=str(tmp_path / "missing" / "qos")) as held:
            ran.append(held)
    assert ran == [False]
    assert "cannot hold the CPU latency at 0 us" in caplog.text


@pytest.mark.parametrize("bad", [-1, 2_000_000_001, 1.5, True, "0"])
def test_rejects_values_the_kernel_cannot_take(bad):
    with pytest.raises(ValueError, match="microseconds"), hold_cpu_latency(bad):
        pass


@pytest.mark.skipif(not (os.path.exists(CPU_DMA_LATENCY) and os.access(CPU_DMA_LATENCY, os.R_OK | os.W_OK)),
                    reason="no writable /dev/cpu_dma_latency here")
def test_the_kernel_takes_the_request():
    """On Linux the file reads back the aggregate request (the smallest held): ours while held."""
    with hold_cpu_latency(0) as held:
        assert held
        with open(CPU_DMA_LATENCY, "rb") as f:
            assert struct.unpack("i", f.read(4))[0] == 0
