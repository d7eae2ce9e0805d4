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
from dataclasses import dataclass, field

from fc_firmware.control.mixer import MixerStatus
from fc_firmware.control.pid import Pid, PidParams, PidStatus, pid_param_defs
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
class RateStatus:
    """PID terms per axis, the limited setpoints (rad/s) and the torque demands sent."""

    roll: PidStatus = field(default_factory=PidStatus)
    pitch: PidStatus = field(default_factory=PidStatus)
    yaw: PidStatus = field(default_factory=PidStatus)
    sp_p: float = 0.0
    sp_q: float = 0.0
    sp_r: float = 0.0
    sp_limited: bool = False  # a setpoint was clipped to its rate limit this tick
    out_roll: float = 0.0
    out_pitch: float = 0.0
    out_yaw: float = 0.0
    nonfinite: int = 0


def _clip(x: float, lim: float) -> float:
    return lim if x > lim else (-lim if x < -lim else x)


class RateController:
    """``update(sp_p, sp_q, sp_r, p, q, r, dt, sat=None) -> (roll, pitch, yaw)`` torque demands."""

    __slots__ = ("params", "pid_roll", "pid_pitch", "pid_yaw", "status")

    def __init__(self, params: RateParams | None = None) -> None:
        self.params = params if params is not None else RateParams()
        self.pid_roll = Pid(self.params.roll)
        self.pid_pitch = Pid(self.params.pitch)
        self.pid_yaw = Pid(self.params.yaw)
        self.status = RateStatus(roll=self.pid_roll.status, pitch=self.pid_pitch.status, yaw=self.pid_yaw.status)

    def set_params(self, params: RateParams) -> None:
        self.params = params
        self.pid_roll.set_params(params.roll)
        self.pid_pitch.set_params(params.pitch)
        self.pid_yaw.set_params(params.yaw)

    def reset(self) -> None:
        """Zero integrators and filters (e.g. on arming, or while landed)."""
        self.pid_roll.reset()
        self.pid_pitch.reset()
        self.pid_yaw.reset()
        st = self.status
        st.sp_p = st.sp_q = st.sp_r = 0.0
        st.out_roll = st.out_pitch = st.out_yaw = 0.0
        st.sp_limited = False

    def update(self, sp_p: float, sp_q: float, sp_r: float, p: float, q: float, r: float, dt: float,
               sat: MixerStatus | None = None) -> tuple[float, float, float]:
        """Rates in rad/s (body FRD), dt in s; ``sat`` is the mixer's status from the last tick."""
        pr = self.params
        st = self.status
        if not math.isfinite(sp_p):
            sp_p = 0.0
            st.nonfinite += 1
        if not math.isfinite(sp_q):
            sp_q = 0.0
            st.nonfinite += 1
        if not math.isfinite(sp_r):
            sp_r = 0.0
            st.nonfinite += 1
        lp = _clip(sp_p, pr.max_rp)
        lq = _clip(sp_q, pr.max_rp)
        lr = _clip(sp_r, pr.max_y)
        st.sp_limited = lp != sp_p or lq != sp_q or lr != sp_r
        st.sp_p, st.sp_q, st.sp_r = lp, lq, lr
        if sat is not None:
            u_r = self.pid_roll.update(lp, p, dt, sat.roll_pos, sat.roll_neg, pr.ff_roll * lp)
            u_p = self.pid_pitch.update(lq, q, dt, sat.pitch_pos, sat.pitch_neg, pr.ff_pitch * lq)
            u_y = self.pid_yaw.update(lr, r, dt, sat.yaw_pos, sat.yaw_neg, pr.ff_yaw * lr)
        else:
            u_r = self.pid_roll.update(lp, p, dt, False, False, pr.ff_roll * lp)
            u_p = self.pid_pitch.update(lq, q, dt, False, False, pr.ff_pitch * lq)
            u_y = self.pid_yaw.update(lr, r, dt, False, False, pr.ff_yaw * lr)
        st.out_roll, st.out_pitch, st.out_yaw = u_r, u_p, u_y
        return (u_r, u_p, u_y)
