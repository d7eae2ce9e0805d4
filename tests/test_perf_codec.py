"""The lean MAVLink codec of the hot paths (plant and FC shells) against pymavlink, byte for byte."""
from __future__ import annotations

import math
import os
import random

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from plant.shell.loop import PlantShell  # noqa: E402
from simlink.codec import parse_actuators  # noqa: E402
from plant.sim import Plant  # noqa: E402


def _reference_frame(pl: Plant, mav) -> bytes:
    parts = []
    for m in pl.sensor_messages() + [pl.hil_state_quaternion()]:
        parts.append(m.pack(mav))
        mav.seq = (mav.seq + 1) & 0xFF
    return b"".join(parts)


def test_plant_frame_bytes_equal_pymavlink():
    pl = Plant(seed=3)
    ref = Plant(seed=3)
    for p in (pl, ref):
        p.place(z=-5.0, rpm=5547, q=(0.99, 0.05, -0.08, 0.1), v=(1.0, -2.0, 0.5), w=(0.2, -0.1, 0.3))
    shell = PlantShell(pl, 0, log=lambda s: None)
    try:
        ref_mav = mavlink.MAVLink(None, shell.mav.srcSystem, shell.mav.srcComponent)
        shell.mav.seq = ref_mav.seq = 250  # across the sequence wrap
        rng = random.Random(1)
        for k in range(700):  # GPS, battery and ESC frames come due in this span
            cmds = [0.3 + 0.2 * rng.random() for _ in range(4)]
            assert shell._build_frame() == _reference_frame(ref, ref_mav), k
            assert shell.mav.seq == ref_mav.seq
            for p in (pl, ref):
                p.set_commands(cmds)
                p.advance(0.002)
        pl.state[2] = ref.state[2] = 0.0  # zeros in the payload (trailing-zero cut)
        assert shell._build_frame() == _reference_frame(ref, ref_mav)
    finally:
        shell.sock.close()


def test_actuator_parse_matches_pymavlink():
    mav = mavlink.MAVLink(None, 1, 1)
    rx = mavlink.MAVLink(None, 0, 0)
    for controls, mode, t in (([0.1, 0.2, 0.3, 0.4] + [0.0] * 12, 129, 1_234_000),
                              ([0.0] * 16, 0, 0), ([1.0, math.nan, -0.5, 2.0] + [0.0] * 12, 1, 2 ** 40)):
        m = mavlink.MAVLink_hil_actuator_controls_message(t, controls, mode, 1)
        buf = m.pack(mav)
        mav.seq = (mav.seq + 1) & 0xFF
        a = parse_actuators(buf)
        r = rx.decode(bytearray(buf))
        assert a is not None and a.time_usec == r.time_usec and a.mode == r.mode and a.flags == r.flags
        assert [x if not math.isnan(x) else "nan" for x in a.controls] == \
            [x if not math.isnan(x) else "nan" for x in r.controls]
        bad = bytearray(buf)
        bad[15] ^= 1
        assert parse_actuators(bytes(bad)) is None  # CRC
        assert parse_actuators(buf + buf) is None  # not a lone frame: the generic parser takes it
    hb = mavlink.MAVLink_heartbeat_message(1, 2, 0, 0, 3, 3).pack(mav)
    assert parse_actuators(hb) is None


def test_the_plant_reads_the_answer_as_parse_actuators_does():
    """The plant shell's compiled reader of the FC's answer (``simlink.mav2.read_actuators``, via
    ``_received`` on the receive buffer) against ``parse_actuators``: the same time, controls,
    mode and flags for good frames (trailing zeros cut, NaN, big times), the same refusals for
    damaged ones (each byte flipped, cut short, doubled), which go on to the generic parser."""
    mav = mavlink.MAVLink(None, 1, 1)
    pl = Plant(seed=1)
    shell = PlantShell(pl, 0, log=lambda s: None)
    taken = []
    shell._datagram = lambda data, addr: taken.append(data)  # the generic path: what reaches it
    rng = random.Random(4)

    def fields(a):
        return (a.time_usec, [x if not math.isnan(x) else "nan" for x in a.controls], a.mode, a.flags)

    def received(data: bytes):
        shell._rbuf[:len(data)] = data
        taken.clear()
        return shell._received(len(data), ("127.0.0.1", 1))
    try:
        msgs = [([0.1, 0.2, 0.3, 0.4] + [0.0] * 12, 129, 1_234_000, 1), ([0.0] * 16, 0, 0, 0),
                ([1.0, math.nan, -0.5, 2.0] + [0.0] * 12, 1, 2 ** 40, 3), ([0.25] * 16, 255, 2 ** 62, 2 ** 47)]
        msgs += [([rng.random() for _ in range(4)] + [0.0] * 12, 129, rng.randrange(2 ** 40), 1) for _ in range(50)]
        for controls, mode, t, flags in msgs:
            buf = mavlink.MAVLink_hil_actuator_controls_message(t, controls, mode, flags).pack(mav)
            mav.seq = (mav.seq + 1) & 0xFF
            a = received(buf)
            assert a is not None and not taken and fields(a) == fields(parse_actuators(buf))
            for i in range(len(buf)):
                bad = bytearray(buf)
                bad[i] ^= 1 << rng.randrange(8)
                ref = parse_actuators(bytes(bad))
                a = received(bytes(bad))
                if ref is None:  # refused: handed to the generic parser as it came
                    assert a is None and taken == [bytes(bad)], i
                else:  # a flip the CRC does not see (sequence, system, component bytes)
                    assert a is not None and fields(a) == fields(ref), i
            for data in (buf[:-1], buf + buf, buf[:5]):
                assert received(data) is None and taken == [data]
        big = mavlink.MAVLink_hil_actuator_controls_message(2 ** 63 + 5, [0.5] * 16, 1, 2 ** 60).pack(mav)
        assert received(big) is None and taken == [big]  # past int64: the generic parser's
    finally:
        shell.sock.close()


def test_fc_sim_split_matches_pymavlink_split():
    from simlink.codec import RawFrame, split_datagram
    from fc_firmware.shell.frames import split_sim_datagram

    pl = Plant(seed=5)
    pl.place(z=-3.0, rpm=5000)
    shell = PlantShell(pl, 0, log=lambda s: None)
    rx = mavlink.MAVLink(None, 0, 0)
    try:
        for k in range(300):
            pl.advance(0.002)
            data = shell._build_frame()
            for lazy in (True, False):
                ids = frozenset((115,)) if lazy else frozenset()
                a, b = split_sim_datagram(rx, data, lazy), split_datagram(rx, data, ids)
                assert a is not None and len(a) == len(b)
                for x, y in zip(a, b):
                    assert type(x) is type(y)
                    if isinstance(x, RawFrame):
                        assert x.data == y.data
                    else:
                        assert x.to_dict() == y.to_dict(), (k, x, y)
            bad = bytearray(data)
            bad[20] ^= 0x40  # inside HIL_SENSOR's payload
            assert split_sim_datagram(rx, bytes(bad), True) is None
            assert split_sim_datagram(rx, data[:-3], True) is None
    finally:
        shell.sock.close()


def test_the_fc_splits_the_every_frame_datagram_as_the_generic_split_does():
    """split_sim_datagram's shortcut for the usual datagram (HIL_SENSOR then the undecoded truth)
    against split_datagram with the same parsers: the same messages, or None alike, for good
    datagrams of every kind (GPS, battery and ESC frames between), every single-bit flip of a
    usual one, and every truncation."""
    from simlink.codec import RawFrame, split_datagram
    from fc_firmware.shell.frames import sim_lean_parsers, split_sim_datagram

    pl = Plant(seed=7)
    pl.place(z=-3.0, rpm=5000)
    shell = PlantShell(pl, 0, log=lambda s: None)
    rx = mavlink.MAVLink(None, 0, 0)
    lean = sim_lean_parsers()
    ids = frozenset((mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION,))

    def same(data: bytes) -> bool:
        a = split_sim_datagram(rx, data, True, lean)
        a = None if a is None else [(type(m), m.data if isinstance(m, RawFrame) else m.get_type()) for m in a]
        b = split_datagram(rx, data, ids, lean)
        b = None if b is None else [(type(m), m.data if isinstance(m, RawFrame) else m.get_type()) for m in b]
        return a == b
    try:
        usual = None
        for k in range(60):
            pl.advance(0.002)
            data = shell._build_frame()
            assert same(data), k
            if usual is None and len(split_datagram(rx, data, ids, lean)) == 2:
                usual = data
        assert usual is not None
        rng = random.Random(3)
        for i in range(len(usual)):
            for _ in range(3):
                bad = bytearray(usual)
                bad[i] ^= 1 << rng.randrange(8)
                assert same(bytes(bad)), i
            assert same(usual[:i]), i
        assert same(usual + usual[:20])
    finally:
        shell.sock.close()


def test_the_fc_reads_hil_sensor_into_one_reused_frame():
    """The FC's lean parsers: one SensorFrame, one GpsFix and one BatteryReading refilled with
    exactly pymavlink's field values, and RAW_RPM samples with pymavlink's."""
    from simlink.codec import BatteryReading, GpsFix, SensorFrame, lean_raw_rpm, split_datagram
    from fc_firmware.shell.frames import split_sim_datagram

    pl = Plant(seed=6)
    pl.place(z=-3.0, rpm=5000)
    shell = PlantShell(pl, 0, log=lambda s: None)
    rx = mavlink.MAVLink(None, 0, 0)
    frame = SensorFrame()
    gps, batt = GpsFix(), BatteryReading()
    lean = {mavlink.MAVLINK_MSG_ID_HIL_SENSOR: frame.parser(), mavlink.MAVLINK_MSG_ID_RAW_RPM: lean_raw_rpm,
            mavlink.MAVLINK_MSG_ID_HIL_GPS: gps.parser(), mavlink.MAVLINK_MSG_ID_BATTERY_STATUS: batt.parser()}
    rpms = 0
    fixes = {"HIL_GPS": 0, "BATTERY_STATUS": 0}
    try:
        for k in range(100):
            pl.advance(0.002)
            data = shell._build_frame()
            ref = [m for m in split_datagram(rx, data) if m.get_type() == "HIL_SENSOR"][0]
            got = [m for m in split_sim_datagram(rx, data, True, lean) if m.get_type() == "HIL_SENSOR"]
            assert got == [frame]   # the same object every frame
            assert {n: getattr(frame, n) for n in SensorFrame.__slots__} == \
                {n: getattr(ref, n) for n in ref.fieldnames}, k
            ref_rpm = [(m.index, m.frequency) for m in split_datagram(rx, data) if m.get_type() == "RAW_RPM"]
            got_rpm = [(m.index, m.frequency) for m in split_sim_datagram(rx, data, True, lean)
                       if m.get_type() == "RAW_RPM"]
            assert got_rpm == ref_rpm
            rpms += len(got_rpm)
            for kind, obj in (("HIL_GPS", gps), ("BATTERY_STATUS", batt)):
                ref_m = [m for m in split_datagram(rx, data) if m.get_type() == kind]
                got_m = [m for m in split_sim_datagram(rx, data, True, lean) if m.get_type() == kind]
                assert got_m == ([obj] if ref_m else [])
                if ref_m:
                    assert {n: getattr(obj, n) for n in obj.__slots__} == \
                        {n: getattr(ref_m[0], n) for n in obj.__slots__}, (k, kind)
                    fixes[kind] += 1
            bad = bytearray(data)
            bad[20] ^= 0x40
            assert split_sim_datagram(rx, bytes(bad), True, lean) is None
        assert rpms == 40  # RAW_RPM for four motors at 50 Hz: 10 of the 100 frames
        assert fixes == {"HIL_GPS": 2, "BATTERY_STATUS": 2}  # 10 Hz each
    finally:
        shell.sock.close()


def test_generic_encoder_bytes_equal_pymavlink():
    from fc_firmware.firmware import Firmware
    from simlink.codec import encode

    a, b = mavlink.MAVLink(None, 1, 1), mavlink.MAVLink(None, 1, 1)
    a.seq = b.seq = 254
    out = Firmware()._output(123_456)
    out.controls[:4] = [0.25, 0.5, 0.0, 1.0]
    msgs = [out, mavlink.MAVLink_attitude_message(10, 0.1, -0.2, 3.0, 0.0, 0.0, 0.01),
            mavlink.MAVLink_statustext_message(4, b"Low battery: 20% remaining", 0, 0),
            mavlink.MAVLink_debug_vect_message(b"PIDR", 5, 0.1, 0.0, -0.3),
            mavlink.MAVLink_named_value_float_message(7, b"MIXSAT", 1.0),
            mavlink.MAVLink_param_value_message(b"SYS_LOOP_HZ", 1e-42, 6, 120, 0),
            mavlink.MAVLink_heartbeat_message(2, 12, 129, 0, 4, 3),
            mavlink.MAVLink_battery_status_message(0, 0, 1, 32767, [3800] * 3 + [65535] * 7, 1390, 120, -1, 80,
                                                   0, 0)]
    for m in msgs:
        ref = m.pack(a)
        a.seq = (a.seq + 1) & 0xFF
        assert encode(m, b) == ref, m.get_type()
        assert a.seq == b.seq


def test_the_fc_writes_its_answer_as_the_codec_encodes_it():
    """The FC's compiled writer of its tick's HIL_ACTUATOR_CONTROLS (``fc_firmware.shell.
    output_writer``) against ``simlink.codec.encode`` of the same message: the same bytes for
    motor commands of every kind (zeros cut from the payload, float32 rounding, NaN), armed and
    disarmed, times up to past int64; any other message (an older output) goes through encode."""
    from fc_firmware.firmware import Firmware
    from fc_firmware.shell.output_writer import OutputWriter
    from simlink.codec import encode

    fw = Firmware()
    mine, ref = mavlink.MAVLink(None, 7, 1), mavlink.MAVLink(None, 7, 1)
    writer = OutputWriter(fw, mine)
    rng = random.Random(9)
    values = (0.0, 1.0, 0.5, 1e-40, -0.0, math.nan, 0.1234567891234, 3.4e38)
    times = (0, 1, 2_000, 2 ** 32 + 7, 2 ** 53 + 1, 2 ** 63 - 1, 2 ** 63, 2 ** 64 - 1)
    older = None
    for k in range(3000):
        fw.motor[:] = [rng.choice(values) if rng.random() < 0.3 else rng.random() for _ in range(4)]
        fw.armed = rng.random() < 0.5
        out = fw._output(rng.choice(times) if k % 7 == 0 else rng.randrange(2 ** 40))
        got = bytes(writer.frame(out))
        assert got == encode(out, ref), k
        assert mine.seq == ref.seq
        if older is not None:  # not the newest output: the codec's bytes as they are
            assert bytes(writer.frame(older)) == encode(older, ref)
        older = out if k % 2 else None
