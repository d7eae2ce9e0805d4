"""Telemetry coalescing (``fc_firmware.mavlink.link``: lockstep faster than real time): the
streams of successive ticks travel in one datagram until it is COALESCE_S of wall time old or
COALESCE_BYTES long, nothing else sent on the link overtakes them, the loop's wall step sends
what waits, and with coalescing off (real time, in process) every tick's streams go at once."""
import socket

import pytest

from fc_firmware.mavlink.link import COALESCE_BYTES, COALESCE_S, Link
from fc_firmware.mavlink.services import Services
from simlink import mavlink as M
from test_telemetry_arrays import hovering


class _Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture()
def wired():
    """(services of a hovering vehicle on one link with a UDP peer, the peer's socket, the fake wall clock)."""
    s, _ = hovering(ticks=300)
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.5)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ln = Link("GCS", tx, 1, [rx.getsockname()])
    for mid in list(ln.intervals):
        ln.set_rate(mid, 0.0, 0)
    ln.set_rate(M.MAVLINK_MSG_ID_ATTITUDE, 50.0, 0)  # one message per 20-ms telemetry tick
    clock = _Clock()
    svc = Services(s.fw, [ln], 1, (47.0, 8.0, 488.0), wall=clock)
    svc.next_hb_us = 1 << 62  # no heartbeats in the way
    svc.last_hb_wall = clock.t + 1e6
    yield svc, ln, rx, clock
    rx.close()
    tx.close()


def _datagrams(rx) -> list[list[str]]:
    """The message types of each datagram waiting at rx."""
    out = []
    mav = M.MAVLink(None, 0, 0)
    rx.settimeout(0.05)
    try:
        while True:
            data = rx.recv(65535)
            out.append([m.get_type() for m in mav.parse_buffer(data) or []])
    except (socket.timeout, BlockingIOError):
        return out


def _tick(svc, t_us: int, clock, dt_wall: float) -> None:
    clock.t += dt_wall
    svc.on_tick(t_us)


def test_ticks_within_the_window_travel_together(wired):
    svc, ln, rx, clock = wired
    svc.coalesce_s = COALESCE_S
    t = 10_000_000
    step = COALESCE_S * 1.1 / 4  # wall time between two telemetry ticks (20 ms simulated each)
    for k in range(5):
        _tick(svc, t + 20_000 * k, clock, step)
    # the first four wait (the oldest is 3 steps old), the fifth finds it old enough and goes with them
    assert _datagrams(rx) == [["ATTITUDE"] * 5]
    assert not ln.pending
    # slower than the window: what waits goes with the next tick's telemetry
    for k in range(5, 9):
        _tick(svc, t + 20_000 * k, clock, 2 * COALESCE_S)
    assert _datagrams(rx) == [["ATTITUDE"] * 2] * 2 and not ln.pending


def test_a_full_datagram_goes_at_once(wired):
    svc, ln, rx, clock = wired
    svc.coalesce_s = COALESCE_S
    ln.set_rate(M.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY, 50.0, 0)  # the flight array: ~270 B a tick
    for k in range(12):
        _tick(svc, 10_000_000 + 20_000 * k, clock, 0.0)  # no wall time passes
    grams = _datagrams(rx)
    assert len(grams) >= 2 and all(g == ["ATTITUDE", "DEBUG_FLOAT_ARRAY"] * (len(g) // 2) for g in grams)
    assert ln.pending_len < COALESCE_BYTES and ln.stats.tx == len(grams)


def test_nothing_sent_overtakes_the_queued_telemetry(wired):
    svc, ln, rx, clock = wired
    svc.coalesce_s = COALESCE_S
    _tick(svc, 10_000_000, clock, 0.0)
    _tick(svc, 10_020_000, clock, 0.0)
    svc.statustext(M.MAV_SEVERITY_INFO, "hello")  # a reply, a heartbeat, an ack: ln.send
    assert _datagrams(rx) == [["ATTITUDE", "ATTITUDE"], ["STATUSTEXT"]]


def test_the_loop_sends_what_waits_once_it_is_old_enough(wired):
    svc, ln, rx, clock = wired
    svc.coalesce_s = COALESCE_S
    _tick(svc, 10_000_000, clock, 0.0)  # the clock holds after this tick
    assert svc.telemetry_pending()
    clock.t += COALESCE_S * 0.6
    svc.on_wall(clock.t, COALESCE_S * 0.6)
    assert _datagrams(rx) == [] and svc.telemetry_pending()
    clock.t += COALESCE_S * 0.6
    svc.on_wall(clock.t, COALESCE_S * 0.6)
    assert _datagrams(rx) == [["ATTITUDE"]] and not svc.telemetry_pending()


def test_without_coalescing_every_tick_goes_at_once(wired):
    svc, ln, rx, clock = wired
    assert svc.coalesce_s == 0.0  # the default: real time and the in-process link
    for k in range(4):
        _tick(svc, 10_000_000 + 20_000 * k, clock, 0.0)
    assert _datagrams(rx) == [["ATTITUDE"]] * 4 and not ln.pending


def test_the_fc_shell_coalesces_in_lockstep_only():
    from fc_firmware.firmware import Firmware, make_registry
    from fc_firmware.shell.loop import FcShell

    shells = []
    try:
        for realtime in (False, True):
            shells.append(FcShell(Firmware(make_registry()), 1, ("127.0.0.1", 9), ("127.0.0.1", 0),
                                  ("127.0.0.1", 0), [], [], realtime=realtime, log=lambda s: None))
        assert [sh.svc.coalesce_s for sh in shells] == [COALESCE_S, 0.0]
    finally:
        for sh in shells:
            for sock in (sh.gcs.sock, sh.api.sock, sh.sim):
                sock.close()
