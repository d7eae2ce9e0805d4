"""Attitude filter: a Mahony non-linear complementary filter on SO(3) with gyro-bias estimation.

Mahony, Hamel, Pflimlin 2008, "Nonlinear complementary filters on the special orthogonal group";
the structure of PX4's ``attitude_estimator_q``.  Quaternion (w, x, y, z) body-to-world, world
NED, body FRD; rad, rad/s, m/s^2.

Gyro integrated with the exact exponential map; the accelerometer corrects roll/pitch with gain
ATT_KP, its weight reduced linearly to 0 as |f| departs from g by ATT_ACC_GATE (fraction of g);
optionally the accelerometer is compensated for the vehicle's acceleration measured by GPS
velocity differences (ATT_ACC_COMP, as PX4).  The magnetometer corrects yaw only: the measured
field is rotated to the world frame and its horizontal heading error is applied as a rotation
about the world vertical, so it cannot move roll/pitch (tilt-compensated).  Gyro bias is the
integral term (gain ATT_KI, clamped to ATT_BIAS_MAX), learned only below 0.175 rad/s of rotation
(PX4's gate).

Alignment: the first valid accelerometer sample sets roll/pitch directly, the first valid
magnetometer sample sets yaw directly; for ATT_ALIGN_S after that the gains are 10x and, if
ATT_GB_INIT = 1 and the vehicle stayed still (|gyro| < 0.1 rad/s, ||f| - g| < 0.05 g), the mean
gyro over that window becomes the initial gyro bias (and, in ``vertical``, the mean vertical
specific force + g the initial vertical accelerometer bias): a firmware's power-on calibration.

Tilt reset: after the alignment window, when the vehicle is still (|gyro - bias| < 0.1 rad/s,
||f| - g| < 0.05 g) for RESET_S s while the measured down direction is more than ATT_RST_ANG
(rad) from the estimated one, roll/pitch are set from the accelerometer again, yaw from the next
magnetometer sample, and ``s.tilt_reset`` tells the vertical filter to reset.  A gain-limited
correction cannot do this: after an inverted impact the estimate is off by up to 180°, where the
cross-product error sin(angle) is near 0 and the accelerometer weight is 0 until |f| = g, so it
takes many seconds (ArduPilot's DCM resets in the same way when its error grows too large).
"""
from __future__ import annotations

import math

from fc_firmware.compiled import jit
from fc_firmware.control import quat
from fc_firmware.estimator.params import CONV_LP_TAU, RESET_S, EstimatorParams, G
from fc_firmware.estimator.state import EstimatorState
from simlink import frames, geo

from_euler = quat.compiled.from_euler
to_euler = quat.compiled.to_euler
dcm = jit(frames.dcm, inline="always")
wrap_pi = jit(geo.wrap_pi)

_BIAS_SPIN_MAX = 0.175       # rad/s: gyro bias learned only below this rotation rate (PX4)
_INIT_GAIN = 10.0            # gain multiplier during the alignment window
_STILL_GYRO = 0.1            # rad/s: |gyro| below this during alignment counts as still
_STILL_ACC = 0.05            # fraction of g: ||f| - g| below this counts as still


@jit
def tilt_from_accel(ax: float, ay: float, az: float) -> tuple[float, float]:
    """Roll, pitch (rad) from specific force in body FRD (at rest f = R^T (0, 0, -g))."""
    return math.atan2(-ay, -az), math.atan2(ax, math.sqrt(ay * ay + az * az))


@jit
def yaw_from_mag(roll: float, pitch: float, mx: float, my: float, mz: float, decl: float) -> float:
    """Tilt-compensated heading (rad): the measured field levelled by roll/pitch."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    hx = cp * mx + sp * sr * my + sp * cr * mz
    hy = cr * my - sr * mz
    return wrap_pi(math.atan2(-hy, hx) + decl)


@jit
def align(s: EstimatorState, p: EstimatorParams, acc_ok: bool, ax: float, ay: float, az: float,
          fn: float, mag_ok: bool, mx: float, my: float, mz: float) -> None:
    """Before tilt alignment: set roll/pitch (and yaw, with a mag sample) from the first
    accelerometer sample near 1 g and open the fast window; after it, without yaw alignment:
    set yaw from the first mag sample.  Called only while one of the two is pending."""
    if not s.aligned:
        if acc_ok and abs(fn / G - 1.0) < 0.5:
            roll, pitch = tilt_from_accel(ax, ay, az)
            yaw = 0.0
            if mag_ok:
                yaw = yaw_from_mag(roll, pitch, mx, my, mz, p.mag_decl)
                s.yaw_aligned = True
            s.qw, s.qx, s.qy, s.qz = from_euler(roll, pitch, yaw)
            s.aligned = True
            s.fast = True
            s.t_align = s.t
            s.still = True
            s.gsum_x = s.gsum_y = s.gsum_z = 0.0
            s.gsum_n = 0
    else:
        roll, pitch, _ = to_euler((s.qw, s.qx, s.qy, s.qz))
        yaw = yaw_from_mag(roll, pitch, mx, my, mz, p.mag_decl)
        s.qw, s.qx, s.qy, s.qz = from_euler(roll, pitch, yaw)
        s.yaw_aligned = True


@jit
def _tilt_reset(s: EstimatorState, ax: float, ay: float, az: float) -> None:
    """Roll/pitch from the specific force (body FRD, m/s^2), yaw kept until the next mag sample;
    the convergence monitors start again and the vertical filter is told."""
    roll, pitch = tilt_from_accel(ax, ay, az)
    _, _, yaw = to_euler((s.qw, s.qx, s.qy, s.qz))
    s.qw, s.qx, s.qy, s.qz = from_euler(roll, pitch, yaw)
    s.yaw_aligned = False
    s.ex_lp = s.ey_lp = s.ez_lp = 0.0
    s.yaw_err_lp = 0.0
    s.att_ok_time = 0.0
    s.rst_time = 0.0
    s.gan = s.gae = s.gad = 0.0  # the GPS-derived acceleration of the impact is not the vehicle's now
    s.tilt_reset = True
    s.n_tilt_resets += 1


@jit
def mahony_step(s: EstimatorState, p: EstimatorParams, dt: float, gyro_ok: bool, gx: float, gy: float,
                gz: float, acc_ok: bool, ax: float, ay: float, az: float, fn: float, mag_ok: bool,
                mx: float, my: float, mz: float) -> float:
    """One attitude step (after alignment): corrections, gyro bias, propagation, convergence
    timer.  Gyro rad/s, specific force m/s^2 (|f| = fn), mag any unit, all body FRD; the
    ``*_ok`` flags say which samples are valid.  Returns the accelerometer weight (0..1)."""
    if s.fast and s.t - s.t_align >= p.align_s:
        s.fast = False
        if p.gb_init and s.still and s.gsum_n > 0:
            lim = p.bias_max
            s.bx = max(-lim, min(lim, s.gsum_x / s.gsum_n))
            s.by = max(-lim, min(lim, s.gsum_y / s.gsum_n))
            s.bz = max(-lim, min(lim, s.gsum_z / s.gsum_n))
    gain = _INIT_GAIN if s.fast else 1.0

    w, x, y, z = s.qw, s.qx, s.qy, s.qz
    # rotation matrix rows (body-to-world); the third row is world "down" expressed in body
    r11, r12, r13, r21, r22, r23, r31, r32, r33 = dcm(w, x, y, z)

    if not s.fast and acc_ok and gyro_ok and p.rst_ang < math.pi:
        rp, rq, rr = gx - s.bx, gy - s.by, gz - s.bz
        if (rp * rp + rq * rq + rr * rr < _STILL_GYRO * _STILL_GYRO and abs(fn / G - 1.0) < _STILL_ACC
                and -(ax * r31 + ay * r32 + az * r33) < fn * math.cos(p.rst_ang)):
            s.rst_time += dt
            if s.rst_time >= RESET_S:
                _tilt_reset(s, ax, ay, az)
                s.p, s.q, s.r = rp, rq, rr
                return 0.0
        else:
            s.rst_time = 0.0

    # accelerometer: measured down direction vs estimated down, cross product error
    eax = eay = eaz = 0.0
    acc_w = 0.0
    if acc_ok:
        fx, fy, fz = ax, ay, az
        if p.acc_comp and s.gacc_ok:
            # subtract the vehicle's own acceleration (GPS), rotated into body: R^T a
            an, ae, ad = s.gan, s.gae, s.gad
            fx -= r11 * an + r21 * ae + r31 * ad
            fy -= r12 * an + r22 * ae + r32 * ad
            fz -= r13 * an + r23 * ae + r33 * ad
        fnc = math.sqrt(fx * fx + fy * fy + fz * fz)
        if fnc > 1e-3:
            acc_w = 1.0 - abs(fnc / G - 1.0) / p.acc_gate
            if acc_w > 0.0:
                inv = -1.0 / fnc
                dx, dy, dz = fx * inv, fy * inv, fz * inv
                eax = dy * r33 - dz * r32
                eay = dz * r31 - dx * r33
                eaz = dx * r32 - dy * r31
                # convergence monitor: unweighted tilt error, low-passed
                a = dt / (CONV_LP_TAU + dt)
                s.ex_lp += a * (eax - s.ex_lp)
                s.ey_lp += a * (eay - s.ey_lp)
                s.ez_lp += a * (eaz - s.ez_lp)
                eax *= acc_w
                eay *= acc_w
                eaz *= acc_w
            else:
                acc_w = 0.0

    # magnetometer: heading error as a rotation about world down, mapped to body
    emx = emy = emz = 0.0
    if mag_ok:
        hx = r11 * mx + r12 * my + r13 * mz
        hy = r21 * mx + r22 * my + r23 * mz
        hz = r31 * mx + r32 * my + r33 * mz
        if hx * hx + hy * hy > 0.01 * (hx * hx + hy * hy + hz * hz):
            yaw_err = wrap_pi(p.mag_decl - math.atan2(hy, hx))
            emx, emy, emz = yaw_err * r31, yaw_err * r32, yaw_err * r33
            a = dt / (CONV_LP_TAU + dt)
            s.yaw_err_lp += a * (yaw_err - s.yaw_err_lp)
            s.mag_recent = True

    if not gyro_ok:
        return acc_w  # hold attitude; no propagation without a rate sample

    if s.fast:
        gn = math.sqrt(gx * gx + gy * gy + gz * gz)
        if gn > _STILL_GYRO or (acc_ok and abs(fn / G - 1.0) > _STILL_ACC):
            s.still = False
        s.gsum_x += gx
        s.gsum_y += gy
        s.gsum_z += gz
        s.gsum_n += 1

    rp = gx - s.bx
    rq = gy - s.by
    rr = gz - s.bz
    s.p, s.q, s.r = rp, rq, rr

    kp = p.kp * gain
    km = p.k_mag * gain
    # gyro bias: integral of the correction error (not while aligning or spinning fast)
    if not s.fast and p.ki > 0.0 and (rp * rp + rq * rq + rr * rr) < _BIAS_SPIN_MAX * _BIAS_SPIN_MAX:
        k = p.ki * dt
        lim = p.bias_max
        s.bx = max(-lim, min(lim, s.bx - k * (eax + emx)))
        s.by = max(-lim, min(lim, s.by - k * (eay + emy)))
        s.bz = max(-lim, min(lim, s.bz - k * (eaz + emz)))

    wx = rp + kp * eax + km * emx
    wy = rq + kp * eay + km * emy
    wz = rr + kp * eaz + km * emz
    # exact exponential map: q <- q * exp(0.5 * w * dt)
    wn = math.sqrt(wx * wx + wy * wy + wz * wz)
    half = 0.5 * wn * dt
    if wn > 1e-12:
        c = math.cos(half)
        k = math.sin(half) / wn
    else:
        c = 1.0
        k = 0.5 * dt
    dw, dx, dy, dz = c, wx * k, wy * k, wz * k
    nw = w * dw - x * dx - y * dy - z * dz
    nx = w * dx + x * dw + y * dz - z * dy
    ny = w * dy - x * dz + y * dw + z * dx
    nz = w * dz + x * dy - y * dx + z * dw
    n = math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    if nw < 0.0:
        n = -n   # keep w >= 0 (same rotation)
    s.qw, s.qx, s.qy, s.qz = nw / n, nx / n, ny / n, nz / n

    # convergence timer
    e_tilt = math.sqrt(s.ex_lp * s.ex_lp + s.ey_lp * s.ey_lp + s.ez_lp * s.ez_lp)
    ok = (not s.fast) and e_tilt < p.conv_err
    if s.mag_recent and abs(s.yaw_err_lp) >= p.conv_err:
        ok = False
    if acc_w > 0.5 or not ok:
        s.att_ok_time = s.att_ok_time + dt if ok else 0.0
    return acc_w
