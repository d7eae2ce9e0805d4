"""The FC's one-message forms of per-loop and per-motor telemetry: the DEBUG_FLOAT_ARRAY stream
carries the four loops' PID terms that four DEBUG_VECTs carry, and the four motors' RAW_RPMs, in
one message each, from the firmware's state after real ticks of a hovering vehicle."""
from fc_firmware.mavlink.services import Services
from simlink.protocol import PID_ARRAY_ID, PID_ARRAY_NAME, PID_VECT_NAMES, RPM_ARRAY_ID, RPM_ARRAY_NAME
from gcs_tools.inproc import InProcessSim
from simlink import mavlink as M
from simlink.codec import f32


def hovering(seed: int = 4):
    """A vehicle hovering at 5 m for 2500 ticks in process, with its Services ticked along (no links)."""
    s = InProcessSim(seed=seed)
    s.takeoff(5.0)
    svc = Services(s.fw, [], 1, (47.0, 8.0, 488.0))
    for _ in range(2500):
        s.step()
        for m in s.plant.rpm_messages() if s.plant.esc_due else ():
            svc.rpm[m.index] = m
        svc.on_tick(s.fw.time_us)
    return s, svc


def test_debug_float_arrays_carry_the_debug_vects_and_the_raw_rpms():
    s, svc = hovering()
    vects = svc.build(M.MAVLINK_MSG_ID_DEBUG_VECT)
    pid, rpm = svc.build(M.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY)
    assert [v.name for v in vects] == [n.decode() for n in PID_VECT_NAMES]
    assert pid.name == PID_ARRAY_NAME.decode() and pid.array_id == PID_ARRAY_ID and len(pid.data) == 58
    flat = [c for v in vects for c in (v.x, v.y, v.z)]
    assert pid.data[:12] == flat and not any(pid.data[12:])
    assert any(abs(x) > 1e-4 for x in flat)  # a hovering vehicle's integrators are not zero
    raw = [m.frequency for m in svc.build(M.MAVLINK_MSG_ID_RAW_RPM)]
    assert rpm.name == RPM_ARRAY_NAME.decode() and rpm.array_id == RPM_ARRAY_ID
    assert rpm.data[:4] == raw and all(4000 < r < 8000 for r in raw) and not any(rpm.data[4:])
    assert pid.time_usec == rpm.time_usec == s.fw.time_us
    # they travel: packed and parsed back, the same values (float32)
    mav, rx = M.MAVLink(None, 1, 1), M.MAVLink(None, 0, 0)
    back = rx.decode(bytearray(pid.pack(mav)))
    assert [round(x, 5) for x in back.data[:12]] == [round(x, 5) for x in flat]
    assert rx.decode(bytearray(rpm.pack(mav))).data[:4] == [f32(r) for r in raw]


def test_it_is_a_stream_a_client_may_ask_for():
    from fc_firmware.mavlink.link import DEFAULT_RATES
    assert DEFAULT_RATES[M.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY] == 0.0


def test_the_recorder_logs_both_forms_the_same():
    """Four DEBUG_VECTs and four RAW_RPMs, or one DEBUG_FLOAT_ARRAY each: the same /pid and
    /motors/N/rpm values in the recording (as float32 on the wire)."""
    from gcs_tools.recorder import MavlinkRecorder

    s, svc = hovering()
    mav, rx = M.MAVLink(None, 1, 1), M.MAVLink(None, 0, 0)
    a, b = MavlinkRecorder(), MavlinkRecorder()
    for m in svc.build(M.MAVLINK_MSG_ID_DEBUG_VECT) + svc.build(M.MAVLINK_MSG_ID_RAW_RPM):
        a(rx.decode(bytearray(m.pack(mav))))
    for m in svc.build(M.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY):
        b(rx.decode(bytearray(m.pack(mav))))
    paths = [f"/pid/{axis}/{k}" for axis in ("roll", "pitch", "yaw", "climb") for k in "pid"]
    paths += [f"/motors/{i}/rpm" for i in range(1, 5)]
    got_a, got_b = [a.log.scalars[p][1] for p in paths], [b.log.scalars[p][1] for p in paths]
    assert got_a == got_b and all(len(v) == 1 for v in got_a)
    assert got_a[-1][0] == f32(svc.rpm[3].frequency) and any(abs(v[0]) > 1e-4 for v in got_a[:12])
