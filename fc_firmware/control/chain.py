"""The every-tick control chain as one compiled call: attitude (when due) → body rates → mixer.

The firmware's tasks ``attitude`` (ATT_RATE_HZ), ``rate`` and ``mixer`` (every tick) call the
blocks' compiled steps (``attitude_step``, ``rate_step``, ``mix_update``) from one compiled
function, :func:`chain_step`, on the blocks' own record arrays, reading the estimate straight
from the estimator's status record: the tick's Python shrinks to gathering a few flags.

The chain's state between ticks is one float64 array ``X`` (indices ``X_*``): the body-rate
setpoint (rad/s FRD: the attitude controller's output, or the H_RATES setpoint written there),
the torque demands (normalised roll, pitch, yaw) and the motor commands (0..1, motors 1..4).
The firmware's ``sp.rates``, ``torque`` and ``motor`` are views of it.

The bundle :class:`ChainRecords` also carries what the rest of the compiled every-tick path
works on, so that the FC shell's compiled frame (``fc_firmware.shell.fast_frame``) takes one
argument: the estimator's state, parameter and gain arrays, the sensor checks' record
(``fc_firmware.imu_checks``) and that frame's buffers (the datagram in, its sensor values, the
answer out, two integers out).
"""
from __future__ import annotations

import numpy as np

from fc_firmware.compiled import INTERPRETED, entry, jit, new_record
from fc_firmware.control.attitude import AttitudeGains, AttitudeStatus, attitude_step
from fc_firmware.control.mixer import MixerGains, MixerStatus, mix_update
from fc_firmware.control.pid import PidParams, PidState, PidStatus
from fc_firmware.control.rate import RateGains, RateOut, rate_step
from fc_firmware.estimator.params import EstimatorParams
from fc_firmware.estimator.state import EstimatorState, EstimatorStatus
from fc_firmware.imu_checks import new_checks
from simlink.mav2 import SENSOR_VALUES

X_RATES = 0  # 0..2: body-rate setpoint p, q, r (rad/s FRD)
X_TORQUE = 3  # 3..5: torque demands roll, pitch, yaw (normalised)
X_MOTOR = 6  # 6..9: motor commands 1..4 (0..1)
X_LEN = 10

# the blocks' record arrays the chain works on, and X, as one argument (numba unboxes each array
# argument in ~0.09 µs: eleven of them were ~1 µs of every tick, a bundle of them ~0.25 µs):
# compiled, a numba StructRef (its fields typed from the arrays it is made with); interpreted
# (NUMBA_DISABLE_JIT=1), a plain object with the same attributes
CHAIN_FIELDS = ("est", "att_st", "att_g", "rate_s", "rate_st", "rate_p", "rate_g", "rate_o", "mix_st", "mix_g", "x",
                "est_s", "est_p", "est_k", "checks", "rx", "sv", "tx", "io")
RX_BYTES = 1024  # the compiled frame's datagram buffer (the usual sensor frame is ~180 bytes)
TX_BYTES = 96  # its answer's (HIL_ACTUATOR_CONTROLS: 12 + 81 bytes at most)

if INTERPRETED:
    class ChainRecords:
        """The chain's arrays by name (interpreted)."""

        __slots__ = CHAIN_FIELDS

        def __init__(self, *arrays) -> None:
            for name, a in zip(CHAIN_FIELDS, arrays, strict=True):
                setattr(self, name, a)
else:
    from numba.core import types as _nb_types
    from numba.experimental import structref as _structref

    @_structref.register
    class ChainRecordsType(_nb_types.StructRef):
        """numba's type of :class:`ChainRecords`."""

        def preprocess_fields(self, fields):
            return tuple((name, _nb_types.unliteral(t)) for name, t in fields)

    class ChainRecords(_structref.StructRefProxy):
        """The chain's arrays by name (``ChainRecords(*arrays)`` in ``CHAIN_FIELDS`` order), one
        argument of :func:`chain_step`."""

        __slots__ = ()

    _structref.define_proxy(ChainRecords, ChainRecordsType, list(CHAIN_FIELDS))


@jit
def chain_records(*arrays):
    """The :class:`ChainRecords` of ``arrays`` (``CHAIN_FIELDS`` order), made by compiled code:
    cached (the proxy's own constructor compiles in every process: 0.3 s)."""
    return ChainRecords(*arrays)


@jit
def chain_step(B, att_due: bool, qw: float, qx: float, qy: float, qz: float, armed: bool, landed: bool,
               blind_u: float, collective: float, thrust_scale: float, dt: float) -> None:
    """One tick of the chain on the blocks' record arrays in the bundle B (:class:`ChainRecords`:
    estimator status EST; attitude AST, AG; rate RS, RST, RP, RG, RO; mixer MST, MG) and ``X``
    (see the module docstring).

    ``att_due``: the attitude controller runs (its rate came due, and the setpoint is not
    body rates), towards the attitude setpoint (qw, qx, qy, qz), body to NED.  Disarmed, the
    motors are 0 (the mixer still runs, unarmed); ``blind_u`` >= 0 (the IMU failsafe's blind
    descent) is every motor's command; landed at idle collective (<= the mixer's t_idle) no
    torque is mixed.  ``collective`` is thrust space 0..1, ``thrust_scale`` the battery
    monitor's sag factor, dt in s."""
    EST, AST, AG, X = B.est, B.att_st, B.att_g, B.x
    RS, RST, RP, RG, RO = B.rate_s, B.rate_st, B.rate_p, B.rate_g, B.rate_o
    MST, MG = B.mix_st, B.mix_g
    e = EST[0]
    if att_due:
        rp, rq, rr = attitude_step(AST, AG, (qw, qx, qy, qz), (e.qw, e.qx, e.qy, e.qz),
                                   (0.0, 0.0, 0.0), 0.0)
        X[X_RATES], X[X_RATES + 1], X[X_RATES + 2] = rp, rq, rr
    tr, tp, ty = rate_step(RS, RST, RP, RG, RO, MST, X[X_RATES], X[X_RATES + 1], X[X_RATES + 2], e.p, e.q, e.r, dt)
    X[X_TORQUE], X[X_TORQUE + 1], X[X_TORQUE + 2] = tr, tp, ty
    if not armed:
        mix_update(MST, MG, 0.0, 0.0, 0.0, 0.0, False, 1.0)
        u1 = u2 = u3 = u4 = 0.0
    elif blind_u >= 0.0:
        u1 = u2 = u3 = u4 = blind_u
    else:
        if landed and collective <= MG[0].t_idle:
            tr = tp = ty = 0.0  # no torque at idle on the ground
        u1, u2, u3, u4 = mix_update(MST, MG, tr, tp, ty, collective, True, thrust_scale)
    X[X_MOTOR], X[X_MOTOR + 1], X[X_MOTOR + 2], X[X_MOTOR + 3] = u1, u2, u3, u4


def frame_buffers() -> tuple:
    """The compiled frame's buffers (``CHAIN_FIELDS`` rx, sv, tx, io): the datagram in (uint8),
    its sensor values (float64, ``simlink.mav2.SENSOR_VALUES``), the answer out (uint8) and two
    int64 results (the answer's length, the truth's offset)."""
    return (np.zeros(RX_BYTES, dtype=np.uint8), np.zeros(SENSOR_VALUES), np.zeros(TX_BYTES, dtype=np.uint8),
            np.zeros(2, dtype=np.int64))


def example_records():
    """A :class:`ChainRecords` of fresh arrays of every field's kind (the entry points' example)."""
    return chain_records(new_record(EstimatorStatus), new_record(AttitudeStatus), new_record(AttitudeGains),
                         new_record(PidState, n=3), new_record(PidStatus, n=3), new_record(PidParams, n=3),
                         new_record(RateGains), new_record(RateOut), new_record(MixerStatus), new_record(MixerGains),
                         np.zeros(X_LEN), new_record(EstimatorState), new_record(EstimatorParams), np.zeros(6),
                         new_checks(), *frame_buffers())


_chain_step = entry(chain_step, example_records(), True, 1.0, 0.0, 0.0, 0.0, True, False, -1.0, 0.5, 1.0, 0.002)


class ControlChain:
    """The chain bound to a firmware's blocks: their record arrays, the estimator's and the
    sensor checks' (``checks``) and the compiled frame's buffers, gathered once in ``rec``, and
    its ``X``.
    ``step(att_due, q_sp, armed, landed, blind_u, collective, thrust_scale, dt)`` runs one tick."""

    __slots__ = ("x", "rec", "rx_view", "tx_view", "sv", "io")

    def __init__(self, est, att, rate, mixer, checks) -> None:
        self.x = np.zeros(X_LEN)
        rx, self.sv, tx, self.io = buffers = frame_buffers()
        self.rx_view, self.tx_view = memoryview(rx), memoryview(tx)  # the compiled frame's datagram, answer
        self.rec = chain_records(est._ST, att._ST, att._G, rate._S, rate._ST, rate._P, rate._G, rate._O,
                                 mixer.status_array, mixer._G, self.x, est._S, est._P, est._K, checks, *buffers)

    def step(self, att_due: bool, q_sp, armed: bool, landed: bool, blind_u: float, collective: float,
             thrust_scale: float, dt: float) -> None:
        """q_sp: the attitude setpoint (w, x, y, z), used when ``att_due``; see :func:`chain_step`
        (numbers of any Python or numpy kind: the entry point converts them as floats and bools)."""
        _chain_step(self.rec, att_due, q_sp[0], q_sp[1], q_sp[2], q_sp[3], armed, landed, blind_u, collective,
                    thrust_scale, dt)
