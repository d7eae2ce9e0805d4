"""Crash detector: disarm after an inverted or a high-speed ground impact (PX4's failure detector,
"FD_FAIL", and its "Crash detected" STATUSTEXT, in this firmware's terms).

Two conditions, checked at the commander rate while armed and flying (taken off since arming, and
not landed, or landed less than 2 s ago):

* tilt: the estimated tilt beyond FD_FAIL_TILT (deg) for FD_FAIL_TTRI s, on or near the ground
  (landed, or the altitude estimate below FD_GND_ALT m above home), with thrust commanded (the
  collective above the mixer's idle thrust).  An airborne flip is not near the ground.
* impact: an IMU shock (the estimator's: a specific force above 8 g, more than the motors can
  give) while the vertical speed estimate just before it was above FD_IMPACT_V m/s downward.  A
  normal landing (about 1 m/s) or a hard upright one below FD_IMPACT_V gives a shock too, and
  is not a crash.

Either one: STATUSTEXT "Crash detected: ..." at CRITICAL, then disarm (motors off).  The
detection is latched until the vehicle is armed again.  Frames NED; units s, m, m/s, rad (the
tilt parameter in deg, as PX4's FD_FAIL_R/P).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from fc_firmware.params import ParamDef, ParamFields, RegistryParams
from simlink import mavlink

if TYPE_CHECKING:
    from fc_firmware.firmware import Firmware

PARAMS: tuple[ParamDef, ...] = (
    ParamDef("FD_FAIL_TILT", 60.0, 10.0, 180.0, "deg", "Crash: tilt beyond this near the ground (180: off)"),
    ParamDef("FD_FAIL_TTRI", 1.0, 0.02, 10.0, "s", "Crash: the tilt must last this long"),
    ParamDef("FD_GND_ALT", 1.0, 0.0, 20.0, "m", "Crash: below this height the tilt check applies"),
    ParamDef("FD_IMPACT_V", 3.0, 0.0, 50.0, "m/s", "Crash: IMU shock while descending faster (0: off)"),
)

JUST_LANDED_S = 2.0  # s: landed this long or less still counts as flying

_P = ParamFields(PARAMS)


@dataclass(frozen=True, slots=True)
class CrashParams(RegistryParams):
    """Crash detector parameters (see PARAMS): tilt limit as its cosine, s, m, m/s."""

    cos_tilt: float = _P("FD_FAIL_TILT", lambda d: math.cos(math.radians(d)))
    tilt_s: float = _P("FD_FAIL_TTRI")
    gnd_alt: float = _P("FD_GND_ALT")
    impact_v: float = _P("FD_IMPACT_V")


@dataclass(slots=True)
class CrashStatus:
    detected: bool = False          # latched until re-armed
    reason: str = ""
    tilt_time: float = 0.0          # s the tilt condition has held
    last_shock_t: float = -1.0      # s (estimator clock): the last shock seen
    last_shock_vz: float = 0.0      # m/s NED: the vertical speed estimate before it


class CrashDetector:
    """See the module docstring.  ``update`` is the detection (no I/O); :func:`check` feeds it
    from the firmware and reacts."""

    __slots__ = ("params", "status")

    def __init__(self, params: CrashParams | None = None) -> None:
        self.params = params if params is not None else CrashParams()
        self.status = CrashStatus()

    def set_params(self, params: CrashParams) -> None:
        self.params = params

    def reset(self) -> None:
        """Armed again: forget the detection (the last shock seen is kept)."""
        st = self.status
        st.detected = False
        st.reason = ""
        st.tilt_time = 0.0

    def update(self, dt: float, active: bool, tilt_cos: float, near_ground: bool, thrust: bool,
               shock_t: float, shock_vz: float) -> str | None:
        """One check: ``active`` armed and flying; ``tilt_cos`` cos(estimated tilt); ``thrust``
        the collective above idle; ``shock_t``/``shock_vz`` the estimator's last IMU shock (s,
        m/s NED down positive).  Returns the reason when a crash is detected now, else None."""
        st = self.status
        p = self.params
        new_shock = shock_t > st.last_shock_t
        if new_shock:
            st.last_shock_t, st.last_shock_vz = shock_t, shock_vz
        if not active or st.detected:
            st.tilt_time = 0.0
            return None
        why = None
        if new_shock and p.impact_v > 0.0 and shock_vz > p.impact_v:
            why = f"impact at {shock_vz:.1f} m/s"
        if near_ground and thrust and tilt_cos < p.cos_tilt:
            st.tilt_time += dt
            if why is None and st.tilt_time >= p.tilt_s:
                tilt = math.degrees(math.acos(max(-1.0, min(1.0, tilt_cos))))
                why = f"tilt {tilt:.0f} deg near the ground for {st.tilt_time:.1f} s"
        else:
            st.tilt_time = 0.0
        if why is not None:
            st.detected = True
            st.reason = why
        return why


def check(fw: Firmware, dt: float) -> None:
    """At the commander rate (after the land detector): feed the detector, and on a crash say
    it (CRITICAL) and disarm."""
    cd = fw.crash
    e = fw.est.status
    land = fw.land.status
    flying = fw.commander.land_seen_airborne and (not land.landed or land.t_landed <= JUST_LANDED_S)
    if fw.armed and cd.status.detected:
        cd.reset()  # disarmed by the detection, so armed again since
    active = fw.armed and flying
    tilt_cos = 1.0 - 2.0 * (e.qx * e.qx + e.qy * e.qy)
    near = land.landed or e.alt < cd.params.gnd_alt
    why = cd.update(dt, active, tilt_cos, near, fw.collective > fw.mixer.t_idle, e.shock_t, e.shock_vz)
    if why is not None:
        fw.say(mavlink.MAV_SEVERITY_CRITICAL, f"Crash detected: {why}")
        fw.commander.disarm_now("crash detected")
