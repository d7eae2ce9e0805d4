"""Fault specs and their effect on the plant core."""
import math

import pytest

from plant.faults import FaultError, parse_fault
from plant.sim import Plant


def test_parse_specs():
    f = parse_fault("motor2=0.5@30")
    assert (f.kind, f.motor, f.value, f.t_s) == ("motor", 2, 0.5, 30.0)
    assert parse_fault("gyro_stuck@1.5").kind == "gyro_stuck"


@pytest.mark.parametrize("bad", ["motor5=0.5@1", "motor2=1.5@1", "motor2@1", "gyro@1", "gps_lost", "gps_lost@x",
                                 "motor2=nan@1", "baro_frozen@-1"])
def test_bad_specs_are_clear_errors(bad):
    with pytest.raises(FaultError):
        parse_fault(bad)


def test_motor_fault_applies_at_its_time_and_yaws_the_vehicle():
    pl = Plant(noise=False, ideal_voltage=11.4)
    pl.place(z=-50.0, rpm=5547)
    pl.set_commands([0.359] * 4)
    pl.schedule_fault(parse_fault("motor2=0.5@0.5"))
    for _ in range(400):
        pl.advance(0.001)
    assert pl.efficiency.tolist() == [1.0, 1.0, 1.0, 1.0]
    for _ in range(200):
        pl.advance(0.001)
    assert pl.efficiency[1] == 0.5
    # weaker motor 2 (front-right, CCW): roll right (+), pitch down (−), yaw left (−)
    p, q, r = pl.state[10:13]
    assert p > 0 and q < 0 and r < 0 and all(math.isfinite(v) for v in pl.state)


@pytest.mark.parametrize("motor,eff", [(1, 0.5), (2, 0.5), (3, 0.8), (4, 0.0)])
def test_motor_fault_scales_that_motors_thrust_and_torque_by_e(motor, eff):
    """Equal commands give equal rotor speeds (the fault does not touch the speed): the faulted
    motor's thrust and torque are E times the others', the others' unchanged."""
    pl = Plant(noise=False, ideal_voltage=11.4)
    pl.place(z=-50.0, rpm=5547)
    pl.set_commands([0.359] * 4)
    pl.schedule_fault(parse_fault(f"motor{motor}={eff}@0.2"))
    for _ in range(200):
        pl.advance(0.001)
    assert pl.thrust_n.tolist() == [pl.thrust_n[0]] * 4 and pl.thrust_n[0] > 1.0  # before: all equal
    for _ in range(50):
        pl.advance(0.001)
        i = motor - 1
        ref = (i + 1) % 4  # an unfaulted motor at the same speed
        assert pl.rpm.tolist() == [pl.rpm[0]] * 4
        assert pl.thrust_n[i] == pytest.approx(eff * pl.thrust_n[ref], rel=1e-12, abs=1e-12)
        assert pl.torque_nm[i] == pytest.approx(eff * pl.torque_nm[ref], rel=1e-12, abs=1e-12)
        others = [pl.thrust_n[j] for j in range(4) if j != i]
        assert others == [others[0]] * 3
    assert pl.efficiency[motor - 1] == eff


def _tumbling_plant():
    """A plant at 50 m with unequal commands: it rolls, pitches, yaws and loses height."""
    pl = Plant(seed=1)
    pl.place(z=-50.0, rpm=5000)
    pl.set_commands([0.45, 0.25, 0.30, 0.20])
    return pl


def test_gyro_stuck_output_is_constant_while_the_vehicle_rotates():
    pl = _tumbling_plant()
    pl.schedule_fault(parse_fault("gyro_stuck@0.1"))
    before = []
    for _ in range(50):  # 0.1 s at 500 Hz: a real gyro (noise) never repeats a sample
        pl.advance(0.002)
        before.append(pl.hil_sensor_fields()[4:7])
    assert len(set(before)) == len(before)
    stuck = pl.hil_sensor_fields()[4:7]
    w0 = pl.state[10:13].copy()
    for _ in range(250):
        pl.advance(0.002)
        f = pl.hil_sensor_fields()
        assert f[4:7] == stuck  # HIL_SENSOR xgyro, ygyro, zgyro as sent
        assert pl.hil_sensor().xgyro == stuck[0]
    assert max(abs(a - b) for a, b in zip(pl.state[10:13], w0)) > 0.5  # it did rotate (rad/s)
    pl.schedule_fault(parse_fault(f"clear@{pl.time_us * 1e-6}"))
    pl.advance(0.002)
    assert pl.hil_sensor_fields()[4:7] != stuck


def test_baro_frozen_output_is_constant_while_the_altitude_changes():
    pl = _tumbling_plant()
    pl.schedule_fault(parse_fault("baro_frozen@0.2"))
    before = set()
    for _ in range(100):  # baro at 50 Hz: 10 samples before the fault, each different
        pl.advance(0.002)
        before.add(pl.hil_sensor_fields()[10:14])
    assert len(before) >= 10
    frozen = pl.hil_sensor_fields()[10:14]  # abs_pressure, diff_pressure, pressure_alt, temperature
    z0 = pl.altitude_m
    for _ in range(500):
        pl.advance(0.002)
        f = pl.hil_sensor_fields()
        assert f[10:14] == frozen
        assert pl.hil_sensor().abs_pressure == frozen[0]
    assert abs(pl.altitude_m - z0) > 1.0  # it did change height (m)
    pl.schedule_fault(parse_fault(f"clear@{pl.time_us * 1e-6}"))
    for _ in range(20):
        pl.advance(0.002)
    assert pl.hil_sensor_fields()[10:14] != frozen


def _gps_messages(msgs):
    return [m for m in msgs if m.get_type() == "HIL_GPS"]


def test_gps_lost_sends_no_more_gps_messages():
    pl = Plant(seed=1)
    pl.schedule_fault(parse_fault("gps_lost@1.0"))
    per_phase = []
    for t_end in (1.0, 3.0):
        n = 0
        while pl.time_us < t_end * 1e6:
            pl.advance(0.002)
            n += len(_gps_messages(pl.sensor_messages()))
            assert not (pl.faults.gps_lost and pl.gps_due)
        per_phase.append(n)
    assert per_phase[0] == 10  # 10 Hz for the first second
    assert per_phase[1] == 0  # none in the 2 s after the fault: no position, no fix
    pl.schedule_fault(parse_fault("clear@3.0"))
    got = []
    while pl.time_us < 4.0e6:
        pl.advance(0.002)
        got += _gps_messages(pl.sensor_messages())
    assert len(got) == 10 and all(m.fix_type == 3 for m in got)  # back after clear, with a 3-D fix


def test_sensor_faults_from_specs():
    pl = Plant(seed=1)
    for spec in ("gyro_stuck@0.1", "baro_frozen@0.1", "gps_lost@0.1"):
        pl.schedule_fault(parse_fault(spec))
    for _ in range(100):
        pl.advance(0.002)
    assert pl.faults.gyro_stuck and pl.faults.baro_frozen and pl.faults.gps_lost
    pl.schedule_fault(parse_fault("clear@0.3"))
    for _ in range(100):
        pl.advance(0.002)
    assert not (pl.faults.gyro_stuck or pl.faults.baro_frozen or pl.faults.gps_lost)
