"""Rerun recordings of a flight, on the timeline ``sim`` (simulated seconds).

Samples are buffered per entity as columns and written with ``rr.send_columns`` (about 1.5 µs
a row instead of ~50 µs for ``rr.log`` of one row), so recording costs the vehicle little.

Entity layout (units in brackets):
  /world/vehicle            Transform3D of the true pose (NED, m; quaternion body-to-world)
  /world/vehicle/body       Boxes3D + arms model of the airframe (FRD)
  /world/trail              Points3D, the true positions
  /world/estimate           Transform3D of the firmware's estimated pose
  /world/mission            LineStrips3D + Points3D of the mission's path and waypoints (NED, m)
  /world/fence              LineStrips3D of the fence: inclusion green, exclusion red (NED, m)
  /world/setpoint           Transform3D of the position setpoint (the firmware's NED, m)
  /navigation/cross_track                            [m] to the mission's path (truth)
  /navigation/setpoint/{north,east}, /navigation/estimate/{north,east}  [m NED]
  /navigation/mission_seq                            the current mission item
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

SCALAR_GROUPS = ("rates", "attitude", "altitude", "motors", "mixer", "battery", "pid", "navigation")


class FlightLog:
    """Column buffers; ``scalar(path, t, v)``, ``pose(path, t, xyz, q_wxyz)``, ``event(t, text)``,
    and whole columns at once (``scalar_columns``, ``pose_columns``).  A writer that keeps rows
    back (the recorder's 50 Hz streams) adds its ``sync`` with :meth:`add_source`: every read of
    the log (``scalars``, ``poses``, ``count``, ``pending``, the senders) calls it first.  Whole
    columns are kept as the arrays they came in until such a read (or a row of the same path)
    puts them in its lists: numpy → list costs about as much as taking the rows apart did, and
    a recorder in flight then leaves it to the writing at the end."""

    def __init__(self) -> None:
        self._scalars: dict[str, tuple[list, list]] = defaultdict(lambda: ([], []))
        self._poses: dict[str, tuple[list, list, list]] = defaultdict(lambda: ([], [], []))
        self._sources: list = []
        self.events: list[tuple[float, str, str]] = []
        self.dropped = 0  # samples that arrived non-finite
        self.flushed: dict[str, int] = defaultdict(int)  # rows already sent and dropped by flush()
        self._static_sent: set[int] = set()  # id()s of the streams that have the static entities
        self._trail_n = 0  # /world/vehicle samples seen by flush() (the trail takes every 10th)
        self.statics: dict[str, tuple[int, str, dict]] = {}  # path -> (version, kind, args): plan geometry
        self._statics_sent: set[tuple[int, str, int]] = set()  # (id(rec), path, version)
        self._live_sent: dict[str, int] = {}  # path -> rows already sent by send_new()
        self._cols: dict[str, list] = {}  # path -> columns logged and not in its lists yet: (t, v) or (t, xyz, q_xyzw)

    def add_source(self, sync) -> None:
        """``sync()`` puts a writer's kept-back rows into the log; called before every read."""
        self._sources.append(sync)

    def _pull(self) -> None:
        for sync in self._sources:
            sync()
        for path in list(self._cols):
            self._settle(path)

    def _settle(self, path: str) -> None:
        """The columns of ``path`` logged by :meth:`scalar_columns` / :meth:`pose_columns` into its lists."""
        for c in self._cols.pop(path):
            if len(c) == 2:
                ts, vs = self._scalars[path]
                ts.extend(c[0].tolist())
                vs.extend(c[1].tolist())
            else:
                ts, ps, qs = self._poses[path]
                ts.extend(c[0].tolist())
                ps.extend(map(tuple, c[1].tolist()))
                qs.extend(map(tuple, c[2].tolist()))

    @property
    def scalars(self) -> dict[str, tuple[list, list]]:
        """path → (times s, values), everything logged so far and not flushed."""
        self._pull()
        return self._scalars

    @property
    def poses(self) -> dict[str, tuple[list, list, list]]:
        """path → (times s, positions xyz m, quaternions xyzw), as ``scalars``."""
        self._pull()
        return self._poses

    def scalar(self, path: str, t: float, v: float) -> None:
        if not math.isfinite(v):
            self.dropped += 1
            return
        if path in self._cols:  # after the columns logged before it
            self._settle(path)
        ts, vs = self._scalars[path]
        ts.append(t)
        vs.append(v)

    def scalar_columns(self, path: str, t: np.ndarray, v: np.ndarray) -> None:
        """Rows of ``path`` at once: times (s) and values, float64 arrays; non-finite values are
        dropped and counted, as by :meth:`scalar`."""
        ok = np.isfinite(v)
        if not ok.all():
            self.dropped += int(len(v) - np.count_nonzero(ok))
            t, v = t[ok], v[ok]
        self._scalars[path]  # (the path is in the log from now on)
        self._cols.setdefault(path, []).append((t, v))

    def pose(self, path: str, t: float, xyz, q_wxyz) -> None:
        if path in self._cols:
            self._settle(path)
        ts, ps, qs = self._poses[path]
        ts.append(t)
        ps.append(tuple(xyz))
        w, x, y, z = q_wxyz
        qs.append((x, y, z, w))  # rerun wants xyzw

    def pose_columns(self, path: str, t: np.ndarray, xyz: np.ndarray, q_wxyz: np.ndarray) -> None:
        """Rows of ``path`` at once: times (s), (N, 3) positions (m) and (N, 4) quaternions (w, x, y, z)."""
        self._poses[path]
        self._cols.setdefault(path, []).append((t, xyz, q_wxyz[:, [1, 2, 3, 0]]))  # rerun wants xyzw

    def static(self, path: str, kind: str, **args) -> None:
        """Static geometry (kind "strips": strips, colors; "points": positions, labels, colors), sent
        to every stream once per change (a new plan replaces the old one)."""
        version = self.statics[path][0] + 1 if path in self.statics else 0
        self.statics[path] = (version, kind, args)

    def event(self, t: float, text: str, level: str = "INFO") -> None:
        self.events.append((t, text, level))

    def count(self, path: str) -> int:
        """Rows of ``path`` logged so far (including those :meth:`flush` already sent)."""
        self._pull()
        n = self.flushed.get(path, 0)
        if path in self._scalars:
            n += len(self._scalars[path][0])
        elif path in self._poses:
            n += len(self._poses[path][0])
        elif path == "/events":
            n += len(self.events)
        return n

    @property
    def pending(self) -> int:
        """Rows buffered and not yet sent by :meth:`flush`."""
        self._pull()
        return (sum(len(ts) for ts, _ in self._scalars.values()) + sum(len(ts) for ts, _, _ in self._poses.values())
                + len(self.events))

    # ------------------------------------------------------------------ writing
    def _send_static(self, rec) -> None:
        import rerun as rr

        if id(rec) in self._static_sent:
            return
        self._static_sent.add(id(rec))
        rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_DOWN, static=True)
        a = 0.11844
        rec.log("/world/vehicle/body", rr.Boxes3D(half_sizes=[[0.05, 0.04, 0.02]], colors=[[200, 200, 200]]),
                static=True)
        rec.log("/world/vehicle/arms", rr.LineStrips3D(
            [[[-a, a, 0], [a, -a, 0]], [[a, a, 0], [-a, -a, 0]], [[0, 0, 0], [0.15, 0, 0]]],
            colors=[[60, 60, 220], [60, 60, 220], [230, 60, 60]]), static=True)
        rec.log("/world/vehicle/props", rr.Points3D([[-a, a, 0], [a, a, 0], [a, -a, 0], [-a, -a, 0]],
                                                     radii=0.05, labels=["1", "2", "3", "4"]), static=True)
        rec.log("/world/setpoint/marker", rr.Points3D([[0, 0, 0]], radii=0.15, colors=[[250, 120, 0]]), static=True)

    def _send_statics(self, rec) -> None:
        import rerun as rr

        for path, (version, kind, args) in self.statics.items():
            key = (id(rec), path, version)
            if key in self._statics_sent:
                continue
            self._statics_sent.add(key)
            if kind == "strips":
                rec.log(path, rr.LineStrips3D(args["strips"], colors=args.get("colors")), static=True)
            else:
                rec.log(path, rr.Points3D(args["positions"], labels=args.get("labels"), colors=args.get("colors"),
                                          radii=args.get("radii", 0.3)), static=True)

    def _send_rows(self, rec, trail_stride: int | None = None, scalars=None, poses=None, events=None) -> None:
        """Send the buffered rows (or the given ``scalars``/``poses``/``events`` slices of them);
        the callers have pulled the kept-back rows in."""
        import rerun as rr

        self._send_statics(rec)
        scalars = self._scalars if scalars is None else scalars
        poses = self._poses if poses is None else poses
        events = self.events if events is None else events

        for path, (ts, vs) in scalars.items():
            if ts:
                rec.send_columns(path, indexes=[rr.TimeColumn("sim", duration=np.asarray(ts))],
                                 columns=rr.Scalars.columns(scalars=np.asarray(vs, dtype=np.float64)))
        for path, (ts, ps, qs) in poses.items():
            if not ts:
                continue
            rec.send_columns(path, indexes=[rr.TimeColumn("sim", duration=np.asarray(ts))],
                             columns=rr.Transform3D.columns(translation=np.asarray(ps), quaternion=np.asarray(qs)))
            if path == "/world/vehicle":
                if trail_stride is None:  # everything at once: at most ~2000 trail points
                    k, first = max(1, len(ts) // 2000), 0
                else:  # incremental: every trail_stride-th sample of the whole flight
                    k = trail_stride
                    first = (-self._trail_n) % k
                    self._trail_n += len(ts)
                pts = np.asarray(ps)[first::k]
                tt = np.asarray(ts)[first::k]
                if len(tt):
                    rec.send_columns("/world/trail", indexes=[rr.TimeColumn("sim", duration=tt)],
                                     columns=rr.Points3D.columns(positions=pts, radii=np.full(len(pts), 0.03)))
        for t, text, level in events:
            rec.set_time("sim", duration=t)
            rec.log("/events", rr.TextLog(text, level=level))

    def send(self, rec) -> None:
        """Send everything buffered to a RecordingStream (a file sink, a viewer, ...)."""
        self._send_static(rec)
        self._pull()
        self._send_rows(rec)

    def flush(self, rec, trail_stride: int = 10) -> int:
        """Send the rows buffered since the last flush to ``rec`` and drop them from the buffers
        (for live streams and long recordings: memory stays bounded, the viewer sees the flight
        as it happens).  :meth:`count` still counts them.  Returns the number of rows sent."""
        self._send_static(rec)
        n = self.pending  # (the kept-back rows pulled in once: what is sent is what is dropped)
        if not n:
            return 0
        self._send_rows(rec, trail_stride)
        for path, (ts, vs) in self._scalars.items():
            self.flushed[path] += len(ts)
            ts.clear()
            vs.clear()
        for path, (ts, ps, qs) in self._poses.items():
            self.flushed[path] += len(ts)
            ts.clear()
            ps.clear()
            qs.clear()
        self.flushed["/events"] += len(self.events)
        self.events.clear()
        return n

    def send_new(self, rec, trail_stride: int = 10) -> int:
        """Send to ``rec`` the rows logged since the last ``send_new`` and keep them (a live view
        of a log written whole at the end; one such stream per log).  Returns the rows sent."""
        self._send_static(rec)
        sent = self._live_sent
        scalars, poses = {}, {}
        self._pull()
        for path, (ts, vs) in self._scalars.items():
            a, b = sent.get(path, 0), min(len(ts), len(vs))
            if b > a:
                scalars[path] = (ts[a:b], vs[a:b])
                sent[path] = b
        for path, (ts, ps, qs) in self._poses.items():
            a, b = sent.get(path, 0), min(len(ts), len(ps), len(qs))
            if b > a:
                poses[path] = (ts[a:b], ps[a:b], qs[a:b])
                sent[path] = b
        a, b = sent.get("/events", 0), len(self.events)
        events = self.events[a:b]
        sent["/events"] = b
        n = sum(len(v[0]) for v in scalars.values()) + sum(len(v[0]) for v in poses.values()) + len(events)
        if n:
            self._send_rows(rec, trail_stride, scalars, poses, events)
        return n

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
                rrb.TimeSeriesView(origin="/navigation", name="navigation [m]"),
            ),
            column_shares=[2, 3],
        ),
        collapse_panels=True,
    )
