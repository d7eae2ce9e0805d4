"""Failsafes end to end over MAVLink: OFFBOARD setpoints lost, battery LOW/CRITICAL/EMERGENCY,
motor and sensor faults from the command line."""
import math

from gcs_tools.client import launch


def _hover(v, alt):
    v.run_until(10.0)
    v.arm_when_ready()
    v.takeoff(alt)
    v.wait_altitude(alt, 0.3, sim_timeout_s=30.0)


def test_offboard_setpoints_stop_hold_then_land():
    v = launch(seed=2, extra_args=["--com-of-loss-t", "0.6"])
    try:
        _hover(v, 10.0)
        v.send_rates_dps(0, 0, 0)
        v.set_mode("OFFBOARD")
        v.run_for(2.0)
        assert v.mode_name == "OFFBOARD"
        v.clear_setpoints()  # the script stops streaming: the FC times it out on the wall clock
        v.wait_until(lambda v: v.mode_name == "AUTO.LOITER", sim_timeout_s=120.0, what="hold")
        t_hold = v.sim_time_s
        assert any("Offboard setpoints lost" in t for t in v.texts())
        v.wait_until(lambda v: v.mode_name == "AUTO.LAND", sim_timeout_s=30.0, what="land")
        assert v.sim_time_s - t_hold >= 4.5  # held COM_OBL_HOLD (5 s) first
        v.wait_disarmed(sim_timeout_s=60.0)
        assert v.altitude < 0.3
    finally:
        v.shutdown()


def test_battery_levels_over_mavlink(tmp_path):
    af = tmp_path / "small.toml"
    af.write_text("[battery]\ncapacity_ah = 0.25\n")
    v = launch(seed=3, airframe=str(af), params={"BAT_CAPACITY": 250.0, "COM_LOW_BAT_ACT": 2})  # CRITICAL → land
    states = []
    try:
        v.set_message_interval("BATTERY_STATUS", 2)
        v.add_listener(lambda m: states.append((v.sim_time_s, m.charge_state, m.battery_remaining))
                       if m.get_type() == "BATTERY_STATUS" else None)
        _hover(v, 5.0)
        v.wait_until(lambda v: not v.armed, sim_timeout_s=400.0, wall_timeout_s=300.0, step_s=2.0,
                     what="battery failsafe landing")
        seen = [s for _, s, _ in states]
        first = {c: next(t for t, s, _ in states if s == c) for c in (1, 2, 3, 4) if c in seen}
        # MAV_BATTERY_CHARGE_STATE OK, LOW, CRITICAL, EMERGENCY (reached while it lands)
        assert set(first) == {1, 2, 3, 4}, seen[-5:]
        assert first[1] < first[2] < first[3] < first[4]
        texts = " | ".join(v.texts())
        assert "Low battery" in texts and "Critical battery" in texts and "AUTO.LAND" in texts
        assert "Emergency battery" in texts
        assert v.altitude < 0.3
    finally:
        v.shutdown()


def test_motor_fault_from_the_command_line():
    v = launch(seed=4, extra_args=["--fault", "motor3=0.4@25"])
    try:
        _hover(v, 15.0)
        v.run_until(24.0)
        v.set_message_interval("HIL_STATE_QUATERNION", 20)
        alts = []
        v.add_listener(lambda m: alts.append(m.alt / 1000.0 - 488.0) if m.get_type() == "HIL_STATE_QUATERNION" else None)
        v.run_until(35.0)
        assert alts and min(alts) > 13.5 and abs(alts[-1] - 15.0) < 0.6
        assert v.armed and all(math.isfinite(x) for x in (v.roll, v.pitch, v.yaw))
    finally:
        v.shutdown()


def test_realtime_with_loss_delay_and_reordering_holds_10m():
    """Real time (both sides on the wall clock) with 5 % of the sensor frames lost, 20 ms of
    delay and some reordering: the takeoff and hold still work, within 0.5 m."""
    v = launch(seed=6, hold=False, extra_args=["--realtime", "--link-loss", "0.05", "--link-delay", "20",
                                               "--link-reorder"])
    try:
        v.wait_until(lambda v: v.prearm_ok, sim_timeout_s=30.0, wall_timeout_s=60.0, what="pre-arm ready")
        v.arm()
        v.takeoff(10.0)
        v.wait_until(lambda v: v.mode_name == "AUTO.LOITER", sim_timeout_s=30.0, wall_timeout_s=60.0)
        alts = []
        t_end = v.sim_time_s + 6.0
        v.add_listener(lambda m: alts.append(m.relative_alt / 1000.0) if m.get_type() == "GLOBAL_POSITION_INT" else None)
        v.wait_until(lambda v: v.sim_time_s >= t_end, sim_timeout_s=20.0, wall_timeout_s=60.0)
        assert len(alts) > 20 and all(abs(a - 10.0) <= 0.5 for a in alts), (min(alts), max(alts))
    finally:
        v.shutdown()


def test_faults_from_the_client_library():
    v = launch(seed=9)
    try:
        _hover(v, 12.0)
        v.wait_mode("AUTO.LOITER", sim_timeout_s=10.0)
        v.inject_fault("motor1=0.6")
        v.run_for(5.0)
        assert v.armed and abs(v.altitude - 12.0) < 1.0
        since = len(v.statustexts)
        v.inject_fault(f"gps_lost@{v.clock_time_s + 1.0:.3f}")
        v.run_for(4.0)
        assert any("GPS lost" in t for t in v.texts(since)), v.texts(since)
        assert abs(v.altitude - 12.0) < 1.0 and v.armed
        v.inject_fault("clear")
        v.run_for(3.0)
        v.inject_fault("baro_frozen")
        v.wait_until(lambda v: v.mode_name == "AUTO.LAND", sim_timeout_s=5.0)
        assert any("Baro output frozen" in t for t in v.texts(since))
        from gcs_tools.client import CommandDenied
        import pytest
        with pytest.raises(CommandDenied):
            v.command_long(31011, 0, 1.5, 2, float("nan"), what="bad fault")
        v.wait_disarmed(sim_timeout_s=60.0)
    finally:
        v.shutdown()
