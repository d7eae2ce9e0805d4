"""The flight controller's MAVLink services on its GCS and API links (part of the process shell).

What a ground station or an offboard script sees: heartbeat, telemetry streams (rates in
simulated time), the parameter protocol, the command protocol, setpoints, TIMESYNC, empty
missions, and the simulator-clock command SIM_CLOCK (31010) that is forwarded to the plant.

Not part of the pure core: this module is used only by :mod:`fc_firmware.shell`; it reads the
wall clock only where the ground is watched (peer time-outs, OFFBOARD setpoint staleness,
parameter download pacing, a heartbeat fallback while the simulated clock stands still).
"""
from __future__ import annotations

import math
import os
import struct
import time
from collections import deque
from typing import Callable

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from fc_firmware.battery_monitor import BatteryLevel  # noqa: E402
from fc_firmware.commander import FORCE_MAGIC  # noqa: E402
from fc_firmware.modes import Mode, mode_from_px4, px4_custom_mode  # noqa: E402
from fc_firmware.params import ParamError  # noqa: E402

SIM_CLOCK = 31010
# SIM_FAULT (MAV_CMD_USER_2): param1 kind (0 motor efficiency, 1 gyro stuck, 2 baro frozen,
# 3 GPS lost, 4 clear all), param2 motor efficiency 0..1, param3 motor 1..4, param4 simulated
# time (s) to apply it at (NaN or < 0: now).  Checked here, forwarded to the plant.
SIM_FAULT = 31011
_FAULT_KINDS = 5
COMP_ID = mavlink.MAV_COMP_ID_AUTOPILOT1
EARTH_RADIUS_M = 6378137.0
PEER_TIMEOUT_S = 30.0
PARAM_BATCH = 16          # PARAM_VALUE per batch of a download
PARAM_BATCH_PERIOD_S = 0.002

SEV_ALERT, SEV_CRITICAL, SEV_ERROR, SEV_WARNING, SEV_NOTICE, SEV_INFO = 1, 2, 3, 4, 5, 6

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
    mavlink.MAVLINK_MSG_ID_RAW_RPM: 0.0,
    mavlink.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: 0.0,
    mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 0.0,
}
# common.xml has no PID_TUNING (it is ardupilotmega's): the PID terms travel as DEBUG_VECT
PID_VECT_NAMES = (b"PIDR", b"PIDP", b"PIDY", b"PIDZ")  # roll, pitch, yaw rate; climb rate

# as PX4 says it (PARAM_FLOAT and PARAM_ENCODE_BYTEWISE both: integers travel bytewise in param_value)
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED)

_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY)
_INT_PARAM_TYPES = (mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_UINT8, mavlink.MAV_PARAM_TYPE_INT16,
                    mavlink.MAV_PARAM_TYPE_UINT16, mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_UINT32)
_F32 = struct.Struct("<f")
_I32 = struct.Struct("<i")


try:  # pymavlink's own CRC backend (x25crc uses it when present)
    from fastcrc.crc16 import mcrf4xx as crc16
except ImportError:  # pragma: no cover
    from pymavlink.generator.mavcrc import x25crc as _x25

    def crc16(b: bytes) -> int:
        return _x25(b).crc

_HDR8 = struct.Struct("<BBBBBBHB")  # MAVLink 2 header after the magic: len, flags, seq, sys, comp, id
_U16 = struct.Struct("<H")


def mav2_frame(msg_id: int, crc_extra: bytes, payload: bytes, seq: int, sysid: int, compid: int) -> bytes:
    """One unsigned MAVLink 2 frame, byte for byte what pymavlink's ``pack`` makes (trailing
    zero bytes of the payload cut, at least one kept)."""
    p = payload.rstrip(b"\0") or payload[:1]
    body = _HDR8.pack(len(p), 0, 0, seq, sysid, compid, msg_id & 0xFFFF, msg_id >> 16) + p
    return b"\xfd" + body + _U16.pack(crc16(body + crc_extra))


_ENCODERS: dict = {}


def _encoder(cls):
    """A function msg → payload bytes for a pymavlink message class: its fields in wire order
    read straight off the object (what the class's generated ``pack`` feeds its Struct)."""
    types = dict(zip(cls.fieldnames, cls.fieldtypes))
    fmt = cls.unpacker.format
    parts = []
    for name, alen in zip(cls.ordered_fieldnames, cls.array_lengths):
        if types.get(name) == "char":
            parts.append(f"m._{name}_raw")
        elif alen:
            parts += [f"m.{name}[{i}]" for i in range(alen)]
        else:
            parts.append(f"m.{name}")
    pack = cls.unpacker.pack
    fn = eval(f"lambda m: pack({', '.join(parts)})", {"pack": pack})  # noqa: S307 (generated from pymavlink)
    fn.fmt = fmt
    return fn, bytes((cls.crc_extra,))


def encode(msg, mav) -> bytes:
    """``msg.pack(mav)`` with the lean packer (and mav.seq advanced): same bytes, a third of the
    time.  Falls back to pymavlink when the link signs."""
    cls = type(msg)
    enc = _ENCODERS.get(cls)
    if enc is None:
        enc = _ENCODERS[cls] = _encoder(cls)
    seq = mav.seq
    mav.seq = (seq + 1) & 0xFF
    if mav.signing.sign_outgoing:
        mav.seq = seq
        buf = msg.pack(mav)
        mav.seq = (seq + 1) & 0xFF
        return buf
    return mav2_frame(cls.id, enc[1], enc[0](msg), seq, mav.srcSystem, mav.srcComponent)


def f32(v: float) -> float:
    """v rounded to float32 (what travels in a MAVLink float field)."""
    try:
        return _F32.unpack(_F32.pack(v))[0]
    except OverflowError:
        return math.copysign(math.inf, v)


def int_to_wire(v: int) -> float:
    """PX4's bytewise INT32 encoding: the int's four bytes read as a float32."""
    return _F32.unpack(_I32.pack(int(v)))[0]


def wire_to_int(v: float) -> int:
    return _I32.unpack(_F32.pack(v))[0]


class RawFrame:
    """A frame left undecoded (see ``split_datagram(raw_ids=...)``); ``decode()`` when needed."""

    __slots__ = ("msg_id", "data", "mav")

    def __init__(self, msg_id: int, data: bytes, mav) -> None:
        self.msg_id, self.data, self.mav = msg_id, data, mav

    def get_type(self) -> str:
        return "RAW"

    def decode(self):
        try:
            return self.mav.decode(bytearray(self.data))
        except Exception:
            return None


def split_datagram(mav: mavlink.MAVLink, data: bytes, raw_ids: frozenset = frozenset(),
                   lean: dict | None = None) -> list | None:
    """Decode every MAVLink frame of one datagram; None if any part is malformed
    (bad magic, truncated, bad CRC, unknown message id).  MAVLink 2 frames whose id is in
    ``raw_ids`` are returned undecoded as :class:`RawFrame` (not even CRC-checked: decode on use).
    ``lean`` maps a message id to ``parse(data, i, ln)`` for unsigned MAVLink 2 frames of that id:
    the message, or None for a bad frame (a faster path than pymavlink's for hot messages)."""
    out = []
    i, n = 0, len(data)
    try:
        while i < n:
            magic = data[i]
            if magic == 0xFD:
                if i + 10 > n:
                    return None
                ln = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
                if i + ln > n:
                    return None
                mid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
                if lean is not None and mid in lean and not data[i + 2] & 1:
                    m = lean[mid](data, i, ln)
                    if m is None:
                        return None
                    out.append(m)
                    i += ln
                    continue
                if mid in raw_ids:
                    out.append(RawFrame(mid, data[i:i + ln], mav))
                    i += ln
                    continue
            elif magic == 0xFE:
                if i + 6 > n:
                    return None
                ln = 8 + data[i + 1]
                if i + ln > n:
                    return None
            else:
                return None
            m = mav.decode(bytearray(data[i:i + ln]))
            if isinstance(m, mavlink.MAVLink_unknown):
                return None
            out.append(m)
            i += ln
    except Exception:  # MAVError, struct.error, ValueError, TypeError … never crash on input
        return None
    return out


class LinkStats:
    __slots__ = ("rx", "rx_msgs", "rx_bad", "rx_ignored", "rx_unsigned", "rx_stale", "tx", "tx_errors")

    def __init__(self) -> None:
        self.rx = self.rx_msgs = self.rx_bad = self.rx_ignored = self.rx_unsigned = self.rx_stale = 0
        self.tx = self.tx_errors = 0

    def __str__(self) -> str:
        return (f"rx {self.rx} datagrams ({self.rx_bad} malformed, {self.rx_unsigned} refused unsigned or "
                f"wrongly signed, {self.rx_ignored} messages for others), tx {self.tx} ({self.tx_errors} send errors)")


class Link:
    """One UDP link (GCS or API): a bound socket, its peers, its encoder and its stream table."""

    def __init__(self, name: str, sock, sysid: int, configured: list[tuple[str, int]]) -> None:
        self.name = name
        self.sock = sock
        self.mav = mavlink.MAVLink(None, sysid, COMP_ID)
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

    def set_rate(self, msg_id: int, hz: float, now_us: int) -> None:
        if hz <= 0.0:
            self.intervals[msg_id] = 0
        else:
            self.intervals[msg_id] = max(1, int(round(1e6 / hz)))
        self.next_due[msg_id] = now_us
        self.next_any = 0

    def enable_signing(self, key: bytes, link_id: int) -> None:
        """MAVLink 2 signing: sign what is sent, accept only messages signed with ``key``."""
        from simlink import signing
        signing.enable(self.mav, self.rx_mav, key, link_id)
        self.signing = True

    def signature_rejections(self) -> int:
        from simlink import signing
        return signing.rejected(self.rx_mav)

    def pack(self, msg) -> bytes:
        return encode(msg, self.mav)

    def send(self, msg, addr=None) -> None:
        """To one address, or to every peer of the link."""
        if addr is None and not self.peers:
            return
        buf = self.pack(msg)
        for a in ((addr,) if addr is not None else tuple(self.peers)):
            try:
                self.sock.sendto(buf, a)
                self.stats.tx += 1
            except OSError:  # e.g. ICMP port unreachable reported on a later call: nobody listens
                self.stats.tx_errors += 1

    def send_bytes(self, buf: bytes) -> None:
        """Packed frames (one datagram) to every peer of the link."""
        for a in tuple(self.peers):
            try:
                self.sock.sendto(buf, a)
                self.stats.tx += 1
            except OSError:
                self.stats.tx_errors += 1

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
        return gone


class Services:
    """All MAVLink services of the FC on its ground links.

    ``handle(link, addr, msg)`` acts on a message from a peer; ``on_tick(t_us)`` after every
    firmware tick sends the due streams and STATUSTEXTs; ``on_wall(now)`` (often, wall clock)
    paces parameter downloads, watches OFFBOARD setpoint staleness and forgets silent peers.
    """

    def __init__(self, fw, links: list[Link], sysid: int, home: tuple[float, float, float],
                 realtime: bool = False, persist: Callable[[str, float], None] | None = None,
                 forward_clock: Callable[[object], None] | None = None, offboard_loss_s: float = 1.0,
                 log: Callable[[str], None] | None = None) -> None:
        self.fw = fw
        self.links = links
        self.sysid = sysid
        self.home = home
        self.realtime = realtime
        self.persist = persist or (lambda name, value: None)
        self.forward_clock = forward_clock or (lambda msg: None)
        self.offboard_loss_s = offboard_loss_s
        self.log = log or (lambda s: None)
        self.truth = None  # the plant's last HIL_STATE_QUATERNION (decoded only when used)
        self.rpm = [None] * 4  # the plant's last RAW_RPM per motor (ESC telemetry), forwarded as it came
        self._text_id = 0  # STATUSTEXT id of the last chunked text
        self.truth_raw: RawFrame | None = None
        self.t_us = 0
        self.last_hb_wall = 0.0
        self.next_hb_us = 0
        self.last_sp_wall = time.monotonic()
        self.offboard_run_s = 0.0  # wall time the clock ran since the last setpoint
        self._ticked = False
        self.extra_errors = 0  # malformed datagrams on the simulator link, FC side
        self.plant_errors = 0  # datagrams the plant dropped on the simulator port (it reports them)
        self.refused_values = 0  # commands DENIED for their values (errors_count1, with the setpoints)
        self._reject_said: dict[str, float] = {}  # sim time (s) a rejection was last reported, per kind
        self._dispatch = {
            "HEARTBEAT": None,
            "PARAM_REQUEST_LIST": self._param_request_list,
            "PARAM_REQUEST_READ": self._param_request_read,
            "PARAM_SET": self._param_set,
            "COMMAND_LONG": self._command_long,
            "COMMAND_INT": self._command_int,
            "SET_MODE": self._set_mode_msg,
            "SET_ATTITUDE_TARGET": self._set_attitude_target,
            "SET_POSITION_TARGET_LOCAL_NED": self._set_position_target,
            "MANUAL_CONTROL": self._manual_control,
            "MISSION_REQUEST_LIST": self._mission_request_list,
            "TIMESYNC": self._timesync,
            "PING": self._ping,
        }

    # ================================================================== helpers
    def statustext(self, severity: int, text: str, link: Link | None = None, addr=None) -> None:
        """STATUSTEXT; a text longer than 50 characters goes as MAVLink 2 chunks (one id,
        chunk_seq 0, 1, ...; a chunk shorter than 50 characters ends it)."""
        raw = text.encode("ascii", "replace")
        if len(raw) <= 50:
            msgs = [mavlink.MAVLink_statustext_message(severity, raw, 0, 0)]
        else:
            self._text_id = self._text_id % 65535 + 1
            parts = [raw[i:i + 50] for i in range(0, len(raw), 50)]
            if len(parts[-1]) == 50:
                parts.append(b"")
            msgs = [mavlink.MAVLink_statustext_message(severity, c, self._text_id, k) for k, c in enumerate(parts)]
        for msg in msgs:
            for ln in ((link,) if link is not None else self.links):
                ln.send(msg, addr)

    def send_all(self, msg) -> None:
        for ln in self.links:
            ln.send(msg)

    def _for_us(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        if ts not in (0, self.sysid):
            return False
        tc = getattr(msg, "target_component", 0)
        return tc in (0, COMP_ID)

    def _flush_fw_messages(self) -> list[str]:
        fw = self.fw
        if not fw.messages:
            return []
        out = fw.drain_messages()
        for sev, text in out:
            self.statustext(sev, text)
        return [t for _, t in out]

    def _bad_value(self, link, addr, reason: str) -> int:
        """A command refused for its values: counted (SYS_STATUS errors_count1), said to the
        sender as a STATUSTEXT; returns MAV_RESULT_DENIED for the ack."""
        self.refused_values += 1
        self.statustext(SEV_WARNING, reason, link, addr)
        return mavlink.MAV_RESULT_DENIED

    def _refused(self, link, addr, reason: str) -> None:
        """The firmware refused: make sure its reason went out as a STATUSTEXT."""
        said = self._flush_fw_messages()
        if reason and reason[:50] not in said:
            self.statustext(SEV_WARNING, reason, link, addr)

    # ================================================================== input
    def handle(self, link: Link, addr, msg, now: float) -> None:
        t = msg.get_type()
        if t not in self._dispatch:
            return
        fn = self._dispatch[t]
        if fn is None:
            return
        if not self._for_us(msg):
            link.stats.rx_ignored += 1
            return
        fn(link, addr, msg, now)

    # ------------------------------------------------------------------ parameters
    def param_value(self, name: str, index: int | None = None):
        reg = self.fw.params
        d = reg.definition(name)
        v = reg[name]
        if index is None:
            index = reg.index(name)
        if d.kind == "int":
            return mavlink.MAVLink_param_value_message(name.encode(), int_to_wire(int(v)),
                                                       mavlink.MAV_PARAM_TYPE_INT32, len(reg), index)
        return mavlink.MAVLink_param_value_message(name.encode(), v, mavlink.MAV_PARAM_TYPE_REAL32, len(reg), index)

    def _param_request_list(self, link, addr, msg, now) -> None:
        link.param_queue.clear()
        link.param_queue.extend(range(len(self.fw.params)))
        link.param_next = 0.0

    def _param_request_read(self, link, addr, msg, now) -> None:
        reg = self.fw.params
        try:
            if msg.param_index >= 0:
                name = reg.by_index(msg.param_index)
            else:
                name = msg.param_id
                reg.definition(name)
        except ParamError as e:
            self.statustext(SEV_WARNING, f"Param read: {e}", link, addr)
            return
        link.send(self.param_value(name), addr)

    def _param_set(self, link, addr, msg, now) -> None:
        reg = self.fw.params
        name = msg.param_id
        try:
            d = reg.definition(name)
        except ParamError:
            self.statustext(SEV_WARNING, f"Param set: unknown parameter {name}"[:50], link, addr)
            return  # nothing to answer with: no such parameter
        if msg.param_type in _INT_PARAM_TYPES:
            value: float = float(wire_to_int(msg.param_value))
        else:
            value = msg.param_value
        old = reg[name]
        if math.isfinite(value):
            # a float32 round trip of the current value or of a bound is that value
            if f32(value) == f32(old):
                value = old
            elif f32(value) == f32(d.min):
                value = d.min
            elif f32(value) == f32(d.max):
                value = d.max
        try:
            new = reg.set(name, value)
        except ParamError as e:
            self.statustext(SEV_WARNING, f"Param rejected: {e}"[:50], link, addr)
            self.log(f"fc: PARAM_SET rejected: {e}")
            self.send_all(self.param_value(name))
            return
        if new != old:
            self.persist(name, new)
            if name == "SYS_LOOP_HZ":
                self.forward_clock(self.param_value(name))
        self._flush_fw_messages()
        self.send_all(self.param_value(name))

    def _pump_params(self, now: float) -> None:
        for ln in self.links:
            q = ln.param_queue
            if not q or now < ln.param_next:
                continue
            ln.param_next = now + PARAM_BATCH_PERIOD_S
            reg = self.fw.params
            for _ in range(min(PARAM_BATCH, len(q))):
                i = q.popleft()
                ln.send(self.param_value(reg.by_index(i), i))

    # ------------------------------------------------------------------ commands
    def _ack(self, link, addr, msg, command: int, result: int, progress: int = 0, param2: int = 0) -> None:
        link.send(mavlink.MAVLink_command_ack_message(command, result, progress, param2, msg.get_srcSystem(),
                                                      msg.get_srcComponent()), addr)

    def _command_long(self, link, addr, msg, now) -> None:
        c = msg.command
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        if c == mavlink.MAV_CMD_NAV_TAKEOFF:
            alt = p[6]
            if self.fw.params["MIS_TKO_AMSL"] and math.isfinite(alt):
                alt -= self.home[2]  # QGroundControl sends the AMSL altitude, as PX4 reads it
            res = self._takeoff(link, addr, alt)
            self._ack(link, addr, msg, c, res)
            return
        self._command(link, addr, msg, c, p)

    def _command_int(self, link, addr, msg, now) -> None:
        c = msg.command
        if c == mavlink.MAV_CMD_NAV_TAKEOFF:
            f = msg.frame
            if f in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT):
                alt = msg.z - self.home[2]
            elif f in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
                alt = msg.z
            else:
                self._ack(link, addr, msg, c, self._bad_value(link, addr, f"Takeoff denied: frame {f} not supported"))
                return
            self._ack(link, addr, msg, c, self._takeoff(link, addr, alt))
            return
        if c == SIM_CLOCK:  # the clock is a COMMAND_LONG service
            self._ack(link, addr, msg, c, mavlink.MAV_RESULT_UNSUPPORTED)
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        self._command(link, addr, msg, c, p)

    def _takeoff(self, link, addr, alt: float) -> int:
        ok, why = self.fw.takeoff(None if math.isnan(alt) else float(alt))
        if ok:
            self._flush_fw_messages()
            return mavlink.MAV_RESULT_ACCEPTED
        self._refused(link, addr, why)
        return mavlink.MAV_RESULT_DENIED

    def _command(self, link, addr, msg, c: int, p) -> None:
        fw = self.fw
        A, D = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED
        if c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            force = int(round(p[1])) == FORCE_MAGIC if math.isfinite(p[1]) else False
            if p[0] == 1.0:
                ok, why = fw.arm(force)
            elif p[0] == 0.0:
                ok, why = fw.disarm(force)
            else:
                self._ack(link, addr, msg, c, self._bad_value(link, addr, f"Arm/disarm: param1 must be 0 or 1, not {p[0]:g}"))
                return
            if ok:
                self._flush_fw_messages()
            else:
                self._refused(link, addr, why)
            self._ack(link, addr, msg, c, A if ok else D)
        elif c == mavlink.MAV_CMD_NAV_LAND:
            ok, why = fw.land_now()
            if ok:
                self._flush_fw_messages()
            else:
                self._refused(link, addr, why)
            self._ack(link, addr, msg, c, A if ok else D)
        elif c == mavlink.MAV_CMD_DO_SET_MODE:
            if not all(math.isfinite(v) for v in p[:3]):
                self._ack(link, addr, msg, c, self._bad_value(link, addr, "Set mode: non-finite parameters"))
                return
            ok, why = self._set_mode(p[0], p[1], p[2])
            if ok:
                self._flush_fw_messages()
            else:
                self._refused(link, addr, why)
            self._ack(link, addr, msg, c, A if ok else D)
        elif c == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._ack(link, addr, msg, c, self._set_interval(link, addr, p[0], p[1]))
        elif c == mavlink.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p[0]) if math.isfinite(p[0]) else -1
            if mid not in link.intervals:
                self._ack(link, addr, msg, c, self._bad_value(link, addr, f"Message interval: {mid} not streamable"))
                return
            self._ack(link, addr, msg, c, A)
            iv = link.intervals[mid]
            link.send(mavlink.MAVLink_message_interval_message(mid, iv if iv > 0 else -1), addr)
        elif c == mavlink.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p[0]) if math.isfinite(p[0]) else -1
            m = self.build(mid)
            if m is None and mid == mavlink.MAVLINK_MSG_ID_PARAM_VALUE and math.isfinite(p[1]):
                try:
                    m = self.param_value(fw.params.by_index(int(p[1])))
                except ParamError:
                    m = None
            if m is None:
                self._ack(link, addr, msg, c, self._bad_value(link, addr, f"Request message: {mid} not available"))
                return
            self._ack(link, addr, msg, c, A)
            for one in (m if isinstance(m, list) else (m,)):
                link.send(one, addr)
        elif c == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(link, addr, msg, c, A)
            link.send(self.build(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION), addr)
        elif c == SIM_CLOCK:
            self._sim_clock(link, addr, msg, p)
        elif c == SIM_FAULT:
            self._sim_fault(link, addr, msg, p)
        else:
            self._ack(link, addr, msg, c, mavlink.MAV_RESULT_UNSUPPORTED)

    def _set_mode(self, base: float, main: float, sub: float) -> tuple[bool, str]:
        """DO_SET_MODE's finite param1..3 (base mode, PX4 main and sub mode) to a firmware mode."""
        if not int(base) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return False, "Set mode: only custom (PX4) modes are supported"
        custom = (int(main) & 0xFF) << 16 | (int(sub) & 0xFF) << 24
        mode = mode_from_px4(custom)
        if mode is None:
            return False, f"Set mode: mode {int(main)}/{int(sub)} not provided"
        return self.fw.set_mode(mode)

    def _set_mode_msg(self, link, addr, msg, now) -> None:
        """SET_MODE (MAVProxy's 'mode' command): base_mode + PX4 custom_mode."""
        mode = mode_from_px4(msg.custom_mode) if msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED else None
        if mode is None:
            self.statustext(SEV_WARNING, "Set mode: mode not provided", link, addr)
            return
        ok, why = self.fw.set_mode(mode)
        if ok:
            self._flush_fw_messages()
        else:
            self._refused(link, addr, why)

    def _set_interval(self, link, addr, mid_f: float, interval: float) -> int:
        mid = int(mid_f) if math.isfinite(mid_f) else -1
        if mid not in link.intervals and mid != mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return self._bad_value(link, addr, f"Message interval: {mid} not streamable")
        if not math.isfinite(interval) or (interval < 0 and interval != -1):
            return self._bad_value(link, addr, f"Message interval: bad interval {interval:g}")
        if mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            if interval in (0, 1e6):
                return mavlink.MAV_RESULT_ACCEPTED
            return self._bad_value(link, addr, "Message interval: HEARTBEAT is fixed at 1 Hz")
        if interval == -1:
            link.set_rate(mid, 0.0, self.t_us)
        elif interval == 0:
            link.set_rate(mid, DEFAULT_RATES[mid], self.t_us)
        else:
            link.set_rate(mid, 1e6 / max(interval, 1000.0), self.t_us)  # at most 1 kHz
        return mavlink.MAV_RESULT_ACCEPTED

    def _sim_clock(self, link, addr, msg, p) -> None:
        if self.realtime:
            self.statustext(SEV_WARNING, "Sim clock: real-time mode has no clock control", link, addr)
            self._ack(link, addr, msg, SIM_CLOCK, mavlink.MAV_RESULT_DENIED)
            return
        mode = p[0]
        if mode not in (0.0, 1.0, 2.0) or (mode == 1.0 and not (math.isfinite(p[1]) and p[1] >= 0.0)):
            self._ack(link, addr, msg, SIM_CLOCK, self._bad_value(link, addr, "Sim clock: param1 0/1/2, param2 >= 0 s"))
            return
        # to the plant first: a client that acts on the ack (kills a process, say) finds it sent
        self.forward_clock(mavlink.MAVLink_command_long_message(0, 0, SIM_CLOCK, 0, mode, p[1], 0, 0, 0, 0, 0))
        self._ack(link, addr, msg, SIM_CLOCK, mavlink.MAV_RESULT_IN_PROGRESS)

    def _sim_fault(self, link, addr, msg, p) -> None:
        kind, value, motor, t = p[0], p[1], p[2], p[3]
        ok = math.isfinite(kind) and kind == int(kind) and 0 <= kind < _FAULT_KINDS
        if ok and kind == 0:
            ok = math.isfinite(value) and 0.0 <= value <= 1.0 and motor in (1.0, 2.0, 3.0, 4.0)
        if not ok:
            self._ack(link, addr, msg, SIM_FAULT,
                      self._bad_value(link, addr, "Sim fault: param1 kind 0..4; motor: param2 0..1, param3 1..4"))
            return
        at = t if math.isfinite(t) and t >= 0.0 else self.t_us * 1e-6
        self.forward_clock(mavlink.MAVLink_command_long_message(0, 0, SIM_FAULT, 0, kind, value, motor, at, 0, 0, 0))
        self._ack(link, addr, msg, SIM_FAULT, mavlink.MAV_RESULT_ACCEPTED)

    def clock_restarted(self) -> None:
        """Simulated time began again at 0 (a restarted plant): streams and heartbeat from now."""
        self.t_us = 0
        self.next_hb_us = 0
        for ln in self.links:
            for mid in ln.next_due:
                ln.next_due[mid] = 0
            ln.next_any = 0

    def clock_ack(self, ack) -> None:
        """The plant's answer to SIM_CLOCK: to every peer of every link."""
        for ln in self.links:
            ln.send(mavlink.MAVLink_command_ack_message(SIM_CLOCK, ack.result, ack.progress, ack.result_param2, 0, 0))

    # ------------------------------------------------------------------ setpoints and the rest
    def _setpoint_ok(self, link, addr, kind: str) -> None:
        self.last_sp_wall = time.monotonic()
        self.offboard_run_s = 0.0

    def unsigned_rejected(self, link, addr) -> None:
        """A datagram refused for its signature (counted in the link's stats): say so to that
        peer at most once per second of simulated time."""
        t = self.t_us * 1e-6
        key = ("unsigned", addr)
        if t - self._reject_said.get(key, -1e9) >= 1.0:
            self._reject_said[key] = t
            self.statustext(SEV_WARNING, "Unsigned or wrongly signed message refused (signing is on)", link, addr)

    def _rejected(self, link, addr, what: str, now: float) -> None:
        """A setpoint without an ack was refused (counted in the firmware): say why, at most once
        per second of simulated time per kind, so a flood of bad setpoints cannot flood the link."""
        t = self.t_us * 1e-6
        if t - self._reject_said.get(what, -1e9) >= 1.0:
            self._reject_said[what] = t
            self.statustext(SEV_WARNING, f"{what} rejected (non-finite or out of range)", link, addr)

    def _set_attitude_target(self, link, addr, msg, now) -> None:
        if self.fw.set_attitude_target(msg.type_mask, msg.q, (msg.body_roll_rate, msg.body_pitch_rate,
                                                              msg.body_yaw_rate), msg.thrust):
            self._setpoint_ok(link, addr, "attitude")
        else:
            self._rejected(link, addr, "SET_ATTITUDE_TARGET", now)

    def _set_position_target(self, link, addr, msg, now) -> None:
        if msg.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
            self.fw.rejected_setpoints += 1
            self._rejected(link, addr, "SET_POSITION_TARGET_LOCAL_NED (frame)", now)
            return
        if self.fw.set_position_target(msg.type_mask, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz):
            self._setpoint_ok(link, addr, "position")
        else:
            self._rejected(link, addr, "SET_POSITION_TARGET_LOCAL_NED", now)

    def _manual_control(self, link, addr, msg, now) -> None:
        if msg.target not in (0, self.sysid):
            link.stats.rx_ignored += 1
            return
        if not self.fw.manual_control(msg.x, msg.y, msg.z, msg.r):
            self._rejected(link, addr, "MANUAL_CONTROL", now)

    def _mission_request_list(self, link, addr, msg, now) -> None:
        link.send(mavlink.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                                        msg.mission_type), addr)

    def _timesync(self, link, addr, msg, now) -> None:
        if msg.tc1 == 0:
            link.send(mavlink.MAVLink_timesync_message(self.t_us * 1000, msg.ts1), addr)

    def _ping(self, link, addr, msg, now) -> None:
        """A PING request (target 0/0; MAVSDK sends one every 5 s) is answered as PX4 does: the
        same time_usec and seq, addressed to the sender.  A PING addressed to us is an answer."""
        if msg.target_system == 0 and msg.target_component == 0:
            link.send(mavlink.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                                   msg.get_srcComponent()), addr)

    # ================================================================== output
    def heartbeat(self):
        fw = self.fw
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if fw.armed:
            base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        if fw.mode in (Mode.STABILIZED, Mode.ALTCTL):
            base |= mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED | mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        elif fw.mode in (Mode.MANUAL, Mode.ACRO):
            base |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        else:
            base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
            if fw.mode != Mode.OFFBOARD:
                base |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED
        lvl = fw.batt.status.level
        if fw.sensor_stale or fw.blind_descent or (fw.armed and lvl >= BatteryLevel.CRITICAL):
            status = mavlink.MAV_STATE_CRITICAL
        elif fw.armed:
            status = mavlink.MAV_STATE_ACTIVE
        else:
            status = mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base,
                                                 px4_custom_mode(fw.mode), status, 3)

    def _lat_lon(self, x: float, y: float) -> tuple[int, int]:
        lat0, lon0, _ = self.home
        lat = lat0 + math.degrees(x / EARTH_RADIUS_M)
        lon = lon0 + math.degrees(y / (EARTH_RADIUS_M * math.cos(math.radians(lat0))))
        return int(round(lat * 1e7)), int(round(lon * 1e7))

    def build(self, mid: int):
        """The message with id mid as of now (None if this FC does not provide it)."""
        fw = self.fw
        e = fw.est.status
        ms = (self.t_us // 1000) & 0xFFFFFFFF
        M = mavlink
        if mid == M.MAVLINK_MSG_ID_ATTITUDE:
            return M.MAVLink_attitude_message(ms, e.roll, e.pitch, e.yaw, e.p, e.q, e.r)
        if mid == M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            return M.MAVLink_attitude_quaternion_message(ms, e.qw, e.qx, e.qy, e.qz, e.p, e.q, e.r)
        if mid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return M.MAVLink_local_position_ned_message(ms, e.x, e.y, e.z, e.vx, e.vy, e.vz)
        if mid == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            lat, lon = self._lat_lon(e.x, e.y)
            hdg = int(round(math.degrees(e.yaw) % 360.0 * 100)) % 36000
            return M.MAVLink_global_position_int_message(
                ms, lat, lon, int(round((self.home[2] + e.alt) * 1000)), int(round(e.alt * 1000)),
                _i16(e.vx * 100), _i16(e.vy * 100), _i16(e.vz * 100), hdg)
        if mid == M.MAVLINK_MSG_ID_GPS_RAW_INT:
            g = fw.last_gps
            if g is None or self.t_us - g.time_usec > 1_500_000:  # none yet, or the receiver went silent
                return M.MAVLink_gps_raw_int_message(self.t_us, M.GPS_FIX_TYPE_NO_GPS, 0, 0, 0, 65535, 65535,
                                                     65535, 65535, 255)
            return M.MAVLink_gps_raw_int_message(g.time_usec, g.fix_type, g.lat, g.lon, g.alt, g.eph, g.epv,
                                                 g.vel, g.cog, g.satellites_visible)
        if mid == M.MAVLINK_MSG_ID_ATTITUDE_TARGET:
            q = fw.q_sp
            r = fw.rate_sp
            return M.MAVLink_attitude_target_message(ms, 0, list(q), r[0], r[1], r[2], max(0.0, min(1.0, fw.collective)))
        if mid == M.MAVLINK_MSG_ID_VFR_HUD:
            gs = math.hypot(e.vx, e.vy)
            return M.MAVLink_vfr_hud_message(gs, gs, int(round(math.degrees(e.yaw) % 360.0)) % 360,
                                             int(round(max(0.0, min(1.0, fw.collective)) * 100)),
                                             self.home[2] + e.alt, -e.vz)
        if mid == M.MAVLINK_MSG_ID_SYS_STATUS:
            return self._sys_status()
        if mid == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_MC, int(fw.landed_state))
        if mid == M.MAVLINK_MSG_ID_BATTERY_STATUS:
            return self._battery_status()
        if mid == M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW:
            m = fw.motor
            pwm = [int(round(1000 + 1000 * max(0.0, min(1.0, u)))) for u in m]
            return M.MAVLink_servo_output_raw_message(self.t_us & 0xFFFFFFFF, 0, pwm[0], pwm[1], pwm[2], pwm[3],
                                                      0, 0, 0, 0)
        if mid == M.MAVLINK_MSG_ID_HOME_POSITION:
            lat0, lon0, alt0 = self.home
            return M.MAVLink_home_position_message(int(round(lat0 * 1e7)), int(round(lon0 * 1e7)),
                                                   int(round(alt0 * 1000)), 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                                                   0.0, 0.0, 0.0, self.t_us)
        if mid == M.MAVLINK_MSG_ID_SYSTEM_TIME:
            return M.MAVLink_system_time_message(int(time.time() * 1e6), ms)
        if mid == M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION:
            if self.truth is None and self.truth_raw is not None:
                self.truth = self.truth_raw.decode()
            return self.truth
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            return self.heartbeat()
        if mid == M.MAVLINK_MSG_ID_DEBUG_VECT:
            rs = fw.rate.status
            vp = fw.alt.status.vz_pid
            return [M.MAVLink_debug_vect_message(name, self.t_us, ps.p, ps.i, ps.d)
                    for name, ps in zip(PID_VECT_NAMES, (rs.roll, rs.pitch, rs.yaw, vp))]
        if mid == M.MAVLINK_MSG_ID_RAW_RPM:
            return [m for m in self.rpm if m is not None] or None
        if mid == M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT:
            return M.MAVLink_named_value_float_message(ms, b"MIXSAT", 1.0 if fw.mixer.status.saturated else 0.0)
        if mid == M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED:
            a = fw.alt.status
            return M.MAVLink_position_target_local_ned_message(
                ms, M.MAV_FRAME_LOCAL_NED, 0b110111111000, fw.x_sp, fw.y_sp, -a.alt_sp, 0.0, 0.0, -a.climb_sp,
                0.0, 0.0, 0.0, fw.yaw_sp, 0.0)
        if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return M.MAVLink_autopilot_version_message(
                CAPABILITIES, (1 << 24) | (15 << 16) | (0 << 8) | 255, 0, 0, 1, [0] * 8, [0] * 8, [0] * 8,
                0x3185, 0x5153, 0x5153_0000 + self.sysid)
        return None

    def _sys_status(self):
        fw = self.fw
        e = fw.est.status
        b = fw.batt.status
        health = 0
        if not fw.sensor_stale and fw.last_imu_us >= 0:
            health |= mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
        if e.attitude_valid:
            health |= mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
        if e.alt_valid:
            health |= mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
        if e.gps_fix_type >= 3:
            health |= mavlink.MAV_SYS_STATUS_SENSOR_GPS
        if b.valid and b.level < BatteryLevel.CRITICAL:
            health |= mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
        if not fw.armed and not fw.prearm_failures():
            health |= mavlink.MAV_SYS_STATUS_PREARM_CHECK
        errors = sum(ln.stats.rx_bad for ln in self.links) + self.extra_errors + self.plant_errors
        present = _SENSORS | mavlink.MAV_SYS_STATUS_PREARM_CHECK
        # errors_count1: setpoints, parameter writes and commands refused for their values
        refused = fw.rejected_setpoints + fw.params.rejected + self.refused_values
        unsigned = sum(ln.stats.rx_unsigned for ln in self.links)  # errors_count2
        return mavlink.MAVLink_sys_status_message(
            present, present, health, 0,
            min(65534, int(round(b.voltage_filt * 1000))) if b.valid else 65535,
            _i16(b.current_filt * 100) if b.valid else -1,
            int(round(max(0.0, min(1.0, b.remaining)) * 100)) if b.valid else -1,
            0, min(65535, errors), min(65535, refused), min(65535, unsigned), 0, 0)

    def _battery_status(self):
        fw = self.fw
        b = fw.batt.status
        n = int(fw.batt.params.n_cells)
        if b.valid:
            cell = min(65534, int(round(b.cell_v * 1000)))
            volts = [cell] * min(n, 10) + [65535] * (10 - min(n, 10))
        else:
            volts = [65535] * 10
        charge = {0: mavlink.MAV_BATTERY_CHARGE_STATE_OK, 1: mavlink.MAV_BATTERY_CHARGE_STATE_LOW,
                  2: mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL,
                  3: mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY}.get(int(b.level), 0)
        tr = int(b.time_remaining_s) if b.time_remaining_s >= 0 else 0
        return mavlink.MAVLink_battery_status_message(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, volts,
            _i16(b.current_filt * 100) if b.valid else -1, int(b.mah_used), -1,
            int(round(max(0.0, min(1.0, b.remaining)) * 100)) if b.valid else -1, tr, charge)

    # ------------------------------------------------------------------ per tick / per wall step
    def on_tick(self, t_us: int) -> None:
        """After a firmware tick at simulated time t_us."""
        self.t_us = t_us
        self._ticked = True
        if self.fw.messages:
            self._flush_fw_messages()
        if t_us >= self.next_hb_us:
            self.next_hb_us = t_us + 1_000_000
            self._send_heartbeat()
        for ln in self.links:
            if not ln.peers or t_us < ln.next_any:
                continue
            # the streams due now go out in one datagram per peer
            nd = ln.next_due
            bufs = []
            nxt_any = 1 << 62
            for mid, iv in ln.intervals.items():
                if not iv:
                    continue
                due = nd[mid]
                if t_us >= due:
                    nxt = due + iv
                    due = nd[mid] = nxt if nxt > t_us else t_us + iv
                    m = self.build(mid)
                    if m is not None:
                        if isinstance(m, list):
                            for one in m:
                                bufs.append(ln.pack(one))
                        else:
                            bufs.append(ln.pack(m))
                if due < nxt_any:
                    nxt_any = due
            ln.next_any = nxt_any
            if bufs:
                ln.send_bytes(b"".join(bufs))

    def _send_heartbeat(self) -> None:
        self.last_hb_wall = time.monotonic()
        self.send_all(self.heartbeat())

    def on_wall(self, now: float, dt_wall: float) -> None:
        """Often (every loop pass): pacing and watchdogs on the wall clock."""
        self._pump_params(now)
        if now - self.last_hb_wall >= 1.0:  # the simulated clock stands still (held, no plant)
            self._send_heartbeat()
        fw = self.fw
        if self._ticked:
            self._ticked = False
            self.offboard_run_s += dt_wall
        if fw.mode == Mode.OFFBOARD and self.offboard_run_s > self.offboard_loss_s:
            self.log(f"fc: no OFFBOARD setpoint for {self.offboard_run_s:.1f} s (wall, clock running)")
            fw.offboard_lost()
            self._flush_fw_messages()

    def expire_peers(self, now: float) -> None:
        for ln in self.links:
            for a in ln.expire(now):
                self.log(f"fc: {ln.name} peer {a[0]}:{a[1]} silent for {PEER_TIMEOUT_S:.0f} s: forgotten")

    def param_queue_active(self) -> bool:
        return any(ln.param_queue for ln in self.links)


def _i16(v: float) -> int:
    if not math.isfinite(v):
        return 0
    return max(-32767, min(32767, int(round(v))))
