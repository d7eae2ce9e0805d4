"""A MAVLink recorder: turns the flight controller's telemetry (and the plant's ground truth,
which the FC forwards as HIL_STATE_QUATERNION, or in its flight array) into a :class:`FlightLog` on the timeline
``sim``, for Rerun.  It is a listener on a :class:`gcs_tools.client.Vehicle` connection:
``vehicle.add_listener(recorder)``; :meth:`MavlinkRecorder.request_streams` also has the vehicle
parse the recorded messages with :mod:`gcs_tools.lean_rx` (no pymavlink objects for them).

Message → entity (time from each message's own time_boot_ms / time_usec):
  HIL_STATE_QUATERNION → /world/vehicle, /attitude/*/true, /altitude/true
  ATTITUDE             → /attitude/*/estimate, /rates/*/measured
  ATTITUDE (or ATTITUDE_QUATERNION) + LOCAL_POSITION_NED → /world/estimate, /altitude/estimate
  ATTITUDE_TARGET      → /rates/*/setpoint, /attitude/*/setpoint
  POSITION_TARGET_LOCAL_NED → /altitude/setpoint, /navigation/setpoint/*, /world/setpoint
  MISSION_ITEM_REACHED, MISSION_CURRENT → /events, /navigation/mission_seq; a plan given to
  ``set_plan`` → /world/mission/*, /world/fence, /navigation/cross_track (``gcs_tools.nav_view``)
  SERVO_OUTPUT_RAW     → /motors/N/command;  RAW_RPM (index 0..3) → /motors/N/rpm
  NAMED_VALUE_FLOAT MIXSAT → /mixer/saturated
  DEBUG_VECT PIDR/PIDP/PIDY/PIDZ (x = P, y = I, z = D) → /pid/{roll,pitch,yaw,climb}/{p,i,d}
  DEBUG_FLOAT_ARRAY FLIGHT (``simlink.protocol``) → all of the eight above and the truth
  BATTERY_STATUS       → /battery/{voltage,current,soc}
  HEARTBEAT changes, STATUSTEXT → /events
The 50 Hz streams (``BATCHED``) are not handled message by message: each message's frame is kept
(:class:`gcs_tools.recorder_rows.Rows`, one list append) and :meth:`MavlinkRecorder.sync` decodes
the kept rows as numpy columns and logs them, every ``SYNC_ROWS`` rows and before every read of
the log.  A position's estimated pose takes the estimated attitude of its time stamp (or the last
one before it; at one time stamp ATTITUDE_QUATERNION's quaternion before ATTITUDE's angles).
From a quad-sitl FC (its AUTOPILOT_VERSION says so) :meth:`MavlinkRecorder.request_streams` asks
for the flight array and the battery only (``FLIGHT_STREAMS_HZ``): one message per 20 ms where
the standard streams (``STREAMS_HZ``, what it asks any other FC for) are up to fifteen, for both
the FC and this side.  The truth's positions are from the first truth sample's place, or, in the
flight array, from the FC's home, which the array carries; the mission is drawn from the same
place (``origin``).  Once the recorder takes the flight array (asked for, or
the first one seen) the standard messages it replaces are not recorded (they still come at their
default rates).
Lost messages are counted from gaps in each sender's MAVLink sequence numbers (``lost``).  The
FC numbers all messages of a link in one sequence, also those it sends to one peer only
(COMMAND_ACK, answers to another ground station), so with other peers active on the link
``lost`` counts those too.  ``missing`` counts samples missing from the time-stamped 50 Hz
streams once they were requested (a gap in their simulated time stamps), which other peers do
not disturb.
"""
from __future__ import annotations

import numpy as np

from simlink import mavlink
from simlink import protocol as P
from simlink.geo import latlon_to_ned
from simlink.protocol import FLIGHT_ARRAY_NAME, PID_VECT_NAMES

from gcs_tools.client import TextJoiner, VehicleError
from gcs_tools.lean_rx import LeanParser
from gcs_tools.nav_view import PlanView
from gcs_tools.recorder_rows import Rows, euler_to_quat_columns, latlon_to_ned_columns, quat_to_euler_columns
from gcs_tools.recording import FlightLog

AXES = ("roll", "pitch", "yaw")
PID_AXES = {"PIDR": "roll", "PIDP": "pitch", "PIDY": "yaw", "PIDZ": "climb"}
# What the recorder asks the FC for (simulated-time rates).  The FC sends the streams due in one
# tick as one datagram: every period is a multiple of the 20 ms of the 50 Hz streams (and all
# are asked for at once), so they travel together, about one datagram per 20 ms.
# The standard streams (any FC):
STREAMS_HZ = {
    "ATTITUDE": 50, "ATTITUDE_TARGET": 50, "LOCAL_POSITION_NED": 50,
    "POSITION_TARGET_LOCAL_NED": 25, "SERVO_OUTPUT_RAW": 50, "DEBUG_VECT": 50, "RAW_RPM": 50,
    "NAMED_VALUE_FLOAT": 50, "BATTERY_STATUS": 10, "HIL_STATE_QUATERNION": 50,
}
# A quad-sitl FC's flight array instead of the first eight (simlink.protocol.FLIGHT_ARRAY_FIELDS)
FLIGHT_STREAMS_HZ = {"DEBUG_FLOAT_ARRAY": 50, "BATTERY_STATUS": 10}
# what the flight array replaces: not recorded once the recorder takes it
FLIGHT_COVERS = frozenset(("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "ATTITUDE_TARGET",
                           "POSITION_TARGET_LOCAL_NED", "SERVO_OUTPUT_RAW", "NAMED_VALUE_FLOAT", "DEBUG_VECT",
                           "RAW_RPM", "HIL_STATE_QUATERNION"))
# Time-stamped messages: (time field, scale to s, whether it is the recorder's "now" (the time of
# the events and of BATTERY_STATUS), the requested period in s of a stream with one message per
# time stamp, whose gaps are counted as ``missing``, else 0)
_HZ = {**STREAMS_HZ, **FLIGHT_STREAMS_HZ}
_TIME = {t: (f, k, now, 1.0 / _HZ[t] if period else 0.0) for t, f, k, now, period in (
    ("ATTITUDE", "time_boot_ms", 1e-3, True, True), ("ATTITUDE_TARGET", "time_boot_ms", 1e-3, True, True),
    ("LOCAL_POSITION_NED", "time_boot_ms", 1e-3, True, True),
    ("HIL_STATE_QUATERNION", "time_usec", 1e-6, True, True), ("SERVO_OUTPUT_RAW", "time_usec", 1e-6, False, True),
    ("POSITION_TARGET_LOCAL_NED", "time_boot_ms", 1e-3, True, False),
    ("DEBUG_FLOAT_ARRAY", "time_usec", 1e-6, True, True),
    ("NAMED_VALUE_FLOAT", "time_boot_ms", 1e-3, True, False))}
# The streams kept as rows and logged by the column (:meth:`MavlinkRecorder.sync`), attitude first
BATCHED = ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "HIL_STATE_QUATERNION", "ATTITUDE_TARGET",
           "POSITION_TARGET_LOCAL_NED", "SERVO_OUTPUT_RAW", "NAMED_VALUE_FLOAT", "DEBUG_VECT", "DEBUG_FLOAT_ARRAY")
SYNC_ROWS = 4096  # rows kept at most before they are logged
_Q_ID = np.array([1.0, 0.0, 0.0, 0.0])
_Q_KEEP = 1024  # estimated attitudes kept for the positions still to come
# entity paths, built once
_P_TRUE = tuple(f"/attitude/{a}/true" for a in AXES)
_P_EST = tuple(f"/attitude/{a}/estimate" for a in AXES)
_P_RATE = tuple(f"/rates/{a}/measured" for a in AXES)
_P_RATE_SP = tuple(f"/rates/{a}/setpoint" for a in AXES)
_P_ATT_SP = tuple(f"/attitude/{a}/setpoint" for a in AXES)
_P_CMD = tuple(f"/motors/{i + 1}/command" for i in range(4))
_P_RPM = tuple(f"/motors/{i + 1}/rpm" for i in range(4))
_P_PID = {name: tuple(f"/pid/{axis}/{k}" for k in "pid") for name, axis in PID_AXES.items()}
_P_PID_ARRAY = tuple(_P_PID[n.decode()] for n in PID_VECT_NAMES)
_FLIGHT = FLIGHT_ARRAY_NAME.decode()
_SEV = {  # MAV_SEVERITY → Rerun text-log level
    mavlink.MAV_SEVERITY_EMERGENCY: "CRITICAL", mavlink.MAV_SEVERITY_ALERT: "CRITICAL",
    mavlink.MAV_SEVERITY_CRITICAL: "CRITICAL", mavlink.MAV_SEVERITY_ERROR: "ERROR",
    mavlink.MAV_SEVERITY_WARNING: "WARN", mavlink.MAV_SEVERITY_NOTICE: "INFO", mavlink.MAV_SEVERITY_INFO: "INFO",
    mavlink.MAV_SEVERITY_DEBUG: "DEBUG",
}


def use_lean_rx(vehicle) -> None:
    """Parse the vehicle's datagrams with :class:`gcs_tools.lean_rx.LeanParser` (the recorded
    messages without pymavlink objects), unless it already has a datagram parser."""
    if getattr(vehicle, "_parse_datagram", False) is None and hasattr(vehicle, "set_datagram_parser"):
        vehicle.set_datagram_parser(LeanParser(vehicle.conn.mav))


class MavlinkRecorder:
    """Callable listener: ``recorder(msg)`` for every message; ``log`` is the FlightLog."""

    def __init__(self, log: FlightLog | None = None) -> None:
        self.log = log if log is not None else FlightLog()
        self.received = 0
        self.lost = 0
        self.missing = 0  # samples missing from the requested timed streams
        self._stream_t: dict[str, float] | None = None  # last time stamp per timed stream, once requested
        self._seq: dict[tuple[int, int], int] = {}
        self._t = 0.0
        self._origin = None  # (lat_deg, lon_deg, alt_m) the truth's positions are from (see origin)
        # the estimated attitude (times s, (N, 4) quaternions w, x, y, z) the positions' poses take
        self._q_est = (np.zeros(0), np.zeros((0, 4)))
        self._hb = None
        self._texts = TextJoiner()
        self.plan = PlanView(self.log)  # the mission and fence drawn, and the cross-track error
        self._handlers = {name[4:]: getattr(self, name) for name in dir(self) if name.startswith("_on_")}
        self._rows = {name: Rows(name) for name in BATCHED}  # kept for sync(), in BATCHED's order
        self._kept = 0
        self._covered: frozenset = frozenset()  # FLIGHT_COVERS once the flight array is taken
        self.log.add_source(self.sync)

    @property
    def origin(self) -> tuple | None:
        """(lat deg, lon deg, alt m AMSL) the logged truth's positions are from: the first truth
        sample's place, or the FC's home that its flight array carries; None before either."""
        return self._origin

    def _set_origin(self, lat: float, lon: float, alt: float) -> None:
        self._origin = (lat, lon, alt)
        self.plan.set_origin(lat, lon, alt)

    def set_plan(self, mission=(), fence=()) -> None:
        """Draw the mission's path and the fence (items as MISSION_ITEM_INT carries them) and log
        the true cross-track error to that path from now on (``gcs_tools.nav_view``)."""
        self.sync()  # the truth kept so far is from before the plan
        self.plan.set_plan(mission, fence)

    def request_streams(self, vehicle, wall_timeout: float = 2.0, flight_array: bool | None = None) -> None:
        """Ask the FC for the telemetry this recorder needs (SET_MESSAGE_INTERVAL): the flight
        array (``FLIGHT_STREAMS_HZ``) from a quad-sitl FC, which :meth:`is_quad_sitl` asks
        (``flight_array`` None), else the standard streams (``STREAMS_HZ``).

        All requests go out at once (one round trip, so that little telemetry passes at the
        default rates); if not every one is ACCEPTED within ``wall_timeout`` they are asked
        again one by one, which tells which stream was refused (logged as an event).  It also
        gives the vehicle the lean receive path for the recorded messages (:func:`use_lean_rx`) and
        tells a quad-sitl FC that it reads large datagrams (``Vehicle.set_link_datagram``)."""
        use_lean_rx(vehicle)
        if flight_array is None:
            flight_array = self.is_quad_sitl(vehicle, wall_timeout)
        streams = FLIGHT_STREAMS_HZ if flight_array else STREAMS_HZ
        if flight_array:
            self._covered = FLIGHT_COVERS
            try:  # (this client reads large datagrams: fewer of them, fewer wake-ups of this process)
                vehicle.set_link_datagram()
            except VehicleError as e:
                self.log.event(self._t, f"recorder: large datagrams refused ({e})", "WARN")
        ts, tc = vehicle._tgt()
        cmd = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
        acks = []

        def ack(m) -> bool:
            if m.get_type() == "COMMAND_ACK" and m.command == cmd:
                acks.append(m.result)
            return len(acks) >= len(streams)

        for name, hz in streams.items():
            mid = getattr(mavlink, "MAVLINK_MSG_ID_" + name)
            vehicle._send(mavlink.MAVLink_command_long_message(ts, tc, cmd, 0, mid, 1e6 / hz, 0, 0, 0, 0, 0))
        vehicle.pump(wall_timeout, until=ack)
        if len(acks) == len(streams) and all(r == mavlink.MAV_RESULT_ACCEPTED for r in acks):
            self._stream_t = {}
            return
        self._stream_t = {}
        if not acks:  # nothing answered (signing on without our key, or no FC): record what comes
            self.log.event(self._t, "recorder: no answer to any stream request: recording the default streams",
                           "WARN")
            return
        for name, hz in streams.items():
            try:
                vehicle.set_message_interval(name, hz)
            except Exception as e:  # an FC without that stream: record what there is
                self.log.event(self._t, f"recorder: stream {name} refused ({e})", "WARN")

    @staticmethod
    def is_quad_sitl(vehicle, wall_timeout: float = 2.0) -> bool:
        """Whether the vehicle's FC is quad-sitl's (its AUTOPILOT_VERSION's vendor and product,
        asked for once with REQUEST_MESSAGE; False without an answer in ``wall_timeout`` wall s)."""
        av = vehicle.messages.get("AUTOPILOT_VERSION")
        if av is None:
            try:
                av = vehicle.request_message("AUTOPILOT_VERSION", timeout=wall_timeout, ack_timeout=wall_timeout,
                                             retries=1)
            except VehicleError:  # refused, or no answer (signing on without our key)
                return False
        return av is not None and (av.vendor_id, av.product_id) == (P.VENDOR_ID, P.PRODUCT_ID)

    def __call__(self, m) -> None:
        t = m.get_type()
        if t == "BAD_DATA":
            return
        self.received += 1
        key = (m.get_srcSystem(), m.get_srcComponent())
        seq = m.get_seq()
        seqs = self._seq
        last = seqs.get(key)
        if last is not None:
            gap = (seq - last - 1) % 256
            if gap and gap < 200:  # a large jump is a restarted sender, not loss
                self.lost += gap
        seqs[key] = seq
        if t in self._covered:
            return
        stamp = _TIME.get(t)
        if stamp is not None:
            ts = getattr(m, stamp[0]) * stamp[1]
            if stamp[2]:
                self._t = ts
            st = self._stream_t
            if st is not None and stamp[3]:
                last = st.get(t)
                st[t] = ts
                if last is not None:
                    n = round((ts - last) / stamp[3]) - 1
                    if 0 < n < 1000:  # a restart or a rate set by someone else is not a gap we can judge
                        self.missing += n
        rows = self._rows.get(t)
        if rows is not None:
            if t == "DEBUG_FLOAT_ARRAY" and not self._covered and m.name == _FLIGHT:
                self._covered = FLIGHT_COVERS  # an FC that sends it: the flight array from now on
            rows.add(m)
            self._kept += 1
            if self._kept >= SYNC_ROWS:
                self.sync()
            return
        fn = self._handlers.get(t)
        if fn is not None:
            fn(m)

    # ------------------------------------------------------------------ the 50 Hz streams, by the column
    def sync(self) -> None:
        """Decode the kept rows of the batched streams and log them (the log calls this before
        every read; :meth:`__call__` every ``SYNC_ROWS`` rows)."""
        self._kept = 0
        for name, rows in self._rows.items():  # the attitude estimate first: positions use it
            if rows.frames:
                getattr(self, "_cols_" + name)(rows.take())

    def _cols_HIL_STATE_QUATERNION(self, a) -> None:
        t = a["time_usec"] * 1e-6
        lat, lon, alt = a["lat"] * 1e-7, a["lon"] * 1e-7, a["alt"] / 1000.0
        if self._origin is None:
            self._set_origin(float(lat[0]), float(lon[0]), float(alt[0]) + 0.0)
        lat0, lon0, alt0 = self._origin
        x, y = latlon_to_ned_columns(lat, lon, lat0, lon0)
        self._truth(t, x, y, -(alt - alt0), a["attitude_quaternion"].astype(np.float64))

    def _truth(self, t, x, y, z, q) -> None:
        """The truth's columns logged: times s, position m NED from the origin, attitude w, x, y, z."""
        log = self.log
        log.pose_columns("/world/vehicle", t, np.column_stack((x, y, z)), q)
        for path, ang in zip(_P_TRUE, quat_to_euler_columns(q)):
            log.scalar_columns(path, t, np.degrees(ang))
        log.scalar_columns("/altitude/true", t, -z)
        if self.plan.path:
            for ti, xi, yi in zip(t.tolist(), x.tolist(), y.tolist()):
                self.plan.cross_track(ti, xi, yi)

    def _attitude_estimate(self, t: np.ndarray, q: np.ndarray) -> None:
        """Keep the estimated attitude (times s, (N, 4) w, x, y, z) for the positions' poses."""
        ta, qa = self._q_est
        ta, qa = np.concatenate((ta, t)), np.concatenate((qa, q))
        order = np.argsort(ta, kind="stable")
        keep = order[-_Q_KEEP:]  # without positions to pose, the last ones are enough
        self._q_est = (ta[keep], qa[keep])

    def _cols_ATTITUDE(self, a) -> None:
        t = a["time_boot_ms"] / 1000.0
        roll, pitch, yaw = (a[k].astype(np.float64) for k in ("roll", "pitch", "yaw"))
        self._attitude_estimate(t, euler_to_quat_columns(roll, pitch, yaw))
        col = self.log.scalar_columns
        for i, (ang, k) in enumerate(((roll, "rollspeed"), (pitch, "pitchspeed"), (yaw, "yawspeed"))):
            col(_P_EST[i], t, np.degrees(ang))
            col(_P_RATE[i], t, np.degrees(a[k].astype(np.float64)))

    def _cols_ATTITUDE_QUATERNION(self, a) -> None:
        q = np.column_stack([a[k].astype(np.float64) for k in ("q1", "q2", "q3", "q4")])
        self._attitude_estimate(a["time_boot_ms"] / 1000.0, q)

    def _cols_LOCAL_POSITION_NED(self, a) -> None:
        t = a["time_boot_ms"] / 1000.0
        x, y, z = (a[k].astype(np.float64) for k in ("x", "y", "z"))
        ta, qa = self._q_est  # the estimate's attitude at each position's time (or the one before)
        i = np.searchsorted(ta, t, side="right") - 1
        q = np.tile(_Q_ID, (len(t), 1))
        have = i >= 0
        q[have] = qa[i[have]]
        k = max(int(i.max()), 0)
        self._q_est = (ta[k:], qa[k:])  # what later positions may still need
        log = self.log
        log.pose_columns("/world/estimate", t, np.column_stack((x, y, z)), q)
        log.scalar_columns("/altitude/estimate", t, -z)
        log.scalar_columns("/navigation/estimate/north", t, x)
        log.scalar_columns("/navigation/estimate/east", t, y)

    def _cols_ATTITUDE_TARGET(self, a) -> None:
        t = a["time_boot_ms"] / 1000.0
        col = self.log.scalar_columns
        for path, k in zip(_P_RATE_SP, ("body_roll_rate", "body_pitch_rate", "body_yaw_rate")):
            col(path, t, np.degrees(a[k].astype(np.float64)))
        for path, ang in zip(_P_ATT_SP, quat_to_euler_columns(a["q"].astype(np.float64))):
            col(path, t, np.degrees(ang))

    def _cols_POSITION_TARGET_LOCAL_NED(self, a) -> None:
        t = a["time_boot_ms"] / 1000.0
        x, y, z = (a[k].astype(np.float64) for k in ("x", "y", "z"))
        log = self.log
        log.scalar_columns("/altitude/setpoint", t, -z)
        log.scalar_columns("/navigation/setpoint/north", t, x)
        log.scalar_columns("/navigation/setpoint/east", t, y)
        log.pose_columns("/world/setpoint", t, np.column_stack((x, y, z)), np.tile(_Q_ID, (len(t), 1)))

    def _cols_SERVO_OUTPUT_RAW(self, a) -> None:
        t = a["time_usec"] * 1e-6
        for i, path in enumerate(_P_CMD):
            pwm = a[f"servo{i + 1}_raw"].astype(np.float64)
            self.log.scalar_columns(path, t, np.where(pwm != 0, (pwm - 1000) / 1000.0, 0.0))

    def _cols_NAMED_VALUE_FLOAT(self, a) -> None:
        a = a[a["name"] == b"MIXSAT"]
        self.log.scalar_columns("/mixer/saturated", a["time_boot_ms"] / 1000.0, a["value"].astype(np.float64))

    def _cols_DEBUG_VECT(self, a) -> None:
        for name, paths in _P_PID.items():
            b = a[a["name"] == name.encode()]
            if len(b):
                t = b["time_usec"] * 1e-6
                for path, k in zip(paths, "xyz"):
                    self.log.scalar_columns(path, t, b[k].astype(np.float64))

    def _cols_DEBUG_FLOAT_ARRAY(self, a) -> None:
        """The FC's flight array (``simlink.protocol.FLIGHT_ARRAY_FIELDS``): what ATTITUDE,
        LOCAL_POSITION_NED, ATTITUDE_TARGET, POSITION_TARGET_LOCAL_NED, SERVO_OUTPUT_RAW, MIXSAT,
        the DEBUG_VECTs, the RAW_RPMs and HIL_STATE_QUATERNION give, logged the same (the
        estimate's pose takes the attitude of its own row; the truth's position is from the FC's
        home, the origin)."""
        a = a[a["name"] == FLIGHT_ARRAY_NAME]
        if not len(a):
            return
        t, d = a["time_usec"] * 1e-6, a["data"].astype(np.float64)
        h = d[0, P.FA_HOME:]
        home = (float(h[0] + h[1]), float(h[2] + h[3]), float(h[4]))
        if self._origin is None:
            self._set_origin(*home)
        true = d[:, P.FA_TRUE_POS:P.FA_TRUE_POS + 3]
        k = ~np.isnan(true[:, 0])
        if k.any():
            lat0, lon0, alt0 = self._origin  # the home, unless truth samples came before (then from the first)
            dx, dy = latlon_to_ned(home[0], home[1], lat0, lon0)
            self._truth(t[k], true[k, 0] + dx, true[k, 1] + dy, true[k, 2] - (home[2] - alt0),
                        d[k, P.FA_TRUE_Q:P.FA_TRUE_Q + 4])
        log = self.log
        col = log.scalar_columns
        for k, paths in enumerate(_P_PID_ARRAY):
            for j in range(3):
                col(paths[j], t, d[:, P.FA_PID + 3 * k + j])
        for i in range(4):
            rpm = d[:, P.FA_RPM + i]
            known = ~np.isnan(rpm)
            if known.any():
                col(_P_RPM[i], t[known], rpm[known])
            col(_P_CMD[i], t, d[:, P.FA_CMD + i])
        col("/mixer/saturated", t, d[:, P.FA_MIXSAT])
        att, rates = d[:, P.FA_ATT:P.FA_ATT + 3], d[:, P.FA_RATE:P.FA_RATE + 3]
        for i in range(3):
            col(_P_EST[i], t, np.degrees(att[:, i]))
            col(_P_RATE[i], t, np.degrees(rates[:, i]))
        pos = d[:, P.FA_POS:P.FA_POS + 3]
        log.pose_columns("/world/estimate", t, pos, euler_to_quat_columns(att[:, 0], att[:, 1], att[:, 2]))
        col("/altitude/estimate", t, -pos[:, 2])
        col("/navigation/estimate/north", t, pos[:, 0])
        col("/navigation/estimate/east", t, pos[:, 1])
        for i in range(3):
            col(_P_RATE_SP[i], t, np.degrees(d[:, P.FA_RATE_SP + i]))
        for path, ang in zip(_P_ATT_SP, quat_to_euler_columns(d[:, P.FA_Q_SP:P.FA_Q_SP + 4])):
            col(path, t, np.degrees(ang))
        sp = d[:, P.FA_POS_SP:P.FA_POS_SP + 3]
        col("/altitude/setpoint", t, -sp[:, 2])
        col("/navigation/setpoint/north", t, sp[:, 0])
        col("/navigation/setpoint/east", t, sp[:, 1])
        log.pose_columns("/world/setpoint", t, sp, np.tile(_Q_ID, (len(t), 1)))

    # ------------------------------------------------------------------ handlers, one message at a time
    def _on_MISSION_ITEM_REACHED(self, m) -> None:
        self.log.event(self._t, f"Mission item {m.seq} reached")

    def _on_MISSION_CURRENT(self, m) -> None:
        if m.total != 0xFFFF:
            self.log.scalar("/navigation/mission_seq", self._t, m.seq)

    def _on_RAW_RPM(self, m) -> None:
        i = m.index
        if 0 <= i < 4:
            self.log.scalar(_P_RPM[i], self._t, m.frequency)

    def _on_BATTERY_STATUS(self, m) -> None:
        t = self._t
        cells = [v for v in m.voltages if v != 65535]
        if cells:
            self.log.scalar("/battery/voltage", t, sum(cells) / 1000.0)
        if m.current_battery >= 0:
            self.log.scalar("/battery/current", t, m.current_battery / 100.0)
        if m.battery_remaining >= 0:
            self.log.scalar("/battery/soc", t, m.battery_remaining / 100.0)

    def _on_HEARTBEAT(self, m) -> None:
        if m.autopilot == mavlink.MAV_AUTOPILOT_INVALID:  # a GCS, not the vehicle
            return
        from fc_firmware.modes import MODE_NAMES, mode_from_px4

        armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        prev = self._hb
        self._hb = (armed, m.custom_mode)
        if prev is None or prev[0] != armed:
            self.log.event(self._t, "armed" if armed else "disarmed")
        if prev is None or prev[1] != m.custom_mode:
            mode = mode_from_px4(m.custom_mode)
            self.log.event(self._t, f"mode {MODE_NAMES[mode] if mode is not None else m.custom_mode}")

    def _on_STATUSTEXT(self, m) -> None:
        text = self._texts.add(m)  # a long text is one event, not one per 50-character chunk
        if text is not None:
            self.log.event(self._t, text, _SEV.get(m.severity, "INFO"))
