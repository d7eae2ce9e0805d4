"""Battery monitor: filtered voltage/current, charge used, internal resistance, state of charge,
warning levels and a thrust scale for voltage sag.

Units: V, A, Ohm (whole pack), mAh, s; fractions 0..1.  Stepped by :meth:`BatteryMonitor.update`
(10 Hz nominal; dt is an argument and may vary).

* Filters: first-order low-pass, alpha = 1 - exp(-2*pi*f_c*dt) (BAT_V_FILT_HZ, BAT_I_FILT_HZ),
  initialised to the first sample.
* Charge used: coulomb counting of the measured (unfiltered) current, mah += I*dt/3.6.
* Internal resistance: a scalar recursive least-squares fit of -dV = R*dI over consecutive
  samples whose current differs by at least BAT_R_DI_MIN, forgetting factor 0.9 per accepted
  step, seeded with BAT_R_INTERNAL at the weight of one 5 A step; single fits outside
  [0, 2*R_MAX] are rejected and the estimate is clamped to [R_MIN, R_MAX].
  BAT_R_INTERNAL is for the whole pack (PX4's BAT1_R_INTERNAL is per cell).
* Sag-compensated voltage v_comp = V_filt + I_filt * R_est.
* State of charge: PX4's linear voltage model (Battery::calculateStateOfChargeVoltageBased):
  soc_v = (v_comp/N - BAT_V_EMPTY) / (BAT_V_CHARGED - BAT_V_EMPTY), clamped 0..1, used once, on
  the first sample, as the initial charge; afterwards remaining = initial - mah/BAT_CAPACITY
  (+ an optional slow pull toward soc_v at rate BAT_SOC_BLEND per second, default 0 = pure
  coulomb counting, because the linear model is only a rough OCV curve).
* Levels OK < LOW < CRITICAL < EMERGENCY on the remaining fraction (PX4 thresholds): a level is
  raised once remaining has stayed below its threshold for BAT_PERSIST_S of simulated time
  (the timer restarts whenever remaining is back at or above the threshold); a raised level is
  cleared only when remaining rises above threshold + BAT_HYST.  The reported level is the
  highest raised one.
* thrust_scale = clamp(N*BAT_V_NOMINAL / V_filt, 1, BAT_SCALE_MAX) when BAT_V_SCALE_EN = 1, else
  1.  Intended use: the mixer multiplies its normalised motor commands by it.  The ESC gives
  the motor u*V_terminal and rotor speed follows that voltage, so scaling u by V_ref/V keeps the
  rotor speed (hence thrust) that a command produced at the nominal pack voltage as the pack
  sags or discharges.  Never below 1: a fresh pack above nominal is not throttled down.

Rejected inputs (counted, never enter a filter): non-finite dt/voltage/current, dt <= 0 or > 60 s,
voltage <= 0 or above 5 V per cell, current below -5 A or above 1000 A.  During a rejected
sample the charge counter keeps integrating the last good current (sample-and-hold) and the
level timers keep running, so a flaky sensor does not stop the clock.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

from fc_firmware.params import ParamDef, ParamFields, ParamRegistry, RegistryParams, flag, reset_to_defaults

R_MIN = 0.0005          # Ohm, pack: bounds on the resistance estimate
R_MAX = 0.5
_R_LAMBDA = 0.9         # RLS forgetting per accepted current step
_R_PRIOR_DI2 = 25.0     # A^2: the prior counts as one 5 A step
_I_NEG_MAX = 5.0        # A: more negative than this is nonsense (no regeneration on this vehicle)
_I_MAX = 1000.0         # A
_V_CELL_MAX = 5.0       # V per cell
_R_DT_MAX = 0.5         # s: consecutive samples further apart are not used for the R fit
_DT_MAX = 60.0          # s: a longer dt is nonsense and rejected


class BatteryLevel(IntEnum):
    """Warning level; values as MAV_BATTERY_CHARGE_STATE minus one (OK=0 ... EMERGENCY=3)."""

    OK = 0
    LOW = 1
    CRITICAL = 2
    EMERGENCY = 3


PARAMS: tuple[ParamDef, ...] = (
    ParamDef("BAT_N_CELLS", 3, 1, 14, "", "Number of cells in series", "int"),
    ParamDef("BAT_CAPACITY", 3830.0, 50.0, 100000.0, "mAh", "Pack capacity"),
    ParamDef("BAT_V_EMPTY", 3.5, 2.5, 4.0, "V", "Cell voltage at empty (linear SoC model)"),
    ParamDef("BAT_V_CHARGED", 4.05, 3.6, 4.4, "V", "Cell voltage at full (linear SoC model)"),
    ParamDef("BAT_V_NOMINAL", 3.8, 3.0, 4.4, "V", "Cell voltage the thrust scale refers to"),
    ParamDef("BAT_R_INTERNAL", 0.02, 0.0005, 0.5, "Ohm", "Initial pack internal resistance"),
    ParamDef("BAT_R_DI_MIN", 2.0, 0.1, 100.0, "A", "Current step needed for an R update"),
    ParamDef("BAT_V_FILT_HZ", 1.0, 0.01, 5.0, "Hz", "Voltage low-pass cutoff"),
    ParamDef("BAT_I_FILT_HZ", 1.0, 0.01, 5.0, "Hz", "Current low-pass cutoff"),
    ParamDef("BAT_LOW_THR", 0.15, 0.0, 0.5, "", "Remaining fraction for LOW"),
    ParamDef("BAT_CRIT_THR", 0.07, 0.0, 0.5, "", "Remaining fraction for CRITICAL"),
    ParamDef("BAT_EMERGEN_THR", 0.05, 0.0, 0.5, "", "Remaining fraction for EMERGENCY"),
    ParamDef("BAT_HYST", 0.02, 0.0, 0.2, "", "Recovery above threshold needed to clear a level"),
    ParamDef("BAT_PERSIST_S", 2.0, 0.0, 60.0, "s", "Time below a threshold before it is raised"),
    ParamDef("BAT_SOC_BLEND", 0.0, 0.0, 0.1, "1/s", "Pull of remaining toward the voltage SoC"),
    ParamDef("BAT_V_SCALE_EN", 0, 0, 1, "", "Output a thrust scale for voltage sag", "int"),
    ParamDef("BAT_SCALE_MAX", 1.3, 1.0, 2.0, "", "Thrust scale upper limit"),
    ParamDef("BAT_ARM_V", 3.6, 0.0, 4.4, "V", "Minimum filtered cell voltage to arm"),
)


_P = ParamFields(PARAMS)


@dataclass(frozen=True, slots=True)
class BatteryParams(RegistryParams):
    """Battery monitor parameters (see PARAMS for units and meaning)."""

    n_cells: int = _P("BAT_N_CELLS", int)
    capacity_mah: float = _P("BAT_CAPACITY")
    v_empty: float = _P("BAT_V_EMPTY")
    v_charged: float = _P("BAT_V_CHARGED")
    v_nominal: float = _P("BAT_V_NOMINAL")
    r_internal: float = _P("BAT_R_INTERNAL")
    r_di_min: float = _P("BAT_R_DI_MIN")
    v_filt_hz: float = _P("BAT_V_FILT_HZ")
    i_filt_hz: float = _P("BAT_I_FILT_HZ")
    low_thr: float = _P("BAT_LOW_THR")
    crit_thr: float = _P("BAT_CRIT_THR")
    emergen_thr: float = _P("BAT_EMERGEN_THR")
    hyst: float = _P("BAT_HYST")
    persist_s: float = _P("BAT_PERSIST_S")
    soc_blend: float = _P("BAT_SOC_BLEND")
    v_scale_en: bool = _P("BAT_V_SCALE_EN", flag)
    scale_max: float = _P("BAT_SCALE_MAX")
    arm_v: float = _P("BAT_ARM_V")


_DEFAULT = BatteryParams()


@dataclass(slots=True)
class LevelState:
    """Persistence timers (s) and raised flags, one per level above OK."""

    t_low: float = 0.0
    t_crit: float = 0.0
    t_emerg: float = 0.0
    low: bool = False
    crit: bool = False
    emerg: bool = False


def _persist(remaining: float, thr: float, hyst: float, persist_s: float, dt: float, t: float,
             raised: bool) -> tuple[float, bool]:
    """One level's timer: (time below thr, raised) after dt s.  Raised once below thr for
    persist_s; the timer restarts on recovery; cleared only above thr + hyst."""
    if remaining < thr:
        t += dt
        return t, raised or t >= persist_s
    return 0.0, raised and remaining <= thr + hyst


class LevelMonitor:
    """Remaining fraction -> BatteryLevel with persistence and hysteresis (module docstring)."""

    def __init__(self, low_thr: float = _DEFAULT.low_thr, crit_thr: float = _DEFAULT.crit_thr,
                 emergen_thr: float = _DEFAULT.emergen_thr, hyst: float = _DEFAULT.hyst,
                 persist_s: float = _DEFAULT.persist_s) -> None:
        self.low_thr, self.crit_thr, self.emergen_thr = low_thr, crit_thr, emergen_thr
        self.hyst, self.persist_s = hyst, persist_s
        self.state = LevelState()
        self.level = BatteryLevel.OK

    def reset(self) -> None:
        s = self.state
        s.t_low = s.t_crit = s.t_emerg = 0.0
        s.low = s.crit = s.emerg = False
        self.level = BatteryLevel.OK

    def update(self, dt: float, remaining: float) -> BatteryLevel:
        """Advance the timers by dt (s) with the remaining fraction (0..1)."""
        s = self.state
        h, ps = self.hyst, self.persist_s
        s.t_low, s.low = _persist(remaining, self.low_thr, h, ps, dt, s.t_low, s.low)
        s.t_crit, s.crit = _persist(remaining, self.crit_thr, h, ps, dt, s.t_crit, s.crit)
        s.t_emerg, s.emerg = _persist(remaining, self.emergen_thr, h, ps, dt, s.t_emerg, s.emerg)
        if s.emerg:
            self.level = BatteryLevel.EMERGENCY
        elif s.crit:
            self.level = BatteryLevel.CRITICAL
        elif s.low:
            self.level = BatteryLevel.LOW
        else:
            self.level = BatteryLevel.OK
        return self.level


@dataclass(slots=True)
class BatteryState:
    """Internal state (allocated once; reset in place)."""

    initialised: bool = False
    v_filt: float = 0.0
    i_filt: float = 0.0
    v_last: float = 0.0         # last accepted raw sample
    i_last: float = 0.0
    dt_since_last: float = 0.0  # s since the last accepted sample
    mah: float = 0.0
    soc0: float = 1.0
    blend: float = 0.0          # correction added by the voltage blend
    r_sxx: float = 0.0          # RLS sums for -dV = R*dI
    r_sxy: float = 0.0
    r_est: float = 0.0          # Ohm, pack; BAT_R_INTERNAL on reset
    cached_dt: float = -1.0
    a_v: float = 0.0
    a_i: float = 0.0


@dataclass(slots=True)
class BatteryStatus:
    """Outputs, filled every update.  time_remaining_s is -1 when unknown (current < 0.1 A)."""

    voltage_filt: float = 0.0   # V, pack
    current_filt: float = 0.0   # A
    cell_v: float = 0.0         # V, filtered per cell
    mah_used: float = 0.0
    r_est: float = 0.0          # Ohm, pack; BAT_R_INTERNAL on reset
    v_comp: float = 0.0         # V, sag-compensated pack voltage
    remaining: float = 1.0      # 0..1
    initial_soc: float = 1.0    # 0..1, from the first sample's voltage
    level: BatteryLevel = BatteryLevel.OK
    thrust_scale: float = 1.0
    time_remaining_s: float = -1.0
    valid: bool = False         # at least one good sample
    n_rejected: int = 0
    n_r_updates: int = 0


class BatteryMonitor:
    """Battery monitor; ``update(dt, voltage_v, current_a)`` then read ``status``."""

    def __init__(self, params: BatteryParams | None = None) -> None:
        self.params = params if params is not None else BatteryParams()
        self.state = BatteryState()
        self.status = BatteryStatus()
        self.levels = LevelMonitor()
        self._v_ref = 0.0
        self._soc_span = 1.0
        self.set_params(self.params)
        self.reset()

    def set_params(self, params: BatteryParams) -> None:
        """Install new parameters and derive constants (filter alphas are re-derived on next dt)."""
        self.params = params
        self._v_ref = params.n_cells * params.v_nominal
        self._soc_span = max(1e-3, params.v_charged - params.v_empty)
        lv = self.levels
        lv.low_thr, lv.crit_thr, lv.emergen_thr = params.low_thr, params.crit_thr, params.emergen_thr
        lv.hyst, lv.persist_s = params.hyst, params.persist_s
        self.state.cached_dt = -1.0

    def bind(self, reg: ParamRegistry) -> None:
        """Follow the registry: new params whenever one of PARAMS changes."""
        reg.subscribe(lambda r: self.set_params(BatteryParams.from_registry(r)),
                      [d.name for d in PARAMS])

    def reset(self) -> None:
        """Forget the pack (a new battery): charge counter, SoC, filters, R back to the param."""
        s = self.state
        reset_to_defaults(s)
        s.r_est = self.params.r_internal
        s.r_sxx = _R_PRIOR_DI2
        s.r_sxy = s.r_est * _R_PRIOR_DI2
        st = self.status
        reset_to_defaults(st)
        st.r_est = s.r_est
        self.levels.reset()

    def arming_ok(self, min_cell_v: float | None = None) -> bool:
        """True when a sample has arrived and the filtered cell voltage is at least
        ``min_cell_v`` (V per cell; default BAT_ARM_V).  Voltage only: the arming check reads
        ``status.level`` for charge."""
        lim = self.params.arm_v if min_cell_v is None else min_cell_v
        return self.status.valid and self.status.cell_v >= lim

    def soc_from_voltage(self, v_pack: float) -> float:
        """PX4's linear model: pack voltage (sag-compensated) -> state of charge 0..1."""
        p = self.params
        soc = (v_pack / p.n_cells - p.v_empty) / self._soc_span
        return 0.0 if soc < 0.0 else (1.0 if soc > 1.0 else soc)

    def update(self, dt: float, voltage_v: float, current_a: float) -> BatteryStatus:
        """One measurement: pack terminal voltage (V) and current drawn (A, positive out)."""
        s = self.state
        p = self.params
        st = self.status
        if not (0.0 < dt <= _DT_MAX):
            st.n_rejected += 1
            return st
        good = (math.isfinite(voltage_v) and math.isfinite(current_a)
                and 0.0 < voltage_v <= _V_CELL_MAX * p.n_cells
                and -_I_NEG_MAX <= current_a <= _I_MAX)
        if not good:
            st.n_rejected += 1
            if not s.initialised:
                return st
            s.mah += s.i_last * dt / 3.6           # sample-and-hold the last good current
            s.dt_since_last += dt
            self._finish(dt)
            return st

        if not s.initialised:
            s.initialised = True
            s.v_filt, s.i_filt = voltage_v, current_a
            s.soc0 = self.soc_from_voltage(voltage_v + current_a * s.r_est)
            st.initial_soc = s.soc0
        else:
            if dt != s.cached_dt:
                s.cached_dt = dt
                s.a_v = 1.0 - math.exp(-2.0 * math.pi * p.v_filt_hz * dt)
                s.a_i = 1.0 - math.exp(-2.0 * math.pi * p.i_filt_hz * dt)
            s.v_filt += s.a_v * (voltage_v - s.v_filt)
            s.i_filt += s.a_i * (current_a - s.i_filt)
            # internal resistance: consecutive samples across a current step
            di = current_a - s.i_last
            if abs(di) >= p.r_di_min and s.dt_since_last + dt <= _R_DT_MAX:
                r_one = -(voltage_v - s.v_last) / di
                if 0.0 <= r_one <= 2.0 * R_MAX:
                    s.r_sxx = _R_LAMBDA * s.r_sxx + di * di
                    s.r_sxy = _R_LAMBDA * s.r_sxy + r_one * di * di
                    r = s.r_sxy / s.r_sxx
                    s.r_est = R_MIN if r < R_MIN else (R_MAX if r > R_MAX else r)
                    st.n_r_updates += 1
        s.mah += current_a * dt / 3.6
        s.v_last, s.i_last = voltage_v, current_a
        s.dt_since_last = 0.0
        self._finish(dt)
        return st

    def _finish(self, dt: float) -> None:
        s = self.state
        p = self.params
        st = self.status
        v_comp = s.v_filt + s.i_filt * s.r_est
        rem = s.soc0 - s.mah / p.capacity_mah + s.blend
        if p.soc_blend > 0.0:
            k = p.soc_blend * dt
            if k > 1.0:
                k = 1.0
            s.blend += k * (self.soc_from_voltage(v_comp) - rem)
            rem = s.soc0 - s.mah / p.capacity_mah + s.blend
        rem = 0.0 if rem < 0.0 else (1.0 if rem > 1.0 else rem)

        st.valid = True
        st.voltage_filt = s.v_filt
        st.current_filt = s.i_filt
        st.cell_v = s.v_filt / p.n_cells
        st.mah_used = s.mah
        st.r_est = s.r_est
        st.v_comp = v_comp
        st.remaining = rem
        st.level = self.levels.update(dt, rem)
        if p.v_scale_en and s.v_filt > 0.0:
            sc = self._v_ref / s.v_filt
            st.thrust_scale = 1.0 if sc < 1.0 else (p.scale_max if sc > p.scale_max else sc)
        else:
            st.thrust_scale = 1.0
        if s.i_filt > 0.1:
            st.time_remaining_s = rem * p.capacity_mah * 3.6 / s.i_filt
        else:
            st.time_remaining_s = -1.0
