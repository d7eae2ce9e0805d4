"""A ground-side client for a quad-sitl vehicle (or any PX4-like autopilot) over pymavlink.

One :class:`Vehicle` per connection.  The design is single-threaded on the receive side:
every call pumps the incoming messages (telemetry updates the properties as it arrives), so
nothing changes behind the caller's back.  A small sender thread keeps the link alive on the
wall clock while the caller is busy elsewhere: a GCS HEARTBEAT at 1 Hz and, while an offboard
setpoint is active, the same setpoint again at 5 Hz (the firmware drops OFFBOARD after 1 s of
wall time without one).  Re-sending an identical setpoint does not change the trajectory, so
this keeps lockstep runs deterministic.

Simulated time is in the caller's hands through the SIM_CLOCK command (31010):
:meth:`Vehicle.hold`, :meth:`Vehicle.run_until`, :meth:`Vehicle.run_for`,
:meth:`Vehicle.run_free`; :meth:`Vehicle.wait_until` advances a held clock in small chunks and
stops at the end of the first chunk in which the predicate held.  All time budgets are in
simulated seconds; wall-clock time-outs are only hang guards.

Units: altitude in m above home (up positive), angles in rad unless a method says ``_deg``
or ``_dps``, ``z`` in m NED (down positive) for position targets.

Errors carry the vehicle's reason: :class:`CommandDenied` / :class:`CommandUnsupported` (with
the STATUSTEXTs that arrived around the COMMAND_ACK), :class:`ParamRejected`,
:class:`ParamNotFound`, :class:`LinkTimeout` (no answer at all), and :class:`TimeoutError` from
:meth:`Vehicle.wait_until` with the last state in the message.
"""
from __future__ import annotations

import math
import os
import select
import socket
import struct
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable

os.environ["MAVLINK20"] = "1"  # before pymavlink is imported: MAVLink 2 (COMMAND_ACK.result_param2 etc.)
from pymavlink import mavutil  # noqa: E402

if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":  # pymavlink was imported earlier without MAVLINK20
    mavutil.set_dialect(mavutil.current_dialect)

from fc_firmware.modes import (MODE_NAMES, PX4_AUTO_SUB, PX4_MAIN, Mode, mode_from_name, mode_from_px4,
                               px4_custom_mode)  # noqa: E402
from plant.rigid_body import euler_to_quat  # noqa: E402

mavlink = mavutil.mavlink

MAV_CMD_SIM_CLOCK = 31010
CLOCK_HOLD, CLOCK_RUN_UNTIL, CLOCK_RUN_FREE = 0, 1, 2
FORCE_MAGIC = 21196
HIL_STATE_QUATERNION_ID = 115

RESULT_NAMES = {
    0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
    5: "IN_PROGRESS", 6: "CANCELLED",
}
LANDED_STATE_NAMES = {0: "UNDEFINED", 1: "ON_GROUND", 2: "IN_AIR", 3: "TAKEOFF", 4: "LANDING"}


class VehicleError(RuntimeError):
    """Base class of the errors this client raises."""


class LinkTimeout(VehicleError, TimeoutError):
    """The vehicle did not answer at all (wall-clock hang guard)."""


class CommandError(VehicleError):
    """A COMMAND_LONG was refused.  ``result`` is the MAV_RESULT, ``texts`` the STATUSTEXTs."""

    def __init__(self, command: int, result: int, texts: list[str], what: str | None = None) -> None:
        self.command = command
        self.result = result
        self.texts = list(texts)
        name = what or _command_name(command)
        reason = "; ".join(self.texts) if self.texts else "no reason given"
        super().__init__(f"{name}: {RESULT_NAMES.get(result, result)}: {reason}")

    @property
    def reason(self) -> str:
        return "; ".join(self.texts)


class CommandDenied(CommandError):
    """DENIED, FAILED, TEMPORARILY_REJECTED or CANCELLED."""


class CommandUnsupported(CommandError):
    """UNSUPPORTED."""


class ParamError(VehicleError):
    """A parameter operation failed."""


class ParamRejected(ParamError):
    """PARAM_SET answered with a different (the old) value; ``reason`` from the STATUSTEXT."""

    def __init__(self, name: str, requested: float, current: float, texts: list[str]) -> None:
        self.name = name
        self.requested = requested
        self.current = current
        self.texts = list(texts)
        reason = "; ".join(self.texts) if self.texts else "no reason given"
        super().__init__(f"PARAM_SET {name}={requested!r} rejected (value stays {current!r}): {reason}")

    @property
    def reason(self) -> str:
        return "; ".join(self.texts)


class ParamNotFound(ParamError, KeyError):
    """The vehicle did not answer for that parameter name."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


def _command_name(cmd: int) -> str:
    if cmd == MAV_CMD_SIM_CLOCK:
        return "SIM_CLOCK"
    e = mavlink.enums.get("MAV_CMD", {}).get(cmd)
    return e.name if e is not None else f"command {cmd}"


def _f32(v: float) -> float:
    """``v`` rounded to float32, as it travels in MAVLink."""
    return struct.unpack("<f", struct.pack("<f", float(v)))[0]


def decode_param(value: float, param_type: int) -> float | int:
    """PARAM_VALUE.param_value → Python value (PX4 bytewise encoding for integer types)."""
    raw = struct.pack("<f", value)
    if param_type == mavlink.MAV_PARAM_TYPE_INT32:
        return struct.unpack("<i", raw)[0]
    if param_type == mavlink.MAV_PARAM_TYPE_UINT32:
        return struct.unpack("<I", raw)[0]
    if param_type in (mavlink.MAV_PARAM_TYPE_INT16, mavlink.MAV_PARAM_TYPE_UINT16,
                      mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_UINT8):
        fmt = {mavlink.MAV_PARAM_TYPE_INT16: "<h", mavlink.MAV_PARAM_TYPE_UINT16: "<H",
               mavlink.MAV_PARAM_TYPE_INT8: "<b", mavlink.MAV_PARAM_TYPE_UINT8: "<B"}[param_type]
        return struct.unpack(fmt, raw[:struct.calcsize(fmt)])[0]
    return value


def encode_param(value: float, param_type: int) -> float:
    """Python value → the float that goes into PARAM_SET.param_value."""
    if param_type in (mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_REAL64):
        return float(value)
    v = float(value)
    if not math.isfinite(v) or v != round(v):
        raise ParamError(f"{value!r} is not an integer")
    iv = int(round(v))
    fmt = {mavlink.MAV_PARAM_TYPE_INT32: "<i", mavlink.MAV_PARAM_TYPE_UINT32: "<I",
           mavlink.MAV_PARAM_TYPE_INT16: "<h", mavlink.MAV_PARAM_TYPE_UINT16: "<H",
           mavlink.MAV_PARAM_TYPE_INT8: "<b", mavlink.MAV_PARAM_TYPE_UINT8: "<B"}.get(param_type, "<i")
    try:
        raw = struct.pack(fmt, iv)
    except struct.error:
        raise ParamError(f"{value!r} does not fit the parameter's integer type") from None
    return struct.unpack("<f", raw.ljust(4, b"\0"))[0]


def _parse_listen(listen: str) -> str:
    """'127.0.0.1:14550', ':14550', '14550' or a mavutil URL → a mavutil URL."""
    s = str(listen).strip()
    if ":" in s and s.split(":", 1)[0] in ("udpin", "udp", "udpout", "tcp", "tcpin", "udpbcast", "serial"):
        return s
    if s.isdigit():
        return f"udpin:127.0.0.1:{s}"
    host, _, port = s.rpartition(":")
    return f"udpin:{host or '127.0.0.1'}:{port}"


class TextJoiner:
    """STATUSTEXT messages → whole texts: a MAVLink 2 long text comes in 50-character chunks with
    one id (chunk_seq 0, 1, …), and a chunk shorter than 50 characters ends it."""

    def __init__(self) -> None:
        self._chunks: dict[int, list[str]] = {}

    def add(self, m) -> str | None:
        """The whole text once ``m`` completes one, else None."""
        text = m.text if isinstance(m.text, str) else bytes(m.text).decode("utf-8", "replace")
        text = text.rstrip("\0")
        tid = getattr(m, "id", 0)
        if not tid:
            return text
        parts = self._chunks.setdefault(tid, [])
        parts.append(text)
        if len(text) >= 50 and len(parts) < 20:
            return None
        return "".join(self._chunks.pop(tid))


@dataclass
class StatusText:
    sim_time_s: float
    severity: int
    text: str

    def __str__(self) -> str:
        return self.text


class Vehicle:
    """A connection to one vehicle.  See the module docstring.

    ``Vehicle.connect("127.0.0.1:14550")`` binds the UDP port and waits for a heartbeat.
    """

    def __init__(self, conn, *, target_system: int | None = None, target_component: int = 1,
                 keepalive: bool = True, ack_timeout: float = 1.5, retries: int = 3,
                 wall_timeout: float = 60.0) -> None:
        self.conn = conn
        self.target_system = target_system
        self.target_component = target_component
        self.ack_timeout = ack_timeout
        self.retries = retries
        self.wall_timeout = wall_timeout
        self.process: "SitlProcess | None" = None  # set by launch()
        self._send_lock = threading.RLock()
        self._closed = False
        self._listeners: list[Callable[[object], None]] = []
        self._setpoints: dict[str, Callable[[], None]] = {}  # kind → sender (insertion order)
        self._last_sp_send = 0.0
        # telemetry state
        self.heartbeat = None
        self.heartbeat_count = 0
        self.last_heartbeat_wall = 0.0
        self.armed = False
        self.base_mode = 0
        self.custom_mode = 0
        self.system_status = 0
        self.time_boot_ms = 0
        self.time_usec = 0
        self.roll = self.pitch = self.yaw = 0.0
        self.rollspeed = self.pitchspeed = self.yawspeed = 0.0
        self.altitude = 0.0  # m above home (GLOBAL_POSITION_INT.relative_alt)
        self.alt_msl = 0.0
        self.lat = self.lon = 0.0
        self.vz = 0.0  # m/s NED
        self.local_position = None  # (x, y, z, vx, vy, vz) NED
        self.battery_voltage = float("nan")
        self.battery_current = float("nan")
        self.battery_remaining = -1  # %
        self.landed_state = 0
        self.sensors_present = 0
        self.sensors_health = 0
        self.truth = None  # last HIL_STATE_QUATERNION
        self.home = None  # last HOME_POSITION
        self.statustexts: list[StatusText] = []
        self._texts = TextJoiner()
        self.messages: dict[str, object] = {}  # last message of each type
        self.param_types: dict[str, int] = {}
        self.param_cache: dict[str, float | int] = {}
        self.param_count = -1
        # clock
        self.clock_held = False
        self._clock_target_s: float | None = None
        self._clock_ack_s: float | None = None
        self._keepalive_thread = None
        self._stop = threading.Event()
        self._rxq: deque = deque()  # parsed messages not yet taken
        try:
            conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        except (AttributeError, OSError):
            pass
        if keepalive:
            self._keepalive_thread = threading.Thread(target=self._keepalive, name="quad-sitl-keepalive",
                                                      daemon=True)
            self._keepalive_thread.start()

    # ------------------------------------------------------------------ connection
    @classmethod
    def connect(cls, listen: str = "127.0.0.1:14550", timeout: float = 30.0, *, wait: bool = True,
                source_system: int = 255, source_component: int = 190, signing_key: bytes | str | None = None,
                **kw) -> "Vehicle":
        """Bind ``listen`` (host:port or a mavutil URL) and wait for the autopilot's heartbeat.

        With ``wait=False`` it returns at once (call :meth:`wait_heartbeat` later).  A URL with
        port 0 binds an ephemeral port; :attr:`local_port` tells which.  ``signing_key`` (32
        bytes, or a key file's path: see simlink.signing) signs everything sent and accepts
        only messages signed with it.
        """
        url = _parse_listen(listen)
        conn = mavutil.mavlink_connection(url, source_system=source_system, source_component=source_component,
                                          autoreconnect=False)
        if signing_key is not None:
            from simlink.signing import load_signing_key, signing_timestamp

            key = signing_key if isinstance(signing_key, bytes) else load_signing_key(signing_key)
            # a link id of its own: the receiver keeps one timestamp per (link id, system, component),
            # so two clients with the same ids and link id would lock each other out as replays
            try:
                port = conn.port.getsockname()[1]
            except (AttributeError, OSError):
                port = 0
            conn.setup_signing(key, sign_outgoing=True, initial_timestamp=signing_timestamp(),
                               link_id=1 + (os.getpid() * 7919 + port) % 255)
        v = cls(conn, **kw)
        if wait:
            try:
                v.wait_heartbeat(timeout)
            except BaseException:
                v.close()
                raise
        return v

    @property
    def local_port(self) -> int | None:
        try:
            return self.conn.port.getsockname()[1]
        except (AttributeError, OSError):
            return None

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._keepalive_thread is not None:
            self._keepalive_thread.join(timeout=2.0)
        with self._send_lock:
            try:
                self.conn.close()
            except Exception:
                pass

    def shutdown(self, timeout: float = 5.0) -> int | None:
        """Close the connection and stop the processes :func:`launch` started (if any)."""
        self.close()
        return self.process.stop(timeout) if self.process is not None else None

    def __enter__(self) -> "Vehicle":
        return self

    def __exit__(self, *exc) -> None:
        self.shutdown()

    def add_listener(self, fn: Callable[[object], None]) -> Callable[[object], None]:
        """Call ``fn(msg)`` for every message from the vehicle (after the state is updated)."""
        self._listeners.append(fn)
        return fn

    def remove_listener(self, fn) -> None:
        if fn in self._listeners:
            self._listeners.remove(fn)

    # ------------------------------------------------------------------ receiving
    def _recv_one(self, timeout: float):
        """One parsed message (any source), or None after ``timeout`` wall seconds."""
        q = self._rxq
        if q:
            return q.popleft()
        if self._read_datagram() or timeout <= 0:
            return q.popleft() if q else None
        try:
            r, _, _ = select.select([self.conn.port], [], [], timeout)
        except (OSError, ValueError):
            return None
        if r:
            self._read_datagram()
        return q.popleft() if q else None

    def _read_datagram(self) -> bool:
        """Parse one waiting datagram into the receive queue (False: none waiting).

        What ``mavfile.recv_msg`` does for a UDP link, without its per-message bookkeeping
        (``post_message``: per-system message tables, loss counts, parameter caches), which
        this client keeps itself; ``message_hooks`` (the tlog writer) are still called."""
        c = self.conn
        if not isinstance(c, mavutil.mavudp):  # another kind of link: pymavlink's own path
            m = c.recv_msg()
            if m is not None:
                self._rxq.append(m)
            return m is not None
        try:
            data, addr = c.port.recvfrom(65535)
        except OSError:  # nothing waiting (EAGAIN), interrupted, or ICMP port unreachable
            return False
        if getattr(c, "udp_server", False) and addr not in c.clients:
            c.clients.add(addr)  # where mavudp.write sends (the FC's link address)
            c.clients_last_alive[addr] = time.time()
        msgs = c.mav.parse_buffer(data)
        if not msgs:
            return True
        hooks = c.message_hooks
        for m in msgs:
            for h in hooks:
                h(c, m)
        self._rxq.extend(msgs)
        return True

    def pump(self, timeout: float = 0.0, until: Callable[[object], bool] | None = None):
        """Process incoming messages for up to ``timeout`` wall seconds (0: what is queued).

        With ``until``, return the first message for which ``until(msg)`` is true (else None).
        """
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            m = self._recv_one(max(left, 0.0))
            if m is None:
                if left <= 0:
                    return None
                continue
            if not self._accept(m):
                continue
            if until is not None and until(m):
                return m

    def _accept(self, m) -> bool:
        """Update the state from ``m``; False if it is not from our vehicle."""
        t = m.get_type()
        if t == "BAD_DATA":
            return False
        src = m.get_srcSystem()
        if t == "HEARTBEAT":
            if m.type == mavlink.MAV_TYPE_GCS or m.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
                return False
            if self.target_system is None:
                self.target_system = src
                self.target_component = m.get_srcComponent()
        if self.target_system is None or src != self.target_system:
            return False
        self.messages[t] = m
        h = getattr(self, "_on_" + t, None)
        if h is not None:
            h(m)
        tb = getattr(m, "time_boot_ms", None)
        if tb is not None and t not in ("SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED"):
            if tb >= self.time_boot_ms or tb + 5000 < self.time_boot_ms:
                self.time_boot_ms = int(tb)
        for fn in list(self._listeners):
            fn(m)
        return True

    def _on_HEARTBEAT(self, m) -> None:
        self.heartbeat = m
        self.heartbeat_count += 1
        self.last_heartbeat_wall = time.monotonic()
        self.base_mode = m.base_mode
        self.custom_mode = m.custom_mode
        self.system_status = m.system_status
        self.armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def _on_ATTITUDE(self, m) -> None:
        self.roll, self.pitch, self.yaw = m.roll, m.pitch, m.yaw
        self.rollspeed, self.pitchspeed, self.yawspeed = m.rollspeed, m.pitchspeed, m.yawspeed

    def _on_GLOBAL_POSITION_INT(self, m) -> None:
        self.altitude = m.relative_alt / 1000.0
        self.alt_msl = m.alt / 1000.0
        self.lat, self.lon = m.lat * 1e-7, m.lon * 1e-7
        self.vz = m.vz / 100.0

    def _on_LOCAL_POSITION_NED(self, m) -> None:
        self.local_position = (m.x, m.y, m.z, m.vx, m.vy, m.vz)

    def _on_SYS_STATUS(self, m) -> None:
        if m.voltage_battery != 65535:
            self.battery_voltage = m.voltage_battery / 1000.0
        if m.current_battery >= 0:
            self.battery_current = m.current_battery / 100.0
        self.battery_remaining = m.battery_remaining
        self.sensors_present = m.onboard_control_sensors_present
        self.sensors_health = m.onboard_control_sensors_health

    def _on_BATTERY_STATUS(self, m) -> None:
        cells = [v for v in m.voltages if v != 65535]
        if cells:
            self.battery_voltage = sum(cells) / 1000.0
        if m.current_battery >= 0:
            self.battery_current = m.current_battery / 100.0
        if m.battery_remaining >= 0:
            self.battery_remaining = m.battery_remaining

    def _on_EXTENDED_SYS_STATE(self, m) -> None:
        self.landed_state = m.landed_state

    def _on_STATUSTEXT(self, m) -> None:
        text = self._texts.add(m)
        if text is not None:
            self.statustexts.append(StatusText(self.sim_time_s, m.severity, text))

    def _on_HIL_STATE_QUATERNION(self, m) -> None:
        self.truth = m
        self.time_usec = max(self.time_usec, int(m.time_usec))

    def _on_HOME_POSITION(self, m) -> None:
        self.home = m

    def _on_SYSTEM_TIME(self, m) -> None:
        pass

    def _on_PARAM_VALUE(self, m) -> None:
        name = m.param_id if isinstance(m.param_id, str) else bytes(m.param_id).decode("ascii", "replace")
        name = name.rstrip("\0")
        self.param_types[name] = m.param_type
        self.param_cache[name] = decode_param(m.param_value, m.param_type)
        self.param_count = m.param_count

    # ------------------------------------------------------------------ state views
    @property
    def sim_time_s(self) -> float:
        """Simulated time from telemetry (time_boot_ms), or the clock's last hold time if later."""
        t = self.time_boot_ms / 1000.0
        if self._clock_ack_s is not None and self._clock_ack_s > t:
            t = self._clock_ack_s
        return t

    @property
    def mode(self) -> Mode | None:
        return mode_from_px4(self.custom_mode) if self.heartbeat is not None else None

    @property
    def mode_name(self) -> str:
        m = self.mode
        if m is not None:
            return MODE_NAMES[m]
        return f"custom_mode 0x{self.custom_mode:08x}" if self.heartbeat is not None else "UNKNOWN"

    @property
    def landed_state_name(self) -> str:
        return LANDED_STATE_NAMES.get(self.landed_state, str(self.landed_state))

    @property
    def landed(self) -> bool:
        return self.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND

    @property
    def prearm_ok(self) -> bool | None:
        """SYS_STATUS pre-arm bit (None if the vehicle does not report it)."""
        bit = mavlink.MAV_SYS_STATUS_PREARM_CHECK
        if not self.sensors_present & bit:
            return None
        return bool(self.sensors_health & bit)

    @property
    def attitude_deg(self) -> tuple[float, float, float]:
        return math.degrees(self.roll), math.degrees(self.pitch), math.degrees(self.yaw)

    @property
    def rates_dps(self) -> tuple[float, float, float]:
        return math.degrees(self.rollspeed), math.degrees(self.pitchspeed), math.degrees(self.yawspeed)

    def texts(self, since: int = 0) -> list[str]:
        return [s.text for s in self.statustexts[since:]]

    def state(self) -> str:
        """One line describing the vehicle (used in error messages)."""
        r, p, y = self.attitude_deg
        last = "; ".join(self.texts()[-3:])
        return (f"t={self.sim_time_s:.3f}s armed={self.armed} mode={self.mode_name} alt={self.altitude:.2f}m "
                f"vz={self.vz:.2f}m/s att=({r:.1f},{p:.1f},{y:.1f})deg landed={self.landed_state_name} "
                f"batt={self.battery_voltage:.2f}V/{self.battery_remaining}% last texts: [{last}]")

    def _log_note(self) -> str:
        p = self.process
        return f"; log {p.log_path}:\n{p.log_tail(30)}" if p is not None else ""

    def __repr__(self) -> str:
        return f"<Vehicle sys={self.target_system} {self.state()}>"

    # ------------------------------------------------------------------ sending
    def _send(self, msg) -> None:
        with self._send_lock:
            if self._closed:
                raise VehicleError("connection closed")
            self.conn.mav.send(msg)

    def _tgt(self) -> tuple[int, int]:
        if self.target_system is None:
            raise VehicleError("no heartbeat from a vehicle yet (call wait_heartbeat)")
        return self.target_system, self.target_component

    def send_heartbeat(self) -> None:
        self._send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                     mavlink.MAV_STATE_ACTIVE, 3))

    def _keepalive(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            try:
                if now >= next_hb:
                    next_hb = now + 1.0
                    self.send_heartbeat()
                if self._setpoints and now - self._last_sp_send >= 0.2 and self.target_system is not None:
                    self.resend_setpoints()
            except Exception:
                pass
            self._stop.wait(0.05)

    def wait_heartbeat(self, timeout: float = 30.0):
        """Wait (wall seconds) for the autopilot's heartbeat; returns it."""
        deadline = time.monotonic() + timeout
        n0 = self.heartbeat_count
        while time.monotonic() < deadline:
            if self._send_lock.acquire(timeout=0.1):
                try:
                    if not self._closed:
                        self.conn.mav.send(mavlink.MAVLink_heartbeat_message(
                            mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, mavlink.MAV_STATE_ACTIVE, 3))
                finally:
                    self._send_lock.release()
            m = self.pump(min(0.5, max(0.0, deadline - time.monotonic())),
                          until=lambda m: m.get_type() == "HEARTBEAT")
            if m is not None or self.heartbeat_count > n0:
                return self.heartbeat
        raise LinkTimeout(f"no heartbeat within {timeout:g} s on {self.conn.address}")

    # ------------------------------------------------------------------ commands
    def command_long(self, command: int, p1: float = 0, p2: float = 0, p3: float = 0, p4: float = 0,
                     p5: float = 0, p6: float = 0, p7: float = 0, *, timeout: float | None = None,
                     retries: int | None = None, accept_in_progress: bool = True, what: str | None = None):
        """Send COMMAND_LONG and wait for its COMMAND_ACK; returns the ack.

        Raises :class:`CommandDenied` / :class:`CommandUnsupported` with the STATUSTEXTs that
        arrived around the ack, :class:`LinkTimeout` if no ack came after ``retries`` sends.
        """
        ts, tc = self._tgt()
        timeout = self.ack_timeout if timeout is None else timeout
        retries = self.retries if retries is None else retries
        n_text0 = len(self.statustexts)
        ack = None
        for attempt in range(max(1, retries)):
            self._send(mavlink.MAVLink_command_long_message(ts, tc, command, attempt, p1, p2, p3, p4, p5, p6, p7))
            ack = self.pump(timeout, until=lambda m: m.get_type() == "COMMAND_ACK" and m.command == command)
            if ack is not None:
                break
        if ack is None:
            raise LinkTimeout(f"{what or _command_name(command)}: no COMMAND_ACK after {retries} tries "
                              f"({self.state()}){self._log_note()}")
        res = ack.result
        if res == mavlink.MAV_RESULT_ACCEPTED or (res == mavlink.MAV_RESULT_IN_PROGRESS and accept_in_progress):
            return ack
        texts = self._collect_texts(n_text0)
        cls = CommandUnsupported if res == mavlink.MAV_RESULT_UNSUPPORTED else CommandDenied
        raise cls(command, res, texts, what)

    def _collect_texts(self, since: int, wait: float = 0.5) -> list[str]:
        """STATUSTEXTs since index ``since``; waits up to ``wait`` wall s for one if none yet."""
        if len(self.statustexts) > since:
            self.pump(0.02)
        else:
            self.pump(wait, until=lambda m: m.get_type() == "STATUSTEXT")
            self.pump(0.02)
        return self.texts(since)

    def arm(self, force: bool = False):
        """ARM (``force``: skip the pre-arm checks with 21196).  Raises CommandDenied with the reason."""
        ack = self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, FORCE_MAGIC if force else 0, what="ARM")
        self.armed = True
        return ack

    def disarm(self, force: bool = False):
        ack = self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, FORCE_MAGIC if force else 0, what="DISARM")
        self.armed = False
        self.clear_setpoints()
        return ack

    def arm_when_ready(self, sim_timeout_s: float = 15.0, step_s: float = 0.5, force: bool = False):
        """Try to arm every ``step_s`` simulated seconds until it is accepted.

        With the clock held the attempts happen at exact simulated times (deterministic).
        Raises the last :class:`CommandDenied` once ``sim_timeout_s`` has passed.
        """
        t_end = self.sim_time_s + sim_timeout_s
        while True:
            try:
                return self.arm(force=force)
            except CommandDenied as e:
                if self.sim_time_s + 1e-9 >= t_end:
                    raise CommandDenied(e.command, e.result, e.texts,
                                        f"ARM (not ready after {sim_timeout_s:g} s simulated)") from None
                self._advance(min(step_s, t_end - self.sim_time_s))

    def set_mode(self, mode: Mode | str | int):
        """DO_SET_MODE with PX4 custom mode.  ``mode``: a Mode, a name ('OFFBOARD', 'AUTO.LAND',
        'hold', ...) or a raw PX4 custom_mode int.  For OFFBOARD the active setpoint is sent first."""
        m = self._resolve_mode(mode)
        cm = px4_custom_mode(m) if isinstance(m, Mode) else int(m)
        main, sub = (cm >> 16) & 0xFF, (cm >> 24) & 0xFF
        name = MODE_NAMES[m] if isinstance(m, Mode) else f"custom_mode 0x{cm:08x}"
        if m == Mode.OFFBOARD:
            self.resend_setpoints()
        ack = self.command_long(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub,
                                what=f"set mode {name}")
        self.custom_mode = cm
        if isinstance(m, Mode):
            if m != Mode.OFFBOARD:
                self.clear_setpoints()
        return ack

    @staticmethod
    def _resolve_mode(mode) -> Mode | int:
        if isinstance(mode, Mode):
            return mode
        if isinstance(mode, str):
            m = mode_from_name(mode)
            if m is None:
                n = mode.strip().upper().replace("_", ".")
                if n in PX4_MAIN:
                    return PX4_MAIN[n] << 16
                if n.startswith("AUTO.") and n[5:] in PX4_AUTO_SUB:
                    return (4 << 16) | (PX4_AUTO_SUB[n[5:]] << 24)
                raise ValueError(f"unknown mode {mode!r}; known: {', '.join(MODE_NAMES.values())}")
            return m
        return int(mode)

    def takeoff(self, alt_m: float):
        """NAV_TAKEOFF to ``alt_m`` above home (AUTO.TAKEOFF, then AUTO.LOITER)."""
        self.clear_setpoints()
        return self.command_long(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), float("nan"), float("nan"),
                                 float(alt_m), what=f"TAKEOFF to {alt_m:g} m")

    def land(self):
        """NAV_LAND here (AUTO.LAND)."""
        self.clear_setpoints()
        return self.command_long(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, float("nan"), float("nan"), float("nan"),
                                 float("nan"), what="LAND")

    def set_message_interval(self, msg_id: int | str, hz: float | None):
        """Stream ``msg_id`` (id or name) at ``hz``; 0 stops it, None restores the default."""
        mid = self._msg_id(msg_id)
        if hz is None:
            interval = 0
        elif hz <= 0:
            interval = -1
        else:
            interval = 1e6 / hz
        return self.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mid, interval,
                                 what=f"SET_MESSAGE_INTERVAL {msg_id}")

    def request_message(self, msg_id: int | str, wait: bool = True, timeout: float = 2.0):
        """REQUEST_MESSAGE; with ``wait`` returns the message that answered it."""
        mid = self._msg_id(msg_id)
        ack = self.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, mid, what=f"REQUEST_MESSAGE {msg_id}")
        if not wait:
            return ack
        name = mavlink.mavlink_map[mid].msgname if mid in mavlink.mavlink_map else None
        m = self.messages.get(name) if name else None
        got = self.pump(timeout, until=lambda x: x.get_msgId() == mid)
        return got or m

    @staticmethod
    def _msg_id(msg_id: int | str) -> int:
        if isinstance(msg_id, str):
            mid = getattr(mavlink, "MAVLINK_MSG_ID_" + msg_id.upper(), None)
            if mid is None:
                raise ValueError(f"unknown message {msg_id!r}")
            return mid
        return int(msg_id)

    # ------------------------------------------------------------------ setpoints
    def _set_setpoint(self, kind: str, sender: Callable[[], None]) -> None:
        with self._send_lock:
            self._setpoints.pop(kind, None)
            self._setpoints[kind] = sender
            sender()
            self._last_sp_send = time.monotonic()

    def resend_setpoints(self) -> None:
        """Send every active offboard setpoint again (the firmware needs them at ≥ 1 Hz wall)."""
        with self._send_lock:
            for s in list(self._setpoints.values()):
                s()
            self._last_sp_send = time.monotonic()

    def clear_setpoints(self) -> None:
        """Stop streaming offboard setpoints (the vehicle leaves OFFBOARD after 1 s wall)."""
        with self._send_lock:
            self._setpoints.clear()

    @property
    def setpoint_active(self) -> bool:
        return bool(self._setpoints)

    def _att_target(self, mask: int, q, rates, thrust: float | None) -> Callable[[], None]:
        ts, tc = self._tgt()
        q = [float(v) for v in q]
        rates = [float(v) for v in rates]
        th = 0.0 if thrust is None else float(thrust)

        def send() -> None:
            self._send(mavlink.MAVLink_set_attitude_target_message(
                int(self.sim_time_s * 1000) & 0xFFFFFFFF, ts, tc, mask, q, rates[0], rates[1], rates[2], th))
        return send

    def send_rates(self, roll: float, pitch: float, yaw: float, thrust: float | None = None) -> None:
        """OFFBOARD body rates in rad/s (FRD); ``thrust`` collective 0..1 (hover ≈ 0.214) or
        None for altitude hold.  Keeps being re-sent until another setpoint or clear_setpoints."""
        mask = 128 | (64 if thrust is None else 0)
        self._set_setpoint("attitude", self._att_target(mask, (1.0, 0.0, 0.0, 0.0), (roll, pitch, yaw), thrust))

    def send_rates_dps(self, roll: float, pitch: float, yaw: float, thrust: float | None = None) -> None:
        """:meth:`send_rates` in deg/s."""
        self.send_rates(math.radians(roll), math.radians(pitch), math.radians(yaw), thrust)

    def send_attitude(self, roll: float, pitch: float, yaw: float, thrust: float | None = None,
                      degrees: bool = False) -> None:
        """OFFBOARD attitude (Euler angles, rad unless ``degrees``); thrust as in send_rates."""
        if degrees:
            roll, pitch, yaw = math.radians(roll), math.radians(pitch), math.radians(yaw)
        mask = 7 | (64 if thrust is None else 0)
        self._set_setpoint("attitude", self._att_target(mask, list(euler_to_quat(roll, pitch, yaw)), (0, 0, 0), thrust))

    def send_attitude_deg(self, roll: float, pitch: float, yaw: float, thrust: float | None = None) -> None:
        self.send_attitude(roll, pitch, yaw, thrust, degrees=True)

    def send_position_target(self, z: float | None = None, vz: float | None = None, x: float | None = None,
                             y: float | None = None) -> None:
        """SET_POSITION_TARGET_LOCAL_NED: ``z`` m NED (−20 = 20 m up), ``vz`` m/s NED, optional x, y."""
        if z is None and vz is None and x is None and y is None:
            raise ValueError("give at least one of z, vz, x, y")
        if (x is None) != (y is None):
            raise ValueError("give x and y together")
        ts, tc = self._tgt()
        mask = 1 | 2 | 4 | 8 | 16 | 32 | 64 | 128 | 256 | 1024 | 2048
        if x is not None:
            mask &= ~3
        if z is not None:
            mask &= ~4
        if vz is not None:
            mask &= ~32
        vals = [0.0 if v is None else float(v) for v in (x, y, z, vz)]

        def send() -> None:
            self._send(mavlink.MAVLink_set_position_target_local_ned_message(
                int(self.sim_time_s * 1000) & 0xFFFFFFFF, ts, tc, mavlink.MAV_FRAME_LOCAL_NED, mask,
                vals[0], vals[1], vals[2], 0.0, 0.0, vals[3], 0.0, 0.0, 0.0, 0.0, 0.0))
        self._set_setpoint("position", send)

    def send_altitude_target(self, alt_m: float) -> None:
        """OFFBOARD altitude above home (m, up positive)."""
        self.send_position_target(z=-float(alt_m))

    def manual_control(self, x: float = 0, y: float = 0, z: float = 500, r: float = 0, stream: bool = False) -> None:
        """MANUAL_CONTROL (x pitch, y roll, r yaw in −1000..1000, z throttle 0..1000).
        With ``stream`` it is re-sent like an offboard setpoint."""
        ts, _ = self._tgt()
        vals = [int(round(v)) for v in (x, y, z, r)]

        def send() -> None:
            self._send(mavlink.MAVLink_manual_control_message(ts, vals[0], vals[1], vals[2], vals[3], 0))
        if stream:
            self._set_setpoint("manual", send)
        else:
            send()

    # ------------------------------------------------------------------ parameters
    def _param_id(self, name: str) -> str:
        if not name or len(name) > 16:
            raise ParamError(f"parameter name {name!r}: must be 1..16 characters")
        return name

    def _wait_param(self, name: str | None, index: int | None, timeout: float):
        def match(m) -> bool:
            if m.get_type() != "PARAM_VALUE":
                return False
            pid = m.param_id.rstrip("\0") if isinstance(m.param_id, str) else m.param_id
            if name is not None:
                return pid == name
            return m.param_index == index
        return self.pump(timeout, until=match)

    def get_param(self, name: str, timeout: float | None = None, retries: int | None = None) -> float | int:
        """PARAM_REQUEST_READ by name; ints are decoded from PX4's bytewise encoding."""
        ts, tc = self._tgt()
        name = self._param_id(name)
        timeout = self.ack_timeout if timeout is None else timeout
        n_text0 = len(self.statustexts)
        for _ in range(max(1, self.retries if retries is None else retries)):
            self._send(mavlink.MAVLink_param_request_read_message(ts, tc, name.encode("ascii"), -1))
            m = self._wait_param(name, None, timeout)
            if m is not None:
                return self.param_cache[name]
        texts = self.texts(n_text0)
        raise ParamNotFound(f"parameter {name}: no PARAM_VALUE" + (f": {'; '.join(texts)}" if texts else ""))

    def get_param_by_index(self, index: int, timeout: float | None = None) -> tuple[str, float | int]:
        ts, tc = self._tgt()
        timeout = self.ack_timeout if timeout is None else timeout
        for _ in range(max(1, self.retries)):
            self._send(mavlink.MAVLink_param_request_read_message(ts, tc, b"", int(index)))
            m = self._wait_param(None, index, timeout)
            if m is not None:
                name = m.param_id.rstrip("\0")
                return name, self.param_cache[name]
        raise ParamNotFound(f"parameter index {index}: no PARAM_VALUE")

    def set_param(self, name: str, value: float | int, timeout: float | None = None) -> float | int:
        """PARAM_SET; returns the stored value.  Raises :class:`ParamRejected` with the vehicle's
        reason when the answer carries a different (the old) value."""
        ts, tc = self._tgt()
        name = self._param_id(name)
        ptype = self.param_types.get(name)
        if ptype is None:
            self.get_param(name)
            ptype = self.param_types[name]
        timeout = self.ack_timeout if timeout is None else timeout
        wire = encode_param(value, ptype)
        n_text0 = len(self.statustexts)
        m = None
        for _ in range(max(1, self.retries)):
            self._send(mavlink.MAVLink_param_set_message(ts, tc, name.encode("ascii"), wire, ptype))
            m = self._wait_param(name, None, timeout)
            if m is not None:
                break
        if m is None:
            raise LinkTimeout(f"PARAM_SET {name}: no PARAM_VALUE after {self.retries} tries")
        got = self.param_cache[name]
        if ptype in (mavlink.MAV_PARAM_TYPE_REAL32, mavlink.MAV_PARAM_TYPE_REAL64):
            want = _f32(value)
            ok = (got == want) or (math.isnan(got) and math.isnan(want))
        else:
            ok = got == int(round(float(value)))
        if not ok:
            raise ParamRejected(name, value, got, self._collect_texts(n_text0))
        return got

    def params(self, timeout: float = 30.0, quiet: float = 1.0, rounds: int = 5) -> dict[str, float | int]:
        """Download the full parameter list (PARAM_REQUEST_LIST), asking again by index for the
        ones that did not arrive.  Returns {name: value} in index order."""
        ts, tc = self._tgt()
        by_index: dict[int, str] = {}
        count = [-1]

        def collect(m) -> bool:
            if m.get_type() == "PARAM_VALUE" and 0 <= m.param_index < 65535:
                by_index[m.param_index] = m.param_id.rstrip("\0")
                count[0] = m.param_count
                return False
            return False

        self.add_listener(collect)
        try:
            deadline = time.monotonic() + timeout
            self._send(mavlink.MAVLink_param_request_list_message(ts, tc))
            last_n, last_change = -1, time.monotonic()
            while time.monotonic() < deadline:
                self.pump(0.05)
                n = len(by_index)
                if n != last_n:
                    last_n, last_change = n, time.monotonic()
                if count[0] >= 0 and n >= count[0]:
                    break
                if time.monotonic() - last_change > quiet:
                    break
            if count[0] < 0:
                raise LinkTimeout(f"PARAM_REQUEST_LIST: no PARAM_VALUE within {quiet:g} s")
            for _ in range(rounds):
                missing = [i for i in range(count[0]) if i not in by_index]
                if not missing or time.monotonic() >= deadline:
                    break
                for i in missing:
                    self._send(mavlink.MAVLink_param_request_read_message(ts, tc, b"", i))
                    self._wait_param(None, i, min(self.ack_timeout, max(0.0, deadline - time.monotonic())))
            missing = [i for i in range(count[0]) if i not in by_index]
            if missing:
                raise ParamError(f"parameter download incomplete: {len(missing)} of {count[0]} missing "
                                 f"(indices {missing[:10]}...)")
        finally:
            self.remove_listener(collect)
        return {by_index[i]: self.param_cache[by_index[i]] for i in range(count[0])}

    # ------------------------------------------------------------------ simulated clock
    def _clock(self, action: int, t_s: float = 0.0, wall_timeout: float | None = None):
        """SIM_CLOCK command: wait for the IN_PROGRESS ack and, for hold / run-until, the final
        ACCEPTED ack; returns it (None for run-free)."""
        wall_timeout = self.wall_timeout if wall_timeout is None else wall_timeout
        ack = self.command_long(MAV_CMD_SIM_CLOCK, action, t_s, what="SIM_CLOCK")
        if action == CLOCK_RUN_FREE:
            self.clock_held = False
            self._clock_target_s = None
            return ack
        def final(a) -> bool:
            if a.result != mavlink.MAV_RESULT_ACCEPTED:
                return False
            rp2 = getattr(a, "result_param2", 0) or 0
            # a late final ack of an earlier (re-sent) run-until is not ours
            return not (action == CLOCK_RUN_UNTIL and rp2 < (t_s - 0.01) * 1000.0)

        deadline = time.monotonic() + wall_timeout
        while not final(ack):
            left = deadline - time.monotonic()
            if self.process is not None and not self.process.alive:
                raise VehicleError(f"SIM_CLOCK: quad-sitl up exited (code {self.process.proc.returncode}) "
                                   f"({self.state()}){self._log_note()}")
            if left <= 0:
                raise LinkTimeout(f"SIM_CLOCK: the simulation did not reach the hold "
                                  f"{'at %.3f s ' % t_s if action == CLOCK_RUN_UNTIL else ''}within "
                                  f"{wall_timeout:g} s wall ({self.state()}){self._log_note()}")
            if self._setpoints and time.monotonic() - self._last_sp_send > 0.3:
                self.resend_setpoints()
            got = self.pump(min(left, 0.25), until=lambda m: m.get_type() == "COMMAND_ACK"
                            and m.command == MAV_CMD_SIM_CLOCK)
            if got is None:
                continue
            if got.result not in (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_IN_PROGRESS):
                raise CommandDenied(MAV_CMD_SIM_CLOCK, got.result, self._collect_texts(len(self.statustexts)),
                                    "SIM_CLOCK")
            ack = got
        self.pump(0.0)  # whatever telemetry is already queued
        rp2 = getattr(ack, "result_param2", 0) or 0
        self._clock_ack_s = rp2 / 1000.0 if rp2 > 0 else self.time_boot_ms / 1000.0
        self.clock_held = True
        if action == CLOCK_RUN_UNTIL:
            self._clock_target_s = float(t_s) if abs(self._clock_ack_s - t_s) < 0.05 else self._clock_ack_s
        else:
            self._clock_target_s = self._clock_ack_s
        return ack

    @property
    def clock_time_s(self) -> float:
        """Where the held clock stands (the last run_until target); telemetry time otherwise."""
        if self.clock_held and self._clock_target_s is not None:
            return self._clock_target_s
        return self.sim_time_s

    def inject_fault(self, spec: str):
        """Plant fault injection through the FC (SIM_FAULT, COMMAND_LONG 31011): ``spec`` as on the
        command line, 'motor2=0.5@30', 'gyro_stuck@20', 'baro_frozen', 'gps_lost', 'clear'; without
        '@T' it applies now.  Raises CommandDenied with the vehicle's reason."""
        from plant.faults import KIND_CODE, parse_fault

        now = "@" not in spec
        f = parse_fault(spec + "@0" if now else spec)
        return self.command_long(31011, KIND_CODE[f.kind], f.value, f.motor, float("nan") if now else f.t_s,
                                 what=f"SIM_FAULT {spec}")

    def hold(self):
        """Hold the simulation now."""
        return self._clock(CLOCK_HOLD)

    def run_free(self):
        """Let the simulation run freely (at the speed it was started with)."""
        return self._clock(CLOCK_RUN_FREE)

    def run_until(self, t_sim_s: float, chunk_s: float = 0.5, predicate: Callable[["Vehicle"], bool] | None = None,
                  wall_timeout: float | None = None) -> bool:
        """Run the simulation to simulated time ``t_sim_s`` and hold it there.

        While an offboard setpoint is active it runs in chunks of at most ``chunk_s`` and sends
        the setpoint again before each chunk.  With ``predicate``, stops at the end of the
        first chunk in which it held on some message and returns True (else False).
        """
        hit = [False]
        if predicate is not None:
            if predicate(self):
                return True

            def watch(_m) -> None:
                if not hit[0] and predicate(self):
                    hit[0] = True
            self.add_listener(watch)
        try:
            while True:
                base = self.clock_time_s
                if base >= t_sim_s - 1e-9:
                    break
                nxt = t_sim_s
                if self._setpoints or predicate is not None:
                    nxt = min(t_sim_s, base + chunk_s)
                    if t_sim_s - nxt < 1e-6:
                        nxt = t_sim_s
                if self._setpoints:
                    self.resend_setpoints()
                self._clock(CLOCK_RUN_UNTIL, nxt, wall_timeout)
                if self.clock_time_s < nxt - 1e-6:
                    # the simulation held early (should not happen): stop rather than spin
                    break
                if hit[0]:
                    return True
        finally:
            if predicate is not None:
                self.remove_listener(watch)
        return hit[0]

    def run_for(self, seconds: float, chunk_s: float = 0.5) -> None:
        """Run ``seconds`` of simulated time from where the clock stands, then hold."""
        self.run_until(self.clock_time_s + seconds, chunk_s)

    def _advance(self, seconds: float) -> None:
        """Let ``seconds`` of simulated time pass: run the held clock, or watch a free one."""
        if self.clock_held:
            self.run_for(seconds)
        else:
            t_end = self.sim_time_s + seconds
            deadline = time.monotonic() + self.wall_timeout
            while self.sim_time_s < t_end:
                if time.monotonic() > deadline:
                    raise LinkTimeout(f"simulated time stuck at {self.sim_time_s:.3f} s ({self.state()})")
                self.pump(0.1)

    def wait_until(self, predicate: Callable[["Vehicle"], bool], sim_timeout_s: float,
                   wall_timeout_s: float = 60.0, step_s: float = 0.1, what: str | None = None) -> "Vehicle":
        """Wait until ``predicate(vehicle)`` holds, evaluated after every incoming message.

        A held clock is advanced in chunks of ``step_s`` (returns at the end of the chunk in
        which the predicate first held); a free clock is watched.  Raises TimeoutError with the
        last state when ``sim_timeout_s`` of simulated time pass, LinkTimeout after
        ``wall_timeout_s`` of wall time (a hang guard).
        """
        desc = what or getattr(predicate, "__name__", "condition")
        self.pump(0.0)
        if predicate(self):
            return self
        wall_deadline = time.monotonic() + wall_timeout_s
        if self.clock_held:
            t_end = self.clock_time_s + sim_timeout_s
            while self.clock_time_s < t_end - 1e-9:
                left = wall_deadline - time.monotonic()
                if left <= 0:
                    raise LinkTimeout(f"wait_until({desc}): {wall_timeout_s:g} s wall passed "
                                      f"({self.state()}){self._log_note()}")
                if self.run_until(min(t_end, self.clock_time_s + step_s), chunk_s=step_s, predicate=predicate,
                                  wall_timeout=left):
                    return self
            if predicate(self):
                return self
        else:
            t_end = self.sim_time_s + sim_timeout_s
            hit = [False]

            def watch(_m) -> None:
                if not hit[0] and predicate(self):
                    hit[0] = True
            self.add_listener(watch)
            try:
                while not hit[0]:
                    if self.sim_time_s > t_end:
                        break
                    if time.monotonic() > wall_deadline:
                        raise LinkTimeout(f"wait_until({desc}): {wall_timeout_s:g} s wall passed "
                                          f"({self.state()}){self._log_note()}")
                    if self._setpoints and time.monotonic() - self._last_sp_send > 0.3:
                        self.resend_setpoints()
                    self.pump(0.1)
            finally:
                self.remove_listener(watch)
            if hit[0]:
                return self
        raise TimeoutError(f"wait_until({desc}): not true after {sim_timeout_s:g} s simulated; last state: "
                           f"{self.state()}")

    def wait_disarmed(self, sim_timeout_s: float = 60.0) -> "Vehicle":
        return self.wait_until(lambda v: not v.armed, sim_timeout_s, what="disarmed")

    def wait_altitude(self, alt_m: float, tol_m: float = 0.3, sim_timeout_s: float = 30.0) -> "Vehicle":
        return self.wait_until(lambda v: abs(v.altitude - alt_m) <= tol_m, sim_timeout_s,
                               what=f"altitude {alt_m:g}±{tol_m:g} m")

    def wait_mode(self, mode: Mode | str, sim_timeout_s: float = 10.0) -> "Vehicle":
        m = self._resolve_mode(mode)
        return self.wait_until(lambda v: v.mode == m, sim_timeout_s, what=f"mode {mode}")


Client = Vehicle


def connect(listen: str = "127.0.0.1:14550", timeout: float = 30.0, **kw) -> Vehicle:
    """Shorthand for :meth:`Vehicle.connect`."""
    return Vehicle.connect(listen, timeout, **kw)


__all__ = [
    "Vehicle", "Client", "connect", "VehicleError", "LinkTimeout", "CommandError", "CommandDenied",
    "CommandUnsupported", "ParamError", "ParamRejected", "ParamNotFound", "StatusText", "decode_param",
    "encode_param", "MAV_CMD_SIM_CLOCK", "HIL_STATE_QUATERNION_ID", "FORCE_MAGIC", "launch", "SitlProcess",
    "free_udp_port",
    "free_udp_ports",
]



# ---------------------------------------------------------------------- launching `quad-sitl up`
def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port that was free a moment ago (bind port 0, read it, close)."""
    return free_udp_ports(1, host)[0]


def free_udp_ports(n: int, host: str = "127.0.0.1") -> list[int]:
    """``n`` distinct UDP ports that were free a moment ago: all bound at once (so the kernel
    cannot hand out one twice), read, then closed.  Another program may still take one before it
    is used: :func:`launch` starts again on new ports when that happens."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            socks.append(s)
            s.bind((host, 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


class SitlProcess:
    """A running ``python -m gcs_tools.cli up`` (its own process group) and its log file."""

    def __init__(self, proc, args: list[str], log_path: str, ports: dict[str, int], sinks=()) -> None:
        self.proc = proc
        self.args = args
        self.log_path = log_path
        self.ports = ports
        self._sinks = list(sinks)

    @property
    def pid(self) -> int:
        return self.proc.pid

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def log_tail(self, lines: int = 60) -> str:
        try:
            with open(self.log_path, "r", errors="replace") as f:
                return "".join(f.readlines()[-lines:])
        except OSError:
            return ""

    def stop(self, timeout: float = 5.0) -> int | None:
        """Terminate the launcher, kill it after ``timeout``; then make sure nothing of its
        process group (plant, FC) is left."""
        import signal
        p = self.proc
        try:
            pgid = os.getpgid(p.pid)
        except (ProcessLookupError, PermissionError):
            pgid = None
        if p.poll() is None:
            p.terminate()
            try:
                p.wait(timeout)
            except Exception:
                p.kill()
                try:
                    p.wait(timeout)
                except Exception:
                    pass
        if pgid is not None and pgid == p.pid:  # our own session: children share the group id
            for sig, wait in ((signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
                try:
                    os.killpg(pgid, 0)
                except (ProcessLookupError, PermissionError):
                    break
                try:
                    os.killpg(pgid, sig)
                except (ProcessLookupError, PermissionError):
                    break
                end = time.monotonic() + wait
                while time.monotonic() < end:
                    try:
                        os.killpg(pgid, 0)
                    except (ProcessLookupError, PermissionError):
                        break
                    time.sleep(0.05)
        for s in self._sinks:
            try:
                s.close()
            except OSError:
                pass
        self._sinks.clear()
        return p.returncode


def launch(*, seed: int = 0, speed: str | float = "max", hold: bool = True, params: dict | None = None,
           params_file: str | None = None, airframe: str | None = None, home: tuple | str | None = None,
           link_loss: float | None = None, extra_args: list[str] | tuple = (), state_dir: str | None = None,
           wipe: bool = True, log_path: str | None = None, startup_timeout: float = 60.0,
           python: str | None = None, env: dict | None = None, signing_key_file: str | None = None,
           bind_tries: int = 3, **client_kw) -> Vehicle:
    """Start ``python -m gcs_tools.cli up`` on free ports and return a connected :class:`Vehicle`.

    The vehicle's ``process`` attribute is the :class:`SitlProcess`; ``vehicle.shutdown()``
    closes the connection and stops the processes.  With ``hold`` the simulation starts held
    at t = 0 (the client owns the clock).  ``params`` ({name: value}) are written to a
    'NAME VALUE' file passed as ``--params`` (applied before the first tick), as is ``params_file``.
    A port found free can be taken by another program before the plant or the FC binds it: then
    ``up`` says "cannot bind" and exits, and this starts it again on new ports, up to
    ``bind_tries`` times in all.
    """
    for attempt in range(max(1, bind_tries)):
        try:
            return _launch_once(seed=seed, speed=speed, hold=hold, params=params, params_file=params_file,
                                airframe=airframe, home=home, link_loss=link_loss, extra_args=extra_args,
                                state_dir=state_dir, wipe=wipe, log_path=log_path,
                                startup_timeout=startup_timeout, python=python, env=env,
                                signing_key_file=signing_key_file, **client_kw)
        except _PortTaken:
            if attempt + 1 >= max(1, bind_tries):
                raise
    raise AssertionError("unreachable")


class _PortTaken(VehicleError):
    """``up`` exited before a heartbeat because a port it was given was taken."""


def _launch_once(*, seed, speed, hold, params, params_file, airframe, home, link_loss, extra_args, state_dir,
                 wipe, log_path, startup_timeout, python, env, signing_key_file, **client_kw) -> Vehicle:
    """One try of :func:`launch`."""
    import subprocess
    import sys
    import tempfile

    if signing_key_file is not None:
        client_kw.setdefault("signing_key", signing_key_file)
        extra_args = list(extra_args) + ["--signing-key", str(signing_key_file)]
    v = Vehicle.connect("udpin:127.0.0.1:0", wait=False, **client_kw)
    sinks = []
    try:
        gcs_port = v.local_port
        api_sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # holds the API port; absorbs its traffic
        api_sink.bind(("127.0.0.1", 0))
        sinks.append(api_sink)
        api_port = api_sink.getsockname()[1]
        # the simulator port and the FC's own (local) link ports, none of them the client's
        # (the client's two sockets are still bound here, so the kernel hands out neither of those)
        sim_port, fc_gcs_port, fc_api_port = free_udp_ports(3)
        # hear only this FC: a just-stopped vehicle may still be sending to a port number reused here
        v.conn.port.connect(("127.0.0.1", fc_gcs_port))
        if state_dir is None:
            state_dir = tempfile.mkdtemp(prefix="quad-sitl-state-")
        if log_path is None:
            log_path = os.path.join(state_dir, "up.log")
        args = [python or sys.executable, "-m", "gcs_tools.cli", "up", "--speed", str(speed), "--seed", str(seed),
                "--gcs", f"127.0.0.1:{gcs_port}", "--api", f"127.0.0.1:{api_port}", "--sim-port", str(sim_port),
                "--gcs-port", str(fc_gcs_port), "--api-port", str(fc_api_port), "--state-dir", str(state_dir)]
        if wipe:
            args.append("--wipe")
        if hold:
            args.append("--hold")
        if params:
            if params_file:
                raise ValueError("give params or params_file, not both")
            params_file = os.path.join(state_dir, "params-override.txt")
            os.makedirs(state_dir, exist_ok=True)
            with open(params_file, "w") as f:
                f.write("".join(f"{k} {float(val)!r}\n" for k, val in params.items()))
        if params_file:
            args += ["--params", str(params_file)]
        if airframe:
            args += ["--airframe", str(airframe)]
        if home is not None:
            args += ["--home", home if isinstance(home, str) else ",".join(str(x) for x in home)]
        if link_loss:
            args += ["--link-loss", str(link_loss)]
        args += [str(a) for a in extra_args]
        e = dict(os.environ if env is None else env)
        root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        e["PYTHONPATH"] = root + (os.pathsep + e["PYTHONPATH"] if e.get("PYTHONPATH") else "")
        e.setdefault("PYTHONUNBUFFERED", "1")
        e["MAVLINK20"] = "1"
        logf = open(log_path, "ab")
        try:
            logf.write(("$ " + " ".join(args) + "\n").encode())
            logf.flush()
            proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=logf, stderr=subprocess.STDOUT, env=e,
                                    start_new_session=True)
        finally:
            logf.close()
        sp = SitlProcess(proc, args, log_path, {"gcs": gcs_port, "api": api_port, "sim": sim_port,
                                                "fc_gcs": fc_gcs_port, "fc_api": fc_api_port}, sinks)
        sinks = []
        v.process = sp
    except BaseException:
        for s in sinks:
            s.close()
        v.close()
        raise
    try:
        deadline = time.monotonic() + startup_timeout
        while True:
            if not sp.alive:
                tail = sp.log_tail()
                cls = _PortTaken if "cannot bind" in tail else VehicleError
                raise cls(f"quad-sitl up exited with code {sp.proc.returncode} before a heartbeat; "
                          f"log {log_path}:\n{tail}")
            if time.monotonic() > deadline:
                raise LinkTimeout(f"no heartbeat from quad-sitl up within {startup_timeout:g} s; "
                                  f"log {log_path}:\n{sp.log_tail()}")
            try:
                v.wait_heartbeat(0.5)
            except LinkTimeout:
                continue
            if "plant: simulator link on" in sp.log_tail():  # the FC is up, and the plant has bound its port
                break
            time.sleep(0.01)
        if hold:
            v.hold()
    except BaseException:
        v.shutdown()
        raise
    return v

