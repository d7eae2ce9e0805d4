"""One ground link of the FC (GCS or API): a bound UDP socket, its peers, its MAVLink encoder
and its table of telemetry streams (rates in simulated time)."""
from __future__ import annotations

import math
from collections import deque

from simlink import mavlink, signing
from simlink.codec import encode
from simlink.protocol import DATAGRAM_MIN, FC_COMPID
from simlink.udp import LinkStats

PEER_TIMEOUT_S = 30.0  # wall: a peer silent this long is forgotten (configured peers never are)
# Telemetry coalescing (lockstep, Services.coalesce_s > 0): the streams of successive ticks wait
# until the oldest is this old (wall s) or they fill the largest datagram a peer of the link takes,
# or until anything else is sent on the link (replies never overtake telemetry); each peer gets
# them in datagrams of up to its size (COALESCE_BYTES, under a UDP MTU, unless it asked for more
# with LINK_DATAGRAM).  At 13x real time 5 ms of wall time is three 20-ms telemetry ticks, a third
# of the datagrams and of the peers' wake-ups; a recorder's at 90x fills 1400 bytes in four ticks.
COALESCE_S = 0.005
COALESCE_BYTES = DATAGRAM_MIN

# default stream rates (Hz of simulated time); message id → rate; 0 = off by default
DEFAULT_RATES: dict[int, float] = {
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    mavlink.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE: 20.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET: 10.0,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,  # the last HIL_GPS (fix, satellites): GCS GPS indicators
    mavlink.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 5.0,
    mavlink.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION: 0.0,
    mavlink.MAVLINK_MSG_ID_DEBUG_VECT: 0.0,  # PID terms: names PIDR/PIDP/PIDY/PIDZ, x=P y=I z=D
    mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY: 0.0,  # the flight array (simlink.protocol.FLIGHT_ARRAY_FIELDS)
    mavlink.MAVLINK_MSG_ID_RAW_RPM: 0.0,
    mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: 0.0,
    mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 0.0,
}


class Link:
    """One UDP link (GCS or API): a bound socket, its peers, its encoder and its stream table."""

    def __init__(self, name: str, sock, sysid: int, configured: list[tuple[str, int]]) -> None:
        self.name = name
        self.sock = sock
        self.mav = mavlink.MAVLink(None, sysid, FC_COMPID)
        self.rx_mav = mavlink.MAVLink(None, 0, 0)
        self.configured = set(configured)
        self.peers: dict[tuple, float] = {a: math.inf for a in configured}  # addr → last heard (wall)
        self.stats = LinkStats()
        self.intervals: dict[int, int] = {}  # msg id → interval µs (0 off)
        self.next_due: dict[int, int] = {}
        for mid, hz in DEFAULT_RATES.items():
            self.set_rate(mid, hz, 0)
        self.param_queue: deque[int] = deque()
        self.param_next = 0.0
        self.next_any = 0  # earliest next_due of the enabled streams (0: recompute)
        self.signing = False
        self.pending: list[bytes] = []  # telemetry frames not sent yet (coalescing), a tick's per item
        self.pending_len = 0
        self.pending_t = 0.0  # wall time the oldest of them was queued
        self.datagram: dict[tuple, int] = {}  # addr → the largest datagram it takes (LINK_DATAGRAM), if more
        self.fill = COALESCE_BYTES  # the largest of any peer: queued telemetry goes once it is that long

    def set_rate(self, msg_id: int, hz: float, now_us: int) -> None:
        if hz <= 0.0:
            self.intervals[msg_id] = 0
        else:
            self.intervals[msg_id] = max(1, int(round(1e6 / hz)))
        self.next_due[msg_id] = now_us
        self.next_any = 0

    def start_streams(self, t_us: int) -> None:
        """Every stream's next message due at simulated t_us (power-on, a restarted clock)."""
        for mid in self.next_due:
            self.next_due[mid] = t_us
        self.next_any = 0

    def enable_signing(self, key: bytes, link_id: int) -> None:
        """MAVLink 2 signing: sign what is sent, accept only messages signed with ``key``."""
        signing.enable(self.mav, self.rx_mav, key, link_id)
        self.signing = True

    def signature_rejections(self) -> int:
        return signing.rejected(self.rx_mav)

    def pack(self, msg) -> bytes:
        return encode(msg, self.mav)

    def send(self, msg, addr=None) -> None:
        """To one address, or to every peer of the link (after the telemetry queued before it)."""
        if self.pending:
            self.flush()
        if addr is None and not self.peers:
            return
        buf = self.pack(msg)
        for a in ((addr,) if addr is not None else tuple(self.peers)):
            self._send_to(buf, a)

    def send_bytes(self, buf: bytes) -> None:
        """Packed frames (one datagram) to every peer of the link."""
        for a in tuple(self.peers):
            self._send_to(buf, a)

    def queue(self, buf: bytes, now: float, window_s: float) -> None:
        """Telemetry frames ``buf`` (one tick's) to every peer: at once (``window_s`` 0), or with
        those queued before, sent once the oldest is ``window_s`` old (wall s, ``now``) or they
        fill the largest datagram a peer takes (``fill``)."""
        if window_s <= 0.0:
            self.send_bytes(buf)
            return
        if self.pending and self.pending_len + len(buf) > self.fill:
            self.flush()  # what waits fills a datagram: this tick starts the next
        if not self.pending:
            self.pending_t = now
        self.pending.append(buf)
        self.pending_len += len(buf)
        if self.pending_len >= self.fill:
            self.flush()
        else:
            self.flush_aged(now, window_s)

    def flush_aged(self, now: float, window_s: float) -> None:
        """Send the queued telemetry if the oldest of it is ``window_s`` old (wall s, ``now``)."""
        if self.pending and now - self.pending_t >= window_s:
            self.flush()

    def flush(self) -> None:
        """Send the queued telemetry: to each peer in datagrams of up to its size (a tick's frames
        never split; one longer than that alone), one where it all fits."""
        if not self.pending:
            return
        parts, total = self.pending, self.pending_len
        self.pending = []
        self.pending_len = 0
        whole = None
        for a in tuple(self.peers):
            size = self.datagram.get(a, COALESCE_BYTES)
            if total <= size:
                if whole is None:
                    whole = b"".join(parts)
                self._send_to(whole, a)
                continue
            chunk, n = [], 0
            for p in parts:
                if chunk and n + len(p) > size:
                    self._send_to(b"".join(chunk), a)
                    chunk, n = [], 0
                chunk.append(p)
                n += len(p)
            self._send_to(b"".join(chunk), a)

    def _send_to(self, buf: bytes, a) -> None:
        try:
            self.sock.sendto(buf, a)
            self.stats.tx += 1
        except OSError:  # e.g. ICMP port unreachable reported on a later call: nobody listens
            self.stats.tx_errors += 1

    def set_datagram(self, addr, size: int) -> None:
        """Peer ``addr`` takes datagrams of up to ``size`` bytes (LINK_DATAGRAM; checked by the caller)."""
        if size > COALESCE_BYTES:
            self.datagram[addr] = size
        else:
            self.datagram.pop(addr, None)
        self.fill = max(self.datagram.values(), default=COALESCE_BYTES)

    def heard(self, addr, now: float) -> bool:
        """Note a datagram from addr; True if it is a new peer."""
        new = addr not in self.peers
        if addr not in self.configured:
            self.peers[addr] = now
        return new

    def expire(self, now: float) -> list:
        gone = [a for a, t in self.peers.items() if now - t > PEER_TIMEOUT_S]
        for a in gone:
            del self.peers[a]
            if a in self.datagram:
                self.set_datagram(a, 0)
        return gone
