"""The command protocol on the ground links: COMMAND_LONG and COMMAND_INT, each answered by a
COMMAND_ACK (ARM_DISARM with PX4's force magic, NAV_TAKEOFF, NAV_LAND, NAV_RETURN_TO_LAUNCH, DO_SET_MODE and SET_MODE,
SET/GET_MESSAGE_INTERVAL, REQUEST_MESSAGE, REQUEST_AUTOPILOT_CAPABILITIES, DO_SET_MISSION_CURRENT, MISSION_START,
and the simulator's SIM_CLOCK and SIM_FAULT, checked here and forwarded to the plant; anything
else UNSUPPORTED).
DO_ORBIT (COMMAND_INT and COMMAND_LONG) is parsed here and flown by ``Firmware.orbit`` in POSCTL.ORBIT.
DO_REPOSITION (go-to, COMMAND_INT and COMMAND_LONG) is parsed here (frame, degE7 / degrees, NaN and
INT32_MAX "keep") and flown by ``Firmware.reposition`` in AUTO.LOITER.
A command refused for its values is counted (SYS_STATUS errors_count1) and said as a STATUSTEXT."""
from __future__ import annotations

import math

from fc_firmware.modes import mode_from_px4
from fc_firmware.navigator.orbit import check as orbit_check
from fc_firmware.params import ParamError
from fc_firmware.mavlink.link import DEFAULT_RATES
from simlink import mavlink
from simlink.geo import latlon_to_ned
from simlink.protocol import (DATAGRAM_MAX, DATAGRAM_MIN, FAULT_KINDS, FAULT_MOTOR, FORCE_MAGIC, LINK_DATAGRAM,
                              SIM_CLOCK, SIM_FAULT)

_NO_POSITION = 0x7FFFFFFF  # COMMAND_INT x = y = INT32_MAX: no position given
REPOS_MAX_M = 100_000.0  # m: DO_REPOSITION targets (horizontal, and altitude above home) within this


class CommandProtocol:
    """Mixin of :class:`fc_firmware.mavlink.services.Services`: the command messages."""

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
        if c == mavlink.MAV_CMD_DO_REPOSITION:  # p5/p6 lat/lon degrees (NaN: keep), p7 m AMSL (as PX4)
            lat, lon = p[4], p[5]
            pos = None if math.isnan(lat) or math.isnan(lon) else (lat, lon)
            self._ack(link, addr, msg, c, self._reposition(link, addr, mavlink.MAV_FRAME_GLOBAL, pos, p))
            return
        if c == mavlink.MAV_CMD_DO_ORBIT:  # p5/p6 centre lat/lon degrees (NaN: none), p7 m AMSL
            lat, lon = p[4], p[5]
            pos = None if math.isnan(lat) or math.isnan(lon) else (lat, lon)
            self._ack(link, addr, msg, c, self._orbit(link, addr, mavlink.MAV_FRAME_GLOBAL, pos, p))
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
        if c == mavlink.MAV_CMD_DO_REPOSITION:  # x, y degE7 (both INT32_MAX: keep the position), z m
            p = (msg.param1, msg.param2, msg.param3, msg.param4, 0.0, 0.0, msg.z)
            pos = None if msg.x == msg.y == _NO_POSITION else (msg.x * 1e-7, msg.y * 1e-7)
            self._ack(link, addr, msg, c, self._reposition(link, addr, msg.frame, pos, p))
            return
        if c == mavlink.MAV_CMD_DO_ORBIT:  # x, y degE7 centre (both INT32_MAX: none), z m AMSL
            p = (msg.param1, msg.param2, msg.param3, msg.param4, 0.0, 0.0, msg.z)
            pos = None if msg.x == msg.y == _NO_POSITION else (msg.x * 1e-7, msg.y * 1e-7)
            self._ack(link, addr, msg, c, self._orbit(link, addr, msg.frame, pos, p))
            return
        if c == SIM_CLOCK:  # the clock is a COMMAND_LONG service
            self._ack(link, addr, msg, c, mavlink.MAV_RESULT_UNSUPPORTED)
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        self._command(link, addr, msg, c, p)

    def _reposition(self, link, addr, frame: int, pos, p) -> int:
        """DO_REPOSITION (MAVSDK goto_location, MAVProxy guided): pos (lat, lon) degrees or None
        (keep the position); p7 the altitude in frame (0/5 AMSL, 3/6 above home; NaN keeps it);
        p1 ground speed m/s (<= 0 or NaN: cruise); p4 yaw rad (NaN: keep).  Values out of range
        or non-finite, other frames and targets outside the geofence are refused and counted;
        the firmware refuses disarmed."""
        speed, yaw, alt = p[0], p[3], p[6]
        if frame in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT):
            alt_rel = alt - self.home[2]
        elif frame in (mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            alt_rel = alt
        else:
            return self._bad_value(link, addr, f"Reposition denied: frame {frame} not supported")
        if pos is not None and not (math.isfinite(pos[0]) and math.isfinite(pos[1])
                                    and -90.0 <= pos[0] <= 90.0 and -180.0 <= pos[1] <= 180.0):
            return self._bad_value(link, addr, f"Reposition denied: lat/lon {pos[0]:g}, {pos[1]:g} out of range")
        if math.isinf(alt) or math.isinf(speed) or math.isinf(yaw):
            return self._bad_value(link, addr, "Reposition denied: infinite speed, yaw or altitude")
        if not math.isnan(alt_rel) and not -REPOS_MAX_M <= alt_rel <= REPOS_MAX_M:
            return self._bad_value(link, addr, f"Reposition denied: altitude {alt_rel:g} m above home out of range")
        x = y = None
        origin = self.fw.nav_origin or self.home[:2]  # the datum the estimate's x, y are from
        if pos is not None:
            x, y = latlon_to_ned(pos[0], pos[1], origin[0], origin[1])
            if math.hypot(x, y) > REPOS_MAX_M:
                return self._bad_value(link, addr, f"Reposition denied: target {math.hypot(x, y) / 1000:.0f} km away")
        fence = self.fw.geofence.check_target(x, y, None if math.isnan(alt_rel) else alt_rel, origin)
        if fence is not None:  # outside the geofence (GF_ACTION 2..5)
            return self._bad_value(link, addr, f"Reposition denied: {fence}")
        ok, why = self.fw.reposition(x, y, None if math.isnan(alt_rel) else alt_rel,
                                     None if math.isnan(yaw) else yaw,
                                     speed if math.isfinite(speed) and speed > 0.0 else None)
        if ok:
            self._flush_fw_messages()
            return mavlink.MAV_RESULT_ACCEPTED
        self._refused(link, addr, why)
        return mavlink.MAV_RESULT_DENIED

    def _orbit(self, link, addr, frame: int, pos, p) -> int:
        """DO_ORBIT (MAVSDK do_orbit): p1 radius m (sign: + clockwise), p2 speed m/s (a negative
        one reverses), p3 yaw behaviour (0 front to the centre, 1 initial heading, 3 tangent, 5
        unchanged; 2 and 4 refused), p4 ignored, NaN keeps or defaults each; pos (lat, lon) degrees
        of the centre or None (the vehicle's position, or the centre flown); p7 the altitude m AMSL
        whatever the global frame (0/3/5/6: PX4 reads it so, and MAVSDK sends frame 3 with an AMSL
        altitude), NaN keeps it.  Bad values and other frames are refused and counted; the
        firmware refuses disarmed, landed or without a position estimate."""
        fw = self.fw
        if frame not in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_FRAME_GLOBAL_INT,
                         mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            return self._bad_value(link, addr, f"Orbit denied: frame {frame} not supported")
        why = orbit_check(p[0], p[1], p[2], fw.params["MC_ORBIT_RAD_MAX"], fw.params["POS_VEL_MAX"])
        if why is not None:
            return self._bad_value(link, addr, why)
        if pos is not None and not (math.isfinite(pos[0]) and math.isfinite(pos[1])
                                    and -90.0 <= pos[0] <= 90.0 and -180.0 <= pos[1] <= 180.0):
            return self._bad_value(link, addr, f"Orbit denied: centre {pos[0]:g}, {pos[1]:g} out of range")
        alt_rel = p[6] - self.home[2]
        if math.isinf(alt_rel) or (not math.isnan(alt_rel) and not -REPOS_MAX_M <= alt_rel <= REPOS_MAX_M):
            return self._bad_value(link, addr, f"Orbit denied: altitude {p[6]:g} m AMSL out of range")
        x = y = None
        if pos is not None:
            origin = fw.nav_origin or self.home[:2]
            x, y = latlon_to_ned(pos[0], pos[1], origin[0], origin[1])
            if math.hypot(x, y) > REPOS_MAX_M:
                return self._bad_value(link, addr, f"Orbit denied: centre {math.hypot(x, y) / 1000:.0f} km away")
        nan = math.isnan
        ok, why = fw.orbit(x, y, None if nan(p[0]) else p[0], None if nan(p[1]) else p[1],
                           None if nan(p[2]) else int(p[2]), None if nan(alt_rel) else alt_rel)
        if ok:
            self._flush_fw_messages()
            return mavlink.MAV_RESULT_ACCEPTED
        self._refused(link, addr, why)
        return mavlink.MAV_RESULT_DENIED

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
        elif c == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:  # AUTO.RTL (refused disarmed or without a home)
            from fc_firmware.modes import Mode
            ok, why = fw.set_mode(Mode.AUTO_RTL)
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
            if m is None and mid in link.intervals:  # one this FC streams, not there yet (HOME before a fix)
                self._ack(link, addr, msg, c, mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
                return
            if m is None:
                self._ack(link, addr, msg, c, self._bad_value(link, addr, f"Request message: {mid} not available"))
                return
            self._ack(link, addr, msg, c, A)
            for one in (m if isinstance(m, list) else (m,)):
                link.send(one, addr)
        elif c == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(link, addr, msg, c, A)
            link.send(self.build(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION), addr)
        elif c == mavlink.MAV_CMD_DO_SET_MISSION_CURRENT:  # MAVProxy's `wp set N` (mission_protocol)
            self._ack(link, addr, msg, c, self._do_set_mission_current(link, addr, p[0]))
        elif c == mavlink.MAV_CMD_MISSION_START:  # p1 first item (0 or NaN: the current one), p2 last (ignored)
            self._ack(link, addr, msg, c, self._mission_start(link, addr, p[0]))
        elif c == SIM_CLOCK:
            self._sim_clock(link, addr, msg, p)
        elif c == SIM_FAULT:
            self._sim_fault(link, addr, msg, p)
        elif c == LINK_DATAGRAM:  # the largest datagram the sender reads (its coalesced telemetry's size)
            n = p[0]
            if not (math.isfinite(n) and DATAGRAM_MIN <= n <= DATAGRAM_MAX):
                self._ack(link, addr, msg, c, self._bad_value(
                    link, addr, f"Link datagram: {n:g} bytes not in {DATAGRAM_MIN}..{DATAGRAM_MAX}"))
                return
            link.set_datagram(addr, int(n))
            self._ack(link, addr, msg, c, A)
        else:
            self._ack(link, addr, msg, c, mavlink.MAV_RESULT_UNSUPPORTED)

    def _mission_start(self, link, addr, first: float) -> int:
        """MISSION_START (ArduPilot-style scripts): the mission from item ``first`` (a valid item
        number > 0; 0 or NaN: from the current item) in AUTO.MISSION."""
        from fc_firmware.modes import Mode
        fw = self.fw
        n = self.plans.mission.count
        if math.isfinite(first) and first != 0.0:
            if not (first == int(first) and 0 < first < n):
                return self._bad_value(link, addr, f"Mission start: no item {first:g} (of {n})")
            self.plans.mission.set_current(int(first))
        if fw.mode == Mode.AUTO_MISSION:
            fw.mission.plan_changed() if fw.armed else None
            self.mission_changed()
            return mavlink.MAV_RESULT_ACCEPTED
        ok, why = fw.set_mode(Mode.AUTO_MISSION)
        if ok:
            self._flush_fw_messages()
            self.mission_changed()
            return mavlink.MAV_RESULT_ACCEPTED
        self._refused(link, addr, why)
        return mavlink.MAV_RESULT_DENIED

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
            self.statustext(mavlink.MAV_SEVERITY_WARNING, "Set mode: mode not provided", link, addr)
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
            self.statustext(mavlink.MAV_SEVERITY_WARNING, "Sim clock: real-time mode has no clock control", link, addr)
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
        ok = math.isfinite(kind) and kind == int(kind) and 0 <= kind < len(FAULT_KINDS)
        if ok and kind == FAULT_MOTOR:
            ok = math.isfinite(value) and 0.0 <= value <= 1.0 and motor in (1.0, 2.0, 3.0, 4.0)
        if not ok:
            self._ack(link, addr, msg, SIM_FAULT,
                      self._bad_value(link, addr, "Sim fault: param1 kind 0..4; motor: param2 0..1, param3 1..4"))
            return
        at = t if math.isfinite(t) and t >= 0.0 else self.t_us * 1e-6
        self.forward_clock(mavlink.MAVLink_command_long_message(0, 0, SIM_FAULT, 0, kind, value, motor, at, 0, 0, 0))
        self._ack(link, addr, msg, SIM_FAULT, mavlink.MAV_RESULT_ACCEPTED)
