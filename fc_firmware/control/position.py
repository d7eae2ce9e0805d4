"""Horizontal position hold (NED x, y): position P → velocity PID → acceleration → tilt.

Used by AUTO.LOITER, AUTO.TAKEOFF and AUTO.LAND (hold the horizontal position while the
altitude controller climbs or descends) and by OFFBOARD position setpoints.  The horizontal
acceleration setpoint a (m/s², NED) becomes roll/pitch angle setpoints in the heading frame:
pitch = −atan(a_forward/g), roll = atan(a_right/g), their tilt limited to POS_TILT_MAX.
Without a valid horizontal estimate (no GPS yet) the output is level (zero angles).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from fc_firmware.control.pid import Pid, PidParams
from fc_firmware.params import ParamDef, ParamFields, RegistryParams

G = 9.81

PARAMS: tuple[ParamDef, ...] = (
    ParamDef("POS_P", 0.9, 0.0, 5.0, "1/s", "Horizontal position error to velocity gain"),
    ParamDef("POS_VEL_P", 1.8, 0.0, 10.0, "1/s", "Horizontal velocity error to acceleration gain"),
    ParamDef("POS_VEL_I", 0.4, 0.0, 5.0, "1/s^2", "Horizontal velocity integral gain"),
    ParamDef("POS_VEL_D", 0.1, 0.0, 2.0, "", "Horizontal velocity derivative gain"),
    ParamDef("POS_VEL_MAX", 5.0, 0.1, 20.0, "m/s", "Maximum horizontal speed setpoint"),
    ParamDef("POS_TILT_MAX", 25.0, 1.0, 60.0, "deg", "Maximum tilt commanded by position hold"),
)


_P = ParamFields(PARAMS)


@dataclass(frozen=True, slots=True)
class PositionParams(RegistryParams):
    """Gains: p (1/s), vel_p (1/s), vel_i (1/s^2), vel_d (-); vel_max (m/s); tilt_max_rad (rad)."""

    p: float = _P("POS_P")
    vel_p: float = _P("POS_VEL_P")
    vel_i: float = _P("POS_VEL_I")
    vel_d: float = _P("POS_VEL_D")
    vel_max: float = _P("POS_VEL_MAX")
    tilt_max_rad: float = _P("POS_TILT_MAX", math.radians)


@dataclass(slots=True)
class PositionStatus:
    vx_sp: float = 0.0
    vy_sp: float = 0.0
    ax_sp: float = 0.0
    ay_sp: float = 0.0
    roll_sp: float = 0.0
    pitch_sp: float = 0.0
    tilt_limited: bool = False


class PositionController:
    """``update(x_sp, y_sp, x, y, vx, vy, yaw, dt)`` → (roll_sp, pitch_sp) in rad."""

    __slots__ = ("params", "pid_x", "pid_y", "status")

    def __init__(self, params: PositionParams | None = None) -> None:
        self.pid_x = Pid()
        self.pid_y = Pid()
        self.status = PositionStatus()
        self.set_params(params or PositionParams())

    def set_params(self, params: PositionParams) -> None:
        self.params = params
        a_max = G * math.tan(params.tilt_max_rad)
        pp = PidParams(p=params.vel_p, i=params.vel_i, d=params.vel_d, n=10.0,
                       out_min=-a_max, out_max=a_max, i_max=0.5 * a_max, d_on_meas=True)
        self.pid_x.set_params(pp)
        self.pid_y.set_params(pp)

    def reset(self) -> None:
        self.pid_x.reset()
        self.pid_y.reset()

    def update(self, x_sp: float, y_sp: float, x: float, y: float, vx: float, vy: float,
               yaw: float, dt: float, vx_ff: float = 0.0, vy_ff: float = 0.0,
               vel_max: float | None = None, ax_ff: float = 0.0, ay_ff: float = 0.0,
               vel_limit: float | None = None) -> tuple[float, float]:
        """Follow the target (x_sp, y_sp) m NED moving at (vx_ff, vy_ff) m/s with acceleration
        (ax_ff, ay_ff) m/s² (zero: a fixed target); yaw (rad) is the heading the tilt is built in.
        vel_max (m/s): a lower speed limit for this target (None: POS_VEL_MAX, never above it);
        vel_limit (m/s) replaces POS_VEL_MAX (a mission's MPC_XY_VEL_MAX)."""
        pr = self.params
        st = self.status
        if not all(math.isfinite(v) for v in (x_sp, y_sp, x, y, vx, vy, yaw, vx_ff, vy_ff, ax_ff, ay_ff)):
            return st.roll_sp, st.pitch_sp
        vxs = pr.p * (x_sp - x) + vx_ff
        vys = pr.p * (y_sp - y) + vy_ff
        sp = math.hypot(vxs, vys)
        vm = pr.vel_max if vel_limit is None else vel_limit
        if vel_max is not None:
            vm = min(vm, vel_max)
        if sp > vm:
            k = vm / sp
            vxs *= k
            vys *= k
        ax = self.pid_x.update(vxs, vx, dt) + ax_ff
        ay = self.pid_y.update(vys, vy, dt) + ay_ff
        return self._tilt(vxs, vys, ax, ay, yaw)

    def update_velocity(self, vx_sp: float, vy_sp: float, vx: float, vy: float, yaw: float,
                        dt: float) -> tuple[float, float]:
        """Velocity hold only (no position loop); vx_sp, vy_sp in m/s NED."""
        if not all(math.isfinite(v) for v in (vx_sp, vy_sp, vx, vy, yaw)):
            return self.status.roll_sp, self.status.pitch_sp
        ax = self.pid_x.update(vx_sp, vx, dt)
        ay = self.pid_y.update(vy_sp, vy, dt)
        return self._tilt(vx_sp, vy_sp, ax, ay, yaw)

    def _tilt(self, vxs: float, vys: float, ax: float, ay: float, yaw: float) -> tuple[float, float]:
        st = self.status
        pr = self.params
        st.vx_sp, st.vy_sp, st.ax_sp, st.ay_sp = vxs, vys, ax, ay
        c, s = math.cos(yaw), math.sin(yaw)
        a_fwd = c * ax + s * ay
        a_right = -s * ax + c * ay
        pitch = -math.atan2(a_fwd, G)
        roll = math.atan2(a_right, G)
        tilt = math.hypot(roll, pitch)
        st.tilt_limited = tilt > pr.tilt_max_rad
        if st.tilt_limited:
            k = pr.tilt_max_rad / tilt
            roll *= k
            pitch *= k
        st.roll_sp, st.pitch_sp = roll, pitch
        return roll, pitch
