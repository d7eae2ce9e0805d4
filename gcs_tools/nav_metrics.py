"""How well a flight followed its plan: cross-track error to the planned path, overshoot at
stop waypoints, altitude on the legs.  Pure numpy on (N, 2|3) arrays of NED positions (m, the
same datum for track and plan: home); times in simulated seconds.

Cross-track error is the horizontal distance from the vehicle to the nearest point of the
planned polyline (its legs as segments), so a rounded fly-through corner counts by how far it
leaves the corner's two legs.  Overshoot at a stop waypoint is how far the vehicle goes past
it along the incoming leg (0 if it stops short).
"""
from __future__ import annotations

import math

import numpy as np


def polyline_distance(xy: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Horizontal distance (m) of each point xy (N, 2) to the polyline poly (K, 2), K ≥ 2."""
    xy = np.asarray(xy, float)[:, :2]
    poly = np.asarray(poly, float)[:, :2]
    best = np.full(len(xy), np.inf)
    for a, b in zip(poly[:-1], poly[1:]):
        d = b - a
        n2 = float(d @ d)
        u = np.zeros(len(xy)) if n2 < 1e-12 else np.clip(((xy - a) @ d) / n2, 0.0, 1.0)
        p = a + u[:, None] * d
        best = np.minimum(best, np.hypot(*(xy - p).T))
    return best


def along_track_past(xy: np.ndarray, a, b) -> np.ndarray:
    """Signed distance (m) of each point past b along the leg a → b (negative: short of b)."""
    a, b = np.asarray(a, float)[:2], np.asarray(b, float)[:2]
    u = b - a
    u = u / max(math.hypot(*u), 1e-9)
    return (np.asarray(xy, float)[:, :2] - b) @ u


def rms(v) -> float | None:
    v = np.asarray(v, float)
    return float(np.sqrt(np.mean(v * v))) if len(v) else None


def leg_metrics(t: np.ndarray, pos: np.ndarray, plan: np.ndarray, t0: float, t1: float,
                alt_m: float | None = None) -> dict:
    """Over [t0, t1] (s): cross-track RMS/max (m) to the polyline ``plan`` (K, 2|3), and the
    altitude error (m) to ``alt_m`` (m above home) if given; ``pos`` (N, 3) NED."""
    sel = (t >= t0) & (t <= t1)
    out: dict = {"samples": int(sel.sum())}
    if not sel.any():
        return out
    ct = polyline_distance(pos[sel], plan)
    out["cross_track_rms_m"] = rms(ct)
    out["cross_track_max_m"] = float(ct.max())
    if alt_m is not None:
        err = -pos[sel, 2] - alt_m
        out["altitude_error_max_m"] = float(np.abs(err).max())
        out["altitude_error_rms_m"] = rms(err)
    return out


def stop_overshoot(t: np.ndarray, pos: np.ndarray, a, b, t_arrive: float, t_leave: float) -> dict:
    """At the stop waypoint b (reached from a): the largest distance (m) past b along a → b over
    [t_arrive − 5 s, t_leave], and past where the vehicle settled (its mean along-track position
    over the last 0.5 s before t_leave) — the second leaves out the slowly wandering GPS error,
    the same before and after the stop."""
    sel = (t >= t_arrive - 5.0) & (t <= t_leave)
    if not sel.any():
        return {}
    s = along_track_past(pos[sel], a, b)
    tt = t[sel]
    settled = s[tt >= t_leave - 0.5]
    rest = float(np.mean(settled)) if len(settled) else float(s[-1])
    return {"overshoot_m": max(0.0, float(s.max())), "overshoot_settled_m": max(0.0, float(s.max()) - rest),
            "settled_offset_m": rest}
