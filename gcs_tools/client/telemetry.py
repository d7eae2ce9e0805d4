"""The vehicle's state as its telemetry reports it (:class:`TelemetryMixin` of
:class:`gcs_tools.client.vehicle.Vehicle`): the ``_on_<TYPE>`` handlers the pump calls for each
message from the vehicle, and the views on that state; STATUSTEXTs joined from their chunks.

Units: altitude in m above home (up positive), ``vz`` and ``local_position`` NED (m, m/s),
angles in rad (``attitude_deg``, ``rates_dps`` in degrees), simulated time in s.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

from fc_firmware.modes import MODE_NAMES, Mode, mode_from_px4
from simlink import mavlink

LANDED_STATE_NAMES = {k: e.name.removeprefix("MAV_LANDED_STATE_")
                      for k, e in mavlink.enums["MAV_LANDED_STATE"].items() if not e.name.endswith("_ENUM_END")}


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


class TelemetryMixin:
    """The state from telemetry; the attributes are set in ``Vehicle.__init__``."""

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
