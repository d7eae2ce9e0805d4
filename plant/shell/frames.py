"""The plant's datagrams to the FC: the sensor frame (HIL_SENSOR, then HIL_GPS, BATTERY_STATUS
and RAW_RPM when due, then the truth HIL_STATE_QUATERNION, one datagram, the two every-frame
messages packed lean), the clock acknowledgements, and a digest of the true state."""
from __future__ import annotations

import hashlib
import struct

from simlink import mavlink
from simlink.codec import HIL_SENSOR, HIL_STATE_QUATERNION
from simlink.protocol import SIM_CLOCK


class Frames:
    """Mixin of :class:`plant.shell.loop.PlantShell`: what the plant sends besides raw bytes."""

    def _build_frame(self) -> bytes:
        """HIL_SENSOR, [HIL_GPS, BATTERY_STATUS, RAW_RPM when due,] HIL_STATE_QUATERNION: the
        messages of ``Plant.sensor_messages`` + truth, the two every-frame ones packed lean."""
        pl = self.plant
        mav = self.mav
        seq = mav.seq
        sysid, compid = mav.srcSystem, mav.srcComponent
        parts = [HIL_SENSOR.frame(pl.hil_sensor_fields(), seq, sysid, compid)]
        seq = (seq + 1) & 0xFF
        if pl.gps_due or pl.batt_due or pl.esc_due:
            mav.seq = seq
            for m in pl.due_messages():
                parts.append(self._pack(m))
            seq = mav.seq
        parts.append(HIL_STATE_QUATERNION.frame(pl.hil_state_quaternion_fields(), seq, sysid, compid))
        mav.seq = (seq + 1) & 0xFF
        dropped = self.stats.dropped
        if dropped != self._dropped_said:
            # the simulator port's dropped datagrams (malformed, or not from the FC), for the FC to
            # publish in its own SYS_STATUS errors_comm: only in a frame after the count changed
            self._dropped_said = dropped
            parts.append(self._pack(mavlink.MAVLink_sys_status_message(0, 0, 0, 0, 0, -1, -1, 0, min(dropped, 65535),
                                                                        0, 0, 0, 0)))
        return b"".join(parts)

    def _ack_clock(self, progress: int) -> None:
        t_ms = max(self.last_done_us, 0) // 1000
        ack = mavlink.MAVLink_command_ack_message(SIM_CLOCK, mavlink.MAV_RESULT_ACCEPTED, progress, t_ms, 0, 0)
        self._send(self._pack(ack), lossy=False)

    def _deny_clock(self) -> None:
        ack = mavlink.MAVLink_command_ack_message(SIM_CLOCK, mavlink.MAV_RESULT_DENIED, 0, 0, 0, 0)
        self._send(self._pack(ack), lossy=False)

    def state_digest(self) -> str:
        """A short hash of the true state (determinism checks compare it between runs)."""
        pl = self.plant
        data = struct.pack("<q13d4d", pl.time_us, *pl.state, *pl.rpm)
        return hashlib.sha1(data).hexdigest()[:16]
