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

from fc_firmware.compiled import copy_into, entry, jit, new_record, struct
from fc_firmware.control.pid import Pid, PidParams, PidState, PidStatus, pid_step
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
    """Last tick: velocity setpoint (m/s NED), acceleration setpoint (m/s² NED), tilt setpoints
    (rad) and whether the tilt was limited."""

    vx_sp: float = 0.0
    vy_sp: float = 0.0
    ax_sp: float = 0.0
    ay_sp: float = 0.0
    roll_sp: float = 0.0
    pitch_sp: float = 0.0
    tilt_limited: bool = False


@dataclass(slots=True)
class PositionGains:
    """What the compiled step uses of PositionParams besides the velocity PIDs."""

    p: float = 0.0
    vel_max: float = 0.0
    tilt_max_rad: float = 0.0


@jit
def _tilt(st, g, vxs: float, vys: float, ax: float, ay: float, yaw: float) -> tuple:
    """The acceleration setpoint (ax, ay) m/s² NED → (roll, pitch) rad in the heading frame of
    ``yaw``, tilt limited; recorded in the status record ``st`` with the velocity setpoint."""
    st.vx_sp, st.vy_sp, st.ax_sp, st.ay_sp = vxs, vys, ax, ay
    c, s = math.cos(yaw), math.sin(yaw)
    a_fwd = c * ax + s * ay
    a_right = -s * ax + c * ay
    pitch = -math.atan2(a_fwd, G)
    roll = math.atan2(a_right, G)
    tilt = math.hypot(roll, pitch)
    st.tilt_limited = tilt > g.tilt_max_rad
    if st.tilt_limited:
        k = g.tilt_max_rad / tilt
        roll *= k
        pitch *= k
    st.roll_sp, st.pitch_sp = roll, pitch
    return (roll, pitch)


@jit
def position_step(S, ST, P, G, O, x_sp: float, y_sp: float, x: float, y: float, vx: float, vy: float, yaw: float,
                  dt: float, vx_ff: float, vy_ff: float, vel_max: float, ax_ff: float, ay_ff: float,
                  vel_limit: float) -> tuple:
    """:meth:`PositionController.update` on record arrays: the two velocity PIDs (S, ST, P; x
    then y), the gains G and the status O.  vel_max: inf for none; vel_limit < 0: POS_VEL_MAX."""
    o = O[0]
    g = G[0]
    if not (math.isfinite(x_sp) and math.isfinite(y_sp) and math.isfinite(x) and math.isfinite(y)
            and math.isfinite(vx) and math.isfinite(vy) and math.isfinite(yaw) and math.isfinite(vx_ff)
            and math.isfinite(vy_ff) and math.isfinite(ax_ff) and math.isfinite(ay_ff)):
        return (o.roll_sp, o.pitch_sp)
    vxs = g.p * (x_sp - x) + vx_ff
    vys = g.p * (y_sp - y) + vy_ff
    sp = math.hypot(vxs, vys)
    vm = g.vel_max if vel_limit < 0.0 else vel_limit
    if vel_max < vm:
        vm = vel_max
    if sp > vm:
        k = vm / sp
        vxs *= k
        vys *= k
    ax = pid_step(S[0], ST[0], P[0], vxs, vx, dt, False, False, 0.0) + ax_ff
    ay = pid_step(S[1], ST[1], P[1], vys, vy, dt, False, False, 0.0) + ay_ff
    return _tilt(o, g, vxs, vys, ax, ay, yaw)


@jit
def velocity_step(S, ST, P, G, O, vx_sp: float, vy_sp: float, vx: float, vy: float, yaw: float,
                  dt: float) -> tuple:
    """:meth:`PositionController.update_velocity` on the record arrays of :func:`position_step`."""
    o = O[0]
    if not (math.isfinite(vx_sp) and math.isfinite(vy_sp) and math.isfinite(vx) and math.isfinite(vy)
            and math.isfinite(yaw)):
        return (o.roll_sp, o.pitch_sp)
    ax = pid_step(S[0], ST[0], P[0], vx_sp, vx, dt, False, False, 0.0)
    ay = pid_step(S[1], ST[1], P[1], vy_sp, vy, dt, False, False, 0.0)
    return _tilt(o, G[0], vx_sp, vy_sp, ax, ay, yaw)


def _records() -> tuple:
    """Fresh record arrays of one controller: PID state, status, params (rows x, y), gains, status."""
    return (new_record(PidState, n=2), new_record(PidStatus, n=2), new_record(PidParams, n=2),
            new_record(PositionGains), new_record(PositionStatus))


_position_step = entry(position_step, *_records(), *([0.0] * 10), math.inf, 0.0, 0.0, -1.0)
_velocity_step = entry(velocity_step, *_records(), *([0.0] * 6))


class PositionController:
    """``update(x_sp, y_sp, x, y, vx, vy, yaw, dt)`` → (roll_sp, pitch_sp) in rad.  Compiled
    (:mod:`fc_firmware.compiled`); ``status`` is its status record's fields by name."""

    __slots__ = ("params", "pid_x", "pid_y", "status", "_rec")

    def __init__(self, params: PositionParams | None = None) -> None:
        S, ST, P, _, O = self._rec = _records()
        self.pid_x, self.pid_y = (Pid(None, (S[i:i + 1], ST[i:i + 1], P[i:i + 1])) for i in range(2))
        self.status = struct(O)
        self.set_params(params or PositionParams())

    def set_params(self, params: PositionParams) -> None:
        self.params = params
        a_max = G * math.tan(params.tilt_max_rad)
        pp = PidParams(p=params.vel_p, i=params.vel_i, d=params.vel_d, n=10.0,
                       out_min=-a_max, out_max=a_max, i_max=0.5 * a_max, d_on_meas=True)
        self.pid_x.set_params(pp)
        self.pid_y.set_params(pp)
        copy_into(self._rec[3], PositionGains(params.p, params.vel_max, params.tilt_max_rad))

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
        return _position_step(*self._rec, x_sp, y_sp, x, y, vx, vy, yaw, dt, vx_ff, vy_ff,
                              math.inf if vel_max is None else vel_max, ax_ff, ay_ff,
                              -1.0 if vel_limit is None else vel_limit)

    def update_velocity(self, vx_sp: float, vy_sp: float, vx: float, vy: float, yaw: float,
                        dt: float) -> tuple[float, float]:
        """Velocity hold only (no position loop); vx_sp, vy_sp in m/s NED."""
        return _velocity_step(*self._rec, vx_sp, vy_sp, vx, vy, yaw, dt)
