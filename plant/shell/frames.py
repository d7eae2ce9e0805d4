"""The plant's datagrams to the FC: the sensor frame (HIL_SENSOR, then HIL_GPS, BATTERY_STATUS
and RAW_RPM when due, then the truth HIL_STATE_QUATERNION, one datagram, the two every-frame
messages packed lean), the clock acknowledgements, and a digest of the true state."""
from __future__ import annotations

import hashlib
import struct

import numpy as np

from plant.frame import DUE_BATT, DUE_GPS, DUE_SLOW
from plant.sim import DUE_COUNT
from simlink import mavlink
from simlink.protocol import SIM_CLOCK

FRAME_BUF_BYTES = 512  # HIL_SENSOR, HIL_STATE_QUATERNION, HIL_GPS, BATTERY_STATUS, 4 RAW_RPM: 2 x (12 + 65) + (12 + 39) +
# (12 + 54) + 4 x (12 + 5) = 339 bytes at most


class Frames:
    """Mixin of :class:`plant.shell.loop.PlantShell`: what the plant sends besides raw bytes."""

    def _init_frames(self) -> None:
        """The reused frame buffer: a bytearray, seen as uint8 by the compiled packer and as a
        memoryview to copy the datagram out."""
        self._fbuf = bytearray(FRAME_BUF_BYTES)
        self._fbuf_u8 = np.frombuffer(self._fbuf, dtype=np.uint8)
        self._fmv = memoryview(self._fbuf)

    def _build_frame(self) -> bytes:
        """HIL_SENSOR, [HIL_GPS, BATTERY_STATUS, RAW_RPM when due,] HIL_STATE_QUATERNION: the
        messages of ``Plant.sensor_messages`` + truth, the two every-frame ones packed by one
        compiled call into the shell's reused buffer (``Plant.pack_frame``), GPS and battery by
        another (``Plant.pack_due``), the ESC telemetry by a third (``Plant.pack_rpm``), then
        copied out."""
        pl = self.plant
        mav = self.mav
        seq = mav.seq
        fb = self._fmv
        n = pl.pack_frame(self._fbuf_u8, seq, mav.srcSystem, mav.srcComponent)
        dropped = self.stats.dropped
        if not (pl.due & DUE_SLOW) and dropped == self._dropped_said:
            mav.seq = (seq + 2) & 0xFF
            return fb[:n].tobytes()
        n1 = 12 + self._fbuf[1]  # the end of HIL_SENSOR
        parts = [fb[:n1]]
        mav.seq = (seq + 1) & 0xFF
        end = n
        if pl.due & (DUE_GPS | DUE_BATT):  # sampled and packed by compiled calls after the truth's frame
            end = pl.pack_due(self._fbuf_u8, n, mav.seq, mav.srcSystem, mav.srcComponent)
            parts.append(fb[n:end])
            mav.seq = (mav.seq + DUE_COUNT[pl.due & (DUE_GPS | DUE_BATT)]) & 0xFF
        if pl.esc_due:  # RAW_RPM x 4, one compiled call
            at, end = end, pl.pack_rpm(self._fbuf_u8, end, mav.seq, mav.srcSystem, mav.srcComponent)
            parts.append(fb[at:end])
            mav.seq = (mav.seq + 4) & 0xFF
        parts.append(fb[n1:n])
        mav.seq = (mav.seq + 1) & 0xFF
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
