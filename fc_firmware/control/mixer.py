"""Mixer with desaturation for the X quad: roll/pitch/yaw demands + collective → 4 motor commands.

Motor numbering (airframe.md; HIL_ACTUATOR_CONTROLS.controls[0..3] = motors 1..4):
1 rear-right CW, 2 front-right CCW, 3 front-left CW, 4 rear-left CCW.  Body FRD; positive roll
(right side down) from motors 3, 4; positive pitch (nose up) from motors 2, 3; positive yaw
(nose right) from the CCW motors 2, 4 (their reaction torque is +z).

Mixing is done in *thrust space*: t_i is motor i's thrust as a fraction of its full thrust
(8.53 N at 11.4 V), linear in force:

    t1 = T − k·r − k·p − k·y        t2 = T − k·r + k·p + k·y
    t3 = T + k·r + k·p − k·y        t4 = T + k·r − k·p + k·y       with k = K_AXIS = 0.5

so a demand of ±1 on one axis alone spans the whole 0..1 range at T = 0.5.  Torque per unit
demand (a = 0.11844 m, F_max = 8.53 N, reaction torque/thrust c = 0.013 m):
roll/pitch 4·a·k·F_max = 2.02 N·m (581 rad/s² on Ixx = 0.0034743 kg·m²);
yaw 4·c·k·F_max = 0.222 N·m (31.9 rad/s² on Izz = 0.0069486 kg·m²).

Desaturation priority (each step only uses what the previous one left):
1. Roll and pitch are kept first.  If their spread across the motors alone exceeds the usable
   range [t_idle, 1], both are scaled down by the same factor (their ratio kept).
2. Collective T is the knob: it is shifted to fit roll/pitch inside [t_idle, 1].  Lowering is
   always allowed.  With airmode (MC_AIRMODE = 1) it may also be raised as far as needed.
   Without airmode it may be raised by at most its own height above idle (T <= 2·T_cmd − t_idle):
   not at all at idle collective — no torque on the ground at zero throttle — and progressively
   more as the collective rises, so roll/pitch keep full authority around hover (PX4 never
   raises without airmode; Betaflight raises only above mid-throttle).  What still does not fit
   below the collective is taken from roll and pitch together (ratio kept).
3. Yaw is given up first: it is reduced to what the headroom left by T + roll/pitch allows.
Flags: an axis is flagged saturated in a direction when less than its demand (in that
direction) was allocated; thrust_pos when the collective was lowered or clipped at the top,
thrust_neg when it was raised or clipped at idle.  ``unalloc_*`` = demanded − achieved.

Idle: armed, every motor gets at least the command MOT_SPIN_MIN (t_idle = thrust of that
command); disarmed, all commands are 0.  Thrust model (PX4 THR_MDL_FAC = f): rel_thrust =
f·u² + (1 − f)·u, inverted per motor to get the command u, then clipped to 0..1.  f = 0.6 fits
this airframe, whose thrust grows about as u^1.5 (hover t = 0.214 → u = 0.351; plant 0.359).
``thrust_scale`` (from the battery monitor, >= 1 when the pack sags) multiplies the collective and
the torques before desaturation (clamped to 0.2..5; NaN → 1); achieved/unallocated values are reported in unscaled units.
Non-finite demands are treated as 0 and counted in ``status.nonfinite``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fc_firmware.compiled import copy_into, entry, jit, new_record, struct
from fc_firmware.params import ParamDef, ParamFields, RegistryParams, flag

K_AXIS = 0.5  # thrust-space differential per unit roll/pitch/yaw demand, per motor
_EPS = 1e-9
SCALE_MIN = 0.2  # thrust_scale is clamped to this range (a battery-sag factor is about 1..1.5)
SCALE_MAX = 5.0

PARAMS: tuple[ParamDef, ...] = (
    ParamDef("MOT_SPIN_MIN", 0.05, 0.0, 0.3, "norm", "Motor command when armed at idle"),
    ParamDef("THR_MDL_FAC", 0.6, 0.0, 1.0, "", "Thrust model factor f: rel_thrust = f*u^2 + (1-f)*u"),
    ParamDef("MC_AIRMODE", 0, 0, 1, "", "Airmode: 1 lets the mixer raise collective for roll/pitch", kind="int"),
)


_P = ParamFields(PARAMS)


@dataclass(frozen=True, slots=True)
class MixerParams(RegistryParams):
    """spin_min: idle command (0..1); thr_mdl_fac: thrust-model factor f; airmode: see docstring."""

    spin_min: float = _P("MOT_SPIN_MIN")
    thr_mdl_fac: float = _P("THR_MDL_FAC")
    airmode: bool = _P("MC_AIRMODE", flag)


@dataclass(slots=True)
class MixerStatus:
    """Last mix: commands u1..u4 (0..1), thrusts t1..t4 (thrust space), saturation and unallocated."""

    u1: float = 0.0
    u2: float = 0.0
    u3: float = 0.0
    u4: float = 0.0
    t1: float = 0.0
    t2: float = 0.0
    t3: float = 0.0
    t4: float = 0.0
    roll_pos: bool = False
    roll_neg: bool = False
    pitch_pos: bool = False
    pitch_neg: bool = False
    yaw_pos: bool = False
    yaw_neg: bool = False
    thrust_pos: bool = False
    thrust_neg: bool = False
    saturated: bool = False
    roll: float = 0.0  # achieved demands (unscaled units)
    pitch: float = 0.0
    yaw: float = 0.0
    thrust: float = 0.0
    unalloc_roll: float = 0.0  # demanded − achieved
    unalloc_pitch: float = 0.0
    unalloc_yaw: float = 0.0
    unalloc_thrust: float = 0.0
    armed: bool = False
    nonfinite: int = 0


_SAT_FLAGS = ("roll_pos", "roll_neg", "pitch_pos", "pitch_neg", "yaw_pos", "yaw_neg", "thrust_pos", "thrust_neg")
_NO_SAT = new_record(MixerStatus)  # no flags set (never written)


def sat_record(sat) -> np.ndarray:
    """The mixer's status as a record array, for the compiled controllers that read its
    saturation flags: the mixer's own (``Mixer.status_array``, as it is), none (no flags), or any
    object with the flags (a MixerStatus, a mixer's ``status``), copied."""
    if sat is None:
        return _NO_SAT
    if type(sat) is np.ndarray and sat.dtype is _NO_SAT.dtype and sat.flags.c_contiguous:
        return sat
    arr = new_record(MixerStatus)
    for name in _SAT_FLAGS:
        arr[name] = bool(getattr(sat, name))
    return arr


@dataclass(slots=True)
class MixerGains:
    """What the mix uses of MixerParams: the thrust model's f and 1 − f, the idle thrust
    (thrust space) and airmode."""

    f: float = 0.6
    one_m_f: float = 0.4
    t_idle: float = 0.0
    airmode: bool = False


@jit(inline="always")
def thrust_to_command(t: float, f: float, one_m_f: float) -> float:
    """Invert rel_thrust = f·u² + (1−f)·u for u in 0..1 (stable form, also for f = 0 and f = 1)."""
    if t <= 0.0:
        return 0.0
    if t >= 1.0:
        return 1.0
    return 2.0 * t / (one_m_f + math.sqrt(one_m_f * one_m_f + 4.0 * f * t))


@jit
def mix_step(st, mg, roll: float, pitch: float, yaw: float, thrust: float, armed: bool,
             thrust_scale: float) -> tuple:
    """Mix on the records ``st`` (MixerStatus) and ``mg`` (MixerGains): normalised demands
    (roll/pitch/yaw about −1..1, collective thrust 0..1) → commands (u1, u2, u3, u4)."""
    if not math.isfinite(roll):
        roll = 0.0
        st.nonfinite += 1
    if not math.isfinite(pitch):
        pitch = 0.0
        st.nonfinite += 1
    if not math.isfinite(yaw):
        yaw = 0.0
        st.nonfinite += 1
    if not math.isfinite(thrust):
        thrust = 0.0
        st.nonfinite += 1
    if not math.isfinite(thrust_scale):
        thrust_scale = 1.0
        st.nonfinite += 1
    elif thrust_scale < SCALE_MIN or thrust_scale > SCALE_MAX:
        thrust_scale = SCALE_MIN if thrust_scale < SCALE_MIN else SCALE_MAX
    st.armed = bool(armed)
    if not armed:
        st.u1 = st.u2 = st.u3 = st.u4 = 0.0
        st.t1 = st.t2 = st.t3 = st.t4 = 0.0
        st.roll = st.pitch = st.yaw = st.thrust = 0.0
        st.unalloc_roll = roll
        st.unalloc_pitch = pitch
        st.unalloc_yaw = yaw
        st.unalloc_thrust = thrust
        st.roll_pos = st.roll_neg = st.pitch_pos = st.pitch_neg = False
        st.yaw_pos = st.yaw_neg = st.thrust_pos = st.thrust_neg = False
        st.saturated = False
        return (0.0, 0.0, 0.0, 0.0)

    lo = mg.t_idle
    hi = 1.0
    rng = hi - lo
    sc = thrust_scale
    # demands in thrust space (per-motor differential) after the battery scale
    r = K_AXIS * roll * sc
    p = K_AXIS * pitch * sc
    y = K_AXIS * yaw * sc
    t_cmd = thrust * sc
    if r > 1e6 or r < -1e6:  # keep the arithmetic finite for absurd demands
        r = 1e6 if r > 0.0 else -1e6
    if p > 1e6 or p < -1e6:
        p = 1e6 if p > 0.0 else -1e6
    if y > 1e6 or y < -1e6:
        y = 1e6 if y > 0.0 else -1e6

    thrust_pos = False
    thrust_neg = False
    t = t_cmd
    if t >= hi:
        t = hi
        thrust_pos = True
    if t <= lo:
        t = lo
        thrust_neg = True

    # 1. roll/pitch spread: motor offsets are ±r ± p, so max = |r|+|p|, min = −(|r|+|p|)
    half = abs(r) + abs(p)  # max offset above T (and the same below)
    if 2.0 * half > rng:
        g = rng / (2.0 * half)
        r *= g
        p *= g
        half = 0.5 * rng
    # 2. collective: need lo <= t − half and t + half <= hi
    if t + half > hi:
        t = hi - half
        thrust_pos = True
    if t - half < lo:
        t_up = lo + half  # collective that would fit roll/pitch
        if not mg.airmode:
            t_lim = 2.0 * t_cmd - lo  # raise by at most the collective's height above idle
            if t_up > t_lim:
                t_up = t_lim if t_lim > t else t
        if t_up > t:
            t = t_up
            thrust_neg = True
        if t - half < lo:  # still short below: shrink roll/pitch to the room under the collective
            room = t - lo
            if room < 0.0:
                room = 0.0
            g = room / half if half > 0.0 else 0.0
            r *= g
            p *= g
            half = room
    # 3. yaw: the largest |y| that keeps every motor in range with t, r, p fixed
    b1 = t - r - p
    b2 = t - r + p
    b3 = t + r + p
    b4 = t + r - p
    if y > 0.0:  # motors 2, 4 go up, 1, 3 go down
        ylim = min(hi - b2, hi - b4, b1 - lo, b3 - lo)
        if ylim < 0.0:
            ylim = 0.0
        if y > ylim:
            y = ylim
    elif y < 0.0:
        ylim = min(hi - b1, hi - b3, b2 - lo, b4 - lo)
        if ylim < 0.0:
            ylim = 0.0
        if -y > ylim:
            y = -ylim
    t1 = b1 - y
    t2 = b2 + y
    t3 = b3 - y
    t4 = b4 + y

    u1 = thrust_to_command(t1, mg.f, mg.one_m_f)
    u2 = thrust_to_command(t2, mg.f, mg.one_m_f)
    u3 = thrust_to_command(t3, mg.f, mg.one_m_f)
    u4 = thrust_to_command(t4, mg.f, mg.one_m_f)

    inv = 1.0 / (K_AXIS * sc)
    ra = r * inv
    pa = p * inv
    ya = y * inv
    ta = t / sc
    st.u1, st.u2, st.u3, st.u4 = u1, u2, u3, u4
    st.t1, st.t2, st.t3, st.t4 = t1, t2, t3, t4
    st.roll, st.pitch, st.yaw, st.thrust = ra, pa, ya, ta
    st.unalloc_roll = roll - ra
    st.unalloc_pitch = pitch - pa
    st.unalloc_yaw = yaw - ya
    st.unalloc_thrust = thrust - ta
    tol_r = _EPS * (1.0 + abs(roll))
    tol_p = _EPS * (1.0 + abs(pitch))
    tol_y = _EPS * (1.0 + abs(yaw))
    st.roll_pos = roll - ra > tol_r
    st.roll_neg = ra - roll > tol_r
    st.pitch_pos = pitch - pa > tol_p
    st.pitch_neg = pa - pitch > tol_p
    st.yaw_pos = yaw - ya > tol_y
    st.yaw_neg = ya - yaw > tol_y
    st.thrust_pos = thrust_pos
    st.thrust_neg = thrust_neg
    st.saturated = (st.roll_pos or st.roll_neg or st.pitch_pos or st.pitch_neg or st.yaw_pos
                    or st.yaw_neg or thrust_pos or thrust_neg)
    return (u1, u2, u3, u4)


@jit
def mix_update(ST, G, roll: float, pitch: float, yaw: float, thrust: float, armed: bool,
               thrust_scale: float) -> tuple:
    """:func:`mix_step` on one-element record arrays (the entry point Python calls)."""
    return mix_step(ST[0], G[0], roll, pitch, yaw, thrust, armed, thrust_scale)


@jit
def _command(t: float, f: float, one_m_f: float) -> float:
    return thrust_to_command(t, f, one_m_f)


_mix_update = entry(mix_update, new_record(MixerStatus), new_record(MixerGains), 0.0, 0.0, 0.0, 0.5, True, 1.0)
_command_entry = entry(_command, 0.5, 0.6, 0.4)


class Mixer:
    """``update(roll, pitch, yaw, thrust, armed=True, thrust_scale=1.0) -> (u1, u2, u3, u4)``.

    ``status`` is the last mix's fields by name; ``status_array`` the record array under it
    (what the compiled rate controller reads its saturation flags from)."""

    __slots__ = ("params", "status", "status_array", "_G")

    def __init__(self, params: MixerParams | None = None) -> None:
        self.status_array = new_record(MixerStatus)
        self.status = struct(self.status_array)
        self._G = new_record(MixerGains)
        self.set_params(params if params is not None else MixerParams())

    def set_params(self, params: MixerParams) -> None:
        self.params = params
        f = params.thr_mdl_fac
        u = params.spin_min
        copy_into(self._G, MixerGains(f=f, one_m_f=1.0 - f, t_idle=f * u * u + (1.0 - f) * u,
                                      airmode=bool(params.airmode)))

    @property
    def t_idle(self) -> float:
        """Thrust-space value of the idle command MOT_SPIN_MIN."""
        return float(self._G["t_idle"][0])

    def thrust_to_command(self, t: float) -> float:
        """Invert rel_thrust = f·u² + (1−f)·u for u in 0..1 (stable form, also for f = 0 and f = 1)."""
        g = self._G
        return _command_entry(float(t), float(g["f"][0]), float(g["one_m_f"][0]))

    def command_to_thrust(self, u: float) -> float:
        """The thrust model: rel_thrust = f·u² + (1−f)·u."""
        f = float(self._G["f"][0])
        return f * u * u + (1.0 - f) * u

    def update(self, roll: float, pitch: float, yaw: float, thrust: float,
               armed: bool = True, thrust_scale: float = 1.0) -> tuple[float, float, float, float]:
        """Mix normalised demands (roll/pitch/yaw about −1..1, collective thrust 0..1) to commands."""
        return _mix_update(self.status_array, self._G, float(roll), float(pitch), float(yaw), float(thrust),
                          bool(armed), float(thrust_scale))
