"""MPC_TKO_SPEED limits the AUTO.TAKEOFF climb (PX4's takeoff speed, at most ALT_VEL_UP), in process.

Measured climb rates (true, plant), takeoff to 10 m, seed 2: MPC_TKO_SPEED 1.0 → 1.00–1.08 m/s
between 3 and 7 m, peak 1.18 m/s, 9.4 s to AUTO.LOITER; default 3.0 (= ALT_VEL_UP) → 3.12–3.17
m/s, 3.8 s.
"""
from fc_firmware.modes import Mode
from gcs_tools.inproc import InProcessSim


def _takeoff(params=None, each=None):
    """Take off to 10 m; (seconds from lift-off to AUTO.LOITER, [(alt m, climb m/s)], sim)."""
    s = InProcessSim(seed=2, params=params)
    s.takeoff(10.0)
    rec = []

    def step(s):
        rec.append((s.t, s.altitude_m, -float(s.plant.state[5])))
        if each is not None:
            each(s)
        return s.fw.mode == Mode.AUTO_LOITER
    assert s.run_until(step, 40.0)
    t_lift = next(t for t, a, _ in rec if a > 0.05)
    return s.t - t_lift, [(a, v) for _, a, v in rec], s


def _mid_climb(rec):
    return [v for a, v in rec if 3.0 <= a <= 7.0]


def test_lower_takeoff_speed_climbs_at_that_rate():
    t_default, rec_default, _ = _takeoff()
    t_slow, rec_slow, s = _takeoff({"MPC_TKO_SPEED": 1.0})
    mid = _mid_climb(rec_slow)
    # these runs: 1.00–1.08 m/s, peak 1.18 m/s: bound ±15 % mid-climb, peak +25 %
    assert all(0.85 <= v <= 1.15 for v in mid), f"{min(mid):.3f}..{max(mid):.3f} m/s"
    assert max(v for _, v in rec_slow) <= 1.25
    assert max(_mid_climb(rec_default)) > 2.5  # the default climbs at ALT_VEL_UP (3 m/s)
    assert t_slow > 2.0 * t_default  # 9.4 s against 3.8 s
    # after the takeoff the altitude controller's climb limit is ALT_VEL_UP again
    assert s.fw.alt.params.vel_up == s.fw.params["ALT_VEL_UP"]


def test_takeoff_speed_above_alt_vel_up_changes_nothing():
    _, rec_default, _ = _takeoff()
    _, rec_fast, _ = _takeoff({"MPC_TKO_SPEED": 5.0})
    assert rec_fast == rec_default  # bit for bit: the climb is limited by ALT_VEL_UP


def test_takeoff_speed_changed_during_the_climb_applies_at_once():
    def slow_down(s):
        if s.altitude_m > 2.0 and s.fw.params["MPC_TKO_SPEED"] != 1.0:
            s.fw.params.set("MPC_TKO_SPEED", 1.0)
    _, rec, _ = _takeoff(each=slow_down)
    mid = [v for a, v in rec if 5.0 <= a <= 8.0]
    assert all(0.85 <= v <= 1.15 for v in mid), f"{min(mid):.3f}..{max(mid):.3f} m/s"
