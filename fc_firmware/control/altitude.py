"""Altitude controller: altitude / climb-rate setpoints → normalised collective thrust.

Frames and signs.  Inputs are NED, down positive: ``z`` (m), ``vz`` (m/s), ``z_sp`` (m), ``vz_sp``
(m/s).  Inside, everything is up positive: altitude h = −z, climb rate = −vz.  The output is the
collective thrust T in the mixer's thrust space (fraction of full thrust per motor, 0..1, linear
in force; full collective = 4 × 8.53 N = 34.1 N, i.e. 45.9 m/s² on 0.743 kg).

ALT_MODE = 0, cascade (default):
    climb_sp = clamp(ALT_P·(h_sp − h) + climb_ff, −ALT_VEL_DN, +ALT_VEL_UP)
    T = clamp((ALT_THR_HOVER + PID_vz(climb_sp − climb)) · k_tilt, ALT_THR_MIN, ALT_THR_MAX)
ALT_MODE = 1, the reference report's single PID (altitude error → thrust in newtons, total):
    T = clamp((ALT_THR_HOVER + PID_1(h_sp − h) / ALT1_FULL_N) · k_tilt, ALT_THR_MIN, ALT_THR_MAX)
    with the report's gains ALT1_P/I/D/N = 3 N/m, 1 N/(m·s), 0.001 N·s/m, 100 rad/s (derivative
    on error, as Simulink's PID block) and ALT1_FULL_N = 34.12 N (the total thrust of T = 1).
    The report's PID had no hover feed-forward; here it has, so its integral does not have to
    build up the weight.
``update_vz`` takes a climb-rate (NED vz) setpoint directly (SET_POSITION_TARGET vz, take-off and
landing descents), bypassing the altitude P; it always uses the climb-rate PID (also in
ALT_MODE = 1), limited by the same speed limits.

Tilt compensation: k_tilt = 1 / max(cos(tilt), cos(ALT_TILT_MAX)), with cos(tilt) = R33 of the
attitude (``quat.tilt_cos(q)``), so the vertical thrust component is kept up to ALT_TILT_MAX
(default 60° → at most ×2).  Anti-windup: the vertical PID's output limits are set each tick so
that the limited output stays inside [ALT_THR_MIN, ALT_THR_MAX] after feed-forward and tilt
scaling (conditional integration), and the mixer's ``thrust_pos`` / ``thrust_neg`` flags from the
last tick block integration upwards / downwards.

Non-finite z/vz/dt (or dt <= 0): the last thrust is held (hover thrust before the first good
tick), nothing in the state changes, counted in ``status.nonfinite``.  A non-finite altitude or
climb setpoint keeps the last valid one (or the current altitude / zero climb), also counted.

Default gains.  Vertical plant: climb/T = 45.9/(s·(τs + 1)), τ ≈ 0.035 s.  ALT_VZ_P = 0.15
(= 6.9 m/s² per m/s) puts the climb-rate loop crossover at ≈ 6.9 rad/s (≈ 60° phase margin at
50 Hz with the motor lag); ALT_VZ_I = 0.03 (zero at 0.2 rad/s) removes a hover-thrust error
without much overshoot of the climb-rate limits (a larger I overshoots a limited climb-rate step,
e.g. 8 % at I = 0.05); ALT_P = 1.2 /s then gives an overdamped altitude loop (ζ ≈ 1.2 on the
simplified model; a 1 m step reaches 90 % in ≈ 1.6 s without overshoot, 10 m climbs at the
ALT_VEL_UP limit with < 3 % excess).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from fc_firmware.compiled import StatusView, copy_into, entry, jit, new_record, struct
from fc_firmware.control.mixer import sat_record
from fc_firmware.control.pid import (Pid, PidParams, PidState, PidStatus, pid_param_defs, pid_step,
                                     set_output_limits)
from fc_firmware.params import ParamDef, ParamFields, RegistryParams

PARAMS: tuple[ParamDef, ...] = (
    ParamDef("ALT_MODE", 0, 0, 1, "", "Altitude structure: 0 cascade, 1 report's single PID", kind="int"),
    ParamDef("ALT_P", 1.2, 0.0, 10.0, "1/s", "Altitude error to climb-rate setpoint gain"),
    ParamDef("ALT_VEL_UP", 3.0, 0.1, 20.0, "m/s", "Max climb rate (NED vz >= -ALT_VEL_UP)"),
    ParamDef("ALT_VEL_DN", 1.5, 0.1, 20.0, "m/s", "Max descent rate (NED vz <= ALT_VEL_DN)"),
    *pid_param_defs("ALT_VZ", "Climb rate", "m/s", "norm", p=0.15, i=0.03, d=0.0, n=20.0, i_max=0.2,
                    p_max=2.0, i_gain_max=2.0, d_max=1.0),
    ParamDef("ALT_THR_HOVER", 0.214, 0.05, 0.9, "norm", "Hover collective (thrust space, 1.822/8.53)"),
    ParamDef("ALT_THR_MIN", 0.05, 0.0, 0.5, "norm", "Minimum collective in altitude control"),
    ParamDef("ALT_THR_MAX", 0.9, 0.3, 1.0, "norm", "Maximum collective in altitude control"),
    ParamDef("ALT_TILT_MAX", 60.0, 0.0, 80.0, "deg", "Tilt beyond which tilt compensation stops growing"),
    *pid_param_defs("ALT1", "Single altitude PID", "m", "N", p=3.0, i=1.0, d=0.001, n=100.0, i_max=20.0,
                    p_max=100.0, i_gain_max=100.0, d_max=100.0),
    ParamDef("ALT1_FULL_N", 34.12, 1.0, 200.0, "N", "Total thrust at collective 1 (ALT1 output scale)"),
)


_P = ParamFields(PARAMS)


@dataclass(frozen=True, slots=True)
class AltitudeParams(RegistryParams):
    """See module docstring; speeds m/s, thrusts normalised, tilt_max in rad."""

    mode: int = _P("ALT_MODE", int)
    alt_p: float = _P("ALT_P")
    vel_up: float = _P("ALT_VEL_UP")
    vel_dn: float = _P("ALT_VEL_DN")
    vz: PidParams = _P.read(lambda reg: PidParams.from_registry(reg, "ALT_VZ", out_min=-1.0, out_max=1.0))
    thr_hover: float = _P("ALT_THR_HOVER")
    thr_min: float = _P("ALT_THR_MIN")
    thr_max: float = _P("ALT_THR_MAX")
    tilt_max: float = _P("ALT_TILT_MAX", math.radians)
    single: PidParams = _P.read(lambda reg: PidParams.from_registry(reg, "ALT1", out_min=-1e6, out_max=1e6,
                                                                    d_on_meas=False))
    single_full_n: float = _P("ALT1_FULL_N")


@dataclass(slots=True)
class AltitudeOut:
    """The controller's own status fields, up-positive: alt (m), climb (m/s), their setpoints,
    feed-forward, tilt factor, thrust (the status record compiled code writes)."""

    mode: int = 0  # structure used this tick: 0 cascade, 1 single PID, 2 direct climb rate
    alt_sp: float = 0.0
    alt: float = 0.0
    climb_sp: float = 0.0
    climb: float = 0.0
    climb_limited: bool = False
    hover_ff: float = 0.0  # ALT_THR_HOVER, set by the controller
    tilt_factor: float = 1.0
    tilt_clamped: bool = False
    inverted: bool = False  # tilt >= 90°: minimum collective, integrators held
    thrust: float = 0.0  # hover thrust until the first tick (set by the controller)
    sat_pos: bool = False  # thrust at ALT_THR_MAX
    sat_neg: bool = False  # thrust at ALT_THR_MIN
    have_sp: bool = False
    nonfinite: int = 0


@dataclass(slots=True)
class AltitudeGains:
    """What the compiled step uses of AltitudeParams besides the two PIDs."""

    mode: int = 0
    alt_p: float = 0.0
    vel_up: float = 0.0
    vel_dn: float = 0.0
    thr_hover: float = 0.0
    thr_min: float = 0.0
    thr_max: float = 0.0
    cos_min: float = 1.0  # max(cos(ALT_TILT_MAX), 1e-3)
    single_full_n: float = 1.0


VZ, SINGLE = 0, 1  # the PIDs' rows in the records: climb rate, the report's single PID


@jit
def _tilt_factor(o, g, tilt_cos: float) -> float:
    if not math.isfinite(tilt_cos):
        o.nonfinite += 1
        tilt_cos = 1.0
    c = tilt_cos if tilt_cos < 1.0 else 1.0
    o.inverted = c <= 0.0
    o.tilt_clamped = c < g.cos_min
    if o.tilt_clamped:
        c = g.cos_min
    k = 1.0 / c
    o.tilt_factor = k
    return k


@jit
def _finish(o, g, u: float, k: float, pid_st) -> float:
    t = (g.thr_hover + u) * k
    # at the limit: the PID was limited there (its flags), or rounding put t just beyond
    o.sat_pos = pid_st.sat_pos or t >= g.thr_max
    o.sat_neg = pid_st.sat_neg or t <= g.thr_min
    if t > g.thr_max:
        t = g.thr_max
    elif t < g.thr_min:
        t = g.thr_min
    o.thrust = t
    return t


@jit
def _inverted(o, g) -> float:
    """Upside down (tilt ≥ 90°) thrust only pushes towards the ground: minimum collective,
    integrators held, until the vehicle is upright again."""
    o.thrust = g.thr_min
    o.sat_pos = False
    o.sat_neg = True
    return o.thrust


@jit
def _vz_loop(S, ST, P, o, g, sat, climb_sp: float, climb: float, dt: float, k: float) -> float:
    lim = climb_sp
    if lim > g.vel_up:
        lim = g.vel_up
    elif lim < -g.vel_dn:
        lim = -g.vel_dn
    o.climb_limited = lim != climb_sp
    o.climb_sp = lim
    o.climb = climb
    if o.inverted:
        return _inverted(o, g)
    # PID output range such that (hover + u)·k stays inside [thr_min, thr_max]
    set_output_limits(S[VZ], g.thr_min / k - g.thr_hover, g.thr_max / k - g.thr_hover)
    # beyond the tilt limit the collective has too little vertical authority: hold the integral
    hold = o.tilt_clamped
    u = pid_step(S[VZ], ST[VZ], P[VZ], lim, climb, dt, sat.thrust_pos or hold, sat.thrust_neg or hold, 0.0)
    return _finish(o, g, u, k, ST[VZ])


@jit
def altitude_step(S, ST, P, G, O, SAT, z_sp: float, z: float, vz: float, dt: float, tilt_cos: float,
                  vz_ff: float) -> float:
    """:meth:`AltitudeController.update` on record arrays: the PIDs (S, ST, P; rows VZ, SINGLE),
    the gains G, the status O and the mixer's last status SAT (its thrust flags)."""
    o = O[0]
    g = G[0]
    if not (math.isfinite(z) and math.isfinite(vz) and math.isfinite(dt) and dt > 0.0):
        o.nonfinite += 1
        return o.thrust
    h = -z
    if math.isfinite(z_sp):
        o.alt_sp = -z_sp
        o.have_sp = True
    else:
        o.nonfinite += 1
        if not o.have_sp:
            o.alt_sp = h
            o.have_sp = True
    if not math.isfinite(vz_ff):
        o.nonfinite += 1
        vz_ff = 0.0
    o.alt = h
    k = _tilt_factor(o, g, tilt_cos)
    sat = SAT[0]
    if g.mode == 1:
        o.mode = 1
        o.climb = -vz
        o.climb_sp = 0.0
        o.climb_limited = False
        if o.inverted:
            return _inverted(o, g)
        fn = g.single_full_n
        set_output_limits(S[SINGLE], (g.thr_min / k - g.thr_hover) * fn, (g.thr_max / k - g.thr_hover) * fn)
        u_n = pid_step(S[SINGLE], ST[SINGLE], P[SINGLE], o.alt_sp, h, dt, sat.thrust_pos, sat.thrust_neg, 0.0)
        return _finish(o, g, u_n / fn, k, ST[SINGLE])
    o.mode = 0
    return _vz_loop(S, ST, P, o, g, sat, g.alt_p * (o.alt_sp - h) - vz_ff, -vz, dt, k)


@jit
def climb_step(S, ST, P, G, O, SAT, vz_sp: float, vz: float, dt: float, tilt_cos: float) -> float:
    """:meth:`AltitudeController.update_vz` on the record arrays of :func:`altitude_step`."""
    o = O[0]
    if not (math.isfinite(vz) and math.isfinite(dt) and dt > 0.0):
        o.nonfinite += 1
        return o.thrust
    if not math.isfinite(vz_sp):
        o.nonfinite += 1
        vz_sp = 0.0
    o.mode = 2
    k = _tilt_factor(o, G[0], tilt_cos)
    return _vz_loop(S, ST, P, o, G[0], SAT[0], -vz_sp, -vz, dt, k)


def _records() -> tuple:
    """Fresh record arrays of one controller: PID state, status, params (rows VZ, SINGLE), gains, status."""
    return (new_record(PidState, n=2), new_record(PidStatus, n=2), new_record(PidParams, n=2),
            new_record(AltitudeGains), new_record(AltitudeOut))


_altitude_step = entry(altitude_step, *_records(), sat_record(None), *([0.0] * 6))
_climb_step = entry(climb_step, *_records(), sat_record(None), *([0.0] * 4))


class AltitudeController:
    """``update(z_sp, z, vz, dt, tilt_cos=1.0, sat=None, vz_ff=0.0) -> T`` and
    ``update_vz(vz_sp, vz, dt, tilt_cos=1.0, sat=None) -> T`` (NED inputs, T normalised 0..1).
    Compiled (:mod:`fc_firmware.compiled`); ``sat`` is the mixer's last status (its
    ``status_array``, or any object with ``thrust_pos`` / ``thrust_neg``), or None."""

    __slots__ = ("params", "pid_vz", "pid_single", "status", "_rec")

    def __init__(self, params: AltitudeParams | None = None) -> None:
        params = params if params is not None else AltitudeParams()
        S, ST, P, _, O = self._rec = _records()
        self.pid_vz, self.pid_single = (Pid(pp, (S[i:i + 1], ST[i:i + 1], P[i:i + 1]))
                                        for i, pp in ((VZ, params.vz), (SINGLE, params.single)))
        # the PIDs' terms (vz_pid, single_pid: PidStatus fields) and the AltitudeOut fields by name
        self.status = StatusView(struct(O), vz_pid=self.pid_vz.status, single_pid=self.pid_single.status)
        self.set_params(params)
        self.status.thrust = params.thr_hover

    def set_params(self, params: AltitudeParams) -> None:
        self.params = params
        self.pid_vz.set_params(params.vz)
        self.pid_single.set_params(params.single)
        copy_into(self._rec[3], AltitudeGains(params.mode, params.alt_p, params.vel_up, params.vel_dn,
                                              params.thr_hover, params.thr_min, params.thr_max,
                                              max(math.cos(params.tilt_max), 1e-3), params.single_full_n))
        self.status.hover_ff = params.thr_hover

    def reset(self, thrust: float | None = None) -> None:
        """Zero both PIDs and forget the setpoint; the held thrust becomes ``thrust`` (default hover)."""
        self.pid_vz.reset()
        self.pid_single.reset()
        st = self.status
        st.have_sp = False
        st.thrust = self.params.thr_hover if thrust is None or not math.isfinite(thrust) else thrust

    def ground_contact(self) -> float:
        """On ground contact in a descent (the land detector's): the collective at ALT_THR_MIN and
        the climb-rate PID zeroed, as PX4 idles the thrust so that landing can be told."""
        self.pid_vz.reset()
        st = self.status
        st.thrust = self.params.thr_min
        st.sat_pos = False
        st.sat_neg = True
        return st.thrust

    def update(self, z_sp: float, z: float, vz: float, dt: float, tilt_cos: float = 1.0,
               sat=None, vz_ff: float = 0.0) -> float:
        """Hold altitude: NED z_sp, z (m), vz (m/s); ``vz_ff`` an NED climb-rate feed-forward (cascade)."""
        return _altitude_step(*self._rec, sat_record(sat), z_sp, z, vz, dt, tilt_cos, vz_ff)

    def update_vz(self, vz_sp: float, vz: float, dt: float, tilt_cos: float = 1.0, sat=None) -> float:
        """Follow an NED climb-rate setpoint vz_sp (m/s, down positive) directly."""
        return _climb_step(*self._rec, sat_record(sat), vz_sp, vz, dt, tilt_cos)
