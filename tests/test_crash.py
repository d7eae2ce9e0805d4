"""Crash robustness (issue 13): the altitude estimate after a flip and an inverted impact, and the
crash detector (fc_firmware.crash_detector) that disarms after an inverted or a fast ground impact
and never after a normal landing, a hard upright one or an airborne flip.

In process (gcs_tools.inproc.InProcessSim, seed 1, 500 Hz, sensor noise on) where the behaviour
is the vehicle's; the detector's tilt rule also on its own, fed by hand (the plant rests level
on the ground, so a vehicle lying inverted cannot be flown into).  Measured values are in the
comments; bounds are written beside them.
"""
import math

import pytest

from fc_firmware.crash_detector import CrashDetector, CrashParams
from fc_firmware.estimator import Estimator, G
from fc_firmware.modes import Mode
from gcs_tools.inproc import InProcessSim
from simlink import mavlink

RATES_ONLY = 128 | 64  # SET_ATTITUDE_TARGET: attitude and thrust ignored (altitude held)
ATT_THRUST = 7  # body rates ignored: attitude + thrust


def hover_at(alt, seed=1, **kw):
    s = InProcessSim(seed=seed, **kw)
    s.takeoff(alt)
    assert s.run_until(lambda s: s.fw.mode == Mode.AUTO_LOITER, 30.0)
    s.run_for(2.0)
    return s


def crash_texts(s):
    return [(sev, t) for _, sev, t in s.messages if "Crash detected" in t]


def true_tilt_deg(s):
    r, p, _ = s.plant.euler
    return math.degrees(math.acos(max(-1.0, min(1.0, math.cos(r) * math.cos(p)))))


def fly_report_63(**kw):
    """Report 6.3 in process: OFFBOARD rates roll 70, pitch 30 deg/s with altitude hold at 10 m;
    past 90° of roll in 1.2 s, it falls inverted and hits the ground 2.5 s after the rates start."""
    s = hover_at(10.0, **kw)
    fw = s.fw
    assert fw.set_attitude_target(RATES_ONLY, (1, 0, 0, 0), tuple(math.radians(v) for v in (70, 30, 0)), 0.0)
    assert fw.set_mode(Mode.OFFBOARD)[0]
    t0 = s.t
    assert s.run_until(lambda s: s.plant.on_ground, 5.0)
    return s, t0


# ------------------------------------------------------------------ the estimate after an impact
@pytest.mark.parametrize("loop_hz", [250, 500, 1000])
def test_altitude_estimate_within_1m_of_truth_within_2s_of_level_after_flip_and_impact(loop_hz):
    s, t0 = fly_report_63(loop_hz=loop_hz)
    fw = s.fw
    t_level = s.t  # the plant rests level from the touchdown on (tumbled at about 170° before it)
    assert s.t - t0 == pytest.approx(2.5, abs=0.1)
    rec = []
    s.run_for(6.0, lambda s: rec.append((s.t - t_level, fw.est.status.alt - s.altitude_m,
                                         fw.est.status.roll, fw.est.status.pitch, true_tilt_deg(s))))
    assert all(tilt < 1.0 for *_, tilt in rec), "not resting level"
    # within 1 m for good 0.62 / 0.62 / 0.63 s after level at 250 / 500 / 1000 Hz (before the fix:
    # −23 m 3 s after, never back while armed); bound: 2 s (the issue's), and it stays there
    back = next(t for t, err, *_ in rec if all(abs(e) < 1.0 for tt, e, *_ in rec if tt >= t))
    assert back <= 2.0, f"altitude estimate back within 1 m only {back:.2f} s after level"
    # and the attitude estimate level again (within 5°) by then, with one tilt reset
    assert all(abs(r) < math.radians(5) and abs(p) < math.radians(5) for t, _, r, p, _ in rec if t >= 2.0)
    assert fw.est.status.n_tilt_resets == 1
    assert max(abs(err) for t, err, *_ in rec if t >= 2.0) < 0.3  # these runs: 0.08 m


def test_estimator_relevels_and_resets_the_vertical_state_when_still_and_far_off():
    """The estimator alone: aligned level at rest, then its attitude made 170° wrong (as after an
    impact the plant rests level at once, with no rate for the gyro to see); level, still samples
    bring it back after ATT_RST_ANG is exceeded for 0.2 s, and z/vz to the baro's."""
    e = Estimator()
    dt = 0.002
    baro = 120.0

    def still(n):
        for _ in range(n):
            e.update(dt, 0.0, 0.0, 0.0, 0.0, 0.0, -G, 0.21, 0.0, 0.43, baro, True, True)

    still(2500)  # 5 s: aligned, converged
    st = e.status
    assert st.attitude_converged and abs(st.alt) < 0.05 and st.n_tilt_resets == 0
    s = e.state
    c, sn = math.cos(math.radians(85)), math.sin(math.radians(85))  # roll 170°
    s.qw, s.qx, s.qy, s.qz = c, sn, 0.0, 0.0
    s.z, s.vz = 15.0, 20.0  # what 2 g of wrongly rotated specific force made of them
    still(95)  # 0.19 s: not yet
    assert st.n_tilt_resets == 0 and abs(st.roll) > math.radians(150)
    still(10)
    assert st.n_tilt_resets == 1
    assert abs(st.roll) < math.radians(1) and abs(st.pitch) < math.radians(1)
    assert abs(st.alt) < 0.05 and abs(st.vz) < 0.05


def test_no_tilt_reset_while_off_by_less_than_the_threshold():
    e = Estimator()
    dt = 0.002
    for _ in range(2500):
        e.update(dt, 0.0, 0.0, 0.0, 0.0, 0.0, -G, 0.21, 0.0, 0.43, 120.0, True, True)
    s = e.state
    a = math.radians(25)  # below ATT_RST_ANG (0.5 rad = 28.6°): the gain-limited correction does it
    s.qw, s.qx = math.cos(a / 2), math.sin(a / 2)
    for _ in range(2500):
        e.update(dt, 0.0, 0.0, 0.0, 0.0, 0.0, -G, 0.21, 0.0, 0.43, 120.0, True, True)
    assert e.status.n_tilt_resets == 0 and abs(e.status.roll) < math.radians(3)  # here 2.1°


# ------------------------------------------------------------------ crashes detected
def test_report_63_inverted_impact_is_detected_and_disarms():
    s, _ = fly_report_63()
    fw = s.fw
    t_td = s.t
    s.run_for(0.1)
    # before: still armed, the estimate swung upright and it flew back up to 10 m
    assert not fw.armed, "still armed after the inverted impact"
    (sev, text), = crash_texts(s)
    assert sev == mavlink.MAV_SEVERITY_CRITICAL and text.startswith("Crash detected: impact at")
    speed = float(text.split("impact at ")[1].split(" m/s")[0])
    assert speed == pytest.approx(s.plant.touchdown_speed, rel=0.1)  # these runs: 12.8 (truth 12.77)
    assert any(t == "Disarmed: crash detected" for t in s.texts())
    t_text = next(t for t, _, x in s.messages if "Crash detected" in x)
    assert t_text - t_td <= 0.04  # the commander rate (50 Hz): these runs 0.01 s
    alts = []
    s.run_for(5.0, lambda s: alts.append(s.altitude_m))
    assert max(alts) < 0.05 and all(u == 0.0 for u in fw.motor)
    # armed again (on the ground, level): the detection is forgotten, and nothing is detected
    # before it has flown
    assert fw.crash.status.detected
    assert fw.arm(force=True)[0]
    s.run_for(1.0)
    assert fw.armed and not fw.crash.status.detected and len(crash_texts(s)) == 1


def test_thrust_cut_at_10m_is_an_impact_above_3mps_and_disarms():
    s = hover_at(10.0)
    fw = s.fw
    assert fw.set_attitude_target(ATT_THRUST, (1, 0, 0, 0), (0, 0, 0), 0.0)  # level, thrust 0: idle
    assert fw.set_mode(Mode.OFFBOARD)[0]
    assert s.run_until(lambda s: s.plant.on_ground, 5.0)
    v_td = s.plant.touchdown_speed
    assert v_td > 10.0  # a fall from 10 m: these runs 12.8 m/s
    s.run_for(0.1)
    assert not fw.armed
    (sev, text), = crash_texts(s)
    assert sev == mavlink.MAV_SEVERITY_CRITICAL and "impact at" in text
    speed = float(text.split("impact at ")[1].split(" m/s")[0])
    assert speed == pytest.approx(v_td, rel=0.1)  # the estimate before the shock


def test_tilt_near_the_ground_with_thrust_for_1s_disarms_in_flight():
    """The tilt rule through the firmware: FD_GND_ALT raised above the hover height so that a slow
    ACRO roll at 10 m counts as near the ground; tilt passes 60° at 0.67 s and the crash is
    detected FD_FAIL_TTRI = 1 s later."""
    s = hover_at(10.0, params={"FD_GND_ALT": 20.0})
    fw = s.fw
    assert fw.manual_control(0, 0, 500, 0)
    assert fw.set_mode(Mode.ACRO)[0]
    s.run_for(0.3)
    fw.manual_control(0, 90.0 / fw.params["MAN_RATE_MAX"] * 1000.0, 500, 0)
    t0 = s.t
    t60 = []
    assert s.run_until(lambda s: (t60.append(s.t) if not t60 and true_tilt_deg(s) > 60 else None,
                                  not fw.armed)[1], 4.0)
    (sev, text), = crash_texts(s)
    assert sev == mavlink.MAV_SEVERITY_CRITICAL and "tilt" in text and "near the ground" in text
    t_text = next(t for t, _, x in s.messages if "Crash detected" in x)
    assert t_text - t60[0] == pytest.approx(1.0, abs=0.15)  # these runs: 1.08 s after 60° (t0 + 1.8 s)
    assert t60[0] - t0 == pytest.approx(0.7, abs=0.1)


def test_tilt_rule_needs_the_ground_thrust_and_1s_and_is_latched_until_rearmed():
    cd = CrashDetector(CrashParams())
    inv = -0.98  # cos(169°)
    dt = 0.02

    def run(n, **kw):
        a = {"active": True, "tilt_cos": inv, "near_ground": True, "thrust": True, "shock_t": -1.0, "shock_vz": 0.0}
        a.update(kw)
        return [cd.update(dt, **a) for _ in range(n)]

    for kw in ({"near_ground": False}, {"thrust": False}, {"active": False}, {"tilt_cos": 0.55}):
        assert not any(run(200, **kw)), kw  # 4 s: tilt 56.6° (0.55) is under the 60° limit
    assert not any(run(49))  # 0.98 s
    assert run(1, near_ground=False) == [None] and cd.status.tilt_time == 0.0  # broken: starts again
    out = run(50)
    assert out[:49] == [None] * 49 and out[49].startswith("tilt 169 deg near the ground for 1.0 s")
    assert cd.status.detected and not any(run(100))  # latched: said once
    cd.reset()
    assert not cd.status.detected and run(50)[-1] is not None


def test_impact_rule_takes_each_shock_once_above_3mps_and_only_while_flying():
    cd = CrashDetector(CrashParams())
    up = {"tilt_cos": 1.0, "near_ground": True, "thrust": False}
    assert cd.update(0.02, True, shock_t=5.0, shock_vz=2.9, **up) is None  # a hard landing, upright
    assert cd.update(0.02, False, shock_t=6.0, shock_vz=12.0, **up) is None  # not flying: disarmed
    assert cd.update(0.02, True, shock_t=6.0, shock_vz=12.0, **up) is None  # that shock was seen
    assert cd.update(0.02, True, shock_t=7.0, shock_vz=3.1, **up) == "impact at 3.1 m/s"


# ------------------------------------------------------------------ not crashes
@pytest.mark.parametrize("loop_hz", [250, 500, 1000])
def test_normal_auto_land_is_not_a_crash(loop_hz):
    s = hover_at(10.0, loop_hz=loop_hz)
    assert s.fw.land_now()[0]
    assert s.run_until(lambda s: not s.fw.armed, 40.0)
    assert s.plant.max_touchdown_speed < 1.0  # these runs: 0.7 m/s
    assert not crash_texts(s) and "Disarmed: auto disarm: landed" in s.texts()
    assert s.fw.est.status.n_tilt_resets == 0


def test_hard_upright_landing_below_3mps_is_not_a_crash():
    s = hover_at(1.0)
    fw = s.fw
    hover = fw.params["ALT_THR_HOVER"]
    assert fw.set_attitude_target(ATT_THRUST, (1, 0, 0, 0), (0, 0, 0), 0.7 * hover)  # level, 70 % of hover
    assert fw.set_mode(Mode.OFFBOARD)[0]
    assert s.run_until(lambda s: s.plant.on_ground, 5.0)
    v_td = s.plant.touchdown_speed
    assert 2.0 < v_td < 3.0, f"touchdown {v_td:.2f} m/s"  # these runs: 2.68 m/s
    errs = []
    s.run_for(3.0, lambda s: errs.append(abs(fw.est.status.alt - s.altitude_m)))
    assert fw.est.status.shock_t > 0.0  # it was an IMU shock (|f| > 8 g), but below FD_IMPACT_V
    assert fw.est.status.shock_vz == pytest.approx(v_td, rel=0.1)  # these runs: 2.69 m/s
    assert fw.armed and not crash_texts(s)
    # the shock's sample is beyond the accelerometer's range (1300 m/s^2), its velocity change lost:
    # the estimate went 1.24 m below the ground before the fast baro correction, 0.29 m with it
    assert max(errs) < 0.5


def test_360dps_flip_at_20m_is_not_a_crash():
    s = hover_at(20.0, params={"MAN_RATE_MAX": 360.0, "RATE_MAX_RP": 400.0})
    fw = s.fw
    fw.manual_control(0, 0, 500, 0)
    assert fw.set_mode(Mode.ACRO)[0]
    s.run_for(0.3)
    fw.manual_control(0, 1000, 500, 0)
    inverted = []
    s.run_for(0.9, lambda s: inverted.append(true_tilt_deg(s) > 150))
    assert any(inverted), "never passed inverted"
    fw.manual_control(0, 0, 500, 0)
    assert fw.set_mode(Mode.ALTCTL)[0]  # (STABILIZED at mid stick keeps the 8.8 m/s descent: a real crash)
    alts = []
    s.run_for(3.0, lambda s: alts.append(s.altitude_m))
    assert min(alts) > 10.0  # these runs: 15.3 m
    assert fw.armed and not crash_texts(s) and not s.plant.crashed
    assert fw.est.status.n_tilt_resets == 0 and fw.est.status.shock_t < 0.0
    assert abs(fw.est.status.alt - s.altitude_m) < 0.5
