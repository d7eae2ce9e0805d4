"""The plant's compiled hot path (numba): motors, battery, rigid body and ground, per substep.

``advance`` runs n physics substeps of h seconds with the motor commands held, on float64
arrays owned by :class:`plant.sim.Plant`; the battery and rigid-body classes call the same
``battery_step`` and ``rk4`` for their own methods, so there is one implementation of each.
Array layouts are the ``*_I`` index names below; units and frames as in ``plant.sim``.
The functions are compiled on first use and cached on disk (numba ``cache=True``).
"""
from __future__ import annotations

import math

from numba import njit

# battery state b[]: SoC (0..1), RC voltage (V), current (A), terminal voltage (V), over-current
# flag, over-current events, charge used (Ah), empty flag
B_SOC, B_VRC, B_CUR, B_VOLT, B_OC, B_OC_EVENTS, B_USED_AH, B_EMPTY = range(8)
# battery constants bp[]: cells, R_series (Ω), R1 (Ω), C1 (F), capacity (A·s), max current (A),
# ideal voltage (V; NaN = not ideal)
BP_CELLS, BP_RS, BP_R1, BP_C1, BP_CAP_AS, BP_IMAX, BP_IDEAL = range(7)
# rigid-body constants bc[]: mass (kg), gravity (m/s², 0 = off), drag factor ½·A·Cd (m²),
# Ixx, Iyy, Izz (kg·m²)
BC_M, BC_G, BC_KA, BC_IXX, BC_IYY, BC_IZZ = range(6)
# motor constants mc[]: rpm_v3, rpm_v1, v_max, ct3..ct0, q3..q1, D⁴ (m⁴), K_T (N·m/A), arm a (m)
(MC_V3, MC_V1, MC_VMAX, MC_CT3, MC_CT2, MC_CT1, MC_CT0, MC_Q3, MC_Q2, MC_Q1, MC_D4, MC_KT,
 MC_ARM) = range(13)
# ground/aero constants gc[]: ISA density flag, sea-level-model density ρ (kg/m³), home altitude
# (m AMSL), crash speed (m/s), cos(crash tilt), friction (1/s), weight (N), τ_up (s), τ_down (s)
GC_ISA, GC_RHO, GC_HOME_ALT, GC_CRASH_V, GC_CRASH_COS, GC_FRICTION, GC_WEIGHT, GC_TAU_UP, GC_TAU_DN = range(9)
# ground state gs[]: on-ground flag, crashed flag, crash count, last touchdown speed (m/s),
# largest touchdown speed (m/s)
GS_ON_GROUND, GS_CRASHED, GS_CRASHES, GS_TD_SPEED, GS_TD_MAX = range(5)


@njit(cache=True)
def ocv_cell(soc):
    """Open-circuit voltage of one cell (V) at state of charge soc (0..1, clamped)."""
    s = 0.0 if soc < 0.0 else (1.0 if soc > 1.0 else soc)
    return -1.031 * math.exp(-35.0 * s) + 3.685 + s * (0.2156 + s * (-0.1178 + 0.3201 * s))


@njit(cache=True)
def terminal_voltage(b, bp, current):
    """Pack terminal voltage (V) while delivering current (A)."""
    if not math.isnan(bp[BP_IDEAL]):
        return bp[BP_IDEAL]
    if b[B_EMPTY] != 0.0:
        return 0.0
    v = bp[BP_CELLS] * ocv_cell(b[B_SOC]) - current * bp[BP_RS] - b[B_VRC]
    return v if v > 0.0 else 0.0


@njit(cache=True)
def battery_step(b, bp, current, dt):
    """Draw current (A, ≥ 0; NaN → 0) for dt (s); returns the terminal voltage (V) after it."""
    if not current > 0.0:
        current = 0.0
    ideal = not math.isnan(bp[BP_IDEAL])
    if b[B_EMPTY] != 0.0 and not ideal:
        current = 0.0
    b[B_CUR] = current
    oc = current > bp[BP_IMAX]
    if oc and b[B_OC] == 0.0:
        b[B_OC_EVENTS] += 1.0
    b[B_OC] = 1.0 if oc else 0.0
    dq = current * dt
    b[B_USED_AH] += dq / 3600.0
    b[B_SOC] -= dq / bp[BP_CAP_AS]
    if b[B_SOC] <= 0.0:
        b[B_SOC] = 0.0
        b[B_EMPTY] = 1.0
    r1, c1 = bp[BP_R1], bp[BP_C1]
    if r1 > 0.0 and c1 > 0.0:
        k = math.exp(-dt / (r1 * c1))
        b[B_VRC] = b[B_VRC] * k + current * r1 * (1.0 - k)
    b[B_VOLT] = terminal_voltage(b, bp, current)
    return b[B_VOLT]


@njit(cache=True, inline="always")
def _f(vx, vy, vz, qw, qx, qy, qz, p, q, r, tm, g, kd, ax0, ay0, az0, cx, cy, cz, wn, we, wd):
    """d(v, q, ω)/dt: thrust along −z body, gravity, quadratic drag on the air-relative velocity,
    Euler's equations with a diagonal inertia."""
    ax = -tm * 2.0 * (qx * qz + qw * qy)
    ay = -tm * 2.0 * (qy * qz - qw * qx)
    az = g - tm * (1.0 - 2.0 * (qx * qx + qy * qy))
    ux, uy, uz = vx - wn, vy - we, vz - wd
    k = kd * math.sqrt(ux * ux + uy * uy + uz * uz)
    return (ax - k * ux, ay - k * uy, az - k * uz,
            -0.5 * (qx * p + qy * q + qz * r), 0.5 * (qw * p + qy * r - qz * q),
            0.5 * (qw * q + qz * p - qx * r), 0.5 * (qw * r + qx * q - qy * p),
            ax0 + cx * q * r, ay0 + cy * p * r, az0 + cz * p * q)


@njit(cache=True)
def rk4(s, dt, thrust, mx, my, mz, wn, we, wd, bc, rho):
    """Advance the 13-state s in place by dt (s), inputs held, quaternion renormalised.

    The forces do not depend on position, so the stages carry (v, q, ω) and the position takes
    the RK4 average of the stage velocities: the same result as classic RK4 on the derivative."""
    m = bc[BC_M]
    g = bc[BC_G]
    kd = 0.5 * rho * bc[BC_KA] / m
    tm = thrust / m
    ixx, iyy, izz = bc[BC_IXX], bc[BC_IYY], bc[BC_IZZ]
    cx, cy, cz = (iyy - izz) / ixx, (izz - ixx) / iyy, (ixx - iyy) / izz
    ax0, ay0, az0 = mx / ixx, my / iyy, mz / izz
    h = 0.5 * dt
    v1x, v1y, v1z = s[3], s[4], s[5]
    qw, qx, qy, qz = s[6], s[7], s[8], s[9]
    p, q, r = s[10], s[11], s[12]
    a1 = _f(v1x, v1y, v1z, qw, qx, qy, qz, p, q, r, tm, g, kd, ax0, ay0, az0, cx, cy, cz, wn, we, wd)
    v2x, v2y, v2z = v1x + h * a1[0], v1y + h * a1[1], v1z + h * a1[2]
    a2 = _f(v2x, v2y, v2z, qw + h * a1[3], qx + h * a1[4], qy + h * a1[5], qz + h * a1[6],
            p + h * a1[7], q + h * a1[8], r + h * a1[9], tm, g, kd, ax0, ay0, az0, cx, cy, cz, wn, we, wd)
    v3x, v3y, v3z = v1x + h * a2[0], v1y + h * a2[1], v1z + h * a2[2]
    a3 = _f(v3x, v3y, v3z, qw + h * a2[3], qx + h * a2[4], qy + h * a2[5], qz + h * a2[6],
            p + h * a2[7], q + h * a2[8], r + h * a2[9], tm, g, kd, ax0, ay0, az0, cx, cy, cz, wn, we, wd)
    v4x, v4y, v4z = v1x + dt * a3[0], v1y + dt * a3[1], v1z + dt * a3[2]
    a4 = _f(v4x, v4y, v4z, qw + dt * a3[3], qx + dt * a3[4], qy + dt * a3[5], qz + dt * a3[6],
            p + dt * a3[7], q + dt * a3[8], r + dt * a3[9], tm, g, kd, ax0, ay0, az0, cx, cy, cz, wn, we, wd)
    c = dt / 6.0
    s[0] += c * (v1x + 2.0 * (v2x + v3x) + v4x)
    s[1] += c * (v1y + 2.0 * (v2y + v3y) + v4y)
    s[2] += c * (v1z + 2.0 * (v2z + v3z) + v4z)
    s[3] = v1x + c * (a1[0] + 2.0 * (a2[0] + a3[0]) + a4[0])
    s[4] = v1y + c * (a1[1] + 2.0 * (a2[1] + a3[1]) + a4[1])
    s[5] = v1z + c * (a1[2] + 2.0 * (a2[2] + a3[2]) + a4[2])
    nw = qw + c * (a1[3] + 2.0 * (a2[3] + a3[3]) + a4[3])
    nx = qx + c * (a1[4] + 2.0 * (a2[4] + a3[4]) + a4[4])
    ny = qy + c * (a1[5] + 2.0 * (a2[5] + a3[5]) + a4[5])
    nz = qz + c * (a1[6] + 2.0 * (a2[6] + a3[6]) + a4[6])
    n = math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    s[6], s[7], s[8], s[9] = nw / n, nx / n, ny / n, nz / n
    s[10] = p + c * (a1[7] + 2.0 * (a2[7] + a3[7]) + a4[7])
    s[11] = q + c * (a1[8] + 2.0 * (a2[8] + a3[8]) + a4[8])
    s[12] = r + c * (a1[9] + 2.0 * (a2[9] + a3[9]) + a4[9])


@njit(cache=True)
def _ground(s, gs, gc, h, thrust):
    """Flat ground at z = 0 (NED): touchdown (crash check), then resting level when the thrust's
    vertical part is below the weight (yaw kept, friction on the horizontal velocity)."""
    if s[2] < 0.0:
        gs[GS_ON_GROUND] = 0.0
        return
    qw, qx, qy, qz = s[6], s[7], s[8], s[9]
    r22 = 1.0 - 2.0 * (qx * qx + qy * qy)  # cos(tilt)
    if gs[GS_ON_GROUND] == 0.0:
        gs[GS_TD_SPEED] = s[5]
        if s[5] > gs[GS_TD_MAX]:
            gs[GS_TD_MAX] = s[5]
        if s[5] > gc[GC_CRASH_V] or r22 < gc[GC_CRASH_COS]:
            if gs[GS_CRASHED] == 0.0:
                gs[GS_CRASHES] += 1.0
            gs[GS_CRASHED] = 1.0
    s[2] = 0.0
    if s[5] > 0.0:
        s[5] = 0.0
    if thrust * r22 < gc[GC_WEIGHT]:
        gs[GS_ON_GROUND] = 1.0
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        s[6], s[7], s[8], s[9] = math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)
        k = max(0.0, 1.0 - gc[GC_FRICTION] * h)
        s[3] *= k
        s[4] *= k
        if abs(s[3]) < 1e-3 and abs(s[4]) < 1e-3:
            s[3] = 0.0
            s[4] = 0.0
        s[10] = 0.0
        s[11] = 0.0
        s[12] = 0.0


@njit(cache=True)
def advance(s, rpm, cmd, eff, thrust_n, torque_nm, b, bp, bc, mc, gc, gs, wind, n, h):
    """n substeps of h (s): rotor lag toward the loaded steady speed at u·V_battery, thrust and
    torque curves (× efficiency), battery draw, rigid body, ground.  wind is (n, 3) NED m/s.
    Returns the body rates summed over the substeps (rad/s, FRD) and the last motor current (A)."""
    k_up = 1.0 - math.exp(-h / gc[GC_TAU_UP])
    k_dn = 1.0 - math.exp(-h / gc[GC_TAU_DN])
    v3, v1, vmax = mc[MC_V3], mc[MC_V1], mc[MC_VMAX]
    c3, c2, c1, c0 = mc[MC_CT3], mc[MC_CT2], mc[MC_CT1], mc[MC_CT0]
    q3, q2, q1 = mc[MC_Q3], mc[MC_Q2], mc[MC_Q1]
    a = mc[MC_ARM]
    gx = gy = gz = 0.0
    current = 0.0
    for _ in range(n):
        vb = b[B_VOLT]
        if gc[GC_ISA] != 0.0:
            t = 288.15 - 0.0065 * (gc[GC_HOME_ALT] - s[2])
            rho = 1.225 * (t / 288.15) ** 4.2558  # plant.aero.isa_density, compiled here
        else:
            rho = gc[GC_RHO]
        kf = rho * mc[MC_D4] / 3600.0
        current = 0.0
        for i in range(4):
            v = cmd[i] * vb
            if v > vmax:
                v = vmax
            target = (v3 * v * v + v1) * v if v > 0.0 else 0.0
            w = rpm[i]
            w += (target - w) * (k_up if target > w else k_dn)
            rpm[i] = w
            e = eff[i]
            thrust_n[i] = e * (((c3 * w + c2) * w + c1) * w + c0) * kf * w * w
            qs = ((q3 * w + q2) * w + q1) * w
            torque_nm[i] = e * qs
            current += qs
        current /= mc[MC_KT]
        battery_step(b, bp, current, h)
        F = thrust_n
        thrust = F[0] + F[1] + F[2] + F[3]
        mx = a * ((F[2] + F[3]) - (F[0] + F[1]))
        my = a * ((F[1] + F[2]) - (F[0] + F[3]))
        mz = torque_nm[1] + torque_nm[3] - torque_nm[0] - torque_nm[2]
        rk4(s, h, thrust, mx, my, mz, wind[_, 0], wind[_, 1], wind[_, 2], bc, rho)
        _ground(s, gs, gc, h, thrust)
        gx += s[10]
        gy += s[11]
        gz += s[12]
    return gx, gy, gz, current
