"""The FC's flight array (``simlink.protocol.FLIGHT_ARRAY_FIELDS``): one DEBUG_FLOAT_ARRAY with
what nine standard messages carry (ATTITUDE, LOCAL_POSITION_NED, ATTITUDE_TARGET,
POSITION_TARGET_LOCAL_NED, SERVO_OUTPUT_RAW, NAMED_VALUE_FLOAT MIXSAT, the DEBUG_VECT PID terms,
the RAW_RPMs and the plant's truth, HIL_STATE_QUATERNION) and the FC's home, from the firmware's
state after real ticks of a hovering vehicle, and the recorder logs it as it logs those."""
import math

import numpy as np
import pytest

from fc_firmware.mavlink.services import Services
from gcs_tools.inproc import InProcessSim
from simlink import mavlink as M
from simlink import protocol as P
from simlink.codec import RawFrame, f32
from simlink.geo import latlon_to_ned

HOME = P.DEFAULT_HOME  # the plant's, and its FC's
_TX, _RX = M.MAVLink(None, 1, 51), M.MAVLink(None, 0, 0)


def hovering(seed: int = 4, ticks: int = 2500):
    """A vehicle hovering at 5 m for ``ticks`` ticks in process, with its Services ticked along
    (no links) and given the plant's truth (decoded) as the FC's shell gives it."""
    s = InProcessSim(seed=seed)
    s.takeoff(5.0)
    svc = Services(s.fw, [], 1, HOME)
    for _ in range(ticks):
        step(s, svc)
    return s, svc


def step(s, svc) -> None:
    """One tick, and the truth of its time (as it travels, float32) to the services."""
    truth = s.plant.hil_state_quaternion().pack(_TX)
    s.step()
    for m in s.plant.rpm_messages() if s.plant.esc_due else ():
        svc.rpm[m.index] = m
    svc.truth = _RX.decode(bytearray(truth))
    svc.on_tick(s.fw.time_us)


def _truth_ned(m) -> list:
    """HIL_STATE_QUATERNION → [x, y, z m NED from HOME, qw, qx, qy, qz]."""
    x, y = latlon_to_ned(m.lat * 1e-7, m.lon * 1e-7, HOME[0], HOME[1])
    return [x, y, -(m.alt / 1000.0 - HOME[2]), *m.attitude_quaternion]


def _standard(svc) -> dict:
    """The standard messages of the same state, by type (DEBUG_VECT and RAW_RPM: lists)."""
    out = {}
    for name in ("ATTITUDE", "LOCAL_POSITION_NED", "ATTITUDE_TARGET", "POSITION_TARGET_LOCAL_NED",
                 "SERVO_OUTPUT_RAW", "NAMED_VALUE_FLOAT", "DEBUG_VECT", "RAW_RPM"):
        out[name] = svc.build(getattr(M, "MAVLINK_MSG_ID_" + name))
    return out


def test_the_flight_array_carries_what_the_standard_messages_carry():
    s, svc = hovering()
    fa = svc.build(M.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY)
    assert fa.name == P.FLIGHT_ARRAY_NAME.decode() and fa.array_id == P.FLIGHT_ARRAY_ID
    assert fa.time_usec == s.fw.time_us and len(fa.data) == 58 == len(P.FLIGHT_ARRAY_FIELDS)
    d = {name: fa.data[i] for name, i in P.FA.items()}
    std = _standard(svc)
    att, pos, tgt, ptg = std["ATTITUDE"], std["LOCAL_POSITION_NED"], std["ATTITUDE_TARGET"], std["POSITION_TARGET_LOCAL_NED"]
    assert [d[k] for k in ("roll", "pitch", "yaw", "p", "q", "r")] == [
        att.roll, att.pitch, att.yaw, att.rollspeed, att.pitchspeed, att.yawspeed]
    assert [d[k] for k in ("x", "y", "z", "vx", "vy", "vz")] == [pos.x, pos.y, pos.z, pos.vx, pos.vy, pos.vz]
    assert [d[k] for k in ("qw_sp", "qx_sp", "qy_sp", "qz_sp")] == list(tgt.q)
    assert [d[k] for k in ("p_sp", "q_sp", "r_sp", "thrust")] == [
        tgt.body_roll_rate, tgt.body_pitch_rate, tgt.body_yaw_rate, tgt.thrust]
    assert [d[k] for k in ("x_sp", "y_sp", "z_sp", "vz_sp", "yaw_sp")] == [ptg.x, ptg.y, ptg.z, ptg.vz, ptg.yaw]
    servo = std["SERVO_OUTPUT_RAW"]
    for i in range(4):  # PWM is the command rounded to 1 µs
        assert getattr(servo, f"servo{i + 1}_raw") == round(1000 + 1000 * d[f"cmd{i + 1}"])
    assert d["mixsat"] == std["NAMED_VALUE_FLOAT"].value
    assert [d[f"pid_{loop}_{k}"] for loop in ("roll", "pitch", "yaw", "climb") for k in "pid"] == [
        c for v in std["DEBUG_VECT"] for c in (v.x, v.y, v.z)]
    assert [d[f"rpm{i + 1}"] for i in range(4)] == [m.frequency for m in std["RAW_RPM"]]
    truth = [d[k] for k in ("x_true", "y_true", "z_true", "qw_true", "qx_true", "qy_true", "qz_true")]
    assert truth == _truth_ned(svc.truth) and truth[2] == pytest.approx(-5.0, abs=0.3)
    home = [d[k] for k in ("home_lat_hi", "home_lat_lo", "home_lon_hi", "home_lon_lo", "home_alt")]
    assert all(f32(v) == v for v in home[:4]) and abs(home[1]) < 1e-5 and home[4] == HOME[2]
    assert abs(home[0] + home[1] - HOME[0]) < 1e-12 and abs(home[2] + home[3] - HOME[1]) < 1e-12
    # a hovering vehicle: integrators wound, motors turning at about the hover speed, the setpoint 5 m up
    assert any(abs(d[f"pid_{loop}_i"]) > 1e-4 for loop in ("roll", "pitch", "yaw", "climb"))
    assert all(4000 < d[f"rpm{i + 1}"] < 8000 for i in range(4)) and d["z_sp"] == pytest.approx(-5.0, abs=0.01)
    # it travels: packed and parsed back, the same values as float32
    back = M.MAVLink(None, 0, 0).decode(bytearray(fa.pack(M.MAVLink(None, 1, 1))))
    assert back.data == [f32(x) for x in fa.data]


def test_a_motor_speed_not_known_yet_is_nan():
    s, svc = hovering(ticks=200)
    assert all(m is not None for m in svc.rpm)
    svc.rpm[2] = None
    d = svc.build(M.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY).data
    assert math.isnan(d[P.FA["rpm3"]]) and not any(math.isnan(x) for i, x in enumerate(d) if i != P.FA["rpm3"])


def test_it_is_a_stream_a_client_may_ask_for():
    from fc_firmware.mavlink.link import DEFAULT_RATES
    assert DEFAULT_RATES[M.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY] == 0.0


def test_the_recorder_logs_the_flight_array_as_the_standard_messages():
    """The eight standard messages or the flight array, at 50 ticks: the same entities with the
    same values in the recording (as float32 on the wire; motor commands to PWM's 1 µs; the pose
    of the estimate from the same attitude)."""
    from gcs_tools.recorder import MavlinkRecorder

    s, svc = hovering(ticks=1500)
    mav, rx = M.MAVLink(None, 1, 1), M.MAVLink(None, 0, 0)
    a, b = MavlinkRecorder(), MavlinkRecorder()
    a._set_origin(*HOME)  # the standard path's truth from the home too (else from its first sample)
    for _ in range(50):
        for _ in range(10):
            step(s, svc)
        for m in [*_standard(svc).values(), svc.truth]:
            for one in (m if isinstance(m, list) else (m,)):
                a(rx.decode(bytearray(one.pack(mav))))
        b(rx.decode(bytearray(svc.build(M.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY).pack(mav))))
    la, lb = a.log, b.log
    a.sync(), b.sync()
    assert b._covered and not a._covered  # the flight array, seen, replaces the standard messages
    assert b.origin == pytest.approx(HOME, abs=1e-12)  # from the array's home
    assert set(la.scalars) == set(lb.scalars) and len(la.scalars) == 43
    for path, (ta, va) in la.scalars.items():
        tb, vb = lb.scalars[path]
        assert len(ta) == len(tb) == 50, path
        np.testing.assert_allclose(tb, ta, rtol=0, atol=1e-9, err_msg=path)
        # PWM's 1 µs; the true altitude through float32 (~5 m: 5e-7 m)
        tol = 5e-4 if "/command" in path else 1e-6 if path == "/altitude/true" else 1e-9
        np.testing.assert_allclose(vb, va, rtol=0, atol=tol, err_msg=path)
    for path in ("/world/estimate", "/world/setpoint", "/world/vehicle"):
        (ta, pa, qa), (tb, pb, qb) = la.poses[path], lb.poses[path]
        np.testing.assert_allclose(tb, ta, rtol=0, atol=1e-9)
        np.testing.assert_allclose(pb, pa, rtol=0, atol=1e-6 if path == "/world/vehicle" else 1e-9)
        np.testing.assert_allclose(qb, qa, rtol=0, atol=1e-6)  # ATTITUDE's Euler angles → quaternion either way
    assert lb.scalars["/motors/1/rpm"][1][-1] == f32(svc.rpm[0].frequency)


def test_the_streamed_frame_is_what_pymavlink_packs_of_the_same_values():
    s, svc = hovering(ticks=500)
    ours, theirs = M.MAVLink(None, 1, 1), M.MAVLink(None, 1, 1)
    for k in range(40):  # tick by tick: the state moves; each frame takes the next sequence number
        step(s, svc)
        msg = svc.build(M.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY)
        theirs.seq = k  # (pymavlink's pack leaves it to send to advance)
        got = svc.flight_array.frame(svc.t_us, svc.rpm, svc.truth_ned(), ours)
        assert got == bytes(msg.pack(theirs)) and ours.seq == k + 1
    svc.rpm[0] = None  # not known yet: NaN
    s.fw.sp.x = 1e39  # beyond float32 (struct's packing raises OverflowError): inf
    back = M.MAVLink(None, 0, 0).decode(bytearray(svc.flight_array.frame(svc.t_us, svc.rpm, None, ours)))
    assert back.data[P.FA["x_sp"]] == math.inf and math.isnan(back.data[P.FA["rpm1"]])
    assert back.data[P.FA["y_sp"]] == f32(s.fw.sp.y) and back.time_usec == svc.t_us
    assert all(math.isnan(back.data[P.FA_TRUE_POS + i]) for i in range(7))  # no truth: NaN


def test_the_truth_undecoded_gives_the_same_values_and_a_bad_one_none():
    """The usual frame leaves the truth undecoded (its bytes): the array takes it from them as
    from the decoded message; a frame with a bad CRC, cut short or signed gives no truth (NaN),
    as does no truth at all."""
    s, svc = hovering(ticks=300)
    m = svc.truth
    want = svc.truth_ned()
    assert list(want) == _truth_ned(m)
    frame = bytes(m.pack(M.MAVLink(None, 1, 51)))
    svc.truth, svc.truth_raw = None, RawFrame(M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, frame, None)
    assert svc.truth_ned() == want
    d = svc.build(M.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY).data
    assert d[P.FA_TRUE_POS:P.FA_TRUE_POS + 7] == list(want)
    bad = bytearray(frame)
    bad[-1] ^= 0x5A
    signed = bytearray(frame)
    signed[2] |= 1
    for raw in (bytes(bad), frame[:-3], bytes(signed), frame[:11]):
        svc.truth_raw = RawFrame(M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, raw, None)
        assert svc.truth_ned() is None
        d = svc.build(M.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY).data
        assert all(math.isnan(x) for x in d[P.FA_TRUE_POS:P.FA_TRUE_POS + 7])
    svc.truth_raw = None
    assert svc.truth_ned() is None
