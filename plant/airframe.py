"""Airframe parameters (the plant's true physics), loadable from TOML.

Values are those of ``shared/design/airframe.md`` for the 743 g, 335 mm, 8x4-prop, 3S airframe.
Where airframe.md and the course report disagree, airframe.md is followed (lever arm
a = L_side/2, K_T = 60/(2*pi*K_V) by default, rigid body in quaternions).

A TOML file has the sections ``[body]``, ``[motor]``, ``[battery]``, ``[aero]``, ``[ground]`` and
``[sensors]``; every key is optional and overrides the default of the same name below.
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


class AirframeError(ValueError):
    """A bad airframe file or value; the message names the file and the key."""


def _require(obj, section: str, positive: tuple = (), nonnegative: tuple = ()) -> None:
    """Physical values out of their domain (a zero mass, a negative resistance) are errors
    naming the key, not a division by zero later in the plant."""
    for key in positive:
        v = getattr(obj, key)
        if not (math.isfinite(v) and v > 0.0):
            raise AirframeError(f"[{section}].{key}: {v!r} must be > 0")
    for key in nonnegative:
        v = getattr(obj, key)
        if not (math.isfinite(v) and v >= 0.0):
            raise AirframeError(f"[{section}].{key}: {v!r} must be >= 0")


@dataclass(frozen=True)
class BodyParams:
    """Mass, geometry and inertia.  Inertia left at 0 is derived from mass and geometry as
    four rods about their ends: Ixx = Iyy = m/3·(L_side/2)², Izz = m/3·(L_diag/2)²."""

    mass_kg: float = 0.743
    g_mps2: float = 9.81
    diag_m: float = 0.335
    ixx: float = 0.0
    iyy: float = 0.0
    izz: float = 0.0

    def __post_init__(self) -> None:
        _require(self, "body", positive=("mass_kg", "g_mps2", "diag_m"), nonnegative=("ixx", "iyy", "izz"))
        side = self.diag_m / math.sqrt(2.0)
        if self.ixx == 0.0:
            object.__setattr__(self, "ixx", self.mass_kg / 3.0 * (side / 2.0) ** 2)
        if self.iyy == 0.0:
            object.__setattr__(self, "iyy", self.mass_kg / 3.0 * (side / 2.0) ** 2)
        if self.izz == 0.0:
            object.__setattr__(self, "izz", self.mass_kg / 3.0 * (self.diag_m / 2.0) ** 2)

    @property
    def arm_a_m(self) -> float:
        """Rotor offset along body x and y (m): a = L_side/2; rotors at (±a, ±a, 0) FRD."""
        return self.diag_m / math.sqrt(2.0) / 2.0


@dataclass(frozen=True)
class MotorParams:
    """Motor + ESC + propeller (report 4.1.1, 4.2).

    RPM_ss(V) = rpm_v3·V³ + rpm_v1·V; C_T(RPM) = ct3·RPM³ + ct2·RPM² + ct1·RPM + ct0;
    F = C_T·ρ·n²·D⁴ with n = RPM/60; Q(RPM) = q3·RPM³ + q2·RPM² + q1·RPM (N·m).
    kt_mode "consistent": K_T = 60/(2π·K_V) N·m/A (default); "report": the report's literal 1/K_V.
    """

    rpm_v3: float = -2.6931
    rpm_v1: float = 1400.0
    prop_diameter_m: float = 0.2032
    ct3: float = 2e-15
    ct2: float = -4e-11
    ct1: float = 3e-7
    ct0: float = 0.1013
    q3: float = 4e-14
    q2: float = 8e-12
    q1: float = 3e-6
    kv_rpm_per_v: float = 1400.0
    kt_mode: str = "consistent"
    tau_up_s: float = 0.030
    tau_down_s: float = 0.045
    v_max: float = 13.0

    def __post_init__(self) -> None:
        if self.kt_mode not in ("consistent", "report"):
            raise AirframeError(f"[motor].kt_mode: {self.kt_mode!r} is not 'consistent' or 'report'")
        _require(self, "motor", positive=("rpm_v1", "prop_diameter_m", "kv_rpm_per_v", "tau_up_s", "tau_down_s",
                                          "v_max"))

    @property
    def kt_nm_per_a(self) -> float:
        if self.kt_mode == "report":
            return 1.0 / self.kv_rpm_per_v
        return 60.0 / (2.0 * math.pi * self.kv_rpm_per_v)


@dataclass(frozen=True)
class BatteryParams:
    """3S LiPo pack (report 4.1): OCV(SoC) per cell from Chen & Rincón-Mora (2006), series
    resistance and one RC pair for the whole pack, coulomb counting."""

    n_cells: int = 3
    capacity_ah: float = 3.830
    max_current_a: float = 77.0
    r_series_ohm: float = 0.024
    r1_ohm: float = 0.010
    c1_farad: float = 2000.0
    initial_soc: float = 1.0
    nominal_cell_v: float = 3.8

    def __post_init__(self) -> None:
        if not 0.0 <= self.initial_soc <= 1.0:
            raise AirframeError(f"[battery].initial_soc: {self.initial_soc} outside 0..1")
        if self.n_cells < 1:
            raise AirframeError(f"[battery].n_cells: {self.n_cells} must be >= 1")
        _require(self, "battery", positive=("capacity_ah", "max_current_a", "c1_farad", "nominal_cell_v"),
                 nonnegative=("r_series_ohm", "r1_ohm"))


@dataclass(frozen=True)
class AeroParams:
    """Drag = ½·ρ·|v_air|²·A·C_d against the air-relative velocity (report 4.3).
    isa_density: ρ follows the ISA with altitude instead of the constant rho."""

    rho: float = 1.225
    area_m2: float = 0.0197
    cd: float = 1.0
    isa_density: bool = False

    def __post_init__(self) -> None:
        _require(self, "aero", positive=("rho",), nonnegative=("area_m2", "cd"))


@dataclass(frozen=True)
class GroundParams:
    """Flat ground at z = 0: crash above crash_speed_mps vertical touchdown speed or
    crash_tilt_deg tilt at contact."""

    crash_speed_mps: float = 3.0
    crash_tilt_deg: float = 60.0
    friction_per_s: float = 8.0

    def __post_init__(self) -> None:
        _require(self, "ground", positive=("crash_speed_mps", "crash_tilt_deg"), nonnegative=("friction_per_s",))


@dataclass(frozen=True)
class SensorParams:
    """Noise (1σ white, per sample) and bias (1σ of the constant bias drawn at start)."""

    gyro_noise: float = 0.005          # rad/s
    gyro_bias: float = 0.01            # rad/s
    accel_noise: float = 0.05          # m/s²
    accel_bias: float = 0.05           # m/s²
    mag_noise: float = 0.003           # gauss
    mag_field_ned: tuple = (0.21, 0.0, 0.43)  # gauss, world NED
    baro_noise_hpa: float = 0.01       # hPa (≈ 8 cm)
    baro_rate_hz: float = 50.0
    mag_rate_hz: float = 100.0
    gps_rate_hz: float = 10.0
    gps_pos_noise_m: float = 0.3       # m, 1σ of the slowly wandering error
    gps_noise_tau_s: float = 5.0       # s, its correlation time
    gps_pos_white_m: float = 0.05      # m, white part
    gps_vel_noise_mps: float = 0.05
    battery_rate_hz: float = 10.0
    volt_noise_v: float = 0.01
    curr_noise_a: float = 0.05

    def __post_init__(self) -> None:
        _require(self, "sensors", positive=("baro_rate_hz", "mag_rate_hz", "battery_rate_hz", "gps_noise_tau_s"),
                 nonnegative=("gyro_noise", "gyro_bias", "accel_noise", "accel_bias", "mag_noise", "baro_noise_hpa",
                              "gps_pos_noise_m", "gps_pos_white_m", "gps_vel_noise_mps", "volt_noise_v",
                              "curr_noise_a"))
        if not 5.0 <= self.gps_rate_hz <= 10.0:
            raise AirframeError(f"[sensors].gps_rate_hz: {self.gps_rate_hz} outside 5..10 Hz")
        if len(self.mag_field_ned) != 3:
            raise AirframeError("[sensors].mag_field_ned: needs 3 numbers (gauss, NED)")


@dataclass(frozen=True)
class Airframe:
    """All true plant parameters.  ``Airframe()`` is the reference airframe of airframe.md."""

    body: BodyParams = field(default_factory=BodyParams)
    motor: MotorParams = field(default_factory=MotorParams)
    battery: BatteryParams = field(default_factory=BatteryParams)
    aero: AeroParams = field(default_factory=AeroParams)
    ground: GroundParams = field(default_factory=GroundParams)
    sensors: SensorParams = field(default_factory=SensorParams)

    def with_(self, **sections: Any) -> "Airframe":
        """Copy with some sections replaced, e.g. ``af.with_(battery=replace(af.battery, ...))``."""
        return replace(self, **sections)


def _coerce(section: str, key: str, default: Any, value: Any, where: str) -> Any:
    name = f"{where}[{section}].{key}"
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise AirframeError(f"{name}: expected true/false, got {type(value).__name__} {value!r}")
        return value
    if isinstance(default, int) and not isinstance(default, bool):
        if isinstance(value, bool) or not isinstance(value, int):
            raise AirframeError(f"{name}: expected an integer, got {type(value).__name__} {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise AirframeError(f"{name}: expected a number, got {type(value).__name__} {value!r}")
        if not math.isfinite(value):
            raise AirframeError(f"{name}: {value!r} is not finite")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise AirframeError(f"{name}: expected a string, got {type(value).__name__} {value!r}")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            raise AirframeError(f"{name}: expected a list of numbers, got {value!r}")
        return tuple(float(v) for v in value)
    raise AirframeError(f"{name}: unsupported type")  # pragma: no cover


def airframe_from_dict(data: dict, where: str = "") -> Airframe:
    """Build an Airframe from a nested dict (TOML layout); errors name the section and key."""
    kwargs = {}
    sections = {f.name: f for f in fields(Airframe)}
    for sec, table in data.items():
        if sec not in sections:
            raise AirframeError(f"{where}unknown section [{sec}] (known: {', '.join(sections)})")
        if not isinstance(table, dict):
            raise AirframeError(f"{where}[{sec}] must be a table")
        cls = sections[sec].default_factory  # type: ignore[misc]
        defaults = cls()
        known = {f.name: getattr(defaults, f.name) for f in fields(cls)}
        vals = {}
        for key, value in table.items():
            if key not in known:
                raise AirframeError(f"{where}[{sec}] unknown key {key!r} (known: {', '.join(known)})")
            vals[key] = _coerce(sec, key, known[key], value, where)
        try:
            kwargs[sec] = cls(**vals)
        except AirframeError as e:
            raise AirframeError(f"{where}{e}") from None
    return Airframe(**kwargs)


def load_airframe(path: str | Path) -> Airframe:
    """Load an airframe TOML file; raises AirframeError naming the file, line or key."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise AirframeError(f"{p}: cannot read ({e.strerror})") from None
    except UnicodeDecodeError as e:
        raise AirframeError(f"{p}: not UTF-8 text, so not a TOML airframe ({e.reason} at byte {e.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise AirframeError(f"{p}: not valid TOML: {e}") from None
    return airframe_from_dict(data, where=f"{p}: ")
