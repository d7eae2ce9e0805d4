"""What the shell and the ground links call on the firmware: commands (arm, modes, takeoff,
land, go-to, orbit, link losses), setpoints, and read-only views of its state.  A mixin of
:class:`fc_firmware.firmware.Firmware`; the work is in the blocks it hands over to (commander,
setpoints, navigator, failsafe).  NED m, rad, SI units."""
from __future__ import annotations

from fc_firmware import setpoints as sp_mod
from fc_firmware.modes import MODE_NAMES, Mode


class FirmwareApi:
    """Mixin of :class:`fc_firmware.firmware.Firmware`: its entry points and views."""

    # ------------------------------------------------------------------ commands (from the shell)
    def prearm_failures(self) -> list[str]:
        """Why arming would be refused now (empty: ready); see fc_firmware.commander."""
        return self.commander.prearm_failures()

    def arm(self, force: bool = False) -> tuple[bool, str]:
        """ARM: (accepted, reason)."""
        return self.commander.arm(force)

    def disarm(self, force: bool = False) -> tuple[bool, str]:
        """DISARM: (accepted, reason); refused in the air unless forced."""
        return self.commander.disarm(force)

    def set_mode(self, mode: Mode) -> tuple[bool, str]:
        """A mode request from a GCS: (accepted, reason)."""
        return self.commander.set_mode(mode)

    def takeoff(self, alt_m: float | None) -> tuple[bool, str]:
        """NAV_TAKEOFF to alt_m m above home (None/NaN: MIS_TAKEOFF_ALT): (accepted, reason)."""
        return self.commander.takeoff(alt_m)

    def land_now(self) -> tuple[bool, str]:
        """NAV_LAND: AUTO.LAND here; (accepted, reason)."""
        return self.commander.land_now()

    def reposition(self, x_m: float | None, y_m: float | None, alt_m: float | None, yaw: float | None,
                   speed: float | None = None) -> tuple[bool, str]:
        """DO_REPOSITION (go-to): fly to NED (x_m, y_m) m from the navigation origin
        (:attr:`nav_origin`) at alt_m m above home, heading yaw rad, and hold there in AUTO.LOITER
        (entered if not already, as PX4 does).  None keeps the current position (its stop point),
        altitude or heading setpoint; speed (m/s, None: cruise POS_VEL_MAX, capped at it) limits the
        ground speed of this move.  Armed only.  (accepted, reason)."""
        if not self.armed:
            return False, "Reposition denied: disarmed"
        if self.mode != Mode.AUTO_LOITER:
            ok, why = self.set_mode(Mode.AUTO_LOITER)
            if not ok:
                return False, why
        e = self.est.status
        if x_m is None or y_m is None:
            x_m, y_m = sp_mod.stop_point(e)
        z = -float(alt_m) if alt_m is not None else min(e.z, 0.0)
        self.sp.loiter_target(float(x_m), float(y_m), z, yaw)
        self._repos_limit = (self.sp.x, self.sp.y, float(speed)) if speed is not None else None
        return True, ""

    def orbit(self, x_m: float | None, y_m: float | None, radius: float | None, speed: float | None,
              yaw_mode: int | None, alt_m: float | None) -> tuple[bool, str]:
        """DO_ORBIT: circle NED (x_m, y_m) m from the navigation origin at radius m (+ clockwise),
        speed m/s, yaw_mode, alt_m m above home in POSCTL.ORBIT; None keeps or defaults a value
        (``Orbit.command``, ``fc_firmware.navigator.orbit``).  (accepted, reason)."""
        return self.orbit_nav.command(x_m, y_m, radius, speed, yaw_mode, alt_m)

    @property
    def nav_origin(self) -> tuple[float, float] | None:
        """(lat, lon) degrees that the estimate's NED x, y are relative to: the estimator's first
        GPS fix (within the fix's noise of home), the truth's datum with EKF_USE_TRUTH; None before."""
        st = self.est.status
        if st.using_truth and self._truth_home is not None:
            return self._truth_home[0], self._truth_home[1]
        if self.est.state.origin_set:
            return st.origin_lat_deg, st.origin_lon_deg
        return None

    def offboard_lost(self) -> None:
        """The shell saw OFFBOARD setpoints stop (wall clock): hold, then land."""
        self.failsafe.offboard_lost()

    def gcs_link_lost(self, lost: bool = True) -> None:
        """The shell sees no GCS HEARTBEAT for COM_DL_LOSS_T s (called while so): NAV_DLL_ACT;
        ``lost=False``: heartbeats again (see ``Failsafe.gcs_lost`` / ``gcs_regained``)."""
        if lost:
            self.failsafe.gcs_lost()
        else:
            self.failsafe.gcs_regained()

    def rc_link_lost(self, lost: bool = True) -> None:
        """The shell sees no MANUAL_CONTROL for COM_RC_LOSS_T s (called while so): NAV_RCL_ACT;
        ``lost=False``: sticks again (see ``Failsafe.rc_lost`` / ``rc_regained``)."""
        if lost:
            self.failsafe.rc_lost()
        else:
            self.failsafe.rc_regained()

    # ------------------------------------------------------------------ setpoints (from the shell)
    def set_attitude_target(self, type_mask: int, q, body_rates, thrust: float) -> bool:
        """SET_ATTITUDE_TARGET (see ``Setpoints.set_attitude_target``); False if refused (counted)."""
        return self.sp.set_attitude_target(type_mask, q, body_rates, thrust)

    def set_position_target(self, type_mask: int, x: float, y: float, z: float, vx: float, vy: float,
                            vz: float) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED, m and m/s NED; False if refused (counted)."""
        return self.sp.set_position_target(type_mask, x, y, z, vx, vy, vz)

    def manual_control(self, x: float, y: float, z: float, r: float) -> bool:
        """MANUAL_CONTROL sticks (x, y, r −1000..1000, z 0..1000); False if refused (counted)."""
        return self.sp.manual_control(x, y, z, r)

    # ------------------------------------------------------------------ views
    @property
    def mode_name(self) -> str:
        return MODE_NAMES[self.mode]

    @property
    def sensor_stale(self) -> bool:
        return self.failsafe.sensor_stale

    @property
    def blind_descent(self) -> bool:
        return self.failsafe.blind_descent

    @property
    def gyro_failed(self) -> bool:
        return self.failsafe.gyro_failed

    @property
    def baro_failed(self) -> bool:
        return self.failsafe.baro_failed

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE_* for EXTENDED_SYS_STATE."""
        return self.commander.landed_state

    @property
    def takeoff_alt(self) -> float:
        """m above home, of the last accepted takeoff."""
        return self.commander.takeoff_alt

    @property
    def x_sp(self) -> float:
        """Position setpoint, m NED."""
        return self.sp.x

    @property
    def y_sp(self) -> float:
        return self.sp.y

    @property
    def z_sp(self) -> float:
        return self.sp.z

    @property
    def yaw_sp(self) -> float:
        """Heading setpoint, rad."""
        return self.sp.yaw

    @property
    def q_sp(self) -> tuple[float, float, float, float]:
        """Attitude setpoint (w, x, y, z) body to NED."""
        return self.sp.q

    @property
    def rate_sp(self):
        """Body-rate setpoint, rad/s FRD: three float64, a view of the control chain's array."""
        return self.sp.rates
