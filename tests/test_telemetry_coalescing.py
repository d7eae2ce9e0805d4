"""Telemetry coalescing (``fc_firmware.mavlink.link``: lockstep faster than real time): the
streams of successive ticks travel in one datagram until it is COALESCE_S of wall time old or
COALESCE_BYTES long (or, to a peer that said with LINK_DATAGRAM that it reads more, that long),
nothing else sent on the link overtakes them, the loop's wall step sends what waits, and with
coalescing off (real time, in process) every tick's streams go at once."""
import socket

import pytest

from fc_firmware.mavlink.link import COALESCE_BYTES, COALESCE_S, Link
from fc_firmware.mavlink.services import Services
from simlink import mavlink as M
from simlink.protocol import DATAGRAM_MAX, LINK_DATAGRAM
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


def _datagrams(rx, sizes: list | None = None) -> list[list[str]]:
    """The message types of each datagram waiting at rx (their lengths appended to ``sizes``)."""
    out = []
    mav = M.MAVLink(None, 0, 0)
    rx.settimeout(0.05)
    try:
        while True:
            data = rx.recv(65535)
            if sizes is not None:
                sizes.append(len(data))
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
    sizes = []
    grams = _datagrams(rx, sizes)
    assert len(grams) >= 2 and all(g == ["ATTITUDE", "DEBUG_FLOAT_ARRAY"] * (len(g) // 2) for g in grams)
    assert ln.pending_len < COALESCE_BYTES and ln.stats.tx == len(grams)
    assert COALESCE_BYTES - 400 < min(sizes) and max(sizes) <= COALESCE_BYTES  # full (a tick is ~300 B), never over


def _link_datagram(size: float):
    """A ground station's COMMAND_LONG LINK_DATAGRAM ``size``, as the FC receives it."""
    msg = M.MAVLink_command_long_message(1, 1, LINK_DATAGRAM, 0, size, 0, 0, 0, 0, 0, 0)
    return M.MAVLink(None, 0, 0).decode(bytearray(msg.pack(M.MAVLink(None, 255, 190))))


def test_a_peer_that_reads_large_datagrams_gets_them_and_the_others_theirs(wired):
    """LINK_DATAGRAM from one peer: the telemetry waits until it fills that peer's size (or the
    window); that peer gets it in one datagram, the other in datagrams of up to COALESCE_BYTES,
    the same messages in the same order.  Out of range (or NaN) it is refused and counted, and a
    peer forgotten takes its size with it."""
    svc, ln, rx, clock = wired
    big = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    big.bind(("127.0.0.1", 0))
    try:
        addr = big.getsockname()
        ln.heard(addr, clock.t)
        svc.handle(ln, addr, _link_datagram(16384), 100.0)
        acks = [m for g in _datagrams(big) for m in g]
        assert acks == ["COMMAND_ACK"] and ln.fill == 16384 and ln.datagram == {addr: 16384}
        svc.coalesce_s = COALESCE_S
        ln.set_rate(M.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY, 50.0, 0)
        for k in range(20):  # ~5.9 kB, no wall time passing: all of it waits for the large peer
            _tick(svc, 10_000_000 + 20_000 * k, clock, 0.0)
        assert _datagrams(rx) == [] and _datagrams(big) == [] and ln.pending_len > 4 * COALESCE_BYTES
        clock.t += 1.5 * COALESCE_S  # the window passed: it goes
        svc.on_wall(clock.t, 1.5 * COALESCE_S)
        small_sizes, big_sizes = [], []
        small, large = _datagrams(rx, small_sizes), _datagrams(big, big_sizes)
        assert large == [["ATTITUDE", "DEBUG_FLOAT_ARRAY"] * 20] and big_sizes[0] > 4 * COALESCE_BYTES
        assert [m for g in small for m in g] == large[0] and len(small) == 5 and max(small_sizes) <= COALESCE_BYTES
        refused = svc.refused_values
        for bad in (1000.0, DATAGRAM_MAX + 1.0, float("nan")):
            svc.handle(ln, addr, _link_datagram(bad), 100.0)
        got = [m for g in _datagrams(big) for m in g]
        assert got.count("COMMAND_ACK") == 3 and got.count("STATUSTEXT") == 3 and svc.refused_values == refused + 3
        assert ln.datagram == {addr: 16384}  # unchanged by the refused ones
        ln.expire(clock.t + 1e4)  # silent for longer than PEER_TIMEOUT_S: forgotten
        assert ln.datagram == {} and ln.fill == COALESCE_BYTES
    finally:
        big.close()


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
