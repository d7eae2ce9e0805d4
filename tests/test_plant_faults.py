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
