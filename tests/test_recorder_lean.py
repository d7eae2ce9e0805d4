"""The recorder's lean receive path (gcs_tools.lean_rx): on datagrams captured from a real
vehicle it decodes every recorded message type exactly as pymavlink does (also MAVLink 2
payloads with their trailing zeros cut, and a frame with a bad CRC), and the recorder's FlightLog
is the same whichever parser fed it; with the standard streams (any FC) and with quad-sitl's
flight array."""
from __future__ import annotations

import numpy as np
import pytest

from simlink import mavlink
from simlink.protocol import DATAGRAM_MIN

from gcs_tools.client.vehicle import Vehicle
from gcs_tools.lean_rx import LEAN_TYPES, LeanMessage, LeanParser
from gcs_tools.recorder import FLIGHT_COVERS, MavlinkRecorder


class _Conn:
    """What Vehicle needs of a connection to be fed datagrams by hand."""

    def __init__(self) -> None:
        self.mav = _mav()
        self.message_hooks = []
        self.port = None


@pytest.fixture(scope="module", params=["standard", "flight"])
def captured(request):
    """(datagrams the GCS peer received in a short flight with the recorder's streams, that
    flight's lean parser, whether they were the flight array's)."""
    from gcs_tools.client import launch

    flight = request.param == "flight"
    v = launch(seed=1, speed="max", hold=True)
    grams = []
    try:
        rec = MavlinkRecorder()
        v.add_listener(rec)
        rec.request_streams(v, flight_array=None if flight else False)
        assert bool(rec._covered) == flight  # asked for by itself: quad-sitl's FC has the flight array
        lean = v._parse_datagram
        assert isinstance(lean, LeanParser)
        v.set_datagram_parser(lambda d: (grams.append(bytes(d)), lean(d))[1])
        v.run_until(1.0)
        v.arm_when_ready(sim_timeout_s=10.0, step_s=0.25)
        v.takeoff(5.0)
        v.run_until(5.0)
    finally:
        v.shutdown()
    assert lean.lean > 500 and rec.log.count("/motors/1/rpm") > 100
    return grams, lean, flight


def _fields(m) -> dict:
    out = {f: getattr(m, f) for f in m.get_fieldnames()}
    for k, val in out.items():
        if isinstance(val, tuple):
            out[k] = list(val)
    return out


def _same(a, b) -> None:
    assert a.get_type() == b.get_type()
    assert (a.get_srcSystem(), a.get_srcComponent(), a.get_seq()) == (b.get_srcSystem(), b.get_srcComponent(),
                                                                       b.get_seq())
    assert bytes(a.get_msgbuf()) == bytes(b.get_msgbuf())
    assert _fields(a) == _fields(b), a.get_type()


def _mav():
    mav = mavlink.MAVLink(None, 255, 190)
    mav.robust_parsing = True  # as mavutil's connections parse: a bad frame is BAD_DATA
    return mav


def _both(data: bytes):
    py = _mav().parse_buffer(data) or []
    lean = LeanParser(_mav())(data)
    return py, lean


def test_lean_equals_pymavlink_on_captured_datagrams(captured):
    grams, _, flight = captured
    seen, truncated = set(), set()
    for data in grams:
        py, lean = _both(data)
        assert len(py) == len(lean)
        for a, b in zip(py, lean):
            _same(a, b)
            if isinstance(b, LeanMessage):
                seen.add(b.get_type())
                buf = b.get_msgbuf()
                if buf[1] < type(a).unpacker.size:
                    truncated.add(b.get_type())
    # every recorded type went the lean way (with the flight array, those it replaces come at
    # their default rates, and these five have none; the standard streams have no flight array)
    absent = {"POSITION_TARGET_LOCAL_NED", "NAMED_VALUE_FLOAT", "DEBUG_VECT", "RAW_RPM",
              "HIL_STATE_QUATERNION"} if flight else {"DEBUG_FLOAT_ARRAY"}
    assert seen == set(LEAN_TYPES) - absent
    assert truncated  # some real payloads had their trailing zeros cut
    # the recorder said it reads large datagrams (LINK_DATAGRAM) to quad-sitl's FC: it got some
    assert (max(map(len, grams)) > DATAGRAM_MIN) == flight


def test_lean_pads_truncated_payloads():
    enc = mavlink.MAVLink(None, 7, 42)
    enc.seq = 5  # (pack does not advance it)
    msgs = [mavlink.MAVLink_debug_float_array_message(123, b"PID", 1, [0.5, 0.25] + [0.0] * 56),  # zeros cut
            mavlink.MAVLink_servo_output_raw_message(9, 0, 1500, 1400, 0, 0, 0, 0, 0, 0),  # port (last) 0
            mavlink.MAVLink_attitude_message(0, 0, 0, 0, 0, 0, 0),  # all zero: one byte kept
            mavlink.MAVLink_named_value_float_message(7, b"MIXSAT", 0.0)]
    data = b"".join(bytes(m.pack(enc)) for m in msgs)
    py, lean = _both(data)
    assert [type(m).__name__.startswith("Lean_") for m in lean] == [True] * 4
    for a, b in zip(py, lean):
        assert b.get_msgbuf()[1] < type(a).unpacker.size
        _same(a, b)
    assert (lean[2].get_srcSystem(), lean[2].get_srcComponent(), lean[2].get_seq()) == (7, 42, 5)
    assert lean[0].name == "PID" and lean[0].data[:3] == [0.5, 0.25, 0.0] and len(lean[0].data) == 58
    assert lean[3].name == "MIXSAT" and (lean[1].port, lean[1].servo2_raw) == (0, 1400)


def test_bad_crc_is_what_pymavlink_makes_of_it(captured):
    grams = captured[0]
    data = max(grams, key=len)
    py, _ = _both(data)
    # corrupt the CRC of the first lean-type frame of the datagram
    i = 0
    for m in py:
        if m.get_type() in LEAN_TYPES:
            break
        i += len(m.get_msgbuf())
    ln = len(py[[k for k, m in enumerate(py) if m.get_type() in LEAN_TYPES][0]].get_msgbuf())
    bad = bytearray(data)
    bad[i + ln - 1] ^= 0x5A
    py, lean = _both(bytes(bad))
    assert [m.get_type() for m in lean] == [m.get_type() for m in py]
    assert "BAD_DATA" in [m.get_type() for m in lean]
    for a, b in zip(py, lean):
        if a.get_type() != "BAD_DATA":
            _same(a, b)


def test_signing_key_leaves_everything_to_pymavlink(captured):
    grams = captured[0]
    mav = mavlink.MAVLink(None, 255, 190)
    mav.signing.secret_key = bytes(32)
    mav.signing.allow_unsigned_callback = lambda mav, msg_id: True
    p = LeanParser(mav)
    out = p(grams[-1])
    assert out and not any(isinstance(m, LeanMessage) for m in out) and p.lean == 0


def _replay(grams, lean: bool, flight: bool) -> MavlinkRecorder:
    v = Vehicle(_Conn(), keepalive=False)
    rec = MavlinkRecorder()
    rec._stream_t = {}  # as after request_streams
    if flight:
        rec._covered = FLIGHT_COVERS
    v.add_listener(rec)
    if lean:
        v.set_datagram_parser(LeanParser(v.conn.mav))
    for data in grams:
        msgs = v.conn.mav.parse_buffer(data) if not lean else v._parse_datagram(data)
        for m in msgs:
            v._accept(m)
    return rec, v


def test_flightlog_is_the_same_either_way(captured):
    grams, _, flight = captured
    (ra, va), (rb, vb) = _replay(grams, False, flight), _replay(grams, True, flight)
    la, lb = ra.log, rb.log
    assert dict(la.scalars) == dict(lb.scalars) and dict(la.poses) == dict(lb.poses)
    assert la.events == lb.events and la.dropped == lb.dropped
    assert (ra.received, ra.lost, ra.missing) == (rb.received, rb.lost, rb.missing)
    assert ra.received > 500 and len(la.scalars) >= 40
    # the client's own state is the same too
    for k in ("time_boot_ms", "time_usec", "roll", "pitch", "yaw", "local_position", "battery_voltage",
              "battery_remaining", "altitude", "armed", "custom_mode"):
        assert getattr(va, k) == getattr(vb, k), k


def test_streams_logged_by_the_column_are_the_messages_one_by_one(captured, monkeypatch):
    """The 50 Hz streams are kept as rows and decoded by the column (gcs_tools.recorder_rows):
    each logged value is what the message alone gives with the scalar formulas, to 1e-12, and
    logging in small batches, with the log read between datagrams, gives the same log."""
    import math

    import gcs_tools.recorder as recorder_mod
    from plant.rigid_body import euler_to_quat, quat_to_euler
    from simlink.geo import latlon_to_ned
    from simlink import protocol as P
    from simlink.protocol import FA

    grams, _, flight = captured
    mav = _mav()
    want: dict[str, list] = {}
    origin, q_est, q_t, q_exact = None, (1.0, 0.0, 0.0, 0.0), -1, False

    def put(path, t, v):
        want.setdefault(path, ([], []))
        want[path][0].append(t)
        want[path][1].append(v)

    poses: dict[str, list] = {}
    now = 0.0  # the recorder's time of the untimed messages (RAW_RPM): the last "now" stamp's
    for data in grams:
        for m in mav.parse_buffer(data) or []:
            k = m.get_type()
            if flight and k in FLIGHT_COVERS:
                continue
            stamp = recorder_mod._TIME.get(k)
            if stamp is not None and stamp[2]:
                now = getattr(m, stamp[0]) * stamp[1]
            if k == "HIL_STATE_QUATERNION":
                t = m.time_usec * 1e-6
                if origin is None:
                    origin = (m.lat * 1e-7, m.lon * 1e-7, m.alt / 1000.0)
                x, y = latlon_to_ned(m.lat * 1e-7, m.lon * 1e-7, origin[0], origin[1])
                put("/attitude/roll/true", t, math.degrees(quat_to_euler(*m.attitude_quaternion)[0]))
                put("/altitude/true", t, m.alt / 1000.0 - origin[2])
                poses.setdefault("/world/vehicle", []).append((t, (x, y)))
            elif k == "ATTITUDE_QUATERNION":  # exact: at the same time stamp it is taken before ATTITUDE
                q_est, q_t, q_exact = (m.q1, m.q2, m.q3, m.q4), m.time_boot_ms, True
            elif k == "ATTITUDE":
                if not (q_exact and q_t == m.time_boot_ms):
                    q_est, q_t, q_exact = euler_to_quat(m.roll, m.pitch, m.yaw), m.time_boot_ms, False
                put("/rates/pitch/measured", m.time_boot_ms / 1000.0, math.degrees(m.pitchspeed))
            elif k == "LOCAL_POSITION_NED":
                poses.setdefault("/world/estimate", []).append((m.time_boot_ms / 1000.0, q_est))
            elif k == "ATTITUDE_TARGET":
                put("/attitude/pitch/setpoint", m.time_boot_ms / 1000.0, math.degrees(quat_to_euler(*m.q)[1]))
            elif k == "POSITION_TARGET_LOCAL_NED":
                put("/altitude/setpoint", m.time_boot_ms / 1000.0, -m.z)
            elif k == "SERVO_OUTPUT_RAW":
                put("/motors/2/command", m.time_usec * 1e-6, (m.servo2_raw - 1000) / 1000.0 if m.servo2_raw else 0.0)
            elif k == "NAMED_VALUE_FLOAT" and m.name == "MIXSAT":
                put("/mixer/saturated", m.time_boot_ms / 1000.0, m.value)
            elif k == "DEBUG_VECT" and m.name == "PIDZ":
                put("/pid/climb/i", m.time_usec * 1e-6, m.y)
            elif k == "RAW_RPM" and m.index == 2:
                put("/motors/3/rpm", now, m.frequency)
            elif k == "DEBUG_FLOAT_ARRAY" and m.name == "FLIGHT":
                t, d = m.time_usec * 1e-6, m.data
                if origin is None:  # the FC's home, which the array carries
                    h = d[FA["home_lat_hi"]:]
                    origin = (h[0] + h[1], h[2] + h[3], h[4])
                assert (h[0] + h[1], h[2] + h[3], h[4]) == pytest.approx(P.DEFAULT_HOME, abs=1e-12)
                if not math.isnan(d[FA["x_true"]]):  # the truth, NED from that home
                    put("/attitude/roll/true", t, math.degrees(quat_to_euler(*d[FA["qw_true"]:FA["qw_true"] + 4])[0]))
                    put("/altitude/true", t, -d[FA["z_true"]])
                    poses.setdefault("/world/vehicle", []).append((t, (d[FA["x_true"]], d[FA["y_true"]])))
                put("/rates/pitch/measured", t, math.degrees(d[FA["q"]]))
                put("/attitude/pitch/setpoint", t, math.degrees(quat_to_euler(*d[FA["qw_sp"]:FA["qw_sp"] + 4])[1]))
                put("/altitude/setpoint", t, -d[FA["z_sp"]])
                put("/motors/2/command", t, d[FA["cmd2"]])
                put("/mixer/saturated", t, d[FA["mixsat"]])
                put("/pid/climb/i", t, d[FA["pid_climb_i"]])
                if not math.isnan(d[FA["rpm3"]]):
                    put("/motors/3/rpm", t, d[FA["rpm3"]])
                poses.setdefault("/world/estimate", []).append(
                    (t, euler_to_quat(d[FA["roll"]], d[FA["pitch"]], d[FA["yaw"]])))
    rec, _ = _replay(grams, True, flight)
    log = rec.log
    for path, (ts, vs) in want.items():
        got_t, got_v = log.scalars[path]
        assert len(got_t) == len(ts) > 50, path
        assert got_t == pytest.approx(ts, abs=1e-12) and got_v == pytest.approx(vs, abs=1e-12), path
    gt, gp, _ = log.poses["/world/vehicle"]
    assert gt == [t for t, _ in poses["/world/vehicle"]]
    np.testing.assert_allclose(np.array(gp)[:, :2], [xy for _, xy in poses["/world/vehicle"]], rtol=0, atol=1e-12)
    et, _, eq = log.poses["/world/estimate"]
    assert et == [t for t, _ in poses["/world/estimate"]]
    np.testing.assert_allclose(np.array(eq)[:, [3, 0, 1, 2]], [q for _, q in poses["/world/estimate"]],
                               rtol=0, atol=1e-12)
    # small batches, the log read after every datagram: the same log
    monkeypatch.setattr(recorder_mod, "SYNC_ROWS", 5)
    v = Vehicle(_Conn(), keepalive=False)
    small = MavlinkRecorder()
    small._stream_t = {}
    small._covered = rec._covered
    v.add_listener(small)
    v.set_datagram_parser(LeanParser(v.conn.mav))
    for data in grams:
        for m in v._parse_datagram(data):
            v._accept(m)
        small.log.pending
    assert dict(small.log.scalars) == dict(log.scalars) and dict(small.log.poses) == dict(log.poses)
    assert small.log.events == log.events and (small.lost, small.missing) == (rec.lost, rec.missing)


def test_the_cross_track_starts_with_the_plan(captured):
    """Truth kept back before ``set_plan`` is logged without a cross-track error; every truth
    sample after it has one."""
    import math

    from gcs_tools.plan_files import PlanItem
    from simlink.protocol import FA_TRUE_POS

    grams = captured[0]
    v = Vehicle(_Conn(), keepalive=False)
    rec = MavlinkRecorder()
    v.add_listener(rec)
    v.set_datagram_parser(LeanParser(v.conn.mav))
    half = len(grams) // 2
    mav = _mav()  # the truth samples before the plan, counted without reading the log (which syncs)
    before = sum(m.get_type() == "HIL_STATE_QUATERNION" or (  # (in the flight array: the rows with a truth)
        m.get_type() == "DEBUG_FLOAT_ARRAY" and not math.isnan(m.data[FA_TRUE_POS]))
        for d in grams[:half] for m in mav.parse_buffer(d) or [])
    for k, data in enumerate(grams):
        if k == half:
            lat, lon = round(47.3977 * 1e7), round(8.5456 * 1e7)
            rec.set_plan([PlanItem(i, 3, 16, 0, 1, 0, 0, 0, 0, lat + 1000 * i, lon, 10.0) for i in range(3)])
        for m in v._parse_datagram(data):
            v._accept(m)
    after = rec.log.count("/world/vehicle") - before
    assert after > 100 and rec.log.count("/navigation/cross_track") == after
