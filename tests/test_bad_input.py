"""Bad input end to end: valid MAVLink messages carrying NaN, inf or out-of-range fields are
refused (COMMAND_ACK DENIED, or a STATUSTEXT where MAVLink has no ack), counted, and never
reach the firmware's state; the vehicle keeps flying."""
import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs_tools.client import CommandDenied, launch

NAN = float("nan")


@pytest.fixture(scope="module")
def hovering():
    v = launch(seed=11)
    try:
        v.run_until(10.0)
        v.arm_when_ready()
        v.takeoff(15.0)
        v.wait_altitude(15.0, 0.3, sim_timeout_s=30.0)
        v.send_rates_dps(0, 0, 0)
        v.set_mode("OFFBOARD")
        v.run_for(1.0)
        yield v
    finally:
        v.shutdown()


def _refused(v):
    v.request_message("SYS_STATUS")
    return v.messages["SYS_STATUS"].errors_count1


def _finite_flight(v):
    m = v.messages["ATTITUDE"]
    vals = (m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed)
    return all(math.isfinite(x) for x in vals) and abs(v.altitude - 15.0) < 0.5


@pytest.mark.parametrize("q,thrust,mask,what", [
    ([NAN, 0, 0, 0], 0.5, 7, "NaN quaternion"),
    ([0.5, 0.5, 0.0, 0.0], 0.5, 7, "non-unit quaternion"),
    ([1, 0, 0, 0], 5.0, 7, "thrust 5"),
    ([1, 0, 0, 0], float("inf"), 128, "inf thrust"),
])
def test_bad_attitude_target_refused_counted_and_said(hovering, q, thrust, mask, what):
    v = hovering
    before = _refused(v)
    since = len(v.statustexts)
    ts, tc = v.target_system, v.target_component
    for _ in range(5):
        v._send(mavlink.MAVLink_set_attitude_target_message(0, ts, tc, mask, q, 0.0, 0.0, 0.0, thrust))
    v.run_for(1.2)  # the streamed good setpoint keeps being re-sent by the client
    assert _refused(v) >= before + 5, what
    assert any("SET_ATTITUDE_TARGET rejected" in t for t in v.texts(since)), what
    assert v.mode_name == "OFFBOARD" and _finite_flight(v)


def test_nan_rates_refused(hovering):
    v = hovering
    before = _refused(v)
    ts, tc = v.target_system, v.target_component
    v._send(mavlink.MAVLink_set_attitude_target_message(0, ts, tc, 128 | 64, [1, 0, 0, 0], NAN, 0.0, 0.0, 0.0))
    v.run_for(0.5)
    assert _refused(v) == before + 1 and _finite_flight(v)


def test_manual_control_out_of_range_refused(hovering):
    v = hovering
    before = _refused(v)
    since = len(v.statustexts)
    v._send(mavlink.MAVLink_manual_control_message(v.target_system, 5000, 0, 500, 0, 0))
    v._send(mavlink.MAVLink_manual_control_message(v.target_system, 0, 0, -3, 0, 0))
    v.run_for(1.0)
    assert _refused(v) == before + 2
    assert any("MANUAL_CONTROL rejected" in t for t in v.texts(since))
    assert _finite_flight(v)


def test_position_target_nan_and_wrong_frame_refused(hovering):
    v = hovering
    before = _refused(v)
    ts, tc = v.target_system, v.target_component
    mask = 0b110111111011  # z only
    v._send(mavlink.MAVLink_set_position_target_local_ned_message(0, ts, tc, mavlink.MAV_FRAME_LOCAL_NED, mask,
                                                                   0, 0, NAN, 0, 0, 0, 0, 0, 0, 0, 0))
    v._send(mavlink.MAVLink_set_position_target_local_ned_message(0, ts, tc, mavlink.MAV_FRAME_BODY_NED, mask,
                                                                   0, 0, -30, 0, 0, 0, 0, 0, 0, 0, 0))
    v.run_for(1.0)
    assert _refused(v) == before + 2 and _finite_flight(v)


@pytest.mark.parametrize("alt", [-5.0, 10000.0, float("inf")])
def test_takeoff_to_absurd_altitude_denied_and_counted(hovering, alt):
    v = hovering
    before = _refused(v)
    with pytest.raises(CommandDenied) as e:
        v.command_long(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt, what="takeoff")
    assert "Takeoff denied" in str(e.value)
    assert _refused(v) == before + 1
    assert _finite_flight(v)


@pytest.mark.parametrize("command,params,said", [
    (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (mavlink.MAVLINK_MSG_ID_ATTITUDE, -7), "bad interval"),
    (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (mavlink.MAVLINK_MSG_ID_ATTITUDE, NAN), "bad interval"),
    (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (9999, 100_000), "not streamable"),
    (mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, (9999,), "not streamable"),
    (mavlink.MAV_CMD_REQUEST_MESSAGE, (NAN,), "not available"),
    (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0.5,), "param1 must be 0 or 1"),
    (mavlink.MAV_CMD_DO_SET_MODE, (NAN, 6, 0), "non-finite"),
    (31010, (7,), "Sim clock"),   # SIM_CLOCK
    (31011, (0, 1.5, 2), "Sim fault"),   # SIM_FAULT: motor efficiency above 1
])
def test_command_with_bad_values_denied_said_and_counted(hovering, command, params, said):
    v = hovering
    before = _refused(v)
    since = len(v.statustexts)
    with pytest.raises(CommandDenied):
        v.command_long(command, *params, what="bad values")
    v.run_for(0.1)
    assert _refused(v) == before + 1
    assert any(said in t for t in v.texts(since)), v.texts(since)
    assert v.mode_name == "OFFBOARD" and _finite_flight(v)


def test_param_set_nan_keeps_old_value_and_is_counted(hovering):
    v = hovering
    old = v.get_param("ALT_P")
    before = _refused(v)
    from gcs_tools.client import ParamRejected
    with pytest.raises(ParamRejected):
        v.set_param("ALT_P", NAN)
    assert v.get_param("ALT_P") == pytest.approx(old)
    assert _refused(v) == before + 1
