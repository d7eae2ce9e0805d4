"""The machine's own ceiling for a two-process lockstep, measured in the same run as the rest.

Two Python processes pinned to one CPU trade a datagram the size of a sensor frame over loopback
UDP with blocking sockets, as the plant and the FC do in strict lockstep, but with no work in
between.  A 500 Hz lockstep exchanges one such round trip per 2 ms of simulated time, so with
zero compute it could run at ``ceiling_rtf = 2 ms / round trip``.  These VMs differ 2-4x in
speed; a real-time factor divided by this ceiling is what carries from one to the next.
"""
from __future__ import annotations

import os
import socket
import statistics
import subprocess
import sys
import time

FRAME_BYTES = 160  # a sensor frame's datagram (HIL_SENSOR + truth), as `bench` measures it
LOOP_PERIOD_US = 2000.0  # 500 Hz: one exchange per 2 ms of simulated time

_ECHO = r"""
import os, socket, sys
cpu = int(sys.argv[1])
if cpu >= 0:
    os.sched_setaffinity(0, {cpu})
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("127.0.0.1", 0))
print(s.getsockname()[1], flush=True)
while True:
    data, addr = s.recvfrom(4096)
    if len(data) == 1:
        break
    s.sendto(data, addr)
"""


def _one_cpu() -> int:
    """The CPU both ends are pinned to (the last one this process may use); -1: no pinning."""
    if not hasattr(os, "sched_getaffinity"):
        return -1
    return max(os.sched_getaffinity(0))


def same_core_round_trip_us(n: int = 20_000, size: int = FRAME_BYTES, batch: int = 200) -> float:
    """Median round trip (µs) of a ``size``-byte UDP datagram between this process and an echo
    process, both pinned to one CPU, blocking sockets; the median of per-batch means."""
    cpu = _one_cpu()
    child = subprocess.Popen([sys.executable, "-c", _ECHO, str(cpu)], stdout=subprocess.PIPE, text=True)
    before = os.sched_getaffinity(0) if cpu >= 0 else None
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        port = int(child.stdout.readline())
        if cpu >= 0:
            os.sched_setaffinity(0, {cpu})
        s.connect(("127.0.0.1", port))
        s.settimeout(5.0)
        payload = bytes(size)
        for _ in range(500):  # warm up both interpreters and the socket path
            s.send(payload)
            s.recv(4096)
        means = []
        for _ in range(max(1, n // batch)):
            t0 = time.perf_counter()
            for _ in range(batch):
                s.send(payload)
                s.recv(4096)
            means.append((time.perf_counter() - t0) / batch * 1e6)
        return statistics.median(means)
    finally:
        try:
            s.send(b"x")
        except OSError:
            pass
        s.close()
        try:
            child.wait(5)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
        if before is not None:
            os.sched_setaffinity(0, before)


def ceiling(round_trip_us: float) -> float:
    """The zero-compute real-time factor of a 500 Hz lockstep with that round trip."""
    return LOOP_PERIOD_US / round_trip_us


def add_ratios(out: dict, round_trip_us: float) -> None:
    """Put the ceiling and every real-time factor's share of it into the bench results."""
    c = ceiling(round_trip_us)
    out["same_core_round_trip_us"] = round_trip_us
    out["ceiling_rtf"] = c
    for key, name in (("lockstep_rtf", "lockstep_ceiling_frac"), ("pipelined_rtf", "pipelined_ceiling_frac"),
                      ("lockstep_rtf_recorder", "lockstep_recorder_ceiling_frac"),
                      ("pipelined_rtf_recorder", "pipelined_recorder_ceiling_frac"),
                      ("inproc_rtf_500hz", "inproc_ceiling_ratio")):
        if isinstance(out.get(key), (int, float)):
            out[name] = out[key] / c
