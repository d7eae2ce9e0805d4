"""The FC shell's compiled frame (``fc_firmware.shell.fast_frame``): the same flight, bit for bit,
as the shell's parsing and the firmware's tick; most ticks taken by it; a datagram it does not
take leaves the firmware as it was; its reader agrees with the codec's."""
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import gcs_tools.inproc_link as inproc_link
from fc_firmware.shell import fast_frame
from gcs_tools.bench import scripted_flight
from gcs_tools.inproc_link import launch_inproc
from simlink import mavlink
from simlink.codec import SensorFrame, encode, lean_raw_rpm, split_datagram
from simlink.mav2 import SENSOR_RPM, SENSOR_VALUES, read_sensor_frame


def _flight(monkeypatch, fast: bool, extra_args=(), seconds: float = 24.0) -> dict:
    """A scripted in-process flight (takeoff, hold, OFFBOARD rates, land): a hash of every answer
    the FC sent, the plant's end state, the firmware's events and task counts."""
    monkeypatch.setenv(fast_frame.ENV, "1" if fast else "0")
    h = hashlib.sha256()
    parse = inproc_link.parse_actuators

    def hashed(data):
        h.update(data)
        return parse(data)
    monkeypatch.setattr(inproc_link, "parse_actuators", hashed)
    v = launch_inproc(seed=4, extra_args=extra_args)
    rpm = hashlib.sha256()  # the ESC telemetry the services hold after every frame
    v.conn.add_frame_hook(lambda _t: rpm.update(repr([(r.index, r.frequency) for r in v.conn.svc.rpm if r]).encode()))
    try:
        scripted_flight(v, seconds)
        link = v.conn
        fw = link.fw
        return {"answers": h.hexdigest(), "rpm": rpm.hexdigest(), "frames": link.frames, "plant": link.plant._a.tobytes(),
                "events": list(fw.events), "ticks": fw.ticks, "bad": fw.bad_inputs,
                "tasks": {k: (s["runs"], s["overruns"]) for k, s in fw.sched.stats().items()},
                "checks": fw.failsafe._checks.tobytes(), "est": fw.est._S.tobytes(),
                "hits": link._fast.hits if link._fast is not None else 0,
                "partial": link._fast.partial if link._fast is not None else 0}
    finally:
        v.shutdown()


@pytest.mark.parametrize("extra_args", [(), ("--fault", "gyro_stuck@14", "--fault", "clear@15",
                                             "--fault", "baro_frozen@16", "--fault", "gps_lost@18"),
                                        ("--pipeline",)],
                         ids=["plain", "sensor-faults", "pipelined"])
def test_the_compiled_frame_flies_the_same_flight_bit_for_bit(monkeypatch, extra_args):
    """Compiled frame on and off: every answer, the plant's state, the firmware's events, task
    counts and records the same; with the sensor faults the failsafes act (the frame gives up on
    those ticks) and the flight is still the same."""
    on = _flight(monkeypatch, True, extra_args)
    off = _flight(monkeypatch, False, extra_args)
    hits, partial = on.pop("hits"), on.pop("partial")
    assert off.pop("hits") == off.pop("partial") == 0
    assert on == off
    n = on["frames"]
    if extra_args and extra_args[0] == "--fault":  # failsafes active: the frame gives up more often
        said = " | ".join(text for _, text in on["events"])
        assert "Gyro output stuck" in said and "Baro output frozen" in said and "GPS lost" in said, said
        assert 0.3 * n < hits < 0.7 * n and 0.1 * n < hits + partial < 0.9 * n
    else:  # most ticks whole; those with a Python task due the estimator only (ESC telemetry too),
        # unless a GPS fix or a battery reading came (10 Hz each, on the same frames)
        assert 0.75 * n < hits < 0.85 * n and 0.15 * n < partial < 0.2 * n and 0.97 * n < hits + partial < n


def _usual_datagram(link) -> bytes:
    """One usual sensor datagram (HIL_SENSOR, then the truth) from the in-process plant."""
    for _ in range(50):
        data = link._frames.frame()
        link.plant.advance(0.002)
        msgs = split_datagram(mavlink.MAVLink(None, 0, 0), data)
        if [m.get_type() for m in msgs] == ["HIL_SENSOR", "HIL_STATE_QUATERNION"]:
            return data
    raise AssertionError("no usual frame")


def test_the_reader_agrees_with_the_codec_and_refuses_what_is_not_the_usual_frame():
    v = launch_inproc(seed=1)
    try:
        data = _usual_datagram(v.conn)
    finally:
        v.shutdown()
    buf = np.zeros(1024, dtype=np.uint8)
    out = np.zeros(SENSOR_VALUES)

    def read(d: bytes) -> int:
        buf[:len(d)] = np.frombuffer(d, dtype=np.uint8)
        return read_sensor_frame(buf, len(d), out)
    sensor = SensorFrame()
    msgs = split_datagram(mavlink.MAVLink(None, 0, 0), data, lean={mavlink.MAVLINK_MSG_ID_HIL_SENSOR: sensor.parser()})
    assert read(data) == sensor.time_usec > 0
    names = ("xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro", "xmag", "ymag", "zmag", "abs_pressure",
             "diff_pressure", "pressure_alt", "temperature", "fields_updated", "id")
    assert out[:15].tolist() == [float(getattr(sensor, n)) for n in names]
    i = 12 + data[1]  # the truth's frame
    assert int(out[15]) == i and msgs[1].get_type() == "HIL_STATE_QUATERNION"
    bad_crc = bytearray(data)
    bad_crc[20] ^= 1
    signed = bytearray(data)
    signed[2] |= 1
    gps = encode(mavlink.MAVLink_hil_gps_message(1, 3, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 10), mavlink.MAVLink(None, 1, 1))
    late = encode(mavlink.MAVLink_hil_sensor_message(1 << 63, *[0.5] * 13, 7, 0), mavlink.MAVLink(None, 1, 1))
    assert read(late + data[i:]) == -1  # time_usec past int64 (a good frame otherwise)
    late = encode(mavlink.MAVLink_hil_sensor_message((1 << 63) - 1, *[0.5] * 13, 7, 0), mavlink.MAVLink(None, 1, 1))
    assert read(late + data[i:]) == (1 << 63) - 1 and out[13] == 7.0
    assert out[SENSOR_RPM] == 0
    for d in (bytes(bad_crc), bytes(signed), data[:i] + gps + data[i:], data + b"\0", data[:-1], data[:i]):
        out[:] = -7.0
        assert read(d) == -1 and (out == -7.0).all()
    # ESC telemetry between HIL_SENSOR and the truth: up to four RAW_RPM, as the lean parser reads them
    tx = mavlink.MAVLink(None, 1, 1)
    rpms = [encode(mavlink.MAVLink_raw_rpm_message(k, f), tx) for k, f in ((0, 9123.5), (1, 0.0), (3, 8000.25), (2, 1e4))]
    esc = data[:i] + b"".join(rpms) + data[i:]
    assert read(esc) == sensor.time_usec and out[:15].tolist() == [float(getattr(sensor, n)) for n in names]
    parsed = split_datagram(mavlink.MAVLink(None, 0, 0), esc, lean={mavlink.MAVLINK_MSG_ID_RAW_RPM: lean_raw_rpm})
    assert int(out[15]) == i + sum(map(len, rpms)) and int(out[SENSOR_RPM]) == 4
    assert out[SENSOR_RPM + 1:SENSOR_RPM + 9].tolist() == [x for m in parsed[1:5] for x in (m.index, m.frequency)]
    assert read(data[:i] + rpms[2] + data[i:]) == sensor.time_usec and out[SENSOR_RPM:SENSOR_RPM + 3].tolist() == [1, 3, 8000.25]
    rpm_bad = bytearray(rpms[0])
    rpm_bad[11] ^= 1
    rpm_signed = bytearray(rpms[0])
    rpm_signed[2] |= 1
    fifth = encode(mavlink.MAVLink_raw_rpm_message(4, 1.0), tx)  # index 4: no motor (the general path ignores it)
    for d in (data[:i] + b"".join(rpms) + rpms[0] + data[i:], data[:i] + bytes(rpm_bad) + data[i:],
              data[:i] + bytes(rpm_signed) + data[i:], data[:i] + fifth + data[i:], data[:i] + rpms[0] + gps + data[i:],
              data[:i] + rpms[0][:-1] + data[i:], data[:i] + rpms[0]):
        out[:] = -7.0
        assert read(d) == -1 and (out == -7.0).all()


def test_a_frame_it_does_not_take_leaves_the_firmware_as_it_was():
    """A re-sent frame (the time of the last tick) and a frame whose gyro is the last one's in
    flight: given back to the shell, nothing of the firmware changed."""
    v = launch_inproc(seed=2)
    try:
        v.run_until(1.0)
        v.arm_when_ready(sim_timeout_s=10.0, step_s=0.25)
        v.takeoff(3.0)
        v.run_for(4.0)
        link = v.conn
        fw = link.fw
        ff = link._fast
        assert fw.armed and not fw.land.status.landed
        data = _usual_datagram(link)
        t = SensorFrame()
        split_datagram(mavlink.MAVLink(None, 0, 0), data, lean={mavlink.MAVLINK_MSG_ID_HIL_SENSOR: t.parser()})

        def state():
            return (fw.last_tick_us, fw.ticks, fw.est._S.tobytes(), fw.chain.x.tobytes(), fw.failsafe._checks.tobytes(),
                    ff.writer.mav.seq, ff.hits, ff.partial)
        before = state()
        assert t.time_usec > fw.last_tick_us
        fw.last_tick_us = t.time_usec  # as if this frame was ticked already: a re-sent frame
        assert ff.answer(data) is None
        fw.last_tick_us = before[0]
        assert state() == before
        c = fw.failsafe.checks  # the gyro output unchanged since the last tick: the gyro check's timer runs
        fw.last_tick_us = t.time_usec - fw._frame_us
        c.last_gx, c.last_gy, c.last_gz = t.xgyro, t.ygyro, t.zgyro
        before = state()
        assert ff.answer(data) is None and state() == before
    finally:
        v.shutdown()


def short_flight() -> dict:
    """A 3.5-s in-process flight (a takeoff to 2 m) with the compiled frame: a hash of every
    answer the FC sent and how many ticks the compiled frame took."""
    h = hashlib.sha256()
    parse = inproc_link.parse_actuators

    def hashed(data):
        h.update(data)
        return parse(data)
    inproc_link.parse_actuators = hashed
    try:
        v = launch_inproc(seed=1)
        v.run_until(1.5)
        v.arm_when_ready(sim_timeout_s=10.0, step_s=0.25)
        v.takeoff(2.0)
        v.run_for(1.0)
        ff = v.conn._fast
        out = {"answers": h.hexdigest(), "hits": ff.hits, "partial": ff.partial, "alt": v.conn.plant.altitude_m}
        v.shutdown()
        return out
    finally:
        inproc_link.parse_actuators = parse


def test_the_compiled_frame_interpreted_flies_the_same_flight(monkeypatch):
    """NUMBA_DISABLE_JIT=1 runs the compiled frame's source interpreted (the debugging path): the
    same answers, bit for bit, as compiled."""
    monkeypatch.setenv(fast_frame.ENV, "1")
    compiled = short_flight()
    root = Path(__file__).resolve().parents[1]
    code = ("import json, sys; sys.path.insert(0, sys.argv[1]); from test_fast_frame import short_flight; "
            "from fc_firmware.shell import fast_frame; print(type(fast_frame.fast_frame).__name__); "
            "print(json.dumps(short_flight()))")
    env = dict(os.environ, NUMBA_DISABLE_JIT="1", PYTHONPATH=str(root))
    env.pop(fast_frame.ENV, None)
    out = subprocess.run([sys.executable, "-c", code, str(Path(__file__).parent)], env=env, capture_output=True,
                         text=True, timeout=300, check=True).stdout.splitlines()
    assert out[0] == "function"  # interpreted, not a numba dispatcher
    assert json.loads(out[1]) == compiled and compiled["hits"] > 800 and compiled["alt"] > 1.0


def test_the_compiled_frame_stays_out_while_the_estimator_takes_the_truth():
    """EKF_USE_TRUTH = 1: every tick the general path's (the truth decoded and used); set back to
    0 in flight, the compiled frame takes the ticks again."""
    v = launch_inproc(seed=1, params={"EKF_USE_TRUTH": 1})
    try:
        v.run_until(1.0)
        ff = v.conn._fast
        assert v.conn.frames >= 500 and ff.hits == ff.partial == 0
        v.set_param("EKF_USE_TRUTH", 0)
        v.run_until(2.0)
        assert ff.hits > 350 and ff.partial > 40
    finally:
        v.shutdown()
