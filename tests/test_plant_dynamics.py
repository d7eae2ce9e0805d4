"""Open-loop physics of the plant core: hover, free fall, tumble, moment signs, ground, NaN."""
import math

import pytest

from plant.airframe import Airframe
from plant.sim import Plant
from plant.trim import hover_trim


def _momentum_world(pl):
    b = pl.af.body
    s = pl.state
    w, x, y, z = s[6:10]
    L = (b.ixx * s[10], b.iyy * s[11], b.izz * s[12])
    # R(q)·L
    r = [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
         [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
         [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]
    return [sum(r[i][j] * L[j] for j in range(3)) for i in range(3)]


def test_open_loop_hover_at_trim_drifts_less_than_1cm_in_10s():
    t = hover_trim(Airframe(), 11.4)
    pl = Plant(noise=False, ideal_voltage=11.4)
    pl.place(z=-10.0, rpm=t.hover_rpm)
    pl.set_commands([t.hover_command] * 4)
    for _ in range(10000):
        pl.advance(0.001)
    s = pl.state
    drift = math.sqrt(s[0] ** 2 + s[1] ** 2 + (s[2] + 10.0) ** 2)
    assert drift < 0.01


def test_free_fall_from_500m_approaches_terminal_speed():
    pl = Plant(noise=False)
    pl.place(z=-500.0)
    pl.set_commands([0, 0, 0, 0])
    for _ in range(20000):
        pl.advance(0.001)
    assert pl.state[2] < 0.0, "still airborne"
    assert pl.state[5] == pytest.approx(24.6, rel=0.02)


def test_torque_free_tumble_conserves_momentum_and_energy():
    pl = Plant(noise=False, gravity=False, drag=False)
    pl.place(z=-100.0, w=(3.0, -2.0, 1.0))
    b = pl.af.body

    def energy():
        s = pl.state
        return 0.5 * (b.ixx * s[10] ** 2 + b.iyy * s[11] ** 2 + b.izz * s[12] ** 2)

    L0, E0 = _momentum_world(pl), energy()
    n0 = math.sqrt(sum(c * c for c in L0))
    for _ in range(10000):
        pl.advance(0.001)
        s = pl.state
        assert abs(math.sqrt(sum(c * c for c in s[6:10])) - 1.0) < 1e-9
    L1 = _momentum_world(pl)
    assert math.sqrt(sum((a - c) ** 2 for a, c in zip(L0, L1))) / n0 < 1e-6
    assert abs(energy() - E0) / E0 < 1e-6
    assert pl.state[2] == pytest.approx(-100.0)  # no gravity, no motion


@pytest.mark.parametrize("motors,axis", [((2, 3), 10), ((1, 2), 11), ((1, 3), 12)])
def test_moment_signs_follow_motor_table(motors, axis):
    """More on 3+4 → +roll; on 2+3 → +pitch; on 2+4 → +yaw (0-based indices here)."""
    t = hover_trim(Airframe(), 11.4)
    pl = Plant(noise=False, ideal_voltage=11.4, gravity=False)
    pl.place(z=-10.0, rpm=t.hover_rpm)
    cmds = [t.hover_command] * 4
    for i in motors:
        cmds[i] += 0.05
    pl.set_commands(cmds)
    for _ in range(50):
        pl.advance(0.001)
    rates = pl.state[10:13]
    assert rates[axis - 10] > 0.01
    for k in range(3):
        if k != axis - 10:
            assert abs(rates[k]) < 1e-9


def test_at_rest_on_ground_for_60s():
    pl = Plant(noise=True, seed=3)
    pl.set_commands([0, 0, 0, 0])
    az = []
    for i in range(60000):
        pl.advance(0.001)
        assert pl.state[2] == 0.0
        if i % 10 == 0:
            az.append(pl.accel)
    s = pl.state
    assert s[0] == 0.0 and s[1] == 0.0 and list(s[3:6]) == [0.0, 0.0, 0.0]
    n = len(az)
    mean = [sum(a[k] for a in az) / n for k in range(3)]
    sp = pl.af.sensors
    tol = 4 * sp.accel_bias + 0.01
    assert abs(mean[0]) < tol and abs(mean[1]) < tol
    assert mean[2] == pytest.approx(-9.81, abs=tol)
    sd = math.sqrt(sum((a[2] - mean[2]) ** 2 for a in az) / n)
    assert sd == pytest.approx(sp.accel_noise, rel=0.1)
    assert not pl.crashed


def test_noise_free_accelerometer_reads_minus_g_at_rest():
    pl = Plant(noise=False)
    pl.advance(0.002)
    assert pl.accel == pytest.approx((0.0, 0.0, -9.81), abs=1e-12)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -0.5, 7.0, None, "x"])
def test_bad_motor_command_never_gives_nan_state(bad):
    pl = Plant(noise=False)
    pl.place(z=-10.0, rpm=5547)
    pl.set_commands([bad, 0.36, 0.36, 0.36])
    for _ in range(500):
        pl.advance(0.001)
    assert all(math.isfinite(v) for v in pl.state)
    assert pl.bad_commands == 1
    expected = 1.0 if bad == 7.0 else 0.0
    assert pl.cmd[0] == expected


def test_hard_touchdown_is_a_crash_and_soft_one_is_not():
    pl = Plant(noise=False)
    pl.place(z=-20.0)
    for _ in range(5000):
        pl.advance(0.001)
    assert pl.crashed and pl.state[2] == 0.0
    t = hover_trim(Airframe(), 11.4)
    pl = Plant(noise=False, ideal_voltage=11.4)
    pl.place(z=-0.5, rpm=t.hover_rpm, v=(0, 0, 0.5))
    pl.set_commands([t.hover_command * 0.98] * 4)
    for _ in range(3000):
        pl.advance(0.001)
    assert pl.on_ground and not pl.crashed


def test_takeoff_from_ground_lifts_off():
    pl = Plant(noise=False)
    pl.set_commands([0.5] * 4)
    for _ in range(1000):
        pl.advance(0.001)
    assert pl.state[2] < -0.5 and not pl.on_ground


def test_wind_pushes_hovering_vehicle_downwind():
    from plant.aero import Wind
    t = hover_trim(Airframe(), 11.4)
    pl = Plant(noise=False, ideal_voltage=11.4, wind=Wind(mean_ned=(0.0, 5.0, 0.0)))
    pl.place(z=-10.0, rpm=t.hover_rpm)
    pl.set_commands([t.hover_command] * 4)
    for _ in range(1000):
        pl.advance(0.001)
    assert pl.state[4] > 0.05 and abs(pl.state[3]) < 1e-9


def test_fast_rk4_equals_textbook_rk4_on_the_derivative():
    """RigidBody.rk4 (written out for speed) against classic RK4 on RigidBody.derivative."""
    from plant.rigid_body import RigidBody
    from plant.rigid_body import euler_to_quat
    b = RigidBody(0.743, 9.81, 0.0035, 0.0036, 0.0069, 1.225, 0.0197, 1.0)
    s = [1.0, -2.0, -30.0, 3.0, -1.0, 2.0, *euler_to_quat(0.3, -0.5, 1.0), 2.0, -1.0, 0.5]
    args = (8.0, 0.01, -0.02, 0.003, 1.0, -2.0, 0.5)
    dt = 0.001
    ref = list(s)
    k1 = b.derivative(ref, *args)
    k2 = b.derivative([a + 0.5 * dt * k for a, k in zip(ref, k1)], *args)
    k3 = b.derivative([a + 0.5 * dt * k for a, k in zip(ref, k2)], *args)
    k4 = b.derivative([a + dt * k for a, k in zip(ref, k3)], *args)
    ref = [a + dt / 6 * (p + 2 * q + 2 * r + w) for a, p, q, r, w in zip(ref, k1, k2, k3, k4)]
    n = math.sqrt(sum(v * v for v in ref[6:10]))
    ref[6:10] = [v / n for v in ref[6:10]]
    b.rk4(s, dt, *args)
    assert s == pytest.approx(ref, rel=1e-12, abs=1e-12)
