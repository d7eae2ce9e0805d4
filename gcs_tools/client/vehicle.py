"""One connection to one vehicle: the UDP link, the message pump, and the vehicle's state as
its telemetry reports it.  Single-threaded on the receive side: every call pumps the incoming
messages, so nothing changes behind the caller's back.  A small sender thread keeps the link
alive on the wall clock: a GCS HEARTBEAT at 1 Hz and, while an offboard setpoint is active, the
same setpoint again at 5 Hz (the firmware drops OFFBOARD after 1 s of wall time without one);
re-sending an identical setpoint does not change the trajectory, so lockstep runs stay
deterministic.  On an in-process link (``gcs_tools.inproc_link``, a ``conn`` with
``recv_datagram``) the same keep-alive runs after every simulated frame, on simulated time, with no
thread, and reading with nothing queued steps the world instead of waiting on a socket.

The state views and the telemetry handlers are in ``gcs_tools.client.telemetry``.  Units: altitude in
m above home (up positive), ``vz`` and ``local_position`` NED (m, m/s),
angles in rad (``attitude_deg``, ``rates_dps`` in degrees), simulated time in s.
"""
from __future__ import annotations

import os
import select
import socket
import threading
import time
from collections import deque
from typing import TYPE_CHECKING, Callable

from simlink import mavlink
from simlink.options import listen_url
from simlink.protocol import DEFAULT_GCS
from pymavlink import mavutil  # after simlink: MAVLink 2

from gcs_tools.client.clock import ClockMixin
from gcs_tools.client.commands import CommandsMixin
from gcs_tools.client.errors import LinkTimeout, VehicleError
from gcs_tools.client.mission import MissionMixin
from gcs_tools.client.params import ParamsMixin
from gcs_tools.client.telemetry import StatusText, TelemetryMixin, TextJoiner  # noqa: F401 (re-exported)

if TYPE_CHECKING:
    from gcs_tools.client.processes import SitlProcess

if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":  # pymavlink's mavutil was imported before simlink
    mavutil.set_dialect(mavutil.current_dialect)

DEFAULT_LISTEN = DEFAULT_GCS


class _Gather:
    """A ``mav.file`` that keeps what is written (:meth:`Vehicle._send_as_one`)."""

    def __init__(self) -> None:
        self.buf = bytearray()

    def write(self, b) -> None:
        self.buf += b


class Vehicle(TelemetryMixin, CommandsMixin, MissionMixin, ParamsMixin, ClockMixin):
    """A connection to one vehicle: its link and state here, commands, plans and navigation,
    parameters and the simulated clock from the mixins.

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
        self._listeners: tuple[Callable[[object], None], ...] = ()  # replaced, never changed: safe to walk
        self._kinds: dict[str, tuple] = {}  # message type → (its _on_ handler or None, has time_boot_ms)
        self._parse_datagram: Callable[[bytes], list] | None = None  # None: pymavlink's parse_buffer
        self._setpoints: dict[str, Callable[[], None]] = {}  # kind → sender (insertion order)
        self._hb_silent = False  # go_silent(): no keep-alive heartbeats
        # the keep-alive's clock (s): the wall, or the simulated one of an in-process link
        self._keepalive_clock: Callable[[], float] = getattr(conn, "keepalive_clock", time.monotonic)
        self._last_hb_wall = self._keepalive_clock()  # when the last keep-alive heartbeat went
        self._next_hb = 0.0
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
        self._mission_state_init()
        # clock
        self.clock_held = False
        self._clock_target_s: float | None = None
        self._clock_ack_s: float | None = None
        self._keepalive_thread = None
        self._stop = threading.Event()
        self._rxq: deque = deque()  # parsed messages not yet taken
        self._in_process = hasattr(conn, "recv_datagram")  # a gcs_tools.inproc_link connection
        try:
            conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        except (AttributeError, OSError):
            pass
        if keepalive and hasattr(conn, "add_frame_hook"):
            conn.add_frame_hook(self.keepalive_step)  # in process: on simulated time, no thread
        elif keepalive:
            self._keepalive_thread = threading.Thread(target=self._keepalive, name="quad-sitl-keepalive",
                                                      daemon=True)
            self._keepalive_thread.start()

    # ------------------------------------------------------------------ connection
    @classmethod
    def connect(cls, listen: str = DEFAULT_LISTEN, timeout: float = 30.0, *, wait: bool = True,
                source_system: int = 255, source_component: int = 190, signing_key: bytes | str | None = None,
                **kw) -> "Vehicle":
        """Bind ``listen`` (HOST:PORT, :PORT, PORT or a mavutil URL) and wait ``timeout`` wall s
        for the autopilot's heartbeat.

        With ``wait=False`` it returns at once (call :meth:`wait_heartbeat` later).  A URL with
        port 0 binds an ephemeral port; :attr:`local_port` tells which.  ``signing_key`` (32
        bytes, or a key file's path: see simlink.signing) signs everything sent and accepts
        only messages signed with it.
        """
        url = listen_url(listen)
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
        self._listeners = self._listeners + (fn,)
        return fn

    def remove_listener(self, fn) -> None:
        if fn in self._listeners:
            ls = list(self._listeners)
            ls.remove(fn)
            self._listeners = tuple(ls)

    def set_datagram_parser(self, fn: Callable[[bytes], list] | None) -> None:
        """Parse each received UDP datagram with ``fn(datagram)`` → its messages instead of
        pymavlink's ``parse_buffer`` (a lean receive path, e.g. :class:`gcs_tools.lean_rx.LeanParser`);
        None restores pymavlink's."""
        self._parse_datagram = fn

    # ------------------------------------------------------------------ receiving
    def _recv_one(self, timeout: float):
        """One parsed message (any source), or None after ``timeout`` wall seconds."""
        q = self._rxq
        if q:
            return q.popleft()
        if self._read_datagram() or timeout <= 0:
            return q.popleft() if q else None
        if self._in_process:  # nothing came while the world stepped: nothing to wait for
            return None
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
        if self._in_process:  # gcs_tools.inproc_link: the FC's datagrams, the world stepped for them
            data = c.recv_datagram()
            if data is None:
                return False
        elif not isinstance(c, mavutil.mavudp):  # another kind of link: pymavlink's own path
            m = c.recv_msg()
            if m is not None:
                self._rxq.append(m)
            return m is not None
        else:
            try:
                data, addr = c.port.recvfrom(65535)
            except OSError:  # nothing waiting (EAGAIN), interrupted, or ICMP port unreachable
                return False
            if getattr(c, "udp_server", False) and addr not in c.clients:
                c.clients.add(addr)  # where mavudp.write sends (the FC's link address)
                c.clients_last_alive[addr] = time.time()
        parse = self._parse_datagram
        msgs = c.mav.parse_buffer(data) if parse is None else parse(data)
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
            if self._accept(m) and until is not None and until(m):
                return m
            if left <= 0 and self._in_process and not self._rxq and not self.conn.queued():
                return None  # in process a running clock never runs dry: time is up once what came is taken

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
        kind = self._kinds.get(t)
        if kind is None:  # the first of its type: what is done with this type, found once
            kind = self._kinds[t] = (getattr(self, "_on_" + t, None), hasattr(m, "time_boot_ms") and t not in (
                "SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED"))
        h, boot = kind
        if h is not None:
            h(m)
        if boot:
            tb = m.time_boot_ms
            if tb >= self.time_boot_ms or tb + 5000 < self.time_boot_ms:
                self.time_boot_ms = int(tb)
        for fn in self._listeners:
            fn(m)
        return True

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

    def _send_as_one(self, senders) -> None:
        """Call each of ``senders`` (functions that send with :meth:`_send`) and send what they
        send as one datagram: pymavlink still packs, numbers and signs each message (``mav.send``),
        only its writes are gathered."""
        with self._send_lock:
            mav = self.conn.mav
            out, gathered = mav.file, _Gather()
            mav.file = gathered
            try:
                for send in senders:
                    send()
            finally:
                mav.file = out
            if gathered.buf:
                out.write(bytes(gathered.buf))

    def _tgt(self) -> tuple[int, int]:
        if self.target_system is None:
            raise VehicleError("no heartbeat from a vehicle yet (call wait_heartbeat)")
        return self.target_system, self.target_component

    @staticmethod
    def _gcs_heartbeat():
        return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                                 mavlink.MAV_STATE_ACTIVE, 3)  # 3: mavlink_version

    def send_heartbeat(self) -> None:
        """One GCS HEARTBEAT (the keep-alive thread sends one every wall second)."""
        self._send(self._gcs_heartbeat())

    def go_silent(self) -> Callable[[], float]:
        """Send a last GCS HEARTBEAT now and then no more (a ground station gone silent;
        telemetry is still read): the vehicle has heard a ground station, so it has a link to
        lose, however few keep-alive heartbeats a fast flight left time for.  Returns a function
        giving the seconds (the keep-alive's clock: wall, or simulated in process) since it."""
        with self._send_lock:  # no keep-alive heartbeat after this one
            self._hb_silent = True
            self._last_hb_wall = last = self._keepalive_clock()
            self.send_heartbeat()
        clock = self._keepalive_clock
        return lambda: clock() - last

    def resume_heartbeats(self) -> None:
        self._hb_silent = False

    def keepalive_step(self, now: float) -> None:
        """The keep-alive's work at time ``now`` (s, its clock): the GCS HEARTBEAT at 1 Hz and the
        active offboard setpoints again at 5 Hz.  The keep-alive thread calls it every 50 ms of
        wall time; an in-process link after every frame, on simulated time."""
        if now >= self._next_hb and not self._hb_silent:
            with self._send_lock:  # go_silent() between the test and the send: none
                if not self._hb_silent:
                    self._last_hb_wall = now
                    self._next_hb = now + 1.0
                    self.send_heartbeat()
        if self._setpoints and now - self._last_sp_send >= 0.2 and self.target_system is not None:
            self.resend_setpoints()

    def _keepalive(self) -> None:
        while not self._stop.is_set():
            try:
                self.keepalive_step(time.monotonic())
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
                        self.conn.mav.send(self._gcs_heartbeat())
                finally:
                    self._send_lock.release()
            m = self.pump(min(0.5, max(0.0, deadline - time.monotonic())),
                          until=lambda m: m.get_type() == "HEARTBEAT")
            if m is not None or self.heartbeat_count > n0:
                return self.heartbeat
        raise LinkTimeout(f"no heartbeat within {timeout:g} s on {self.conn.address}")


def connect(listen: str = DEFAULT_LISTEN, timeout: float = 30.0, **kw) -> Vehicle:
    """Shorthand for :meth:`Vehicle.connect`."""
    return Vehicle.connect(listen, timeout, **kw)
