"""Body-rate controller: three PIDs on p, q, r (body FRD, rad/s) → normalised torque demands.

Axis order roll/pitch/yaw.  Outputs are the mixer's normalised demands (about −1..1; see
mixer.py: one unit of roll/pitch demand is 2.02 N·m, one unit of yaw 0.222 N·m).  Derivative on
measurement (no setpoint kick).  Integration is blocked per axis and per direction from the
mixer's last status (``roll_pos`` ... ``yaw_neg``), and by each PID's own output limit.
Rate setpoints are limited to ±RATE_MAX_RP (roll, pitch) and ±RATE_MAX_Y (yaw), given in deg/s.
A non-finite setpoint is replaced by 0 rad/s (hold rate; counted in ``status.nonfinite``); a
non-finite measurement or dt makes the PID hold its last output (counted in that PID's status).

Default gains.  Plant per axis: ω/u = K / (s·(τs + 1)), K = torque per unit demand / inertia,
motor lag τ ≈ 0.030–0.045 s, plus about 3 ms of sample-and-hold and computation delay at 500 Hz.
- roll/pitch: K = 2.02 / 0.0034743 = 582 rad/s² per unit.  P = 0.04, I = 0.08, D = 0.0008,
  N = 100 rad/s give crossover 19–22 rad/s with 60–69° phase margin and > 20 dB gain margin over
  τ = 0.030–0.045 s (integral zero at 2 rad/s, derivative zero at 50 rad/s).
- yaw: K = 0.222 / 0.0069486 = 31.9 rad/s² per unit.  P = 0.3, I = 0.3, D = 0 give crossover
  ≈ 9 rad/s with 60–67° phase margin.
These are starting points for closed-loop tuning against the plant.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from fc_firmware.compiled import StatusView, copy_into, entry, jit, new_record, reset_record, struct
from fc_firmware.control.mixer import sat_record
from fc_firmware.control.pid import Pid, PidParams, PidState, PidStatus, pid_param_defs, pid_step
from fc_firmware.params import ParamDef, ParamFields, RegistryParams

_U = "norm"  # normalised torque demand
_E = "rad/s"

RATE_MAX_RP = ParamDef("RATE_MAX_RP", 220.0, 10.0, 1800.0, "deg/s", "Max roll/pitch rate setpoint")
RATE_MAX_Y = ParamDef("RATE_MAX_Y", 200.0, 10.0, 1800.0, "deg/s", "Max yaw rate setpoint")

PARAMS: tuple[ParamDef, ...] = (
    *pid_param_defs("RATE_RLL", "Roll rate", _E, _U, p=0.04, i=0.08, d=0.0008, n=100.0, i_max=0.3,
                    o_max=1.0, p_max=20.0, i_gain_max=20.0, d_max=1.0),
    ParamDef("RATE_RLL_FF", 0.0, 0.0, 5.0, "norm/(rad/s)", "Roll rate feed-forward gain"),
    *pid_param_defs("RATE_PIT", "Pitch rate", _E, _U, p=0.04, i=0.08, d=0.0008, n=100.0, i_max=0.3,
                    o_max=1.0, p_max=20.0, i_gain_max=20.0, d_max=1.0),
    ParamDef("RATE_PIT_FF", 0.0, 0.0, 5.0, "norm/(rad/s)", "Pitch rate feed-forward gain"),
    *pid_param_defs("RATE_YAW", "Yaw rate", _E, _U, p=0.3, i=0.3, d=0.0, n=100.0, i_max=0.3,
                    o_max=1.0, p_max=20.0, i_gain_max=20.0, d_max=1.0),
    ParamDef("RATE_YAW_FF", 0.0, 0.0, 5.0, "norm/(rad/s)", "Yaw rate feed-forward gain"),
    RATE_MAX_RP,
    RATE_MAX_Y,
)


_P = ParamFields(PARAMS)


@dataclass(frozen=True, slots=True)
class RateParams(RegistryParams):
    """Per-axis PID params, feed-forward gains (norm per rad/s) and setpoint limits (rad/s)."""

    roll: PidParams = _P.read(lambda reg: PidParams.from_registry(reg, "RATE_RLL"))
    pitch: PidParams = _P.read(lambda reg: PidParams.from_registry(reg, "RATE_PIT"))
    yaw: PidParams = _P.read(lambda reg: PidParams.from_registry(reg, "RATE_YAW"))
    ff_roll: float = _P("RATE_RLL_FF")
    ff_pitch: float = _P("RATE_PIT_FF")
    ff_yaw: float = _P("RATE_YAW_FF")
    max_rp: float = _P("RATE_MAX_RP", math.radians)
    max_y: float = _P("RATE_MAX_Y", math.radians)


@dataclass(slots=True)
class RateOut:
    """The rate controller's own outputs: the limited setpoints (rad/s) and the torque demands."""

    sp_p: float = 0.0
    sp_q: float = 0.0
    sp_r: float = 0.0
    sp_limited: bool = False  # a setpoint was clipped to its rate limit this tick
    out_roll: float = 0.0
    out_pitch: float = 0.0
    out_yaw: float = 0.0
    nonfinite: int = 0


@dataclass(slots=True)
class RateGains:
    """What the compiled step uses of RateParams besides the PIDs: feed-forward gains (norm per
    rad/s) and setpoint limits (rad/s)."""

    ff_roll: float = 0.0
    ff_pitch: float = 0.0
    ff_yaw: float = 0.0
    max_rp: float = 0.0
    max_y: float = 0.0


@jit(inline="always")
def _clip(x: float, lim: float) -> float:
    return lim if x > lim else (-lim if x < -lim else x)


@jit
def rate_step(S, ST, P, G, O, SAT, sp_p: float, sp_q: float, sp_r: float, p: float, q: float, r: float,
              dt: float) -> tuple:
    """One tick on record arrays: the three PIDs' state, status and params (S, ST, P; roll,
    pitch, yaw), the gains G, the outputs O and the mixer's last status SAT.  Rates in rad/s
    (body FRD), dt in s; returns the torque demands (roll, pitch, yaw)."""
    g = G[0]
    o = O[0]
    sat = SAT[0]
    if not math.isfinite(sp_p):
        sp_p = 0.0
        o.nonfinite += 1
    if not math.isfinite(sp_q):
        sp_q = 0.0
        o.nonfinite += 1
    if not math.isfinite(sp_r):
        sp_r = 0.0
        o.nonfinite += 1
    lp = _clip(sp_p, g.max_rp)
    lq = _clip(sp_q, g.max_rp)
    lr = _clip(sp_r, g.max_y)
    o.sp_limited = lp != sp_p or lq != sp_q or lr != sp_r
    o.sp_p, o.sp_q, o.sp_r = lp, lq, lr
    u_r = pid_step(S[0], ST[0], P[0], lp, p, dt, sat.roll_pos, sat.roll_neg, g.ff_roll * lp)
    u_p = pid_step(S[1], ST[1], P[1], lq, q, dt, sat.pitch_pos, sat.pitch_neg, g.ff_pitch * lq)
    u_y = pid_step(S[2], ST[2], P[2], lr, r, dt, sat.yaw_pos, sat.yaw_neg, g.ff_yaw * lr)
    o.out_roll, o.out_pitch, o.out_yaw = u_r, u_p, u_y
    return (u_r, u_p, u_y)


_rate_step = entry(rate_step, new_record(PidState, n=3), new_record(PidStatus, n=3), new_record(PidParams, n=3),
                   new_record(RateGains), new_record(RateOut), sat_record(None), *([0.0] * 6), 0.002)


class RateController:
    """``update(sp_p, sp_q, sp_r, p, q, r, dt, sat=None) -> (roll, pitch, yaw)`` torque demands."""

    __slots__ = ("params", "pid_roll", "pid_pitch", "pid_yaw", "status", "_S", "_ST", "_P", "_G", "_O")

    def __init__(self, params: RateParams | None = None) -> None:
        self.params = params if params is not None else RateParams()
        self._S, self._ST, self._P = new_record(PidState, n=3), new_record(PidStatus, n=3), new_record(PidParams, n=3)
        self._G, self._O = new_record(RateGains), new_record(RateOut)
        pr = self.params
        self.pid_roll, self.pid_pitch, self.pid_yaw = (
            Pid(pp, (self._S[i:i + 1], self._ST[i:i + 1], self._P[i:i + 1]))
            for i, pp in enumerate((pr.roll, pr.pitch, pr.yaw)))
        # PID terms per axis (roll, pitch, yaw: PidStatus fields) and the RateOut fields by name
        self.status = StatusView(struct(self._O), roll=self.pid_roll.status, pitch=self.pid_pitch.status,
                                 yaw=self.pid_yaw.status)
        self.set_params(pr)

    def set_params(self, params: RateParams) -> None:
        self.params = params
        self.pid_roll.set_params(params.roll)
        self.pid_pitch.set_params(params.pitch)
        self.pid_yaw.set_params(params.yaw)
        copy_into(self._G, RateGains(params.ff_roll, params.ff_pitch, params.ff_yaw, params.max_rp, params.max_y))

    def reset(self) -> None:
        """Zero integrators and filters (e.g. on arming, or while landed)."""
        self.pid_roll.reset()
        self.pid_pitch.reset()
        self.pid_yaw.reset()
        o = self._O
        nonfinite = int(o["nonfinite"][0])
        reset_record(o, RateOut)
        o["nonfinite"] = nonfinite

    def update(self, sp_p: float, sp_q: float, sp_r: float, p: float, q: float, r: float, dt: float,
               sat=None) -> tuple[float, float, float]:
        """Rates in rad/s (body FRD), dt in s; ``sat`` is the mixer's status from the last tick
        (``Mixer.status_array``, or any object with its saturation flags)."""
        return _rate_step(self._S, self._ST, self._P, self._G, self._O, sat_record(sat), float(sp_p), float(sp_q),
                         float(sp_r), float(p), float(q), float(r), float(dt))
