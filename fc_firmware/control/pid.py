"""PID block in the reference report's Simulink parallel form, discretised at the caller's dt.

    C(s) = P + I/s + D·N·s/(s + N)        (= P + I/s + D·N/(1 + N/s), Simulink "Parallel")

so the report's gains (P, I, D, N) are entered as they are.  Units are the caller's: error unit
in, output unit out; I in output/(error·s), D in output·s/error, N in rad/s.

Discretisation (dt in s, passed on every call, so the gains do not depend on the loop rate):
- P: u_p = P·e.
- I: backward Euler, i_k = i_{k-1} + I·e_k·dt (the updated integral enters this tick's output).
- D: backward Euler of the filtered derivative d' = N·(D·ė − d):
      d_k = (d_{k-1} + D·N·(x_k − x_{k-1})) / (1 + N·dt)
  with x = e (derivative on error) or x = −measurement (derivative on measurement, no setpoint
  kick; the default, used by the rate loops).  Its pole 1/(1 + N·dt) lies in (0, 1] for every
  N·dt ≥ 0, so the filter is stable and never rings however large N·dt is; as N·dt → ∞ it tends
  to the plain difference D·Δx/dt.  On the first call after construction/reset Δx = 0.

Anti-windup (the integral is only ever held, never bled):
- per-direction blocking: ``block_pos`` stops the integral growing (in the positive-output
  direction) — pass the mixer's positive saturation flag for this axis from the last tick;
  ``block_neg`` likewise for the negative direction;
- conditional integration (clamping): the integral grows in a direction only up to the point
  where the unlimited output P + I + D + FF reaches the output limit in that direction;
- a hard integrator limit |i| <= i_max (``i_limited`` set when it clamps).

Non-finite setpoint, measurement, feed-forward or dt (or dt <= 0): the last output is returned
(0 before the first good tick), nothing in the state changes, and ``status.nonfinite`` counts it.
A tick whose arithmetic overflows is refused the same way.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from fc_firmware.compiled import copy_into, entry, jit, new_record, reset_record, struct
from fc_firmware.params import ParamDef

PARAMS: tuple[ParamDef, ...] = ()  # the PID has no parameters of its own; users declare theirs


@dataclass(frozen=True, slots=True)
class PidParams:
    """Gains and limits of one PID (parallel form, see module docstring).

    p, i, d, n: gains; out_min/out_max: output limits; i_max: |integral| limit (output units);
    d_on_meas: derivative on −measurement (True) or on error (False).
    """

    p: float = 0.0
    i: float = 0.0
    d: float = 0.0
    n: float = 100.0
    out_min: float = -1.0
    out_max: float = 1.0
    i_max: float = 1.0
    d_on_meas: bool = True

    def __post_init__(self) -> None:
        for name in ("p", "i", "d", "n", "out_min", "out_max", "i_max"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"PidParams.{name} must be finite")
        if self.n < 0.0 or self.i_max < 0.0 or self.out_min > self.out_max:
            raise ValueError("PidParams: need n >= 0, i_max >= 0, out_min <= out_max")

    @classmethod
    def from_registry(cls, reg: Mapping[str, float], prefix: str, *, out_min: float | None = None,
                      out_max: float | None = None, d_on_meas: bool = True) -> "PidParams":
        """Read ``{prefix}_P/_I/_D/_N/_IMAX`` and, unless given, ``{prefix}_OMAX`` (symmetric limit)
        from a registry (or a table's defaults, :class:`fc_firmware.params.ParamFields`)."""
        omax = reg[f"{prefix}_OMAX"] if out_max is None else out_max
        omin = -omax if out_min is None else out_min
        return cls(p=reg[f"{prefix}_P"], i=reg[f"{prefix}_I"], d=reg[f"{prefix}_D"], n=reg[f"{prefix}_N"],
                   out_min=omin, out_max=omax, i_max=reg[f"{prefix}_IMAX"], d_on_meas=d_on_meas)


def pid_param_defs(prefix: str, what: str, err_unit: str, out_unit: str, *, p: float, i: float, d: float,
                   n: float, i_max: float, o_max: float | None = None,
                   p_max: float = 100.0, i_gain_max: float = 100.0, d_max: float = 10.0) -> tuple[ParamDef, ...]:
    """ParamDefs ``{prefix}_P, _I, _D, _N, _IMAX`` (and ``_OMAX`` when ``o_max`` is given)."""
    defs = [
        ParamDef(f"{prefix}_P", p, 0.0, p_max, f"{out_unit}/({err_unit})", f"{what} proportional gain"),
        ParamDef(f"{prefix}_I", i, 0.0, i_gain_max, f"{out_unit}/({err_unit}*s)", f"{what} integral gain"),
        ParamDef(f"{prefix}_D", d, 0.0, d_max, f"{out_unit}*s/({err_unit})", f"{what} derivative gain"),
        ParamDef(f"{prefix}_N", n, 1.0, 5000.0, "rad/s", f"{what} derivative filter coefficient N"),
        ParamDef(f"{prefix}_IMAX", i_max, 0.0, 1000.0, out_unit, f"{what} integrator limit (absolute)"),
    ]
    if o_max is not None:
        defs.append(ParamDef(f"{prefix}_OMAX", o_max, 0.0, 1000.0, out_unit, f"{what} output limit (absolute)"))
    return tuple(defs)


@dataclass(slots=True)
class PidState:
    """Integrator, derivative filter and memory of the last tick."""

    integral: float = 0.0
    d_filt: float = 0.0
    x_prev: float = 0.0  # last derivative input (error or −measurement)
    primed: bool = False  # x_prev valid
    output: float = 0.0  # last safe output
    dt_cached: float = -1.0
    d_den_inv: float = 1.0  # 1 / (1 + N·dt) for dt_cached
    out_min: float = -1.0  # active output limits (params' limits unless set_output_limits)
    out_max: float = 1.0


@dataclass(slots=True)
class PidStatus:
    """Terms of the last tick (output units) and limit flags; ``nonfinite`` counts refused ticks."""

    p: float = 0.0
    i: float = 0.0
    d: float = 0.0
    ff: float = 0.0
    output: float = 0.0
    sat_pos: bool = False  # output at (or clipped to) out_max
    sat_neg: bool = False  # output at (or clipped to) out_min
    i_limited: bool = False  # integral clamped at ±i_max this tick
    i_blocked: bool = False  # integration held this tick (block flag or output limit)
    nonfinite: int = 0


@jit
def pid_step(s, st, pr, setpoint: float, measurement: float, dt: float,
             block_pos: bool, block_neg: bool, ff: float) -> float:
    """One tick on the records ``s`` (PidState), ``st`` (PidStatus), ``pr`` (PidParams):
    error = setpoint − measurement; returns the limited output (see the module docstring)."""
    if not (math.isfinite(setpoint) and math.isfinite(measurement) and math.isfinite(ff)
            and math.isfinite(dt) and dt > 0.0):
        st.nonfinite += 1
        return s.output

    e = setpoint - measurement
    x = -measurement if pr.d_on_meas else e
    dx = x - s.x_prev if s.primed else 0.0
    if dt != s.dt_cached:
        s.dt_cached = dt
        s.d_den_inv = 1.0 / (1.0 + pr.n * dt)
    d = (s.d_filt + pr.d * pr.n * dx) * s.d_den_inv
    p = pr.p * e

    # integrator with per-direction blocking and conditional integration
    out_min = s.out_min
    out_max = s.out_max
    inc = pr.i * e * dt
    blocked = False
    if inc > 0.0:
        if block_pos:
            inc = 0.0
            blocked = True
        else:
            room = out_max - (p + s.integral + d + ff)  # grow at most up to the output limit
            if inc > room:
                inc = room if room > 0.0 else 0.0
                blocked = True
    elif inc < 0.0:
        if block_neg:
            inc = 0.0
            blocked = True
        else:
            room = out_min - (p + s.integral + d + ff)
            if inc < room:
                inc = room if room < 0.0 else 0.0
                blocked = True
    integral = s.integral + inc
    i_limited = False
    if integral > pr.i_max:
        integral = pr.i_max
        i_limited = True
    elif integral < -pr.i_max:
        integral = -pr.i_max
        i_limited = True

    u = p + integral + d + ff
    if not math.isfinite(u):  # overflow from huge finite inputs: refuse the tick
        st.nonfinite += 1
        return s.output
    sat_pos = u >= out_max  # at or beyond the limit
    sat_neg = u <= out_min
    out = out_max if u > out_max else (out_min if u < out_min else u)

    s.integral = integral
    s.d_filt = d
    s.x_prev = x
    s.primed = True
    s.output = out
    st.p = p
    st.i = integral
    st.d = d
    st.ff = ff
    st.output = out
    st.sat_pos = sat_pos
    st.sat_neg = sat_neg
    st.i_limited = i_limited
    st.i_blocked = blocked
    return out


@jit
def set_output_limits(s, out_min: float, out_max: float) -> None:
    """Override the output limits of the PidState record ``s`` until the next
    ``Pid.set_params`` (for limits that move every tick, e.g. tilt-scaled thrust).  Non-finite
    or inverted limits are ignored."""
    if math.isfinite(out_min) and math.isfinite(out_max) and out_min <= out_max:
        s.out_min = out_min
        s.out_max = out_max


@jit
def pid_update(S, ST, P, setpoint: float, measurement: float, dt: float,
               block_pos: bool, block_neg: bool, ff: float) -> float:
    """:func:`pid_step` on one-element record arrays (the entry point Python calls)."""
    return pid_step(S[0], ST[0], P[0], setpoint, measurement, dt, block_pos, block_neg, ff)


_pid_update = entry(pid_update, new_record(PidState), new_record(PidStatus), new_record(PidParams), 0.0, 0.0, 0.002,
                    False, False, 0.0)


class Pid:
    """One PID channel.  ``update(setpoint, measurement, dt, block_pos, block_neg, ff) -> output``.

    Its state, status and params live in one-element record arrays (``arrays``: views into a
    controller's arrays, whose compiled code steps the PID itself with :func:`pid_step`);
    ``state`` and ``status`` are their fields by name."""

    __slots__ = ("params", "state", "status", "_S", "_ST", "_P")

    def __init__(self, params: PidParams | None = None, arrays: tuple | None = None) -> None:
        self.params = params if params is not None else PidParams()
        if arrays is None:
            arrays = (new_record(PidState), new_record(PidStatus), new_record(PidParams))
        self._S, self._ST, self._P = arrays
        self.state = struct(self._S)
        self.status = struct(self._ST)
        self.set_params(self.params)

    def set_params(self, params: PidParams) -> None:
        """New gains/limits; the integral is kept (clamped to the new limit on the next tick)."""
        self.params = params
        copy_into(self._P, params)
        self.state.dt_cached = -1.0
        self.state.out_min = params.out_min
        self.state.out_max = params.out_max

    def reset(self, integral: float = 0.0) -> None:
        """Zero the filter and output; set the integral (default 0)."""
        s = self.state
        s.integral = integral if math.isfinite(integral) else 0.0
        s.d_filt = 0.0
        s.x_prev = 0.0
        s.primed = False
        s.output = 0.0
        nonfinite = self.status.nonfinite
        reset_record(self._ST, PidStatus)
        self.status.nonfinite = nonfinite

    def update(self, setpoint: float, measurement: float, dt: float,
               block_pos: bool = False, block_neg: bool = False, ff: float = 0.0) -> float:
        """One tick: error = setpoint − measurement; returns the limited output."""
        return _pid_update(self._S, self._ST, self._P, float(setpoint), float(measurement), float(dt),
                          bool(block_pos), bool(block_neg), float(ff))
