"""Setpoint and housekeeping messages on the ground links: SET_ATTITUDE_TARGET,
SET_POSITION_TARGET_LOCAL_NED, SET_POSITION_TARGET_GLOBAL_INT and MANUAL_CONTROL (refused ones counted by the firmware and said
at most once per simulated second per kind), TIMESYNC and PING."""
from __future__ import annotations

from simlink import mavlink
from simlink.geo import latlon_to_ned


class SetpointInput:
    """Mixin of :class:`fc_firmware.mavlink.services.Services`: setpoints and the rest."""

    def _setpoint_ok(self, link, addr, kind: str) -> None:
        self.last_sp_wall = self.wall()
        self.offboard_run_s = 0.0

    def _rejected(self, link, addr, what: str, now: float) -> None:
        """A setpoint without an ack was refused (counted in the firmware): say why, at most once
        per second of simulated time per kind, so a flood of bad setpoints cannot flood the link."""
        t = self.t_us * 1e-6
        if t - self._reject_said.get(what, -1e9) >= 1.0:
            self._reject_said[what] = t
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"{what} rejected (non-finite or out of range)", link, addr)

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
        if self.fw.sp.set_position_target(msg.type_mask, msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz,
                                          msg.afx, msg.afy, msg.yaw, msg.yaw_rate):
            self._setpoint_ok(link, addr, "position")
        else:
            self._rejected(link, addr, "SET_POSITION_TARGET_LOCAL_NED", now)

    def _set_position_target_global(self, link, addr, msg, now) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT: lat_int, lon_int degE7 to NED x, y m from the navigation
        origin; alt m AMSL (frame 5, GLOBAL_INT) or above home (6, GLOBAL_RELATIVE_ALT_INT); other
        frames and latitudes/longitudes out of range are refused (counted).  The type_mask,
        velocities, accelerations and yaw as SET_POSITION_TARGET_LOCAL_NED's."""
        what = "SET_POSITION_TARGET_GLOBAL_INT"
        fw = self.fw
        f, m = msg.coordinate_frame, msg.type_mask
        if f not in (mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            fw.rejected_setpoints += 1
            self._rejected(link, addr, what + " (frame)", now)
            return
        x = y = z = 0.0
        if not m & 3:
            lat, lon = msg.lat_int * 1e-7, msg.lon_int * 1e-7
            if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                fw.rejected_setpoints += 1
                self._rejected(link, addr, what, now)
                return
            origin = fw.nav_origin or self.home[:2]  # the datum the estimate's x, y are from
            x, y = latlon_to_ned(lat, lon, origin[0], origin[1])
        if not m & 4:
            z = -(msg.alt - self.home[2]) if f == mavlink.MAV_FRAME_GLOBAL_INT else -msg.alt
        if fw.sp.set_position_target(m, x, y, z, msg.vx, msg.vy, msg.vz, msg.afx, msg.afy, msg.yaw, msg.yaw_rate):
            self._setpoint_ok(link, addr, "position")
        else:
            self._rejected(link, addr, what, now)

    def _manual_control(self, link, addr, msg, now) -> None:
        if msg.target not in (0, self.sysid):
            link.stats.rx_ignored += 1
            return
        if self.fw.manual_control(msg.x, msg.y, msg.z, msg.r):
            self._sticks_in()  # the RC link's watchdog (link_loss)
        else:
            self._rejected(link, addr, "MANUAL_CONTROL", now)

    def _timesync(self, link, addr, msg, now) -> None:
        if msg.tc1 == 0:
            link.send(mavlink.MAVLink_timesync_message(self.t_us * 1000, msg.ts1), addr)

    def _ping(self, link, addr, msg, now) -> None:
        """A PING request (target 0/0; MAVSDK sends one every 5 s) is answered as PX4 does: the
        same time_usec and seq, addressed to the sender.  A PING addressed to us is an answer."""
        if msg.target_system == 0 and msg.target_component == 0:
            link.send(mavlink.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                                   msg.get_srcComponent()), addr)
