"""Attitude controller: quaternion error → body-rate setpoints (body FRD, rad/s, roll/pitch/yaw).

No Euler angles.  PX4's approach (mc_att_control AttitudeControl):
1. Reduced setpoint: the shortest rotation taking the current body z axis (thrust axis, in the
   world frame) to the setpoint's z axis, applied to the current attitude: tilt is corrected
   first, without yaw.
2. The yaw part left between the reduced and the full setpoint is weighted by ATT_YAW_W (0..1),
   so that yaw errors do not steal roll/pitch authority; the yaw gain is divided by the weight
   so that a pure yaw error still sees ATT_YAW_P.
3. Error quaternion qe = q* ⊗ q_d, made canonical (w >= 0: the shorter way, double-cover safe);
   rate setpoint = 2·vec(qe) ⊙ (ATT_RLL_P, ATT_PIT_P, ATT_YAW_P / ATT_YAW_W)
   (2·sin(α/2)·axis ≈ α·axis for small errors, so the gains are in 1/s).
4. Plus body-rate feed-forward ``rate_ff`` and a world-frame yaw rate ``yaw_rate_ff`` (rad/s about
   world z, e.g. a yaw stick), mapped into the body frame; then each axis is limited to ±RATE_MAX_RP
   (roll, pitch) / ±RATE_MAX_Y (yaw) (the rate controller's parameters).

Quaternions (w, x, y, z), body-to-world (world NED).  A setpoint that is non-finite or not close
to unit norm (|‖q‖ − 1| > 0.01) is rejected (the last valid setpoint is kept; before any valid
setpoint the current attitude is held) and counted in ``status.rejected_sp``; near-unit setpoints
are normalised.  A non-finite or zero attitude estimate gives the feed-forward rates only (limited;
zero if those are non-finite too) and is counted in ``status.nonfinite``.

Defaults ATT_RLL_P = ATT_PIT_P = 6 /s: the attitude loop at ~6 rad/s sits a factor ~3 below the
rate loop's ~20 rad/s crossover; ATT_YAW_P = 3 /s below the yaw rate loop's ~9 rad/s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from fc_firmware.compiled import copy_into, entry, jit, new_record, struct
from fc_firmware.control import quat as Q
from fc_firmware.control.rate import RATE_MAX_RP, RATE_MAX_Y
from fc_firmware.params import ParamDef, ParamFields, RegistryParams

SP_NORM_TOL = 0.01

PARAMS: tuple[ParamDef, ...] = (
    ParamDef("ATT_RLL_P", 6.0, 0.0, 30.0, "1/s", "Roll angle error to roll rate gain"),
    ParamDef("ATT_PIT_P", 6.0, 0.0, 30.0, "1/s", "Pitch angle error to pitch rate gain"),
    ParamDef("ATT_YAW_P", 3.0, 0.0, 30.0, "1/s", "Yaw angle error to yaw rate gain"),
    ParamDef("ATT_YAW_W", 0.4, 0.0, 1.0, "", "Yaw weight: priority of yaw vs tilt error"),
    RATE_MAX_RP,  # shared with rate.py (identical definitions; the registry accepts both)
    RATE_MAX_Y,
)


_P = ParamFields(PARAMS)


@dataclass(frozen=True, slots=True)
class AttitudeParams(RegistryParams):
    """Gains (1/s), yaw weight (0..1), rate limits (rad/s)."""

    p_roll: float = _P("ATT_RLL_P")
    p_pitch: float = _P("ATT_PIT_P")
    p_yaw: float = _P("ATT_YAW_P")
    yaw_weight: float = _P("ATT_YAW_W")
    max_rp: float = _P("RATE_MAX_RP", math.radians)
    max_y: float = _P("RATE_MAX_Y", math.radians)


@dataclass(slots=True)
class AttitudeStatus:
    """Last tick: the attitude setpoint in use, the error vector 2·vec(qe) (rad, body) and rate setpoints."""

    sp_w: float = 1.0
    sp_x: float = 0.0
    sp_y: float = 0.0
    sp_z: float = 0.0
    err_x: float = 0.0
    err_y: float = 0.0
    err_z: float = 0.0
    rate_p: float = 0.0
    rate_q: float = 0.0
    rate_r: float = 0.0
    limited: bool = False  # a rate setpoint was clipped
    have_sp: bool = False  # a valid setpoint has been received since reset
    rejected_sp: int = 0
    nonfinite: int = 0


@dataclass(slots=True)
class AttitudeGains:
    """What the compiled step uses of AttitudeParams: gains (1/s; the yaw gain already divided
    by the weight), the yaw weight (0..1) and the rate limits (rad/s)."""

    p_roll: float = 0.0
    p_pitch: float = 0.0
    k_yaw: float = 0.0
    yaw_w: float = 0.0
    max_rp: float = 0.0
    max_y: float = 0.0


_QC = Q.compiled
_norm, _mul, _conj, _canonical = _QC.norm, _QC.mul, _QC.conj, _QC.canonical
_dcm_z, _from_two_vectors, _rotate_inv = _QC.dcm_z, _QC.from_two_vectors, _QC.rotate_inv


@jit(inline="always")
def _clip(x: float, lim: float) -> float:
    return lim if x > lim else (-lim if x < -lim else x)


@jit(inline="always")
def _finish(st, g, rp: float, rq: float, rr: float, ex: float, ey: float, ez: float) -> tuple:
    lp = _clip(rp, g.max_rp)
    lq = _clip(rq, g.max_rp)
    lr = _clip(rr, g.max_y)
    st.limited = lp != rp or lq != rq or lr != rr
    st.err_x, st.err_y, st.err_z = ex, ey, ez
    st.rate_p, st.rate_q, st.rate_r = lp, lq, lr
    return (lp, lq, lr)


@jit
def attitude_step(ST, G, q_sp: tuple, q: tuple, rate_ff: tuple, yaw_rate_ff: float) -> tuple:
    """One step on the record arrays ``ST`` (AttitudeStatus) and ``G`` (AttitudeGains): rate
    setpoints (body FRD, rad/s) driving attitude ``q`` to ``q_sp`` (both w, x, y, z)."""
    st = ST[0]
    g = G[0]
    fp, fq, fr = rate_ff
    if not (math.isfinite(fp) and math.isfinite(fq) and math.isfinite(fr)):
        fp = fq = fr = 0.0
        st.nonfinite += 1
    if not math.isfinite(yaw_rate_ff):
        yaw_rate_ff = 0.0
        st.nonfinite += 1

    # measured attitude
    qn = _norm(q)
    if not (math.isfinite(qn) and qn > 0.5):
        st.nonfinite += 1
        return _finish(st, g, fp, fq, fr, 0.0, 0.0, 0.0)
    inv = 1.0 / qn
    qc = (q[0] * inv, q[1] * inv, q[2] * inv, q[3] * inv)

    # setpoint: accept, or keep the last valid one (or hold the current attitude)
    n = _norm(q_sp)
    if math.isfinite(n) and abs(n - 1.0) <= SP_NORM_TOL:
        inv = 1.0 / n
        st.sp_w, st.sp_x, st.sp_y, st.sp_z = q_sp[0] * inv, q_sp[1] * inv, q_sp[2] * inv, q_sp[3] * inv
        st.have_sp = True
    else:
        st.rejected_sp += 1
        if not st.have_sp:
            st.sp_w, st.sp_x, st.sp_y, st.sp_z = qc
            st.have_sp = True
    qd = (st.sp_w, st.sp_x, st.sp_y, st.sp_z)

    # 1. reduced (tilt-only) setpoint
    ez = _dcm_z(qc)
    ezd = _dcm_z(qd)
    qd_red = _from_two_vectors(ez, ezd)
    if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
        qd_red = qd  # thrust axes opposite: full attitude control (no separate yaw)
    else:
        qd_red = _mul(qd_red, qc)
    # 2. weighted yaw between reduced and full setpoint
    q_mix = _canonical(_mul(_conj(qd_red), qd))
    mw = q_mix[0]
    mz = q_mix[3]
    mw = 1.0 if mw > 1.0 else (-1.0 if mw < -1.0 else mw)
    mz = 1.0 if mz > 1.0 else (-1.0 if mz < -1.0 else mz)
    yw = g.yaw_w
    qd = _mul(qd_red, (math.cos(yw * math.acos(mw)), 0.0, 0.0, math.sin(yw * math.asin(mz))))
    # 3. error and P law
    qe = _canonical(_mul(_conj(qc), qd))
    ex = 2.0 * qe[1]
    ey = 2.0 * qe[2]
    ez_ = 2.0 * qe[3]
    rp = g.p_roll * ex + fp
    rq = g.p_pitch * ey + fq
    rr = g.k_yaw * ez_ + fr
    # 4. world-frame yaw rate feed-forward: world z seen in body = third row of R = R^T e_z
    if yaw_rate_ff != 0.0:
        bx, by, bz = _rotate_inv(qc, (0.0, 0.0, 1.0))
        rp += bx * yaw_rate_ff
        rq += by * yaw_rate_ff
        rr += bz * yaw_rate_ff
    return _finish(st, g, rp, rq, rr, ex, ey, ez_)


def _floats4(q) -> tuple[float, float, float, float]:
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


_attitude_step = entry(attitude_step, new_record(AttitudeStatus), new_record(AttitudeGains), (1.0, 0.0, 0.0, 0.0),
                       (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)


class AttitudeController:
    """``update(q_sp, q, rate_ff=(0,0,0), yaw_rate_ff=0.0) -> (p_sp, q_sp, r_sp)`` in rad/s."""

    __slots__ = ("params", "status", "_ST", "_G")

    def __init__(self, params: AttitudeParams | None = None) -> None:
        self._ST = new_record(AttitudeStatus)
        self._G = new_record(AttitudeGains)
        self.status = struct(self._ST)
        self.set_params(params if params is not None else AttitudeParams())

    def set_params(self, params: AttitudeParams) -> None:
        self.params = params
        w = params.yaw_weight
        w = 0.0 if w < 0.0 else (1.0 if w > 1.0 else w)
        k_yaw = params.p_yaw / w if w > 1e-4 else params.p_yaw
        copy_into(self._G, AttitudeGains(params.p_roll, params.p_pitch, k_yaw, w, params.max_rp, params.max_y))

    def reset(self) -> None:
        """Forget the setpoint (the current attitude is held until a new one arrives)."""
        st = self.status
        st.have_sp = False
        st.sp_w, st.sp_x, st.sp_y, st.sp_z = 1.0, 0.0, 0.0, 0.0
        st.rate_p = st.rate_q = st.rate_r = 0.0

    def update(self, q_sp: tuple[float, float, float, float], q: tuple[float, float, float, float],
               rate_ff: tuple[float, float, float] = (0.0, 0.0, 0.0),
               yaw_rate_ff: float = 0.0) -> tuple[float, float, float]:
        """Rate setpoints (body FRD, rad/s) driving attitude ``q`` to ``q_sp`` (both w, x, y, z)."""
        return _attitude_step(self._ST, self._G, _floats4(q_sp), _floats4(q),
                             (float(rate_ff[0]), float(rate_ff[1]), float(rate_ff[2])), float(yaw_rate_ff))
