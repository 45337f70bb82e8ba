"""Control-loop runtime aid: hold the CPU's wake-up latency down while a loop (or the service) runs.

Between two control ticks an idle CPU enters a sleep state; on a virtual machine (haltpoll / HLT) or a laptop
with deep C-states the next step then runs on a cold core. Measured on the 2-core VM of docs/benchmarks.md
(osqp, energy, paper trajectory): 0.22 ms per step back to back, 0.44 ms after a 1 ms sleep (a 1 kHz loop's
gap), 0.25 ms after the same sleep with the latency held at 0. Linux's PM QoS interface does what real-time
guides (PREEMPT_RT, ros2_control) prescribe: while `/dev/cpu_dma_latency` is held open with a value of N us,
the idle governor picks no state that takes longer than N us to leave. It is system-wide and ends when the
file is closed; writing it needs root (or the file's group).

    with hold_cpu_latency(0) as held:   # held: True when the kernel took the request
        while running:
            result = alloc.step(...)
"""

from __future__ import annotations

import logging
import os
import struct
from collections.abc import Iterator
from contextlib import contextmanager

log = logging.getLogger("pcw_allocator.realtime")

CPU_DMA_LATENCY = "/dev/cpu_dma_latency"  # Linux PM QoS: the CPU wake-up latency bound, int32 us
MAX_LATENCY_US = 2_000_000_000  # the kernel's range is a signed 32-bit count of microseconds


@contextmanager
def hold_cpu_latency(microseconds: int = 0, path: str | None = None) -> Iterator[bool]:
    """Hold the CPU wake-up latency at `microseconds` (0: no sleep state deeper than polling) for the block.

    Yields True when the request is held, False when this system does not allow it (no such file, not
    permitted): the block runs either way, and a warning says why. Costs power while held (idle cores poll).
    path: the PM QoS file (default CPU_DMA_LATENCY)."""
    path = CPU_DMA_LATENCY if path is None else path
    if isinstance(microseconds, bool) or not isinstance(microseconds, int) or not 0 <= microseconds <= MAX_LATENCY_US:
        raise ValueError(f"microseconds must be an integer from 0 to {MAX_LATENCY_US}, got {microseconds!r}")
    fd = None
    try:
        fd = os.open(path, os.O_WRONLY)
        os.write(fd, struct.pack("i", microseconds))
    except OSError as exc:
        if fd is not None:
            os.close(fd)
        log.warning("cannot hold the CPU latency at %d us (%s: %s); idle cores keep their sleep states",
                    microseconds, path, exc.strerror or exc)
        yield False
        return
    try:
        yield True
    finally:
        os.close(fd)  # the kernel drops the request with the file
