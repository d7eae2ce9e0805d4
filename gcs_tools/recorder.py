"""A MAVLink recorder: turns the flight controller's telemetry (and the plant's ground truth,
which the FC forwards as HIL_STATE_QUATERNION) into a :class:`FlightLog` on the timeline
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
  BATTERY_STATUS       → /battery/{voltage,current,soc}
  HEARTBEAT changes, STATUSTEXT → /events
Lost messages are counted from gaps in each sender's MAVLink sequence numbers (``lost``).  The
FC numbers all messages of a link in one sequence, also those it sends to one peer only
(COMMAND_ACK, answers to another ground station), so with other peers active on the link
``lost`` counts those too.  ``missing`` counts samples missing from the time-stamped 50 Hz
streams once they were requested (a gap in their simulated time stamps), which other peers do
not disturb.
"""
from __future__ import annotations

import math

from plant.rigid_body import euler_to_quat, quat_to_euler
from simlink import mavlink
from simlink.geo import latlon_to_ned
from simlink.protocol import PID_ARRAY_NAME, PID_VECT_NAMES, RPM_ARRAY_NAME

from gcs_tools.client import TextJoiner
from gcs_tools.lean_rx import LeanParser
from gcs_tools.nav_view import PlanView
from gcs_tools.recording import FlightLog

AXES = ("roll", "pitch", "yaw")
PID_AXES = {"PIDR": "roll", "PIDP": "pitch", "PIDY": "yaw", "PIDZ": "climb"}
# What the recorder asks the FC for (simulated-time rates).  The FC sends the streams due in one
# tick as one datagram: every period is a multiple of the 20 ms of the 50 Hz streams (and all
# are asked for at once), so they travel together, about one datagram per 20 ms.
# The PID terms and motor speeds come as one DEBUG_FLOAT_ARRAY each (not four DEBUG_VECTs and
# four RAW_RPMs: 8 messages per 20 ms instead of 14); from an FC that sends those instead, they
# are recorded the same.
STREAMS_HZ = {
    "ATTITUDE": 50, "ATTITUDE_TARGET": 50, "LOCAL_POSITION_NED": 50,
    "POSITION_TARGET_LOCAL_NED": 25, "SERVO_OUTPUT_RAW": 50, "DEBUG_FLOAT_ARRAY": 50,
    "NAMED_VALUE_FLOAT": 50, "BATTERY_STATUS": 10, "HIL_STATE_QUATERNION": 50,
}
# streams with one message per time stamp: (time field, scale to s, requested period in s)
_TIMED = {t: (f, k, 1.0 / STREAMS_HZ[t]) for t, f, k in (
    ("ATTITUDE", "time_boot_ms", 1e-3), ("ATTITUDE_TARGET", "time_boot_ms", 1e-3),
    ("LOCAL_POSITION_NED", "time_boot_ms", 1e-3), ("SERVO_OUTPUT_RAW", "time_usec", 1e-6),
    ("HIL_STATE_QUATERNION", "time_usec", 1e-6))}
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
_PID_ARRAY, _RPM_ARRAY = PID_ARRAY_NAME.decode(), RPM_ARRAY_NAME.decode()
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
        self._origin = None  # (lat_deg, lon_deg, alt_m) of the first truth sample
        self._q_est = (1.0, 0.0, 0.0, 0.0)
        self._hb = None
        self._texts = TextJoiner()
        self.plan = PlanView(self.log)  # the mission and fence drawn, and the cross-track error
        self._handlers = {name[4:]: getattr(self, name) for name in dir(self) if name.startswith("_on_")}

    def set_plan(self, mission=(), fence=()) -> None:
        """Draw the mission's path and the fence (items as MISSION_ITEM_INT carries them) and log
        the true cross-track error to that path from now on (``gcs_tools.nav_view``)."""
        self.plan.set_plan(mission, fence)

    def request_streams(self, vehicle, wall_timeout: float = 2.0) -> None:
        """Ask the FC for the telemetry this recorder needs (SET_MESSAGE_INTERVAL).

        All requests go out at once (one round trip, so that little telemetry passes at the
        default rates); if not every one is ACCEPTED within ``wall_timeout`` they are asked
        again one by one, which tells which stream was refused (logged as an event).  It also
        gives the vehicle the lean receive path for the recorded messages (:func:`use_lean_rx`)."""
        use_lean_rx(vehicle)
        ts, tc = vehicle._tgt()
        cmd = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
        acks = []

        def ack(m) -> bool:
            if m.get_type() == "COMMAND_ACK" and m.command == cmd:
                acks.append(m.result)
            return len(acks) >= len(STREAMS_HZ)

        for name, hz in STREAMS_HZ.items():
            mid = getattr(mavlink, "MAVLINK_MSG_ID_" + name)
            vehicle._send(mavlink.MAVLink_command_long_message(ts, tc, cmd, 0, mid, 1e6 / hz, 0, 0, 0, 0, 0))
        vehicle.pump(wall_timeout, until=ack)
        if len(acks) == len(STREAMS_HZ) and all(r == mavlink.MAV_RESULT_ACCEPTED for r in acks):
            self._stream_t = {}
            return
        self._stream_t = {}
        if not acks:  # nothing answered (signing on without our key, or no FC): record what comes
            self.log.event(self._t, "recorder: no answer to any stream request: recording the default streams",
                           "WARN")
            return
        for name, hz in STREAMS_HZ.items():
            try:
                vehicle.set_message_interval(name, hz)
            except Exception as e:  # an FC without that stream: record what there is
                self.log.event(self._t, f"recorder: stream {name} refused ({e})", "WARN")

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
        st = self._stream_t
        if st is not None:
            timed = _TIMED.get(t)
            if timed is not None:
                ts = getattr(m, timed[0]) * timed[1]
                last = st.get(t)
                st[t] = ts
                if last is not None:
                    n = round((ts - last) / timed[2]) - 1
                    if 0 < n < 1000:  # a restart or a rate set by someone else is not a gap we can judge
                        self.missing += n
        fn = self._handlers.get(t)
        if fn is not None:
            fn(m)

    # ------------------------------------------------------------------ handlers
    def _time_ms(self, m) -> float:
        self._t = m.time_boot_ms / 1000.0
        return self._t

    def _on_HIL_STATE_QUATERNION(self, m) -> None:
        t = m.time_usec * 1e-6
        self._t = t
        lat, lon, alt = m.lat * 1e-7, m.lon * 1e-7, m.alt / 1000.0
        if self._origin is None:
            self._origin = (lat, lon, alt + 0.0)
            self.plan.set_origin(*self._origin)
        lat0, lon0, alt0 = self._origin
        x, y = latlon_to_ned(lat, lon, lat0, lon0)
        z = -(alt - alt0)
        q = m.attitude_quaternion
        log = self.log
        log.pose("/world/vehicle", t, (x, y, z), q)
        scalar = log.scalar
        for path, a in zip(_P_TRUE, quat_to_euler(*q)):
            scalar(path, t, math.degrees(a))
        scalar("/altitude/true", t, -z)
        if self.plan.path:
            self.plan.cross_track(t, x, y)

    def _on_ATTITUDE(self, m) -> None:
        t = self._time_ms(m)
        roll, pitch, yaw = m.roll, m.pitch, m.yaw
        self._q_est = euler_to_quat(roll, pitch, yaw)  # (ATTITUDE_QUATERNION is not asked for)
        scalar = self.log.scalar
        deg = math.degrees
        scalar(_P_EST[0], t, deg(roll))
        scalar(_P_RATE[0], t, deg(m.rollspeed))
        scalar(_P_EST[1], t, deg(pitch))
        scalar(_P_RATE[1], t, deg(m.pitchspeed))
        scalar(_P_EST[2], t, deg(yaw))
        scalar(_P_RATE[2], t, deg(m.yawspeed))

    def _on_ATTITUDE_QUATERNION(self, m) -> None:
        self._q_est = (m.q1, m.q2, m.q3, m.q4)

    def _on_LOCAL_POSITION_NED(self, m) -> None:
        t = self._time_ms(m)
        x, y, z = m.x, m.y, m.z
        log = self.log
        log.pose("/world/estimate", t, (x, y, z), self._q_est)
        scalar = log.scalar
        scalar("/altitude/estimate", t, -z)
        scalar("/navigation/estimate/north", t, x)
        scalar("/navigation/estimate/east", t, y)

    def _on_ATTITUDE_TARGET(self, m) -> None:
        t = self._time_ms(m)
        scalar = self.log.scalar
        deg = math.degrees
        scalar(_P_RATE_SP[0], t, deg(m.body_roll_rate))
        scalar(_P_RATE_SP[1], t, deg(m.body_pitch_rate))
        scalar(_P_RATE_SP[2], t, deg(m.body_yaw_rate))
        for path, a in zip(_P_ATT_SP, quat_to_euler(*m.q)):
            scalar(path, t, deg(a))

    def _on_POSITION_TARGET_LOCAL_NED(self, m) -> None:
        t = self._time_ms(m)
        x, y, z = m.x, m.y, m.z
        log = self.log
        scalar = log.scalar
        scalar("/altitude/setpoint", t, -z)
        scalar("/navigation/setpoint/north", t, x)
        scalar("/navigation/setpoint/east", t, y)
        log.pose("/world/setpoint", t, (x, y, z), (1.0, 0.0, 0.0, 0.0))

    def _on_MISSION_ITEM_REACHED(self, m) -> None:
        self.log.event(self._t, f"Mission item {m.seq} reached")

    def _on_MISSION_CURRENT(self, m) -> None:
        if m.total != 0xFFFF:
            self.log.scalar("/navigation/mission_seq", self._t, m.seq)

    def _on_SERVO_OUTPUT_RAW(self, m) -> None:
        t = m.time_usec * 1e-6
        scalar = self.log.scalar
        for path, pwm in zip(_P_CMD, (m.servo1_raw, m.servo2_raw, m.servo3_raw, m.servo4_raw)):
            scalar(path, t, (pwm - 1000) / 1000.0 if pwm else 0.0)

    def _on_RAW_RPM(self, m) -> None:
        i = m.index
        if 0 <= i < 4:
            self.log.scalar(_P_RPM[i], self._t, m.frequency)

    def _on_NAMED_VALUE_FLOAT(self, m) -> None:
        name = m.name.rstrip("\x00") if isinstance(m.name, str) else m.name.decode().rstrip("\x00")
        if name == "MIXSAT":
            self.log.scalar("/mixer/saturated", self._time_ms(m), m.value)

    def _on_DEBUG_VECT(self, m) -> None:
        name = m.name
        paths = _P_PID.get(name.rstrip("\x00") if isinstance(name, str) else name.decode().rstrip("\x00"))
        if paths is None:
            return
        t = m.time_usec * 1e-6
        scalar = self.log.scalar
        scalar(paths[0], t, m.x)
        scalar(paths[1], t, m.y)
        scalar(paths[2], t, m.z)

    def _on_DEBUG_FLOAT_ARRAY(self, m) -> None:
        """The FC's PID array (P, I, D of each loop, in PID_VECT_NAMES order) or RPM array."""
        name = m.name.rstrip("\x00") if isinstance(m.name, str) else m.name.decode().rstrip("\x00")
        t = m.time_usec * 1e-6
        scalar = self.log.scalar
        d = m.data
        if name == _PID_ARRAY:
            for k, paths in enumerate(_P_PID_ARRAY):
                scalar(paths[0], t, d[3 * k])
                scalar(paths[1], t, d[3 * k + 1])
                scalar(paths[2], t, d[3 * k + 2])
        elif name == _RPM_ARRAY:
            for path, v in zip(_P_RPM, d[:4]):
                scalar(path, t, v)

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
