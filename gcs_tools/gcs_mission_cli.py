"""``quad-sitl gcs`` navigation subcommands (registered by :mod:`gcs_tools.gcs_cli`):

    mission upload FILE                 a QGC .plan's mission items or a WPL 110 file's rows
    mission download [FILE]             the vehicle's mission as WPL 110 (to FILE, else stdout)
    mission clear
    mission start [--wait] [--timeout-sim S]
                                        AUTO.MISSION (arming is yours); --wait until it is done
    fence upload FILE | fence clear     a .plan's geoFence, or a WPL 110 of fence items
    rally upload FILE | rally clear     a .plan's rallyPoints, or a WPL 110 of rally items
    goto LAT LON ALT [--yaw DEG] [--speed M/S] [--wait]
                                        DO_REPOSITION to LAT, LON (deg) at ALT m above home
    rtl [--wait]                        AUTO.RTL; --wait until landed and disarmed

A file that cannot be read exits with 2 and names the file and the line or field.
"""
from __future__ import annotations

import math
import sys

from gcs_tools.gcs_cli import GcsError
from gcs_tools.plan_files import FENCE, MISSION, RALLY, STORE_NAMES, PlanFileError, format_wpl, read_plan_file

STORES = {"mission": MISSION, "fence": FENCE, "rally": RALLY}


def _read_file(args) -> None:
    """Before connecting: read an upload's FILE into ``args.plan`` (exit 2 naming the fault)."""
    if getattr(args, "plan_cmd", None) != "upload":
        return
    mt = STORES[args.gcs_cmd]
    try:
        args.plan = read_plan_file(args.file, mt)
    except PlanFileError as e:
        raise GcsError(str(e), 2) from None
    if not args.plan.items(mt):
        raise GcsError(f"{args.file}: no {STORE_NAMES[mt]} items in it", 2)


def _cmd_plan(v, args, desc) -> int:
    """mission / fence / rally: upload, download, clear, start."""
    store = args.gcs_cmd
    mt = STORES[store]
    op = args.plan_cmd
    name = STORE_NAMES[mt]
    if op == "upload":
        pf = args.plan
        n = v.upload_plan(mt, pf.items(mt))
        others = [f"{len(pf.items(t))} {STORE_NAMES[t]} items (`gcs {STORE_NAMES[t]} upload FILE`)"
                  for t in (MISSION, FENCE, RALLY) if t != mt and pf.items(t)]
        note = f"; the file also has {', '.join(others)}" if others else ""
        print(f"uploaded {n} {name} items from {args.file}{note}")
        return 0
    if op == "download":
        text = format_wpl(v.download_plan(mt))
        if args.file:
            try:
                with open(args.file, "w", encoding="utf-8") as f:
                    f.write(text)
            except OSError as e:
                raise GcsError(f"{name} download: cannot write {args.file}: {e.strerror or e}", 1) from None
            print(f"saved {text.count(chr(10)) - 1} {name} items to {args.file}")
        else:
            sys.stdout.write(text)
        return 0
    if op == "clear":
        v.clear_plan(mt)
        print(f"{name} cleared")
        return 0
    if op == "start":
        v.start_mission()
        v.pump(0.05)
        print(f"mission started: mode {v.mode_name}{'' if v.armed else ' (disarmed: it flies once armed)'}",
              flush=True)
        if args.wait:
            reached = v.wait_mission_done(args.timeout_sim)
            print(f"mission done: items reached {' '.join(map(str, reached))}")
        return 0
    raise GcsError(f"{store}: unknown operation {op!r}", 2)


def _cmd_goto(v, args, desc) -> int:
    for what, x in (("LAT", args.lat), ("LON", args.lon), ("ALT", args.alt)):
        if not math.isfinite(x):
            raise GcsError(f"goto: {what} must be a number, not {x:g}", 2)
    if abs(args.lat) > 90 or abs(args.lon) > 180:
        raise GcsError(f"goto: {args.lat:g} {args.lon:g} is not a latitude (±90) and longitude (±180)", 2)
    v.goto(args.lat, args.lon, args.alt, yaw_deg=args.yaw, speed=args.speed)
    print(f"going to {args.lat:.7f} {args.lon:.7f} at {args.alt:g} m above home", flush=True)
    if args.wait:
        v.wait_position(args.lat, args.lon, args.alt, tol_m=1.0, sim_timeout_s=args.timeout_sim,
                        wall_timeout_s=max(60.0, 10.0 * args.timeout_sim))
        print(f"there: {v.distance_to(args.lat, args.lon):.2f} m off, {v.altitude:.2f} m above home")
    return 0


def _cmd_rtl(v, args, desc) -> int:
    v.rtl()
    print("returning to launch", flush=True)
    if args.wait:
        v.wait_until(lambda s: not s.armed, sim_timeout_s=args.timeout_sim,
                     wall_timeout_s=max(60.0, 10.0 * args.timeout_sim), what="landed and disarmed")
        print("landed, disarmed")
    return 0


def add_subcommands(cmd, conn_opts) -> None:
    """Register mission, fence, rally, goto and rtl through gcs_cli's ``cmd(name, fn, help)``;
    ``conn_opts(parser, suppress=True)`` adds the connection options to a sub-parser."""
    for store, help_ in (("mission", "upload, download, clear, start the mission"),
                         ("fence", "upload or clear the geofence"), ("rally", "upload or clear the rally points")):
        p = cmd(store, _cmd_plan, help_)
        p.set_defaults(gcs_pre=_read_file)
        ops = p.add_subparsers(dest="plan_cmd", required=True, metavar="OP")
        q = ops.add_parser("upload", help=f"upload the {store} of a QGC .plan or WPL 110 file")
        q.add_argument("file", metavar="FILE")
        if store == "mission":
            q = ops.add_parser("download", help="the mission as QGC WPL 110, to FILE or stdout")
            q.add_argument("file", nargs="?", default=None, metavar="FILE")
        ops.add_parser("clear", help=f"clear the vehicle's {store}")
        if store == "mission":
            q = ops.add_parser("start", help="AUTO.MISSION (DO_SET_MODE 4/4); arming is yours")
            q.add_argument("--wait", action="store_true", help="wait until the mission is done")
            q.add_argument("--timeout-sim", type=float, default=300.0, metavar="S",
                           help="simulated seconds to wait with --wait (default 300)")
        for q in ops.choices.values():
            conn_opts(q, suppress=True)
    p = cmd("goto", _cmd_goto, "fly to LAT LON (deg) at ALT m above home and hold (DO_REPOSITION)")
    p.add_argument("lat", type=float, metavar="LAT")
    p.add_argument("lon", type=float, metavar="LON")
    p.add_argument("alt", type=float, metavar="ALT")
    p.add_argument("--yaw", type=float, default=None, metavar="DEG", help="heading there (default: free)")
    p.add_argument("--speed", type=float, default=None, metavar="M/S", help="ground speed (default: cruise)")
    p.add_argument("--wait", action="store_true", help="wait until within 1 m of the target")
    p.add_argument("--timeout-sim", type=float, default=120.0, metavar="S",
                   help="simulated seconds to wait with --wait (default 120)")
    p = cmd("rtl", _cmd_rtl, "return to launch (AUTO.RTL) and land")
    p.add_argument("--wait", action="store_true", help="wait until landed and disarmed")
    p.add_argument("--timeout-sim", type=float, default=300.0, metavar="S",
                   help="simulated seconds to wait with --wait (default 300)")
