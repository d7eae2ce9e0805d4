"""The plant core: one airframe stepped at a fixed physics rate, producing sensor frames.

``Plant.advance(dt)`` integrates dt seconds in physics substeps (1 kHz default), with the motor
commands set by :meth:`Plant.set_commands` held.  The ``hil_*`` methods return the pymavlink
message objects that travel to the flight controller (HIL_SENSOR, HIL_GPS, BATTERY_STATUS, and
HIL_STATE_QUATERNION as ground truth); the same objects are passed in process and over UDP.
Per frame the work is compiled (``plant.frame``): ``advance`` is one call (substeps, then the
sensors with their noise), ``pack_frame`` another (HIL_SENSOR and HIL_STATE_QUATERNION written
into the caller's buffer), and the lockstep shell's usual frame, commands to packed frame, is one
(``advance_packed``); HIL_GPS, BATTERY_STATUS and RAW_RPM (10–50 Hz) are packed by further calls.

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

from plant import frame as fr  # noqa: E402
from simlink.jit import entry  # noqa: E402
from plant import kernel  # noqa: E402
from plant.aero import Wind  # noqa: E402
from plant.airframe import Airframe  # noqa: E402
from plant.battery import Battery  # noqa: E402
from plant.motor import MotorModel  # noqa: E402
from plant.rigid_body import RigidBody, quat_to_euler  # noqa: E402
from plant.sensors import NoiseSource, SensorBiases  # noqa: E402
from simlink.protocol import DEFAULT_HOME  # noqa: E402

ESC_PERIOD_US = 20_000  # ESC telemetry (RAW_RPM: rotor speeds) at 50 Hz
# the slower messages of a frame by its plant.frame.DUE_* bits: HIL_GPS, BATTERY_STATUS, 4 RAW_RPM
DUE_COUNT = tuple(bool(d & fr.DUE_GPS) + bool(d & fr.DUE_BATT) + 4 * bool(d & fr.DUE_ESC) for d in range(8))


_F, _I = np.zeros(1), np.zeros(1, dtype=np.int64)
# the every-frame kernels' entry points (simlink.jit): a plain call, without numba's type dispatch
_step = entry(fr.step_arena, _F, np.zeros((1, 3)), 1, 0.001, 0.002, 0, _I, _F, _I)
_pack = entry(fr.pack, np.zeros(1, dtype=np.uint8), _F, _F, _F, _F, 0, 0, 0, 0, 0)
_pack_rpm = entry(fr.pack_rpm, np.zeros(1, dtype=np.uint8), 0, _F, 0, 0, 0)
_pack_due = entry(fr.pack_due, np.zeros(1, dtype=np.uint8), 0, 0, _F, _F, _I, _I, 0, 0, 0, 0, 0, _F, _I)
_step_pack = entry(fr.step_pack, _F, np.zeros((1, 3)), 1, 0.001, 0.002, 0, _I, _F, _I, np.zeros(1, dtype=np.uint8),
                   _F, 0, 0, 0, True)


class _Later:
    """The entry point of a kernel off the frame path, made (loaded from numba's cache) at its
    first call rather than at import: a vehicle process starts without it."""

    __slots__ = ("fn", "example", "call")

    def __init__(self, fn, *example) -> None:
        self.fn, self.example, self.call = fn, example, None

    def __call__(self, *args):
        if self.call is None:
            self.call = entry(self.fn, *self.example)
        return self.call(*args)


_gps_sample = _Later(fr.gps_sample, _I, _F, _F, 0, _F, _I)
_battery_sample = _Later(fr.battery_sample, _I, _F, _F, _I)


def _into(arena: np.ndarray, at: int, owner, name: str) -> None:
    """Move the float64 array ``owner.name`` into ``arena[at:]`` and make the attribute that view."""
    old = getattr(owner, name)
    if old.size != fr.A_SIZE_AT[at]:
        raise ValueError(f"{name}: {old.size} values where plant.frame's arena has {fr.A_SIZE_AT[at]}")
    view = arena[at:at + old.size]
    view[:] = old
    setattr(owner, name, view)


class Plant:
    """True vehicle state and its sensors.  Not thread-safe; one caller steps it."""

    def __init__(self, airframe: Airframe | None = None, seed: int = 0, noise: bool = True,
                 ideal_voltage: float | None = None, wind: Wind | None = None,
                 home: tuple[float, float, float] = DEFAULT_HOME, physics_hz: float = 1000.0,
                 gravity: bool = True, drag: bool = True, phase_us: int = 0) -> None:
        af = airframe or Airframe()
        self.af = af
        a = self._a = np.zeros(fr.A_SIZE)  # plant.frame's arena: the arrays below are its views
        self.motor = MotorModel(af.motor)
        self.battery = Battery(af.battery, ideal_voltage)
        _into(a, fr.A_BX, self.battery, "x")
        _into(a, fr.A_BC, self.battery, "c")
        self.wind = wind
        self.home = home
        self.physics_dt = 1.0 / physics_hz
        b = af.body
        self.body = RigidBody(b.mass_kg, b.g_mps2, b.ixx, b.iyy, b.izz, af.aero.rho,
                              af.aero.area_m2, af.aero.cd if drag else 0.0, gravity)
        _into(a, fr.A_BODY, self.body, "c")
        self._drag = drag
        self.arm_a = b.arm_a_m
        self.state = a[fr.A_STATE:fr.A_STATE + 13]  # plant.rigid_body layout
        self.state[6] = 1.0
        self.rpm = a[fr.A_RPM:fr.A_RPM + 4]
        self.cmd = a[fr.A_CMD:fr.A_CMD + 4]
        self.efficiency = a[fr.A_EFF:fr.A_EFF + 4]
        self.efficiency[:] = 1.0
        self.thrust_n = a[fr.A_THRUST:fr.A_THRUST + 4]
        self.torque_nm = a[fr.A_TORQUE:fr.A_TORQUE + 4]
        self._gs = a[fr.A_GS:fr.A_GS + 5]  # plant.kernel.GS_* layout
        self._gs[kernel.GS_ON_GROUND] = 1.0
        mp, gp = af.motor, af.ground
        self._mc = a[fr.A_MC:fr.A_MC + 13]
        self._mc[:] = (mp.rpm_v3, mp.rpm_v1, mp.v_max, mp.ct3, mp.ct2, mp.ct1, mp.ct0,
                       mp.q3, mp.q2, mp.q1, self.motor.d4, self.motor.kt, b.arm_a_m)
        self._gc = a[fr.A_GC:fr.A_GC + 9]
        self._gc[:] = (1.0 if (af.aero.isa_density and drag) else 0.0, af.aero.rho, home[2],
                       gp.crash_speed_mps, math.cos(math.radians(gp.crash_tilt_deg)),
                       gp.friction_per_s, b.mass_kg * b.g_mps2, mp.tau_up_s, mp.tau_down_s)
        self.bad_commands = 0
        self.time_us = 0
        # sensors: plant.frame's arrays
        self.noise = NoiseSource(np.random.default_rng(seed), noise)
        self.bias = SensorBiases(af.sensors, self.noise)
        sp = af.sensors
        sn = self._sn = a[fr.A_SN:fr.A_SN + fr.SN_SIZE]
        sn[fr.SN_AZ] = -b.g_mps2
        sn[fr.SN_BARO_TEMP] = 15.0
        self.faults = SensorFaults(sn)
        self.fault_schedule: list = []  # plant.faults.Fault, applied when their time comes
        c = self._sp = a[fr.A_SP:fr.A_SP + fr.SP_SIZE]
        c[fr.SP_ACC_NOISE], c[fr.SP_GYRO_NOISE] = sp.accel_noise, sp.gyro_noise
        c[fr.SP_MAG_NOISE], c[fr.SP_BARO_NOISE] = sp.mag_noise, sp.baro_noise_hpa
        c[fr.SP_MAG_N:fr.SP_MAG_D + 1] = sp.mag_field_ned
        c[fr.SP_BA_X:fr.SP_BA_Z + 1] = self.bias.accel
        c[fr.SP_BG_X:fr.SP_BG_Z + 1] = self.bias.gyro
        c[fr.SP_B_BARO] = self.bias.baro_hpa
        c[fr.SP_HOME_LAT], c[fr.SP_HOME_LON], c[fr.SP_HOME_ALT] = home
        c[fr.SP_G] = b.g_mps2
        c[fr.SP_GPS_POS], c[fr.SP_GPS_WHITE], c[fr.SP_GPS_VEL] = sp.gps_pos_noise_m, sp.gps_pos_white_m, sp.gps_vel_noise_mps
        c[fr.SP_GPS_A] = math.exp(-1.0 / (sp.gps_rate_hz * sp.gps_noise_tau_s))
        c[fr.SP_VOLT_NOISE], c[fr.SP_CURR_NOISE], c[fr.SP_CELLS] = sp.volt_noise_v, sp.curr_noise_a, af.battery.n_cells
        sc = self._sc = np.zeros(fr.SC_SIZE, dtype=np.int64)
        sc[fr.SC_BARO_US] = int(round(1e6 / sp.baro_rate_hz))
        sc[fr.SC_MAG_US] = int(round(1e6 / sp.mag_rate_hz))
        sc[fr.SC_GPS_US] = int(round(1e6 / sp.gps_rate_hz))
        sc[fr.SC_BATT_US] = int(round(1e6 / sp.battery_rate_hz))
        sc[fr.SC_ESC_US] = ESC_PERIOD_US
        # the slower sensors' first samples at phase_us (µs): vehicles of one world on different frames
        sc[fr.SC_NEXT_GPS] = sc[fr.SC_NEXT_BATT] = sc[fr.SC_NEXT_ESC] = phase_us
        self._tq = np.zeros(fr.TQ_SIZE)
        self.due = 0  # plant.frame.DUE_* bits of this frame's slower messages
        self._gps_err = np.zeros(3)  # m NED: the GPS position error's wandering part
        self._go = np.zeros(fr.GO_SIZE, dtype=np.int64)  # the last GPS fix (plant.frame.gps_sample)
        self._bo = np.zeros(fr.BO_SIZE, dtype=np.int64)  # the last battery reading (plant.frame.battery_sample)
        self._step_tail = (self._sc, self.noise.buf, self.noise.ns)  # plant.frame.step_arena's last arguments
        self._plans: dict = {}  # frame dt (s) -> (substeps, substep s, dt µs, wind buffer)
        self._sample(0.0, 0.0, 0.0)

    # ------------------------------------------------------------------ inputs
    def set_commands(self, cmds) -> None:
        """Set the four motor commands (0..1); NaN → 0 and out-of-range → clamped, counted."""
        c = self.cmd
        try:  # the usual case, four numbers in range, without the per-motor checks below
            a, b, d, e = cmds[0], cmds[1], cmds[2], cmds[3]
            if 0.0 <= a <= 1.0 and 0.0 <= b <= 1.0 and 0.0 <= d <= 1.0 and 0.0 <= e <= 1.0:
                c[0], c[1], c[2], c[3] = a, b, d, e
                return
        except (TypeError, ValueError, IndexError):
            pass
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
        self._sc[fr.SC_NEXT_BARO] = self._sc[fr.SC_NEXT_MAG] = self.time_us
        self._sample(float(w[0]), float(w[1]), float(w[2]))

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

    def advance(self, dt: float, into: tuple | None = None) -> int:
        """Integrate dt seconds (in substeps of at most physics_dt) with the commands held.  With
        ``into`` = (buf, seq, sysid, compid, pack): in the same compiled call, if ``pack`` and the
        frame is only HIL_SENSOR and the truth (no HIL_GPS, BATTERY_STATUS or RAW_RPM due), the next
        frame packed into buf as :meth:`pack_frame` does; returns its length (0: not packed)."""
        if self.fault_schedule:
            self._apply_due_faults()
        plan = self._plans.get(dt)
        if plan is None:
            plan = self._plans[dt] = self._plan(dt)
        n, h, dt_us, wind = plan
        if self.wind is not None:  # at each substep's own time: turbulence advances once per substep
            t = self.time_us * 1e-6
            for i in range(n):
                wind[i] = self.wind.velocity(t + i * h, h)
        self.time_us += dt_us
        if into is None:
            due, packed = _step(self._a, wind, n, h, float(dt), self.time_us, *self._step_tail), 0
        else:
            buf, seq, sysid, compid, pack = into
            r = _step_pack(self._a, wind, n, h, float(dt), self.time_us, *self._step_tail, buf, self._tq, int(seq),
                           int(sysid), int(compid), bool(pack))
            due, packed = r & 0xFF, r >> 8
        self.due = due
        if due & fr.NOISE_LOW:
            self.noise.refill()
        return packed

    def advance_packed(self, cmds, dt: float, buf, seq: int, sysid: int, compid: int, pack: bool = True) -> int:
        """:meth:`set_commands` (cmds), then :meth:`advance` (dt) packing the next frame into buf
        (sequence seq) when ``pack`` and that is the whole frame: its length, else 0 (the caller
        builds it).  The lockstep shell's frame, commands to packed bytes: one compiled call
        (``plant.frame.step_pack``) after the commands' checks."""
        self.set_commands(cmds)
        return self.advance(dt, (buf, seq, sysid, compid, pack))

    def _plan(self, dt: float) -> tuple:
        """How a frame of dt s is integrated: substeps (of at most physics_dt), their length (s),
        dt in µs, the substeps' wind buffer ((n, 3) m/s NED, zero without wind)."""
        n = max(1, int(round(dt / self.physics_dt)))
        return n, dt / n, int(round(dt * 1e6)), np.zeros((n, 3))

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
    def _sample(self, p: float, q: float, r: float) -> None:
        """Sample the sensors now with zero acceleration and body rates (p, q, r) rad/s."""
        noise = self.noise
        self.due = fr.sample(self.state, self.time_us, 0.0, 0.0, 0.0, p, q, r, self._sn, self._sp, self._sc,
                             noise.buf, noise.ns)
        if self.due & fr.NOISE_LOW:
            noise.refill()

    def _vec(self, i: int) -> tuple[float, float, float]:
        return tuple(self._sn[i:i + 3].tolist())

    accel = property(lambda self: self._vec(fr.SN_AX), doc="accelerometer (m/s², body FRD, specific force)")
    gyro = property(lambda self: self._vec(fr.SN_GX), doc="gyro (rad/s, body FRD)")
    mag = property(lambda self: self._vec(fr.SN_MX), doc="magnetometer (gauss, body FRD)")
    accel_world = property(lambda self: self._vec(fr.SN_AWX), doc="the last frame's mean acceleration (m/s², NED)")
    baro_hpa = property(lambda self: float(self._sn[fr.SN_BARO_HPA]), doc="barometer pressure (hPa)")
    baro_alt_m = property(lambda self: float(self._sn[fr.SN_BARO_ALT]), doc="barometer pressure altitude (m)")
    baro_temp_c = property(lambda self: float(self._sn[fr.SN_BARO_TEMP]), doc="barometer temperature (°C)")
    fields_updated = property(lambda self: int(self._sn[fr.SN_FIELDS]), doc="HIL_SENSOR fields_updated bits")
    current_a = property(lambda self: float(self._sn[fr.SN_CURRENT]), doc="the last substep's motor current (A)")
    gps_due = property(lambda self: bool(self.due & fr.DUE_GPS), doc="a GPS fix is due this frame")
    batt_due = property(lambda self: bool(self.due & fr.DUE_BATT), doc="a BATTERY_STATUS is due this frame")
    esc_due = property(lambda self: bool(self.due & fr.DUE_ESC), doc="ESC telemetry (RAW_RPM) is due this frame")

    # ------------------------------------------------------------------ messages
    def pack_frame(self, buf, seq: int, sysid: int, compid: int) -> int:
        """HIL_SENSOR (sequence seq) and HIL_STATE_QUATERNION packed into buf (a uint8 numpy array), the second
        numbered after the :meth:`due_messages` that go between them; returns the bytes written
        (``plant.frame.pack``)."""
        return _pack(buf, self.state, self._sn, self._sp, self._tq, self.time_us, int(seq),
                     (seq + 1 + DUE_COUNT[self.due & 7]) & 0xFF, int(sysid), int(compid))

    def pack_rpm(self, buf, at: int, seq: int, sysid: int, compid: int) -> int:
        """The four RAW_RPM of :meth:`rpm_messages` packed into buf (a uint8 numpy array) from
        ``at``, numbered from seq; returns the end (``plant.frame.pack_rpm``)."""
        return _pack_rpm(buf, at, self.rpm, seq, sysid, compid)

    def hil_sensor_fields(self) -> tuple:
        """HIL_SENSOR's fields in wire order (= the constructor's order)."""
        v = self._sn.tolist()
        return (self.time_us, v[fr.SN_AX], v[fr.SN_AY], v[fr.SN_AZ], v[fr.SN_GX], v[fr.SN_GY], v[fr.SN_GZ],
                v[fr.SN_MX], v[fr.SN_MY], v[fr.SN_MZ], v[fr.SN_BARO_HPA], 0.0, v[fr.SN_BARO_ALT],
                v[fr.SN_BARO_TEMP], int(v[fr.SN_FIELDS]), 0)

    def hil_sensor(self) -> mavlink.MAVLink_hil_sensor_message:
        return mavlink.MAVLink_hil_sensor_message(*self.hil_sensor_fields())

    def sample_gps(self) -> np.ndarray:
        """A new GPS fix (draws its noise): HIL_GPS's fields in the constructor's order, int64
        (``plant.frame.gps_sample``; the array is reused by the next fix)."""
        n = self.noise
        _gps_sample(self._go, self._a, self._gps_err, self.time_us, n.buf, n.ns)
        n.keep_reserve()
        return self._go

    def sample_battery(self) -> np.ndarray:
        """A new battery sensor reading (draws its noise): cell mV, cA, over-current flag, int64
        (``plant.frame.battery_sample``; the FC estimates the charge itself)."""
        n = self.noise
        _battery_sample(self._bo, self._a, n.buf, n.ns)
        n.keep_reserve()
        return self._bo

    def hil_gps(self) -> mavlink.MAVLink_hil_gps_message:
        """A new GPS fix as a message (:meth:`sample_gps`)."""
        return mavlink.MAVLink_hil_gps_message(*self.sample_gps().tolist())

    def battery_status(self) -> mavlink.MAVLink_battery_status_message:
        """A new battery reading as a message (:meth:`sample_battery`)."""
        mv, ca, oc = self.sample_battery().tolist()
        n = self.af.battery.n_cells
        return mavlink.MAVLink_battery_status_message(
            0, 1, 3, 32767, [mv] * n + [65535] * (10 - n), ca, -1, -1, -1, 0, 0, [0, 0, 0, 0], 0, oc)

    def pack_due(self, buf, at: int, seq: int, sysid: int, compid: int) -> int:
        """The frame's HIL_GPS and BATTERY_STATUS that came due (:meth:`due_messages` without the
        ESC telemetry, the same draws in the same order) sampled and packed into buf (a uint8
        numpy array) from ``at``, numbered from seq; returns the end."""
        n = self.noise
        at = _pack_due(buf, at, self.due, self._a, self._gps_err, self._go, self._bo, self.time_us,
                       self.af.battery.n_cells, seq, sysid, compid, n.buf, n.ns)
        n.keep_reserve()
        return at

    def hil_state_quaternion_fields(self) -> tuple:
        """HIL_STATE_QUATERNION's fields in wire order, the quaternion flattened (w, x, y, z)."""
        fr.truth(self._tq, self.state, self._sn, self._sp)
        s = self.state.tolist()
        t = [int(v) for v in self._tq.tolist()]
        return (self.time_us, s[6], s[7], s[8], s[9], s[10], s[11], s[12],
                t[fr.TQ_LAT], t[fr.TQ_LON], t[fr.TQ_ALT], t[fr.TQ_VX], t[fr.TQ_VY], t[fr.TQ_VZ], 0, 0,
                t[fr.TQ_XACC], t[fr.TQ_YACC], t[fr.TQ_ZACC])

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

    def due_messages(self, esc: bool = True) -> list:
        """The frame's slower sensors, those that came due: HIL_GPS, BATTERY_STATUS, RAW_RPM (not
        with ``esc=False``: for a reader that ignores ESC telemetry; it draws no noise, so the
        flight is the same)."""
        out = []
        if self.gps_due:
            out.append(self.hil_gps())
        if self.batt_due:
            out.append(self.battery_status())
        if esc and self.esc_due:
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


class SensorFaults:
    """Injected sensor failures: gyro stuck at its last value, baro frozen, GPS lost (flags in
    the compiled sensors' state array)."""

    __slots__ = ("_sn",)

    def __init__(self, sn) -> None:
        self._sn = sn

    def _flag(i: int, doc: str):  # a property factory of the class body
        return property(lambda self: bool(self._sn[i]), lambda self, v: self._sn.__setitem__(i, 1.0 if v else 0.0),
                        doc=doc)

    gyro_stuck = _flag(fr.SN_GYRO_STUCK, "the gyro output is frozen at its last value")
    baro_frozen = _flag(fr.SN_BARO_FROZEN, "the barometer output is frozen")
    gps_lost = _flag(fr.SN_GPS_LOST, "no GPS samples")
    del _flag
