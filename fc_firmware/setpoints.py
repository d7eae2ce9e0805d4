"""Mode → setpoints: what the controllers follow in each flight mode, and the setpoint inputs.

Inputs: MANUAL_CONTROL sticks (:meth:`Setpoints.manual_control`), OFFBOARD setpoints
(:meth:`Setpoints.set_attitude_target`, :meth:`Setpoints.set_position_target`), each checked and
refused (counted in ``Firmware.rejected_setpoints``) when out of range or non-finite.

Output (read by the outer, attitude and rate tasks): a vertical kind ``v_kind`` (V_ALT hold NED z
``z`` m with the climb-rate feed-forward ``vz_ff`` m/s NED, V_VZ follow NED climb rate ``vz`` m/s, V_THRUST collective ``thrust`` in the mixer's thrust
space) and a horizontal kind ``h_kind`` (H_POS hold NED ``x``, ``y`` m with heading ``yaw`` rad, plus
the feed-forward velocity ``vx_ff``, ``vy_ff`` m/s and acceleration ``ax_ff``, ``ay_ff`` m/s² NED of a
moving target, zero for a fixed one; H_VEL follow NED velocity ``vx``, ``vy`` m/s; H_ANGLES ``roll``, ``pitch``, ``yaw`` rad; H_ATTITUDE quaternion ``q_att`` (w, x, y, z) body to NED;
H_RATES body rates ``rates`` rad/s FRD).  ``q`` is the attitude setpoint the outer task made.

| mode              | horizontal                           | vertical                                 |
|-------------------|--------------------------------------|------------------------------------------|
| MANUAL, ACRO      | sticks × MAN_RATE_MAX, MAN_YAW_MAX   | throttle curve (centre = hover)          |
| STABILIZED        | sticks × MAN_TILT_MAX, yaw rate      | throttle curve                           |
| ALTCTL            | as STABILIZED                        | centred (±10 %): hold; else climb rate   |
| AUTO.TAKEOFF      | hold position                        | altitude MIS_TAKEOFF_ALT (or commanded)  |
| AUTO.LOITER       | hold position                        | hold altitude                            |
| AUTO.LAND         | hold position                        | descend ALT_VEL_DN, below LND_ALT_SLOW at LND_SPEED |
| AUTO.RTL          | hold, then home (``navigator.rtl``)  | RTL_RETURN_ALT, RTL_DESCEND_ALT, then as AUTO.LAND |
| AUTO.MISSION      | the path's reference (``navigator.mission``) | the reference's altitude; LAND items as AUTO.LAND |
| POSCTL            | sticks → velocity (MPC_VEL_MANUAL, heading frame); centred: brake, hold | as ALTCTL |
| POSCTL.ORBIT      | the circle of DO_ORBIT (``navigator.orbit``) | its altitude                     |
| OFFBOARD          | attitude, else rates, else x/y (+ velocity feed-forward), else vx/vy, else hold | thrust, else z (+ vz feed-forward), else vz, else hold |
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from fc_firmware.modes import Mode
from fc_firmware.params import ParamDef, ParamFields, ParamRegistry, RegistryParams
from simlink.geo import wrap_pi

if TYPE_CHECKING:
    from fc_firmware.firmware import Firmware

PARAMS: tuple[ParamDef, ...] = (
    ParamDef("MAN_RATE_MAX", 220.0, 10.0, 1000.0, "deg/s", "Full-stick body rate in MANUAL/ACRO"),
    ParamDef("MAN_TILT_MAX", 35.0, 5.0, 70.0, "deg", "Full-stick tilt in STABILIZED/ALTCTL"),
    ParamDef("MAN_YAW_MAX", 150.0, 10.0, 400.0, "deg/s", "Full-stick yaw rate"),
    ParamDef("MPC_VEL_MANUAL", 10.0, 1.0, 20.0, "m/s", "POSCTL: full-stick horizontal speed"),
)

_P = ParamFields(PARAMS)


@dataclass(frozen=True, slots=True)
class StickParams(RegistryParams):
    """Full-stick body rate (rad/s), tilt (rad), yaw rate (rad/s) and POSCTL speed (m/s)."""

    rate: float = _P("MAN_RATE_MAX", math.radians)
    tilt: float = _P("MAN_TILT_MAX", math.radians)
    yaw: float = _P("MAN_YAW_MAX", math.radians)
    vel_manual: float = _P("MPC_VEL_MANUAL")


# vertical setpoint kinds
V_ALT, V_VZ, V_THRUST = 0, 1, 2
# horizontal / attitude setpoint kinds
H_LEVEL, H_POS, H_ANGLES, H_RATES, H_ATTITUDE, H_VEL = 0, 1, 2, 3, 4, 5

BRAKE_ACC = 2.5  # m/s², the deceleration the stop point assumes
BRAKE_D_MAX = 10.0  # m, the stop point at most this far ahead
STICK_DZ = 0.1  # POSCTL: stick deadzone (fraction of full stick, PX4's MPC_HOLD_DZ)
POSCTL_ACC = 4.0  # m/s², POSCTL: the velocity setpoint's acceleration towards the sticks'
POSCTL_DEC = 4.0  # m/s², POSCTL: ... and its deceleration when they are centred
BRAKE_TAU = 0.8  # s, POSCTL: the time constant the brake ends with
HOLD_V = 0.3  # m/s, POSCTL: below this (setpoint at rest) the position is held

# modes that hold where they are entered (bumpless): altitude, stop point, heading
_HOLD_MODES = (Mode.AUTO_LOITER, Mode.AUTO_LAND, Mode.ALTCTL, Mode.OFFBOARD)


def _deadzone(v: float, dz: float = STICK_DZ) -> float:
    """A stick −1..1 with the deadzone dz taken out (0 inside it, full stick still 1)."""
    if abs(v) <= dz:
        return 0.0
    return math.copysign((abs(v) - dz) / (1.0 - dz), v)


def stop_point(e, a_brake: float = BRAKE_ACC, d_max: float = BRAKE_D_MAX) -> tuple[float, float]:
    """Where the vehicle stops braking at a_brake (m/s²) from its velocity (NED x, y in m, from the
    estimator status ``e``): the hold point, so entering a position-hold mode while moving does not
    snap back to where the switch came."""
    v = math.hypot(e.vx, e.vy)
    d = min(v * v / (2.0 * a_brake), d_max)
    if v < 1e-3:
        return e.x, e.y
    return e.x + e.vx / v * d, e.y + e.vy / v * d


class Setpoints:
    """The setpoints and their inputs; see the module docstring.  ``update(dt)`` at the
    commander rate."""

    __slots__ = ("fw", "sticks_p", "v_kind", "h_kind", "z", "vz", "thrust", "x", "y", "yaw", "roll", "pitch",
                 "rates", "q", "q_att", "vx", "vy", "vx_ff", "vy_ff", "ax_ff", "ay_ff", "vz_ff", "ob_q", "ob_rates", "ob_thrust", "ob_z", "ob_vz", "ob_xy", "ob_have_sp",
                 "sticks", "have_sticks", "pc_vx", "pc_vy", "pc_hold", "ob_vel", "ob_vff", "ob_aff", "ob_vz_ff",
                 "ob_yaw", "ob_yaw_rate")

    def __init__(self, fw: Firmware) -> None:
        self.fw = fw
        self.sticks_p = StickParams()
        self.v_kind = V_THRUST
        self.h_kind = H_LEVEL
        self.z = 0.0  # m NED
        self.vz = 0.0  # m/s NED
        self.thrust = 0.0  # collective, thrust space
        self.x = 0.0  # m NED
        self.y = 0.0
        self.yaw = 0.0  # rad
        self.vx = self.vy = 0.0  # m/s NED (H_VEL)
        self.vx_ff = self.vy_ff = 0.0  # m/s NED, feed-forward of a moving H_POS target
        self.ax_ff = self.ay_ff = 0.0  # m/s² NED
        self.vz_ff = 0.0  # m/s NED, feed-forward of a moving V_ALT target
        self.roll = 0.0
        self.pitch = 0.0
        self.rates = [0.0, 0.0, 0.0]  # rad/s FRD (the firmware makes it a view of its control chain's array)
        self.q = (1.0, 0.0, 0.0, 0.0)
        self.q_att = (1.0, 0.0, 0.0, 0.0)
        self.ob_q = None  # offboard attitude (w, x, y, z) or None
        self.ob_rates = None  # offboard body rates (rad/s) or None
        self.ob_thrust = None  # offboard collective or None (altitude hold)
        self.ob_z = None
        self.ob_vz = None
        self.ob_xy = None
        self.ob_have_sp = False
        self.ob_vel = None  # offboard (vx, vy) m/s NED (H_VEL) or None
        self.ob_vff = None  # offboard (vx, vy) m/s NED feed-forward of the x/y target or None
        self.ob_aff = None  # offboard (ax, ay) m/s² NED feed-forward of the x/y target or None
        self.ob_vz_ff = 0.0  # m/s NED, feed-forward of the offboard z target
        self.ob_yaw = None  # offboard heading rad or None
        self.ob_yaw_rate = None  # offboard yaw rate rad/s or None
        self.pc_vx = self.pc_vy = 0.0  # m/s NED, POSCTL's (slewed) velocity setpoint
        self.pc_hold = True  # POSCTL holds the position (sticks centred, stopped)
        self.sticks = [0.0, 0.0, 0.0, 0.0]  # roll, pitch, throttle 0..1, yaw  (normalised)
        self.have_sticks = False

    def set_params(self, reg: ParamRegistry) -> None:
        self.sticks_p = StickParams.from_registry(reg)

    # ------------------------------------------------------------------ mode → setpoints
    def update(self, dt: float) -> None:
        """Turn the mode and its inputs into the setpoint kinds the controllers follow."""
        fw = self.fw
        e = fw.est.status
        m = fw.mode
        sx, sy, thr, syaw = self.sticks
        sp = self.sticks_p
        self.vx_ff = self.vy_ff = self.ax_ff = self.ay_ff = self.vz_ff = 0.0  # a mode with a moving target sets them
        if m in (Mode.MANUAL, Mode.ACRO):
            self.h_kind = H_RATES
            self.rates[0] = sx * sp.rate
            self.rates[1] = sy * sp.rate
            self.rates[2] = syaw * sp.yaw
            self.v_kind = V_THRUST
            self.thrust = self.throttle_curve(thr)
        elif m in (Mode.STABILIZED, Mode.ALTCTL):
            self.h_kind = H_ANGLES
            self.roll = sx * sp.tilt
            self.pitch = sy * sp.tilt
            self.yaw = wrap_pi(self.yaw + syaw * sp.yaw * dt)
            if m == Mode.STABILIZED:
                self.v_kind = V_THRUST
                self.thrust = self.throttle_curve(thr)
            else:
                st = (thr - 0.5) * 2.0
                if abs(st) < 0.1:
                    if self.v_kind != V_ALT:
                        self.z = e.z
                    self.v_kind = V_ALT
                else:
                    a = fw.alt.params
                    self.v_kind = V_VZ
                    self.vz = -st * (a.vel_up if st > 0 else a.vel_dn)
        elif m == Mode.AUTO_TAKEOFF:
            self.h_kind = H_POS
            self.v_kind = V_ALT
            self.z = -fw.commander.takeoff_alt
        elif m == Mode.AUTO_LOITER:
            self.h_kind = H_POS
            self.v_kind = V_ALT
        elif m == Mode.AUTO_LAND:
            self.h_kind = H_POS
            self.land_descent()
        elif m == Mode.AUTO_RTL:  # the phases: fc_firmware.navigator.rtl
            r = fw.rtl
            r.update(dt)
            self.h_kind = H_POS
            self.x, self.y = r.x, r.y
            if r.landing:
                self.land_descent()
            else:
                self.v_kind = V_ALT
                self.z = r.z
        elif m == Mode.AUTO_MISSION:  # the items: fc_firmware.navigator.mission (its reference: the outer task)
            n = fw.mission
            n.update(dt)
            self.h_kind = H_POS
            if n.landing:
                self.land_descent()
            else:
                self.v_kind = V_ALT
        elif m == Mode.POSCTL:  # centred sticks without any MANUAL_CONTROL yet
            self.posctl(dt, *(self.sticks if self.have_sticks else (0.0, 0.0, 0.5, 0.0)))
        elif m == Mode.POSCTL_ORBIT:  # the circle: fc_firmware.navigator.orbit (idle: hold)
            o = fw.orbit_nav
            self.h_kind = H_POS
            self.v_kind = V_ALT
            if o.active:
                o.update(dt)
                self.x, self.y, self.z, self.yaw = o.x, o.y, o.z, o.yaw
                self.vx_ff, self.vy_ff, self.ax_ff, self.ay_ff = o.vx, o.vy, o.ax, o.ay
        elif m == Mode.OFFBOARD:
            if self.ob_q is not None:
                self.h_kind = H_ATTITUDE
                self.q_att = self.ob_q
            elif self.ob_rates is not None:
                self.h_kind = H_RATES
                self.rates[0], self.rates[1], self.rates[2] = self.ob_rates
            elif self.ob_xy is not None:
                self.h_kind = H_POS
                self.x, self.y = self.ob_xy
                if self.ob_vff is not None:
                    self.vx_ff, self.vy_ff = self.ob_vff
                if self.ob_aff is not None:
                    self.ax_ff, self.ay_ff = self.ob_aff
            elif self.ob_vel is not None:  # at most POS_VEL_MAX
                self.h_kind = H_VEL
                vx, vy = self.ob_vel
                k = min(1.0, fw.pos.params.vel_max / max(math.hypot(vx, vy), 1e-9))
                self.vx, self.vy = vx * k, vy * k
            else:
                self.h_kind = H_POS
            if self.h_kind in (H_POS, H_VEL):
                if self.ob_yaw is not None:
                    self.yaw = self.ob_yaw
                elif self.ob_yaw_rate is not None:
                    self.yaw = wrap_pi(self.yaw + self.ob_yaw_rate * dt)
            if self.ob_thrust is not None:
                self.v_kind = V_THRUST
                self.thrust = self.ob_thrust
            elif self.ob_vz is not None:
                self.v_kind = V_VZ
                self.vz = self.ob_vz
            else:
                self.v_kind = V_ALT
                if self.ob_z is not None:
                    self.z = self.ob_z
                    self.vz_ff = self.ob_vz_ff

    def posctl(self, dt: float, right: float, back: float, thr: float, yaw_st: float) -> None:
        """POSCTL from the normalised sticks (roll right +, pitch back +, throttle 0..1, yaw):
        horizontal velocity in the heading frame up to MPC_VEL_MANUAL (past STICK_DZ), slewed at
        POSCTL_ACC / POSCTL_DEC; centred: brake, then hold the position where it stopped.
        Throttle as ALTCTL (centred ±10 %: hold the altitude); yaw stick → MAN_YAW_MAX."""
        e = self.fw.est.status
        sp = self.sticks_p
        self.yaw = wrap_pi(self.yaw + yaw_st * sp.yaw * dt)
        fwd, rgt = _deadzone(-back), _deadzone(right)
        c, s = math.cos(e.yaw), math.sin(e.yaw)
        tvx = (c * fwd - s * rgt) * sp.vel_manual
        tvy = (s * fwd + c * rgt) * sp.vel_manual
        moving = fwd != 0.0 or rgt != 0.0
        if moving and self.pc_hold:  # from the hold: start at the velocity it has (bumpless)
            self.pc_hold = False
            self.pc_vx, self.pc_vy = e.vx, e.vy
        if not self.pc_hold:
            dvx, dvy = tvx - self.pc_vx, tvy - self.pc_vy
            dv = math.hypot(dvx, dvy)
            # centred: the deceleration eases off near rest (at most POSCTL_DEC, then ~1/BRAKE_TAU)
            step = (POSCTL_ACC if moving else min(POSCTL_DEC, max(dv / BRAKE_TAU, 0.3))) * dt
            if dv > step:
                dvx, dvy = dvx * step / dv, dvy * step / dv
            self.pc_vx += dvx
            self.pc_vy += dvy
            if not moving and self.pc_vx == self.pc_vy == 0.0 and math.hypot(e.vx, e.vy) < HOLD_V:
                self.pc_hold = True
                self.x, self.y = stop_point(e)
        if self.pc_hold:
            self.h_kind = H_POS
        else:
            self.h_kind = H_VEL
            self.vx, self.vy = self.pc_vx, self.pc_vy
        self.alt_stick(thr)

    def alt_stick(self, thr: float) -> None:
        """ALTCTL's throttle (0..1): centred ±10 % holds the altitude, else a climb rate up to
        ALT_VEL_UP / ALT_VEL_DN."""
        st = (thr - 0.5) * 2.0
        if abs(st) < 0.1:
            if self.v_kind != V_ALT:
                self.z = self.fw.est.status.z
            self.v_kind = V_ALT
        else:
            a = self.fw.alt.params
            self.v_kind = V_VZ
            self.vz = -st * (a.vel_up if st > 0 else a.vel_dn)

    def land_descent(self) -> None:
        """AUTO.LAND's descent (and AUTO.RTL's last phase): ALT_VEL_DN, below LND_ALT_SLOW at LND_SPEED."""
        fw = self.fw
        self.v_kind = V_VZ
        self.vz = fw.alt.params.vel_dn if fw.est.status.alt > fw.params["LND_ALT_SLOW"] else fw.params["LND_SPEED"]

    def throttle_curve(self, thr: float) -> float:
        """Stick 0..1 → collective, stick centre = hover (PX4's MPC_THR_CURVE default)."""
        a = self.fw.alt.params
        h = a.thr_hover
        if thr <= 0.5:
            return 2.0 * thr * h
        return h + (thr - 0.5) * 2.0 * (a.thr_max - h)

    def mode_entered(self, prev: Mode, mode: Mode) -> None:
        """Bumpless transfer into ``mode`` from ``prev``: hold the altitude, the stop point and the
        heading where the vehicle is (after AUTO.TAKEOFF, the takeoff altitude and position)."""
        e = self.fw.est.status
        if mode in _HOLD_MODES and prev != mode:
            if mode != Mode.OFFBOARD or self.ob_z is None:
                self.z = min(e.z, 0.0) if mode != Mode.AUTO_LAND else e.z
            if prev != Mode.AUTO_TAKEOFF or mode != Mode.AUTO_LOITER:
                self.x, self.y = stop_point(e)
            self.yaw = e.yaw
        if mode == Mode.AUTO_LOITER and prev == Mode.AUTO_TAKEOFF:
            self.z = -self.fw.commander.takeoff_alt
        if mode in (Mode.STABILIZED, Mode.ALTCTL):
            self.yaw = e.yaw
        if mode != prev and Mode.POSCTL_ORBIT in (mode, prev):
            self.fw.orbit_nav.stop()  # a DO_ORBIT (Firmware.orbit) starts it after the switch
        if mode != prev and mode in (Mode.POSCTL, Mode.POSCTL_ORBIT):  # brake, hold, as _HOLD_MODES
            self.z = min(e.z, 0.0)
            self.v_kind = V_ALT
            self.x, self.y = stop_point(e)
            self.yaw = e.yaw
            self.pc_vx, self.pc_vy = e.vx, e.vy
            self.pc_hold = False

    # ------------------------------------------------------------------ inputs
    def loiter_target(self, x: float, y: float, z: float, yaw: float | None = None) -> None:
        """A new AUTO.LOITER hold point (DO_REPOSITION): NED x, y, z m; heading yaw rad (None: keep)."""
        self.x, self.y, self.z = x, y, z
        if yaw is not None:
            self.yaw = wrap_pi(yaw)

    def set_attitude_target(self, type_mask: int, q, body_rates, thrust: float) -> bool:
        """SET_ATTITUDE_TARGET: returns False (counted) if rejected.

        type_mask bits: 1/2/4 ignore roll/pitch/yaw rate, 64 ignore thrust, 128 ignore attitude.
        With attitude ignored the body rates (rad/s FRD) are followed; the thrust field is the
        collective in the mixer's thrust space (hover ≈ ALT_THR_HOVER); thrust ignored → altitude hold.
        """
        use_q = not type_mask & 128
        use_rates = (type_mask & 7) != 7
        use_thrust = not type_mask & 64
        ok = True
        qv = None
        # (tuples of their size, not tuple(generator): that one is made for ten and cut to size,
        # which fills CPython's free list of small tuples with one more per setpoint, 2000 of them)
        if use_q:
            qv = (float(q[0]), float(q[1]), float(q[2]), float(q[3]))
            n = math.sqrt(sum(v * v for v in qv)) if all(math.isfinite(v) for v in qv) else float("nan")
            if not (abs(n - 1.0) < 0.05):
                ok = False
            else:
                qv = (qv[0] / n, qv[1] / n, qv[2] / n, qv[3] / n)
        rates = None
        if use_rates:
            rates = (0.0 if type_mask & 1 else float(body_rates[0]), 0.0 if type_mask & 2 else float(body_rates[1]),
                     0.0 if type_mask & 4 else float(body_rates[2]))
            lim = 4.0 * math.pi
            if not all(math.isfinite(v) and abs(v) <= lim for v in rates):
                ok = False
        if use_thrust and not (math.isfinite(thrust) and 0.0 <= thrust <= 1.0):
            ok = False
        if not ok:
            self.fw.rejected_setpoints += 1
            return False
        if use_q:
            self.ob_q = qv
            self.ob_rates = None
        elif use_rates:
            self.ob_q = None
            self.ob_rates = rates
        self.ob_thrust = float(thrust) if use_thrust else None
        if not use_thrust:
            self.ob_vz = None
        self.ob_have_sp = True
        return True

    def set_position_target(self, type_mask: int, x: float, y: float, z: float, vx: float, vy: float,
                            vz: float, afx: float = 0.0, afy: float = 0.0, yaw: float = math.nan,
                            yaw_rate: float = math.nan) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED (and _GLOBAL_INT, converted): returns False if refused (counted).

        type_mask bits (POSITION_TARGET_TYPEMASK) ignore: 1 x, 2 y, 4 z, 8 vx, 16 vy, 32 vz,
        64/128 afx/afy, 1024 yaw, 2048 yaw rate (MAVSDK: 2552 position + yaw, 2503 velocity + yaw).
        x, y, z m NED from home; vx, vy, vz m/s, afx, afy m/s² NED; yaw rad, yaw_rate rad/s.
        x, y given: hold that point, vx, vy (afx, afy) its feed-forward; only vx, vy: follow that
        velocity (H_VEL).  z given: hold it, vz its feed-forward; only vz: that climb rate.  Yaw is
        followed, else the yaw rate, else the heading kept.  What a message leaves out stays.
        """
        use_z, use_vz = not type_mask & 4, not type_mask & 32
        use_xy, use_vxy, use_axy = not type_mask & 3, not type_mask & 24, not type_mask & 192
        use_yaw, use_rate = not type_mask & 1024, not type_mask & 2048
        checks = ((use_z, (z,), -1000.0, 0.5), (use_vz, (vz,), -20.0, 20.0), (use_xy, (x, y), -1e5, 1e5),
                  (use_vxy, (vx, vy), -20.0, 20.0), (use_axy and use_xy, (afx, afy), -20.0, 20.0),
                  (use_yaw, (yaw,), -2.0 * math.pi, 2.0 * math.pi),
                  (use_rate, (yaw_rate,), -4.0 * math.pi, 4.0 * math.pi))
        used = [c for c in checks if c[0]]
        if not used or not all(math.isfinite(v) and lo <= v <= hi for _, vals, lo, hi in used for v in vals):
            self.fw.rejected_setpoints += 1
            return False
        if use_z:
            self.ob_z = float(z)
            self.ob_vz = None
            self.ob_vz_ff = float(vz) if use_vz else 0.0
        elif use_vz:
            self.ob_vz = float(vz)
        if use_xy:
            self.ob_xy = (float(x), float(y))
            self.ob_vel = None
            self.ob_vff = (float(vx), float(vy)) if use_vxy else None
            self.ob_aff = (float(afx), float(afy)) if use_axy else None
        elif use_vxy:
            self.ob_xy = None
            self.ob_vel = (float(vx), float(vy))
        if use_yaw:
            self.ob_yaw, self.ob_yaw_rate = wrap_pi(float(yaw)), None
        elif use_rate:
            self.ob_yaw, self.ob_yaw_rate = None, float(yaw_rate)
        self.ob_thrust = None
        if use_xy or use_vxy:
            self.ob_q = None
            self.ob_rates = None
        self.ob_have_sp = True
        return True

    def manual_control(self, x: float, y: float, z: float, r: float) -> bool:
        """MANUAL_CONTROL sticks: x pitch (forward +), y roll, r yaw in −1000..1000, z throttle
        0..1000.  Out-of-range values are rejected (counted)."""
        vals = (x, y, z, r)
        if not all(math.isfinite(v) for v in vals) or not (abs(x) <= 1000 and abs(y) <= 1000 and abs(r) <= 1000
                                                           and 0 <= z <= 1000):
            self.fw.rejected_setpoints += 1
            return False
        # forward stick = nose down = negative pitch
        self.sticks[0] = y / 1000.0
        self.sticks[1] = -x / 1000.0
        self.sticks[2] = z / 1000.0
        self.sticks[3] = r / 1000.0
        self.have_sticks = True
        return True
