"""The plant core: one airframe stepped at a fixed physics rate, producing sensor frames.

``Plant.advance(dt)`` integrates dt seconds in physics substeps (1 kHz default), with the motor
commands set by :meth:`Plant.set_commands` held.  The ``hil_*`` methods return the pymavlink
message objects that travel to the flight controller (HIL_SENSOR, HIL_GPS, BATTERY_STATUS, and
HIL_STATE_QUATERNION as ground truth); the same objects are passed in process and over UDP.

Motor commands: 0..1 per motor (order 1..4 of airframe.md).  A NaN or non-finite command is
taken as 0, an out-of-range one is clamped to 0..1; both are counted in ``bad_commands``.
Ground: flat at z = 0 (NED).  Resting (z = 0 and the thrust's vertical part below the weight),
the vehicle is held level with zero velocity and rates; a touchdown faster than
``ground.crash_speed_mps`` or tilted beyond ``ground.crash_tilt_deg`` sets ``crashed``.
"""
from __future__ import annotations

import math

import numpy as np
from simlink import mavlink

from plant import kernel  # noqa: E402
from plant.aero import Wind, isa_pressure_pa  # noqa: E402
from plant.airframe import Airframe  # noqa: E402
from plant.battery import Battery  # noqa: E402
from plant.motor import MotorModel  # noqa: E402
from plant.rigid_body import RigidBody, quat_to_euler, rotate_world_to_body  # noqa: E402
from plant.sensors import NoiseSource, SensorBiases  # noqa: E402
from simlink.geo import ned_to_latlon  # noqa: E402
from simlink.protocol import DEFAULT_HOME, HIL_SENSOR_BARO, HIL_SENSOR_IMU, HIL_SENSOR_MAG  # noqa: E402

ESC_PERIOD_US = 20_000  # ESC telemetry (RAW_RPM: rotor speeds) at 50 Hz


class Plant:
    """True vehicle state and its sensors.  Not thread-safe; one caller steps it."""

    def __init__(self, airframe: Airframe | None = None, seed: int = 0, noise: bool = True,
                 ideal_voltage: float | None = None, wind: Wind | None = None,
                 home: tuple[float, float, float] = DEFAULT_HOME, physics_hz: float = 1000.0,
                 gravity: bool = True, drag: bool = True) -> None:
        af = airframe or Airframe()
        self.af = af
        self.motor = MotorModel(af.motor)
        self.battery = Battery(af.battery, ideal_voltage)
        self.wind = wind
        self.home = home
        self.physics_dt = 1.0 / physics_hz
        b = af.body
        self.body = RigidBody(b.mass_kg, b.g_mps2, b.ixx, b.iyy, b.izz, af.aero.rho,
                              af.aero.area_m2, af.aero.cd if drag else 0.0, gravity)
        self._drag = drag
        self.arm_a = b.arm_a_m
        self.state = np.zeros(13)  # plant.rigid_body layout
        self.state[6] = 1.0
        self.rpm = np.zeros(4)
        self.cmd = np.zeros(4)
        self.efficiency = np.ones(4)
        self.thrust_n = np.zeros(4)
        self.torque_nm = np.zeros(4)
        self._gs = np.zeros(5)  # plant.kernel.GS_* layout
        self._gs[kernel.GS_ON_GROUND] = 1.0
        mp, gp = af.motor, af.ground
        self._mc = np.array([mp.rpm_v3, mp.rpm_v1, mp.v_max, mp.ct3, mp.ct2, mp.ct1, mp.ct0,
                             mp.q3, mp.q2, mp.q1, self.motor.d4, self.motor.kt, b.arm_a_m])
        self._gc = np.array([1.0 if (af.aero.isa_density and drag) else 0.0, af.aero.rho, home[2],
                             gp.crash_speed_mps, math.cos(math.radians(gp.crash_tilt_deg)),
                             gp.friction_per_s, b.mass_kg * b.g_mps2, mp.tau_up_s, mp.tau_down_s])
        self._wind = {}  # substep count -> (n, 3) wind buffer
        self.current_a = 0.0
        self.bad_commands = 0
        self.time_us = 0
        self.accel_world = (0.0, 0.0, 0.0)
        # sensors
        self.noise = NoiseSource(np.random.default_rng(seed), noise)
        self.bias = SensorBiases(af.sensors, self.noise)
        self.faults = SensorFaults()
        self.fault_schedule: list = []  # plant.faults.Fault, applied when their time comes
        sp = af.sensors
        self._baro_period_us = int(round(1e6 / sp.baro_rate_hz))
        self._mag_period_us = int(round(1e6 / sp.mag_rate_hz))
        self._gps_period_us = int(round(1e6 / sp.gps_rate_hz))
        self._batt_period_us = int(round(1e6 / sp.battery_rate_hz))
        self._next_baro = self._next_mag = self._next_gps = self._next_batt = self._next_esc = 0
        self.esc_due = False
        self._gps_a = math.exp(-1.0 / (sp.gps_rate_hz * sp.gps_noise_tau_s))
        self._gps_err = [0.0, 0.0, 0.0]
        self.gyro = (0.0, 0.0, 0.0)
        self.accel = (0.0, 0.0, -b.g_mps2)
        self.mag = (0.0, 0.0, 0.0)
        self.baro_hpa = 0.0
        self.baro_temp_c = 15.0
        self.baro_alt_m = 0.0
        self.fields_updated = 0
        self.gps_due = False
        self.batt_due = False
        self._sample_sensors(1.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))

    # ------------------------------------------------------------------ inputs
    def set_commands(self, cmds) -> None:
        """Set the four motor commands (0..1); NaN → 0 and out-of-range → clamped, counted."""
        c = self.cmd
        for i in range(4):
            try:
                u = float(cmds[i])
            except (TypeError, ValueError, IndexError):
                u = float("nan")
            if not (0.0 <= u <= 1.0):
                self.bad_commands += 1
                u = 0.0 if not math.isfinite(u) or u < 0.0 else 1.0
            c[i] = u

    def place(self, z: float = 0.0, q=(1.0, 0.0, 0.0, 0.0), v=(0.0, 0.0, 0.0),
              w=(0.0, 0.0, 0.0), rpm: float | tuple = 0.0, x: float = 0.0, y: float = 0.0) -> None:
        """Set the true state directly (tests, scenarios): position NED, attitude, velocity,
        body rates and rotor speeds (RPM, one value or four)."""
        s = self.state
        s[0:3] = [x, y, z]
        s[3:6] = list(v)
        s[6:10] = list(q)
        s[10:13] = list(w)
        self.rpm[:] = list(rpm) if isinstance(rpm, (tuple, list)) else [float(rpm)] * 4
        self.on_ground = z >= 0.0 and not any(v)
        self._next_baro = self._next_mag = self.time_us
        self._sample_sensors(self.physics_dt, (0.0, 0.0, 0.0), tuple(w))

    # ------------------------------------------------------------------ stepping
    def schedule_fault(self, fault) -> None:
        """Apply a :class:`plant.faults.Fault` when simulated time reaches its t_s."""
        self.fault_schedule.append(fault)
        self.fault_schedule.sort(key=lambda f: f.t_s)
        self._apply_due_faults()

    def _apply_due_faults(self) -> None:
        fs = self.fault_schedule
        while fs and fs[0].t_s * 1e6 <= self.time_us:
            fs.pop(0).apply(self)

    def advance(self, dt: float) -> None:
        """Integrate dt seconds (in substeps of at most physics_dt) with the commands held."""
        if self.fault_schedule:
            self._apply_due_faults()
        n = max(1, int(round(dt / self.physics_dt)))
        h = dt / n
        s = self.state
        v0x, v0y, v0z = s[3], s[4], s[5]
        wind = self._wind.get(n)
        if wind is None:
            wind = self._wind[n] = np.zeros((n, 3))
        if self.wind is not None:  # at each substep's own time: turbulence advances once per substep
            t = self.time_us * 1e-6
            for i in range(n):
                wind[i] = self.wind.velocity(t + i * h, h)
        bat = self.battery
        gx, gy, gz, self.current_a = kernel.advance(
            s, self.rpm, self.cmd, self.efficiency, self.thrust_n, self.torque_nm, bat.x, bat.c,
            self.body.c, self._mc, self._gc, self._gs, wind, n, h)
        self.time_us += int(round(dt * 1e6))
        # IMU: mean rate and delta-velocity over the frame, as a real IMU integrates them
        g = self.af.body.g_mps2
        aw = (float(s[3] - v0x) / dt, float(s[4] - v0y) / dt, float(s[5] - v0z) / dt - g)
        self.accel_world = (aw[0], aw[1], aw[2] + g)
        self._sample_sensors(dt, aw, (gx / n, gy / n, gz / n))

    # ------------------------------------------------------------------ ground contact
    on_ground = property(lambda self: bool(self._gs[kernel.GS_ON_GROUND]),
                         lambda self, v: self._gs.__setitem__(kernel.GS_ON_GROUND, float(bool(v))),
                         doc="resting on the ground (z = 0, thrust below the weight)")
    crashed = property(lambda self: bool(self._gs[kernel.GS_CRASHED]),
                       lambda self, v: self._gs.__setitem__(kernel.GS_CRASHED, float(bool(v))),
                       doc="a touchdown was faster or more tilted than the ground limits")
    crash_count = property(lambda self: int(self._gs[kernel.GS_CRASHES]), doc="crashes so far")
    touchdown_speed = property(lambda self: float(self._gs[kernel.GS_TD_SPEED]),
                               doc="the last touchdown's vertical speed (m/s, down positive)")
    max_touchdown_speed = property(lambda self: float(self._gs[kernel.GS_TD_MAX]),
                                   doc="the fastest touchdown so far (m/s, down positive)")

    # ------------------------------------------------------------------ sensors
    def _sample_sensors(self, dt: float, accel_world_minus_g, rates) -> None:
        sp = self.af.sensors
        nz = self.noise.normal
        s = self.state.tolist()
        qw, qx, qy, qz = s[6], s[7], s[8], s[9]
        f = self.faults
        fb = rotate_world_to_body(qw, qx, qy, qz, *accel_world_minus_g)
        ba, bg = self.bias.accel, self.bias.gyro
        self.accel = (fb[0] + ba[0] + nz(sp.accel_noise), fb[1] + ba[1] + nz(sp.accel_noise),
                      fb[2] + ba[2] + nz(sp.accel_noise))
        if not f.gyro_stuck:
            self.gyro = (rates[0] + bg[0] + nz(sp.gyro_noise), rates[1] + bg[1] + nz(sp.gyro_noise),
                         rates[2] + bg[2] + nz(sp.gyro_noise))
        upd = HIL_SENSOR_IMU
        t = self.time_us
        if t >= self._next_mag:
            self._next_mag = t + self._mag_period_us
            m = rotate_world_to_body(qw, qx, qy, qz, *sp.mag_field_ned)
            self.mag = (m[0] + nz(sp.mag_noise), m[1] + nz(sp.mag_noise), m[2] + nz(sp.mag_noise))
            upd |= HIL_SENSOR_MAG
        if t >= self._next_baro:
            self._next_baro = t + self._baro_period_us
            if not f.baro_frozen:
                alt = self.home[2] - s[2]
                self.baro_hpa = isa_pressure_pa(alt) / 100.0 + self.bias.baro_hpa + nz(sp.baro_noise_hpa)
                self.baro_temp_c = 15.0 - 0.0065 * alt + 10.0
                self.baro_alt_m = 44330.0 * (1.0 - (self.baro_hpa / 1013.25) ** 0.190284)
            upd |= HIL_SENSOR_BARO
        self.fields_updated = upd
        self.gps_due = t >= self._next_gps and not f.gps_lost
        if t >= self._next_gps:
            self._next_gps = t + self._gps_period_us
        self.batt_due = t >= self._next_batt
        if self.batt_due:
            self._next_batt = t + self._batt_period_us
        self.esc_due = t >= self._next_esc
        if self.esc_due:
            self._next_esc = t + ESC_PERIOD_US

    # ------------------------------------------------------------------ messages
    def hil_sensor_fields(self) -> tuple:
        """HIL_SENSOR's fields in wire order (= the constructor's order)."""
        a, g, m = self.accel, self.gyro, self.mag
        return (self.time_us, a[0], a[1], a[2], g[0], g[1], g[2], m[0], m[1], m[2],
                self.baro_hpa, 0.0, self.baro_alt_m, self.baro_temp_c, self.fields_updated, 0)

    def hil_sensor(self) -> mavlink.MAVLink_hil_sensor_message:
        return mavlink.MAVLink_hil_sensor_message(*self.hil_sensor_fields())

    def hil_gps(self) -> mavlink.MAVLink_hil_gps_message:
        sp = self.af.sensors
        nz = self.noise.normal
        s = self.state.tolist()
        lat0, lon0, alt0 = self.home
        # position error: slowly wandering (first-order Gauss–Markov, as GPS errors are) + white
        a = self._gps_a
        b = math.sqrt(1.0 - a * a)
        e = self._gps_err
        e[0] = a * e[0] + b * nz(sp.gps_pos_noise_m)
        e[1] = a * e[1] + b * nz(sp.gps_pos_noise_m)
        e[2] = a * e[2] + b * nz(1.5 * sp.gps_pos_noise_m)
        x = s[0] + e[0] + nz(sp.gps_pos_white_m)
        y = s[1] + e[1] + nz(sp.gps_pos_white_m)
        lat, lon = ned_to_latlon(x, y, lat0, lon0)
        alt = alt0 - s[2] + e[2] + nz(1.5 * sp.gps_pos_white_m)
        vn = s[3] + nz(sp.gps_vel_noise_mps)
        ve = s[4] + nz(sp.gps_vel_noise_mps)
        vd = s[5] + nz(sp.gps_vel_noise_mps)
        vel = math.hypot(vn, ve)
        cog = (math.degrees(math.atan2(ve, vn)) % 360.0) if vel > 0.2 else 0.0
        return mavlink.MAVLink_hil_gps_message(
            self.time_us, 3, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)),
            80, 120, int(round(vel * 100)), int(round(vn * 100)), int(round(ve * 100)),
            int(round(vd * 100)), int(round(cog * 100)) % 36000, 12, 0, 0)

    def battery_status(self) -> mavlink.MAVLink_battery_status_message:
        """The battery's voltage and current sensor (the FC estimates the charge itself)."""
        sp = self.af.sensors
        nz = self.noise.normal
        b = self.battery
        v = max(0.0, b.voltage + nz(sp.volt_noise_v))
        i = max(0.0, b.current + nz(sp.curr_noise_a))
        n = self.af.battery.n_cells
        cell_mv = min(65534, int(round(v * 1000.0 / n)))
        volts = [cell_mv] * n + [65535] * (10 - n)
        return mavlink.MAVLink_battery_status_message(
            0, 1, 3, 32767, volts, min(32767, int(round(i * 100))), -1, -1, -1, 0,
            0, [0, 0, 0, 0], 0, 1 if b.overcurrent else 0)

    def hil_state_quaternion_fields(self) -> tuple:
        """HIL_STATE_QUATERNION's fields in wire order, the quaternion flattened (w, x, y, z)."""
        s = self.state.tolist()
        lat0, lon0, alt0 = self.home
        lat, lon = ned_to_latlon(s[0], s[1], lat0, lon0)
        g = self.af.body.g_mps2
        aw = self.accel_world
        fb = rotate_world_to_body(s[6], s[7], s[8], s[9], aw[0], aw[1], aw[2] - g)
        return (self.time_us, s[6], s[7], s[8], s[9], s[10], s[11], s[12],
                int(round(lat * 1e7)), int(round(lon * 1e7)), int(round((alt0 - s[2]) * 1000)),
                _i16(s[3] * 100), _i16(s[4] * 100), _i16(s[5] * 100), 0, 0,
                _i16(fb[0] / g * 1000), _i16(fb[1] / g * 1000), _i16(fb[2] / g * 1000))

    def hil_state_quaternion(self) -> mavlink.MAVLink_hil_state_quaternion_message:
        """Ground truth: attitude, body rates, position (as lat/lon/alt), velocity, acceleration."""
        f = self.hil_state_quaternion_fields()
        return mavlink.MAVLink_hil_state_quaternion_message(f[0], [f[1], f[2], f[3], f[4]], *f[5:])

    def rpm_messages(self) -> list:
        """ESC telemetry: one RAW_RPM per motor (index 0..3 = motors 1..4, frequency in RPM)."""
        return [mavlink.MAVLink_raw_rpm_message(i, float(w)) for i, w in enumerate(self.rpm)]

    def sensor_messages(self) -> list:
        """The messages of one frame: HIL_SENSOR always, then :meth:`due_messages`."""
        return [self.hil_sensor()] + self.due_messages()

    def due_messages(self) -> list:
        """The frame's slower sensors, those that came due: HIL_GPS, BATTERY_STATUS, RAW_RPM."""
        out = []
        if self.gps_due:
            out.append(self.hil_gps())
        if self.batt_due:
            out.append(self.battery_status())
        if self.esc_due:
            out += self.rpm_messages()
        return out

    # ------------------------------------------------------------------ views
    @property
    def euler(self) -> tuple[float, float, float]:
        s = self.state.tolist()
        return quat_to_euler(s[6], s[7], s[8], s[9])

    @property
    def altitude_m(self) -> float:
        """Height above the ground (m, up positive)."""
        return -float(self.state[2])


def _i16(v: float) -> int:
    return max(-32767, min(32767, int(round(v))))


class SensorFaults:
    """Injected sensor failures: gyro stuck at its last value, baro frozen, GPS lost."""

    __slots__ = ("gyro_stuck", "baro_frozen", "gps_lost")

    def __init__(self) -> None:
        self.gyro_stuck = False
        self.baro_frozen = False
        self.gps_lost = False
