"""The FC shell's compiled frame: the plant's usual sensor datagram in, the tick's answer out, in
one compiled call, for the ordinary tick (four in five at 500 Hz); on a tick where a Python task
is due (the battery monitor, the commander, the altitude task) its first part only, the datagram
read and the estimator, and the firmware the rest (nearly one in five; those with a GPS fix or a
battery reading, one in fifty, are the shell's and the firmware's).

:func:`fast_frame` reads the datagram (HIL_SENSOR with its CRC, the ESC telemetry's RAW_RPM when
due, then the truth left undecoded: ``simlink.mav2.read_sensor_frame``), checks the IMU data
(present, finite; the gyro and baro checks of ``fc_firmware.imu_checks``), runs the
estimator's tick, the control chain (``fc_firmware.control.chain.chain_step``) and writes
HIL_ACTUATOR_CONTROLS (``simlink.mav2.write_actuators``): the same compiled functions the
firmware's :meth:`tick` calls, on the same records, so the flight is the same bit for bit
(tests/test_fast_frame.py).  Which ticks are ordinary the firmware says
(:meth:`Firmware.fast_inputs`: the next loop period, no failsafe active, nothing but the IMU,
mag and baro to take in: the RPMs are the services', handed to them after the answer); the
frame gives up, before it has changed anything, on any datagram or sample that is not the
ordinary case (another time, a re-sent frame, a missing or non-finite IMU sample, a gyro or
baro output the same as the last): then the shell parses it and the firmware ticks as before.
``QUAD_SITL_FAST_FRAME=0`` turns it off (the same flights, slower).
"""
from __future__ import annotations

import math
import os

from fc_firmware.compiled import jit
from fc_firmware.control.chain import RX_BYTES, X_MOTOR, chain_step, example_records
from fc_firmware.estimator.core import tick as estimator_tick
from fc_firmware.imu_checks import baro_check, gyro_check
from fc_firmware.shell.frames import truth_raw, usual_frame
from simlink.jit import entry
from simlink.codec import RpmSample
from simlink.mav2 import SENSOR_RPM, read_sensor_frame, write_actuators
from simlink.protocol import HIL_SENSOR_BARO, HIL_SENSOR_IMU, HIL_SENSOR_MAG

ENV = "QUAD_SITL_FAST_FRAME"


@jit
def frame_estimator(B, n: int, t_exp: int, dt: float, in_flight: bool) -> int:
    """The ordinary tick's first part at t_exp (µs) on the datagram B.rx[:n] (B: the firmware's
    :class:`fc_firmware.control.chain.ChainRecords`): the datagram read, the IMU data checked and
    the estimator's tick; 1 if its horizontal position is valid after it, else 0 (the truth's
    offset in the datagram in B.io[1]), or -1 with nothing changed when the datagram or its
    samples are not the ordinary case.  dt s."""
    sv = B.sv
    t = read_sensor_frame(B.rx, n, sv)
    if t != t_exp:
        return -1
    fu = int(sv[13])
    if not fu & HIL_SENSOR_IMU:
        return -1
    ax, ay, az, gx, gy, gz = sv[0], sv[1], sv[2], sv[3], sv[4], sv[5]
    if not (math.isfinite(ax) and math.isfinite(ay) and math.isfinite(az) and math.isfinite(gx)
            and math.isfinite(gy) and math.isfinite(gz)):
        return -1
    ck = B.checks[0]
    if in_flight and gx == ck.last_gx and gy == ck.last_gy and gz == ck.last_gz:
        return -1  # the gyro check's timer runs: the firmware's tick
    baro_new = (fu & HIL_SENSOR_BARO) != 0
    alt = sv[11]  # pressure_alt, m
    if baro_new and (ck.baro_failed or alt == ck.baro_last):
        return -1  # the baro check's timer runs: the firmware's tick
    # the tick: from here on nothing gives up
    if in_flight:
        gyro_check(B.checks, gx, gy, gz, dt)  # GYRO_OK: it changed
    if baro_new:
        baro_check(B.checks, alt, t * 1e-6, in_flight)  # BARO_OK: it changed
    estimator_tick(B.est_s, B.est_p, B.est, B.est_k, dt, gx, gy, gz, ax, ay, az, sv[6], sv[7], sv[8], alt,
                   (fu & HIL_SENSOR_MAG) != 0, baro_new)
    B.io[1] = int(sv[15])
    return 1 if B.est[0].xy_valid else 0


@jit
def fast_frame(B, n: int, t_exp: int, dt: float, in_flight: bool, armed: bool, landed: bool, att_due: bool,
               qw: float, qx: float, qy: float, qz: float, collective: float, thrust_scale: float,
               mode: int, flags: int, seq: int, sysid: int, compid: int) -> int:
    """The whole ordinary tick: :func:`frame_estimator`, then the control chain and the answer
    written into B.tx[:B.io[0]]; its result (-1: nothing done).  The other arguments are
    :meth:`Firmware.fast_inputs`'s (the attitude setpoint body to NED; collective 0..1) and the
    answer's MAVLink header (sequence, system and component)."""
    xy = frame_estimator(B, n, t_exp, dt, in_flight)
    if xy < 0:
        return -1
    chain_step(B, att_due, qw, qx, qy, qz, armed, landed, -1.0, collective, thrust_scale, dt)
    X = B.x
    B.io[0] = write_actuators(B.tx, t_exp, X[X_MOTOR], X[X_MOTOR + 1], X[X_MOTOR + 2], X[X_MOTOR + 3], mode,
                              flags, seq, sysid, compid)
    return xy


_B = example_records()
_FAST = entry(fast_frame, _B, 0, 0, 0.002, True, True, False, True, 1.0, 0.0, 0.0, 0.0, 0.5, 1.0, 0, 0, 0, 0, 0)
_ESTIMATOR = entry(frame_estimator, _B, 0, 0, 0.002, True)
del _B


def enabled() -> bool:
    """Whether the compiled frame is on ($QUAD_SITL_FAST_FRAME, default 1)."""
    return os.environ.get(ENV, "1").strip() != "0"


class FastFrame:
    """The compiled frame of a firmware ``fw`` and its services ``svc``, whose answers go out on
    the link of ``writer`` (the shell's :class:`fc_firmware.shell.output_writer.OutputWriter`:
    its sequence numbers and ids) and whose truth frames are kept undecoded with the parser
    ``rx_mav`` (the shell's, of the simulator link).  ``answer(data)``: the answer (a memoryview
    valid until the next call) after the tick, or None: the datagram is the shell's to parse and
    the firmware's to tick.  On a tick where a Python task is due the compiled frame does the
    estimator and the firmware the rest (``Firmware.fast_tick_rest``); on the others it does the
    whole tick.  After an answer the caller sends it and then calls :meth:`finish`: the
    firmware's bookkeeping of a whole tick (``Firmware.fast_done``) and the truth to the services,
    which are then not on the way of the next frame in strict lockstep."""

    __slots__ = ("fw", "svc", "writer", "rx_mav", "hits", "partial", "_done", "_truth")

    def __init__(self, fw, svc, writer, rx_mav) -> None:
        self.fw = fw  # the Firmware (its records are looked up per call: a reboot makes new ones)
        self.svc = svc
        self.writer = writer
        self.rx_mav = rx_mav
        self.hits = 0  # ticks the compiled frame did wholly (statistics)
        self.partial = 0  # ticks it did the estimator of
        self._done = None  # (t µs, dt s, xy valid) of the whole tick answered and not yet finished
        self._truth = None  # (datagram, offset) of the truth of the tick answered, not yet kept

    def answer(self, data):
        fw = self.fw
        n = len(data)
        mav = self.writer.mav
        if n > RX_BYTES or mav.signing.sign_outgoing:
            return None
        a = fw.fast_inputs()
        if a is None:
            return None
        ch = fw.chain
        ch.rx_view[:n] = data
        if not a[0]:  # a Python task is due: the estimator here, the rest by the firmware
            xy = _ESTIMATOR(ch.rec, n, a[1], a[2], a[3])
            if xy < 0:
                return None
            self.partial += 1
            self._truth = (data, int(ch.io[1]))
            return self.writer.frame(fw.fast_tick_rest(a[1], a[2], xy == 1))
        seq = mav.seq
        xy = _FAST(ch.rec, n, *a[1:], seq, mav.srcSystem, mav.srcComponent)
        if xy < 0:
            return None
        mav.seq = (seq + 1) & 0xFF
        self.hits += 1
        self._done = (a[1], a[2], xy == 1)
        io = ch.io
        self._truth = (data, int(io[1]))
        return ch.tx_view[:int(io[0])]

    def finish(self) -> None:
        """After the answer of :meth:`answer`: the firmware's bookkeeping of a whole tick (a
        tick the firmware finished itself has none) and the datagram's truth, undecoded, and
        its ESC telemetry (RAW_RPM) to the services (as ``frames.frame_messages``); once."""
        d, self._done = self._done, None
        if d is not None:
            self.fw.fast_done(*d)
        data, i = self._truth
        self._truth = None
        svc = self.svc
        usual_frame(svc, truth_raw(self.rx_mav, data, i))
        sv = self.fw.chain.sv
        for k in range(SENSOR_RPM + 1, SENSOR_RPM + 1 + 2 * int(sv[SENSOR_RPM]), 2):  # ESC telemetry, as frame_messages
            r = RpmSample()
            r.index, r.frequency = int(sv[k]), float(sv[k + 1])
            svc.rpm[r.index] = r
