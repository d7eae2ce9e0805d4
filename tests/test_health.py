"""Issue 13, "Health means armable": the health a ground station reads (SYS_STATUS gyro, accel,
mag and GPS bits and a HOME_POSITION: MAVSDK's ``health_all_ok``) is not reported before the
pre-arm checks pass, so an ARM sent the moment it shows is accepted; the SYS_STATUS pre-arm bit
says the same as an ARM attempt; a refused ARM says every reason.

The process test runs ``quad-sitl up`` with the clock held (the ``vehicle`` fixture) and steps
it 0.1 s at a time from power-on: every budget is simulated time.
"""
from __future__ import annotations

from importlib.metadata import entry_points

import pytest

from fc_firmware.firmware import Firmware
from gcs_tools.client import CommandDenied
from simlink import mavlink as M


def _entry_point_installed() -> bool:
    return any(ep.name == "quad_sitl" for ep in entry_points(group="pytest11"))


if not _entry_point_installed():  # dev checkout, not pip-installed: load the plugin by hand
    pytest_plugins = ["gcs_tools.pytest_plugin"]

# what MAVSDK's health_all_ok reads from SYS_STATUS (present and healthy), besides a HOME_POSITION
HEALTH_BITS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
               | M.MAV_SYS_STATUS_SENSOR_3D_MAG | M.MAV_SYS_STATUS_SENSOR_GPS)
STEP_S = 0.1
END_S = 15.0


def test_an_arm_sent_the_moment_health_shows_is_accepted(vehicle):
    v = vehicle
    assert v.clock_held and v.sim_time_s == 0.0
    # the ground station's view at least as fresh as the steps (MAVSDK also raises the home rate)
    v.set_message_interval("HOME_POSITION", 10.0)
    rows = []  # (t, healthy, pre-arm bit, arm accepted, texts of the refusal)
    for k in range(int(round(END_S / STEP_S)) + 1):
        t = k * STEP_S
        if k:
            v.run_until(t)
        s = v.request_message("SYS_STATUS")  # as of this held instant
        assert s is not None and s.get_type() == "SYS_STATUS"
        healthy = (s.onboard_control_sensors_present & HEALTH_BITS == HEALTH_BITS
                   and s.onboard_control_sensors_health & HEALTH_BITS == HEALTH_BITS and v.home is not None)
        prearm = bool(s.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK)
        try:
            v.arm()
        except CommandDenied as e:
            rows.append((t, healthy, prearm, False, e.texts))
        else:
            rows.append((t, healthy, prearm, True, []))
            v.disarm()
    table = "\n".join(f"t={t:4.1f} healthy={h} prearm_bit={p} arm={a} {x}" for t, h, p, a, x in rows)
    first = next((r for r in rows if r[1]), None)
    assert first is not None, f"never healthy within {END_S} s:\n{table}"
    assert first[0] <= 5.0, table
    # health shown ⇒ ARM accepted, at every step (and so: before ARM is possible, no health)
    bad = [r for r in rows if r[1] and not r[3]]
    assert not bad, f"healthy but ARM refused at {[r[0] for r in bad]}:\n{table}"
    # once shown, health stays (a vehicle at rest)
    assert all(r[1] for r in rows if r[0] >= first[0]), table
    # the pre-arm bit says what an ARM attempt would get
    assert all(r[2] == r[3] for r in rows), table
    # every refusal says why
    assert all(any(x.startswith("Preflight Fail: ") for x in r[4]) for r in rows if not r[3]), table
    assert not rows[0][3], table  # t = 0: no sensor data yet


@pytest.mark.sitl(args=["--fault", "gps_lost@0"])
def test_home_from_the_first_fix_and_gps_health_from_a_fresh_one(vehicle):
    """HOME_POSITION only once home is set (the estimator's first GPS fix, as PX4), then kept;
    the GPS bit (MAVSDK's global and local position ok) only while the estimator uses a fix.
    Here the GPS gives its first sample (t = 0) and is lost from then on."""
    v = vehicle
    v.set_message_interval("HOME_POSITION", 10.0)
    with pytest.raises(CommandDenied):  # t = 0, held: no fix yet
        v.request_message("HOME_POSITION")
    assert v.home is None
    v.run_until(3.0)
    s = v.request_message("SYS_STATUS")
    assert s.onboard_control_sensors_present & M.MAV_SYS_STATUS_SENSOR_GPS
    assert not s.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_GPS, "GPS healthy without a fix"
    assert s.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_3D_MAG  # the rest is healthy
    home = v.request_message("HOME_POSITION")  # set by the one fix, kept
    assert home is not None and home.get_type() == "HOME_POSITION"
    v.inject_fault("clear")
    v.run_until(4.0)
    assert v.request_message("SYS_STATUS").onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_GPS


def test_a_refused_arm_says_every_reason():
    fw = Firmware()  # no sensor frame, no battery reading: several checks fail at once
    fails = fw.prearm_failures()
    assert len(fails) >= 2, fails
    ok, reason = fw.arm()
    assert not ok and not fw.armed
    said = [text for _, text in fw.drain_messages()]
    for f in fails:
        assert f"Preflight Fail: {f}" in said, (f, said)
    assert reason in said


def test_home_requested_before_it_is_set_is_temporarily_rejected_not_counted(vehicle):
    """MAVSDK asks for HOME_POSITION at connect, before the first GPS fix sets home: the answer
    is TEMPORARILY_REJECTED (ask again later), no warning, not a bad-value refusal."""
    v = vehicle
    assert v.sim_time_s == 0.0  # held at power-on: no sensor frame, no fix, no home yet
    v.request_message("SYS_STATUS")
    before = v.messages["SYS_STATUS"].errors_count1
    since = len(v.statustexts)
    with pytest.raises(CommandDenied) as e:
        v.request_message("HOME_POSITION")
    assert e.value.result == M.MAV_RESULT_TEMPORARILY_REJECTED
    v.request_message("SYS_STATUS")
    assert v.messages["SYS_STATUS"].errors_count1 == before
    assert not [t for t in v.texts(since) if "not available" in t]
    v.run_until(2.0)  # the first fix sets home
    assert v.request_message("HOME_POSITION") is not None
