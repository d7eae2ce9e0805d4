"""Sensor frames: rates of each sensor, noise-free values, seeded determinism, message fields."""
import math

import pytest

from plant.rigid_body import euler_to_quat
from plant.sim import Plant


def _run_frames(pl, n, dt=0.002):
    counts = {"gps": 0, "batt": 0, "baro": 0, "mag": 0}
    for _ in range(n):
        pl.advance(dt)
        msgs = pl.sensor_messages()
        names = [m.get_type() for m in msgs]
        counts["gps"] += names.count("HIL_GPS")
        counts["batt"] += names.count("BATTERY_STATUS")
        fu = msgs[0].fields_updated
        counts["baro"] += bool(fu & 0x200)
        counts["mag"] += bool(fu & 0x40)
    return counts


def test_sensor_rates_over_10s():
    c = _run_frames(Plant(noise=False), 5000)
    assert c["gps"] == pytest.approx(100, abs=1)
    assert c["batt"] == pytest.approx(100, abs=1)
    assert c["baro"] == pytest.approx(500, abs=2)
    assert c["mag"] == pytest.approx(1000, abs=2)


def test_noise_free_sensors_match_truth_when_tilted():
    pl = Plant(noise=False, gravity=False, drag=False)
    q = euler_to_quat(0.0, 0.0, math.radians(90))
    pl.place(z=-100.0, q=q, w=(0.1, -0.2, 0.3))
    pl.advance(0.001)
    m = pl.hil_sensor()
    assert (m.xgyro, m.ygyro, m.zgyro) == pytest.approx((0.1, -0.2, 0.3), abs=1e-3)
    # heading east: the north field component appears on body −y
    assert m.ymag == pytest.approx(-0.21, abs=0.02) and m.zmag == pytest.approx(0.43, abs=0.02)
    assert m.abs_pressure == pytest.approx(1013.25 * (1 - 2.25577e-5 * 588) ** 5.25588, rel=1e-4)
    assert m.pressure_alt == pytest.approx(588.0, abs=0.5)


def test_gps_message_around_home():
    pl = Plant(noise=False)
    pl.place(z=-20.0, x=111.0)
    g = pl.hil_gps()
    assert g.fix_type == 3 and g.satellites_visible >= 6
    assert g.alt == pytest.approx((488.0 + 20.0) * 1000, abs=1)
    assert (g.lat - 47.397742e7) / 1e7 == pytest.approx(111.0 / 6378137.0 * 180 / math.pi, rel=1e-3)


def test_same_seed_same_noise_other_seed_other_noise():
    a, b, c = Plant(seed=5), Plant(seed=5), Plant(seed=6)
    for pl in (a, b, c):
        for _ in range(10):
            pl.advance(0.002)
    assert a.hil_sensor().xgyro == b.hil_sensor().xgyro
    assert a.hil_sensor().xgyro != c.hil_sensor().xgyro


def test_battery_status_carries_voltage_and_current():
    pl = Plant(noise=False)
    m = pl.battery_status()
    assert sum(v for v in m.voltages if v != 65535) / 1000 == pytest.approx(pl.battery.voltage, abs=0.003)
    assert m.current_battery == 0


def test_sensor_faults():
    pl = Plant(noise=True, seed=1)
    pl.advance(0.002)
    g0 = pl.gyro
    pl.faults.gyro_stuck = True
    pl.faults.gps_lost = True
    gps = 0
    for _ in range(200):
        pl.advance(0.002)
        assert pl.gyro == g0
        gps += pl.gps_due
    assert gps == 0
