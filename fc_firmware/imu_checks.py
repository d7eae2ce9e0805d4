"""The per-tick sensor plausibility checks of the failsafes, compiled (one source for the
firmware's tick and the FC shell's compiled frame, ``fc_firmware.shell.fast_frame``): a gyro
output that does not change, a baro output that does not change.  Their state is one record
(:class:`ImuChecks`); :class:`fc_firmware.failsafe.Failsafe` says and acts on what they return.

Times in s (simulated), gyro in rad/s FRD, baro altitude in m.
"""
from __future__ import annotations

from dataclasses import dataclass

from fc_firmware.compiled import entry, jit, new_record

GYRO_OK, GYRO_STUCK, GYRO_FAILED_NOW = 0, 1, 2  # gyro_check: changing (or not yet for long), stuck, stuck now
BARO_OK, BARO_BACK, BARO_SKIP, BARO_FROZEN_NOW = 0, 1, 2, 3  # baro_check: use it, use it (changing again), not, not (frozen now)


@dataclass
class ImuChecks:
    """The checks' state: the last gyro output (rad/s FRD) and how long it has been the same
    (s), whether it counts as failed; the last baro altitude (m; NaN before the first) and when
    it last changed (s), whether the baro counts as failed; and their parameters, s
    (FS_GYRO_STUCK_T, FS_BARO_STUCK_T: the firmware writes them here when they change)."""

    last_gx: float = 0.0
    last_gy: float = 0.0
    last_gz: float = 0.0
    gyro_same_t: float = 0.0
    gyro_failed: bool = False
    baro_last: float = float("nan")
    baro_changed_t: float = 0.0
    baro_failed: bool = False
    gyro_stuck_t: float = 0.2
    baro_stuck_t: float = 1.0


@jit
def gyro_check(R, gx: float, gy: float, gz: float, dt: float) -> int:
    """Every tick in flight with IMU data: the gyro output (gx, gy, gz) against the last one.
    GYRO_OK while it changes or has been the same for less than gyro_stuck_t s; GYRO_STUCK after
    that, GYRO_FAILED_NOW on the tick it becomes stuck (``gyro_failed`` set; cleared when the
    output changes)."""
    c = R[0]
    res = GYRO_OK
    if gx == c.last_gx and gy == c.last_gy and gz == c.last_gz:
        c.gyro_same_t += dt
        if c.gyro_same_t >= c.gyro_stuck_t:
            res = GYRO_STUCK
            if not c.gyro_failed:
                c.gyro_failed = True
                res = GYRO_FAILED_NOW
    else:
        c.gyro_same_t = 0.0
        c.gyro_failed = False
    c.last_gx, c.last_gy, c.last_gz = gx, gy, gz
    return res


@jit
def baro_check(R, alt: float, t: float, in_flight: bool) -> int:
    """Each new baro sample (altitude m at time t s): BARO_OK (use it) while the output changes,
    BARO_BACK when it changes again after a failure (``baro_failed`` cleared; use it); unchanged
    for baro_stuck_t s in flight, BARO_FROZEN_NOW once (``baro_failed`` set) and BARO_SKIP after;
    unchanged and not (yet) frozen: BARO_OK, or BARO_SKIP while the baro counts as failed.
    A NaN sample counts as changed (it is refused later, by the estimator)."""
    c = R[0]
    if alt != c.baro_last:
        c.baro_last = alt
        c.baro_changed_t = t
        if c.baro_failed:
            c.baro_failed = False
            return BARO_BACK
        return BARO_OK
    if in_flight and t - c.baro_changed_t >= c.baro_stuck_t:
        if not c.baro_failed:
            c.baro_failed = True
            return BARO_FROZEN_NOW
        return BARO_SKIP
    return BARO_SKIP if c.baro_failed else BARO_OK


def new_checks():
    """A fresh :class:`ImuChecks` record (a one-element record array)."""
    return new_record(ImuChecks)


_gyro_check = entry(gyro_check, new_checks(), 0.0, 0.0, 0.0, 0.002)
_baro_check = entry(baro_check, new_checks(), 0.0, 0.0, True)
