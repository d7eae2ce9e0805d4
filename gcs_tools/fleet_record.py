"""The recorder of a world of N vehicles: ``quad-sitl up --count N --rerun FILE.rrd`` (or
``--rerun-spawn``, ``--rerun-connect URL``) records the whole fleet in one recording.

It is ``up``'s extra child, ``python -m gcs_tools.fleet_record --count N ...``: one client socket
per vehicle (each FC is given it as an extra ``--api i:127.0.0.1:PORT``; the ports go back to
``up`` through ``--ready-fd``), one :class:`gcs_tools.recorder.MavlinkRecorder` per vehicle, and
each vehicle's entities under ``/vehicles/{sysid}`` (``/vehicles/2/altitude/true``,
``/vehicles/2/world/vehicle``, ``/vehicles/2/events``, ...).  The 3-D view shows every vehicle
in the first one's frame: each ``/vehicles/{sysid}/world`` is translated by its home's offset
(north, east) from the first home (each recorder's ``origin``: the FC's home in its flight array).  With ``--release-clock``
(``up`` without ``--hold``) the world, started held, runs once every vehicle's streams are set.
One vehicle (``up`` without ``--count``) is recorded by ``quad-sitl record``, entity paths as
they always were.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

from simlink.geo import latlon_to_ned
from simlink.protocol import LOOPBACK

_PREFIX = "quad-sitl record (fleet)"


class PrefixedStream:
    """A Rerun RecordingStream seen by one vehicle's FlightLog: every entity path under
    ``prefix``; everything else passed through."""

    def __init__(self, rec, prefix: str) -> None:
        self._rec = rec
        self.prefix = prefix

    def log(self, path: str, *args, **kw):
        return self._rec.log(self.prefix + path, *args, **kw)

    def send_columns(self, path: str, *args, **kw):
        return self._rec.send_columns(self.prefix + path, *args, **kw)

    def __getattr__(self, name):
        return getattr(self._rec, name)


def fleet_blueprint(sysids):
    """The 3-D view and the events of all vehicles beside one tab of time series per vehicle."""
    import rerun.blueprint as rrb

    def tab(s):
        p = f"/vehicles/{s}"
        return rrb.Vertical(
            rrb.TimeSeriesView(origin=f"{p}/altitude", name=f"{s}: altitude [m]"),
            rrb.TimeSeriesView(origin=f"{p}/attitude", name=f"{s}: attitude [deg]"),
            rrb.TimeSeriesView(origin=f"{p}/rates", name=f"{s}: body rates [deg/s]"),
            rrb.TimeSeriesView(origin=f"{p}/motors", name=f"{s}: motors"),
            rrb.TimeSeriesView(origin=f"{p}/battery", name=f"{s}: battery"),
            name=f"system {s}")

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(rrb.Spatial3DView(origin="/vehicles", name="3-D"),
                         rrb.TextLogView(origin="/vehicles", name="events"), row_shares=[3, 1]),
            rrb.Tabs(*[tab(s) for s in sysids]),
            column_shares=[2, 3]),
        collapse_panels=True)


def open_fleet_stream(out, spawn: bool, connect_url, sysids):
    """A RecordingStream with the file / spawned viewer / gRPC sinks and the fleet blueprint."""
    import rerun as rr

    from gcs_tools.record_cmd import DEFAULT_VIEWER_URL, check_spawn, check_viewer_url

    rec = rr.RecordingStream("quad-sitl")
    sinks = []
    if out:
        sinks.append(rr.FileSink(str(out)))
    if spawn:
        check_spawn()
        rec.spawn(connect=False)
        sinks.append(rr.GrpcSink(DEFAULT_VIEWER_URL))
    if connect_url:
        check_viewer_url(connect_url)
        sinks.append(rr.GrpcSink(connect_url))
    if not sinks:
        return None
    rec.set_sinks(*sinks, default_blueprint=fleet_blueprint(sysids))
    rec.log("/vehicles", rr.ViewCoordinates.RIGHT_HAND_Z_DOWN, static=True)
    return rec


def run(args: argparse.Namespace) -> int:
    import rerun as rr

    from gcs_tools.client import Vehicle, VehicleError
    from gcs_tools.record_cmd import recorder_process, wait_for_vehicle
    from gcs_tools.recorder import MavlinkRecorder

    stop = recorder_process(args.nice)
    n = args.count
    vs = [Vehicle.connect(f"udpin:{LOOPBACK}:0", wait=False, signing_key=args.signing_key) for _ in range(n)]
    for v in vs:
        v._fleet = vs  # one clock: run_free through the first runs the world (gcs_tools.client.clock)
    if args.ready_fd is not None:  # tell `up` the ports, one per vehicle
        try:
            os.write(args.ready_fd, (",".join(str(v.local_port) for v in vs) + "\n").encode())
        finally:
            os.close(args.ready_fd)
    recorders = [MavlinkRecorder() for _ in range(n)]
    code = 0
    rec = None
    streams: list = []
    try:
        for i, v in enumerate(vs):
            if not wait_for_vehicle(v, args.timeout, stop):
                print(f"{_PREFIX}: {stop['why'] or f'no heartbeat from vehicle {i} within {args.timeout:g} s'}",
                      file=sys.stderr)
                return 0 if stop["why"] else 1
        sysids = [v.target_system for v in vs]
        try:
            rec = open_fleet_stream(args.out, args.rerun_spawn, args.rerun_connect, sysids)
        except Exception as e:  # a sink that cannot open: nothing to record to
            print(f"{_PREFIX}: {e}", file=sys.stderr)
            return 2
        streams = [PrefixedStream(rec, f"/vehicles/{s}") if rec is not None else None for s in sysids]
        placed = [False] * n
        for v, r in zip(vs, recorders):
            v.add_listener(r)
        try:
            for v, r in zip(vs, recorders):
                r.request_streams(v)
            if args.release_clock:
                vs[0].run_free()
        except VehicleError as e:
            print(f"{_PREFIX}: {e}", file=sys.stderr)
            code = 1
        print(f"{_PREFIX}: recording systems {', '.join(map(str, sysids))} from t = {vs[0].sim_time_s:.3f} s"
              + (f" to {args.out}" if args.out else ""), file=sys.stderr, flush=True)

        def flush() -> None:
            if rec is None:
                return
            for r, s in zip(recorders, streams):
                r.log.flush(s)  # (what it kept logged first: a recorder knows its origin from the rows)
            first = recorders[0].origin  # each vehicle's truth is from its own origin (its home)
            for i, r in enumerate(recorders):
                if not placed[i] and r.origin is not None and first is not None:
                    placed[i] = True
                    north, east = latlon_to_ned(r.origin[0], r.origin[1], first[0], first[1])
                    rec.log(f"/vehicles/{sysids[i]}/world", rr.Transform3D(translation=[north, east, 0.0]),
                            static=True)

        next_flush = time.monotonic() + args.flush
        while code == 0 and not stop["why"]:
            vs[0].pump(0.05)
            for v in vs[1:]:
                v.pump(0.0)
            now = time.monotonic()
            if now >= next_flush:
                flush()
                next_flush = now + args.flush
        for v in vs:  # what already reached the sockets still counts
            v.pump(0.0)
            v.pump(0.02)
    finally:
        for v in vs:
            v.close()
    lines = []
    for s, r in zip(sysids, recorders):
        summary = (f"received {r.received} messages, lost {r.lost} (MAVLink sequence gaps), "
                   f"{r.missing} samples missing from the 50 Hz streams")
        r.log.event(r._t, f"recorder: {summary}", "INFO" if r.lost == r.missing == 0 else "WARN")
        lines.append(f"system {s}: {summary}")
    if rec is not None:
        flush()
        try:
            rec.flush(timeout_sec=10.0)
        except Exception as e:  # a viewer that went away
            print(f"{_PREFIX}: flushing the recording: {e}", file=sys.stderr)
        rec.disconnect()
    print(f"{_PREFIX}: {stop['why'] or 'stopped'}: " + "; ".join(lines)
          + (f"; wrote {args.out}" if args.out else ""), file=sys.stderr, flush=True)
    return code


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m gcs_tools.fleet_record", description=__doc__.splitlines()[0])
    p.add_argument("--count", type=int, required=True, metavar="N")
    p.add_argument("--out", default=None, metavar="FILE.rrd")
    p.add_argument("--rerun-spawn", action="store_true")
    p.add_argument("--rerun-connect", default=None, metavar="URL")
    p.add_argument("--signing-key", default=None, metavar="FILE")
    p.add_argument("--timeout", type=float, default=120.0, metavar="S")
    p.add_argument("--flush", type=float, default=0.5, metavar="S")
    p.add_argument("--nice", type=int, default=10, metavar="N")
    p.add_argument("--ready-fd", type=int, default=None)
    p.add_argument("--release-clock", action="store_true")
    args = p.parse_args(argv)
    if args.count < 1:
        p.error("--count must be at least 1")
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
