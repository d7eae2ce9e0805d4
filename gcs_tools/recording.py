"""Rerun recordings of a flight, on the timeline ``sim`` (simulated seconds).

Samples are buffered per entity as columns and written with ``rr.send_columns`` (about 1.5 µs
a row instead of ~50 µs for ``rr.log`` of one row), so recording costs the vehicle little.

Entity layout (units in brackets):
  /world/vehicle            Transform3D of the true pose (NED, m; quaternion body-to-world)
  /world/vehicle/body       Boxes3D + arms model of the airframe (FRD)
  /world/trail              Points3D, the true positions
  /world/estimate           Transform3D of the firmware's estimated pose
  /rates/{roll,pitch,yaw}/{setpoint,measured}        [deg/s]
  /attitude/{roll,pitch,yaw}/{setpoint,estimate,true} [deg]
  /altitude/{setpoint,estimate,true}                 [m above home]
  /motors/{1,2,3,4}/{command,rpm}                    [0..1], [RPM]
  /mixer/saturated                                   [0/1]
  /battery/{voltage,current,soc}                     [V], [A], [0..1]
  /pid/{roll,pitch,yaw}/{p,i,d}, /pid/climb/{p,i,d}  [normalised]
  /events                   TextLog: mode changes, arming, failsafes, STATUSTEXT
"""
from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

SCALAR_GROUPS = ("rates", "attitude", "altitude", "motors", "mixer", "battery", "pid")


class FlightLog:
    """Column buffers; ``scalar(path, t, v)``, ``pose(path, t, xyz, q_wxyz)``, ``event(t, text)``."""

    def __init__(self) -> None:
        self.scalars: dict[str, tuple[list, list]] = defaultdict(lambda: ([], []))
        self.poses: dict[str, tuple[list, list, list]] = defaultdict(lambda: ([], [], []))
        self.events: list[tuple[float, str, str]] = []
        self.dropped = 0  # samples that arrived non-finite

    def scalar(self, path: str, t: float, v: float) -> None:
        if not math.isfinite(v):
            self.dropped += 1
            return
        ts, vs = self.scalars[path]
        ts.append(t)
        vs.append(v)

    def pose(self, path: str, t: float, xyz, q_wxyz) -> None:
        ts, ps, qs = self.poses[path]
        ts.append(t)
        ps.append(tuple(xyz))
        w, x, y, z = q_wxyz
        qs.append((x, y, z, w))  # rerun wants xyzw

    def event(self, t: float, text: str, level: str = "INFO") -> None:
        self.events.append((t, text, level))

    def count(self, path: str) -> int:
        if path in self.scalars:
            return len(self.scalars[path][0])
        if path in self.poses:
            return len(self.poses[path][0])
        return 0

    # ------------------------------------------------------------------ writing
    def send(self, rec) -> None:
        """Send everything buffered to a RecordingStream (a file sink, a viewer, ...)."""
        import rerun as rr

        rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_DOWN, static=True)
        a = 0.11844
        rec.log("/world/vehicle/body", rr.Boxes3D(half_sizes=[[0.05, 0.04, 0.02]], colors=[[200, 200, 200]]),
                static=True)
        rec.log("/world/vehicle/arms", rr.LineStrips3D(
            [[[-a, a, 0], [a, -a, 0]], [[a, a, 0], [-a, -a, 0]], [[0, 0, 0], [0.15, 0, 0]]],
            colors=[[60, 60, 220], [60, 60, 220], [230, 60, 60]]), static=True)
        rec.log("/world/vehicle/props", rr.Points3D([[-a, a, 0], [a, a, 0], [a, -a, 0], [-a, -a, 0]],
                                                     radii=0.05, labels=["1", "2", "3", "4"]), static=True)
        for path, (ts, vs) in self.scalars.items():
            rec.send_columns(path, indexes=[rr.TimeColumn("sim", duration=np.asarray(ts))],
                             columns=rr.Scalars.columns(scalars=np.asarray(vs, dtype=np.float64)))
        for path, (ts, ps, qs) in self.poses.items():
            rec.send_columns(path, indexes=[rr.TimeColumn("sim", duration=np.asarray(ts))],
                             columns=rr.Transform3D.columns(translation=np.asarray(ps), quaternion=np.asarray(qs)))
            if path == "/world/vehicle" and ts:
                k = max(1, len(ts) // 2000)
                pts = np.asarray(ps)[::k]
                tt = np.asarray(ts)[::k]
                rec.send_columns("/world/trail", indexes=[rr.TimeColumn("sim", duration=tt)],
                                 columns=rr.Points3D.columns(positions=pts, radii=np.full(len(pts), 0.03)))
        for t, text, level in self.events:
            rec.set_time("sim", duration=t)
            rec.log("/events", rr.TextLog(text, level=level))

    def write(self, path: str, application_id: str = "quad-sitl") -> None:
        import rerun as rr

        rec = rr.RecordingStream(application_id)
        rec.save(str(path), default_blueprint=default_blueprint())
        self.send(rec)
        rec.flush()
        rec.disconnect()


def default_blueprint():
    """The 3-D view beside the time series looked at first: rates, altitude, motors, battery."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(rrb.Spatial3DView(origin="/world", name="3-D"),
                         rrb.TextLogView(origin="/events", name="events"), row_shares=[3, 1]),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/rates", name="body rates [deg/s]"),
                rrb.TimeSeriesView(origin="/attitude", name="attitude [deg]"),
                rrb.TimeSeriesView(origin="/altitude", name="altitude [m]"),
                rrb.TimeSeriesView(origin="/motors", name="motors"),
                rrb.TimeSeriesView(origin="/battery", name="battery"),
            ),
            column_shares=[2, 3],
        ),
        collapse_panels=True,
    )


def record_inproc_step(log: FlightLog, s) -> None:
    """Log one frame of an in-process vehicle (gcs_tools.inproc.InProcessSim) from its status structs."""
    from plant.rigid_body import quat_to_euler

    t = s.t
    pl, fw = s.plant, s.fw
    st = pl.state
    e = fw.est.status
    d = math.degrees
    log.pose("/world/vehicle", t, (st[0], st[1], st[2]), st[6:10])
    log.pose("/world/estimate", t, (e.x, e.y, e.z), (e.qw, e.qx, e.qy, e.qz))
    rs = fw.rate.status
    for k, axis in enumerate(("roll", "pitch", "yaw")):
        log.scalar(f"/rates/{axis}/setpoint", t, d((rs.sp_p, rs.sp_q, rs.sp_r)[k]))
        log.scalar(f"/rates/{axis}/measured", t, d(st[10 + k]))
    true_e = quat_to_euler(*st[6:10])
    asp = quat_to_euler(*fw.q_sp)
    for k, axis in enumerate(("roll", "pitch", "yaw")):
        log.scalar(f"/attitude/{axis}/setpoint", t, d(asp[k]))
        log.scalar(f"/attitude/{axis}/estimate", t, d((e.roll, e.pitch, e.yaw)[k]))
        log.scalar(f"/attitude/{axis}/true", t, d(true_e[k]))
    log.scalar("/altitude/setpoint", t, fw.alt.status.alt_sp)
    log.scalar("/altitude/estimate", t, e.alt)
    log.scalar("/altitude/true", t, -st[2])
    for i in range(4):
        log.scalar(f"/motors/{i + 1}/command", t, fw.motor[i])
        log.scalar(f"/motors/{i + 1}/rpm", t, pl.rpm[i])
    log.scalar("/mixer/saturated", t, 1.0 if fw.mixer.status.saturated else 0.0)
    b = fw.batt.status
    log.scalar("/battery/voltage", t, pl.battery.voltage)
    log.scalar("/battery/current", t, pl.battery.current)
    log.scalar("/battery/soc", t, b.remaining)
    for axis, ps in (("roll", rs.roll), ("pitch", rs.pitch), ("yaw", rs.yaw), ("climb", fw.alt.status.vz_pid)):
        log.scalar(f"/pid/{axis}/p", t, ps.p)
        log.scalar(f"/pid/{axis}/i", t, ps.i)
        log.scalar(f"/pid/{axis}/d", t, ps.d)
