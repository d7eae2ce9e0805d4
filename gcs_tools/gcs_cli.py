"""``quad-sitl gcs``: a small command-line ground station for a running vehicle.

    quad-sitl gcs [--listen HOST:PORT | --connect HOST:PORT] [--sysid S] [--timeout S] COMMAND ...

    status [--once] [--interval S]      one screen: mode, armed, attitude, altitude, battery
    arm [--force] | disarm [--force]
    takeoff ALT [--wait]                NAV_TAKEOFF to ALT m above home
    land [--wait]                       NAV_LAND here
    mode NAME                           MANUAL, STABILIZED, ALTCTL, POSCTL, AUTO.LOITER, ...
    rates R P Y [--for S]               OFFBOARD body rates (deg/s) with altitude hold for S
                                        simulated seconds, then back to the previous mode
    param list [PATTERN] | get NAME | set NAME VALUE | save FILE | load FILE
    mission upload FILE | download [FILE] | clear | start [--wait]
    fence upload FILE | clear          rally upload FILE | clear
    goto LAT LON ALT [--wait]          rtl [--wait]     (gcs_tools.gcs_mission_cli)

The link: ``--listen`` (default 127.0.0.1:14550, where the FC sends by default) binds the port
and waits for the FC's telemetry; ``--connect HOST:PORT`` writes to the FC's GCS port
(18570+I) instead, which makes this command a peer the FC answers.  The connection options go
before or after COMMAND.  The gcs commands never touch the simulated clock: use them on a
vehicle that runs (``quad-sitl up --speed 1``), not on one held by a test.  Many vehicles on one
GCS port (``quad-sitl up --count N``): ``--sysid S`` picks the one with system id S (the
commands go out to every FC that wrote to the port; each answers only its own).

Exit status: 0 done; 1 the vehicle refused (its reason is printed) or did not answer
("no heartbeat from ... within N s"); 2 bad usage.  ``save`` writes 'NAME VALUE' lines of
every parameter; ``load`` reads such lines (or QGC's 'sysid compid NAME VALUE type'), sets
each that differs and reports every one the vehicle rejects.
"""
from __future__ import annotations

import argparse
import math
import sys
import time

from simlink import options
from simlink.protocol import DEFAULT_GCS as DEFAULT_LISTEN  # the client's default, without importing it
from simlink.protocol import GCS_BIND_BASE, LOOPBACK


class GcsError(RuntimeError):
    """A failure to report as one line; ``code`` is the exit status."""

    def __init__(self, text: str, code: int = 1) -> None:
        super().__init__(text)
        self.code = code


# ---------------------------------------------------------------------- connection
def link_url(listen: str | None, connect: str | None) -> tuple[str, str]:
    """(mavutil URL, description) of the link to a vehicle: ``connect`` HOST:PORT (or :PORT on
    127.0.0.1) writes to the FC's GCS port; else bind ``listen`` (default 127.0.0.1:14550).
    Raises ValueError naming the option."""
    if connect:
        s = connect.strip()
        host, port = options.host_port(LOOPBACK + s if s.startswith(":") else s, "--connect", resolve=False)
        return f"udpout:{host}:{port}", f"{host}:{port}"
    listen = listen or DEFAULT_LISTEN
    try:
        return options.listen_url(listen), f"{listen} (listening)"
    except ValueError as e:
        raise ValueError(f"--listen {e}") from None


def _link(args) -> tuple[str, str]:
    try:
        return link_url(getattr(args, "listen", None), getattr(args, "connect", None))
    except ValueError as e:
        raise GcsError(str(e), 2) from None


def open_vehicle(args):
    from simlink.signing import SigningKeyError, load_signing_key
    from gcs_tools.client import LinkTimeout, Vehicle

    url, desc = _link(args)
    key = None
    if getattr(args, "signing_key", None):
        try:
            key = load_signing_key(args.signing_key)
        except SigningKeyError as e:
            raise GcsError(f"--signing-key: {e}", 2) from None
    try:
        sysid = getattr(args, "sysid", None)
        if sysid is not None and not 1 <= sysid <= 255:
            raise GcsError(f"--sysid {sysid}: a system id is 1..255", 2)
        v = Vehicle.connect(url, wait=False, signing_key=key, target_system=sysid)
    except OSError as e:
        raise GcsError(f"cannot open {desc}: {e.strerror or e}", 1) from None
    try:
        try:
            v.wait_heartbeat(args.timeout)
        except LinkTimeout:
            who = f"system {sysid}" if sysid is not None else desc
            raise GcsError(f"no heartbeat from {who}{' on ' + desc if sysid is not None else ''} within "
                           f"{args.timeout:g} s", 1) from None
        v.pump(0.05)  # the first telemetry after the heartbeat
    except BaseException:
        v.close()
        raise
    return v


# ---------------------------------------------------------------------- status
def _fmt(v: float, spec: str, unit: str = "") -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:{spec}}{unit}"


def status_text(v, desc: str = "") -> str:
    """The status screen of a Vehicle, as text."""
    r, p, y = v.attitude_deg
    rr_, pr, yr = v.rates_dps
    pre = v.prearm_ok
    lines = [
        f"system {v.target_system}{' via ' + desc if desc else ''}   t = {v.sim_time_s:.3f} s (simulated)",
        f"mode      {v.mode_name:<14} armed {'YES' if v.armed else 'no ':<4}  landed {v.landed_state_name}"
        f"   pre-arm {'-' if pre is None else ('ok' if pre else 'FAILING')}",
        f"attitude  roll {r:+7.2f}°   pitch {p:+7.2f}°   yaw {y:+8.2f}°",
        f"rates     roll {rr_:+7.2f}°/s pitch {pr:+7.2f}°/s yaw {yr:+8.2f}°/s",
        f"altitude  {v.altitude:7.2f} m above home ({v.alt_msl:.2f} m AMSL), climb {-v.vz:+.2f} m/s",
        f"battery   {_fmt(v.battery_voltage, '.2f', ' V')}  {_fmt(v.battery_current, '.2f', ' A')}  "
        f"{'-' if v.battery_remaining < 0 else str(v.battery_remaining) + ' %'}",
    ]
    texts = v.statustexts[-4:]
    if texts:
        lines.append("messages  " + "\n          ".join(f"[{s.sim_time_s:8.3f} s] {s.text}" for s in texts))
    return "\n".join(lines)


def _cmd_status(v, args, desc) -> int:
    want = ("ATTITUDE", "GLOBAL_POSITION_INT", "SYS_STATUS", "EXTENDED_SYS_STATE")
    end = time.monotonic() + 3.0
    while time.monotonic() < end and not all(k in v.messages for k in want):
        v.pump(0.05)
    if args.once:
        print(status_text(v, desc), flush=True)
        return 0
    tty = sys.stdout.isatty()
    try:
        while True:
            if time.monotonic() - v.last_heartbeat_wall > 5.0:
                text = f"no heartbeat for {time.monotonic() - v.last_heartbeat_wall:.0f} s\n" + status_text(v, desc)
            else:
                text = status_text(v, desc)
            if tty:
                sys.stdout.write("\x1b[H\x1b[2J" + text + "\n(Ctrl-C to quit)\n")
            else:
                sys.stdout.write(text + "\n\n")
            sys.stdout.flush()
            v.pump(args.interval)
    except KeyboardInterrupt:
        return 0


# ---------------------------------------------------------------------- commands
def _cmd_arm(v, args, desc) -> int:
    v.arm(force=args.force)
    print("armed" + (" (forced)" if args.force else ""))
    return 0


def _cmd_disarm(v, args, desc) -> int:
    v.disarm(force=args.force)
    print("disarmed" + (" (forced)" if args.force else ""))
    return 0


def _cmd_takeoff(v, args, desc) -> int:
    if not (math.isfinite(args.alt) and args.alt > 0):
        raise GcsError(f"takeoff: altitude must be a positive number of metres, not {args.alt:g}", 2)
    v.takeoff(args.alt)
    print(f"taking off to {args.alt:g} m")
    if args.wait:
        v.wait_until(lambda s: abs(s.altitude - args.alt) <= 0.3, sim_timeout_s=120.0, wall_timeout_s=600.0,
                     what=f"altitude {args.alt:g} m")
        print(f"at {v.altitude:.2f} m")
    return 0


def _cmd_land(v, args, desc) -> int:
    v.land()
    print("landing")
    if args.wait:
        v.wait_until(lambda s: not s.armed, sim_timeout_s=300.0, wall_timeout_s=900.0, what="landed and disarmed")
        print("landed, disarmed")
    return 0


def _cmd_mode(v, args, desc) -> int:
    try:
        v._resolve_mode(args.name)
    except ValueError as e:
        raise GcsError(f"mode: {e}", 2) from None
    v.set_mode(args.name)
    v.pump(0.05)
    print(f"mode {v.mode_name}")
    return 0


def _cmd_rates(v, args, desc) -> int:
    from fc_firmware.modes import Mode

    if not (math.isfinite(args.seconds) and args.seconds > 0):
        raise GcsError("rates: --for must be a positive number of seconds", 2)
    before = v.mode
    v.send_rates_dps(args.roll, args.pitch, args.yaw)  # thrust None: altitude hold
    if v.mode != Mode.OFFBOARD:
        v.set_mode(Mode.OFFBOARD)
    t0 = v.sim_time_s
    print(f"OFFBOARD body rates ({args.roll:g}, {args.pitch:g}, {args.yaw:g}) deg/s for {args.seconds:g} s",
          flush=True)
    try:
        v.wait_until(lambda s: s.sim_time_s - t0 >= args.seconds or s.mode != Mode.OFFBOARD,
                     sim_timeout_s=args.seconds + 1.0, wall_timeout_s=max(60.0, 10 * args.seconds),
                     what=f"{args.seconds:g} s of rates")
    finally:
        v.clear_setpoints()
    if v.mode != Mode.OFFBOARD:
        texts = "; ".join(v.texts()[-2:])
        raise GcsError(f"rates: the vehicle left OFFBOARD after {v.sim_time_s - t0:.2f} s "
                       f"(now {v.mode_name}){': ' + texts if texts else ''}")
    back = before if before not in (None, Mode.OFFBOARD) else Mode.AUTO_LOITER
    v.set_mode(back)
    print(f"done after {v.sim_time_s - t0:.2f} s; mode {v.mode_name}")
    return 0


# ---------------------------------------------------------------------- parameters
def format_value(value) -> str:
    """A parameter value as text: ints as ints, floats as the shortest float32 text."""
    if isinstance(value, int):
        return str(value)
    import numpy as np
    return str(np.float32(value))  # the shortest text that reads back as the same float32


def read_param_lines(path: str) -> list[tuple[int, str, float]]:
    """(line number, NAME, value) from 'NAME VALUE' or QGC 'sysid compid NAME VALUE type' lines."""
    try:
        text = open(path, encoding="utf-8").read()
    except (OSError, UnicodeDecodeError) as e:
        raise GcsError(f"param load: cannot read {path}: {getattr(e, 'strerror', None) or e}", 2) from None
    out = []
    for n, line in enumerate(text.splitlines(), 1):
        s = line.split("#", 1)[0].strip()
        if not s:
            continue
        f = s.replace(",", " ").replace("=", " ").split()
        if len(f) == 5 and f[0].isdigit() and f[1].isdigit():
            f = f[2:4]
        if len(f) != 2:
            raise GcsError(f"param load: {path}:{n}: expected 'NAME VALUE', got {line.strip()!r}", 2)
        try:
            out.append((n, f[0], float(f[1])))
        except ValueError:
            raise GcsError(f"param load: {path}:{n}: {f[1]!r} is not a number", 2) from None
    return out


def _reasons_once(e: Exception) -> str:
    """The error's text with each of the vehicle's reasons once (a refusal can arrive as more
    than one identical STATUSTEXT)."""
    text = str(e)
    texts = getattr(e, "texts", None)
    if texts:
        joined = "; ".join(texts)
        if text.endswith(joined):
            return text[: len(text) - len(joined)] + "; ".join(dict.fromkeys(texts))
    return "; ".join(dict.fromkeys(text.split("; ")))


def _cmd_param(v, args, desc) -> int:
    from gcs_tools.client import ParamError

    op = args.param_cmd
    if op == "list":
        ps = v.params()
        pat = (args.pattern or "").upper()
        for k, val in ps.items():
            if pat in k:
                print(f"{k} {format_value(val)}")
        return 0
    if op == "get":
        print(f"{args.name} {format_value(v.get_param(args.name))}")
        return 0
    if op == "set":
        try:
            value = float(args.value)
        except ValueError:
            raise GcsError(f"param set: {args.value!r} is not a number", 2) from None
        got = v.set_param(args.name, value)
        print(f"{args.name} {format_value(got)}")
        return 0
    if op == "save":
        ps = v.params()
        try:
            with open(args.file, "w", encoding="utf-8") as f:
                f.write(f"# quad-sitl parameters of system {v.target_system}, {len(ps)} values\n")
                for k, val in ps.items():
                    f.write(f"{k} {format_value(val)}\n")
        except OSError as e:
            raise GcsError(f"param save: cannot write {args.file}: {e.strerror or e}", 1) from None
        print(f"saved {len(ps)} parameters to {args.file}")
        return 0
    if op == "load":
        rows = read_param_lines(args.file)
        current = v.params()
        changed = unchanged = 0
        rejects = []
        for n, name, value in rows:
            old = current.get(name)
            if old is None:
                rejects.append(f"{args.file}:{n}: {name}: not a parameter of this vehicle")
                continue
            if float(old) == float(value) or format_value(old) == format_value(value):
                unchanged += 1
                continue
            try:
                v.set_param(name, value)
                changed += 1
            except ParamError as e:
                rejects.append(f"{args.file}:{n}: {_reasons_once(e)}")
        for r in rejects:
            print(r, file=sys.stderr)
        print(f"loaded {args.file}: {changed} set, {unchanged} unchanged, {len(rejects)} rejected")
        return 1 if rejects else 0
    raise GcsError(f"param: unknown operation {op!r}", 2)


# ---------------------------------------------------------------------- parser
def _conn_opts(p: argparse.ArgumentParser, suppress: bool) -> None:
    d = (lambda x: argparse.SUPPRESS) if suppress else (lambda x: x)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--listen", default=d(None), metavar="HOST:PORT",
                   help=f"bind here and wait for the FC's telemetry (default {DEFAULT_LISTEN})")
    g.add_argument("--connect", default=d(None), metavar="HOST:PORT",
                   help=f"write to the FC's GCS port ({GCS_BIND_BASE}+I) and become its peer")
    p.add_argument("--timeout", type=float, default=d(10.0), metavar="S",
                   help="wall seconds to wait for the vehicle's heartbeat (default 10)")
    p.add_argument("--signing-key", default=d(None), metavar="FILE",
                   help="MAVLink 2 signing key file (32 bytes, hex, or a passphrase)")
    p.add_argument("--sysid", type=int, default=d(None), metavar="S",
                   help="the vehicle with system id S (up --count N: 1..N on one GCS port); default the first heard")


def add_subcommand(sub) -> None:
    g = sub.add_parser("gcs", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                       help="command a running vehicle: status, arm, takeoff, mode, rates, param, "
                            "mission, goto, rtl ...")
    _conn_opts(g, suppress=False)
    gs = g.add_subparsers(dest="gcs_cmd", required=True, metavar="COMMAND")

    def cmd(name, fn, help_):
        p = gs.add_parser(name, help=help_)
        _conn_opts(p, suppress=True)
        p.set_defaults(gcs_fn=fn, func=run)
        return p

    p = cmd("status", _cmd_status, "mode, armed, attitude, altitude, battery (refreshing)")
    p.add_argument("--once", action="store_true", help="print one snapshot and exit")
    p.add_argument("--interval", type=float, default=0.5, metavar="S", help="refresh period, wall s (default 0.5)")
    p = cmd("arm", _cmd_arm, "arm (pre-arm checks apply unless --force)")
    p.add_argument("--force", action="store_true", help="skip the pre-arm checks")
    p = cmd("disarm", _cmd_disarm, "disarm (in the air only with --force)")
    p.add_argument("--force", action="store_true", help="disarm even in the air")
    p = cmd("takeoff", _cmd_takeoff, "take off to ALT m above home")
    p.add_argument("alt", type=float, metavar="ALT")
    p.add_argument("--wait", action="store_true", help="wait until the altitude is reached")
    p = cmd("land", _cmd_land, "land here")
    p.add_argument("--wait", action="store_true", help="wait until landed and disarmed")
    p = cmd("mode", _cmd_mode, "set the flight mode")
    p.add_argument("name", metavar="NAME")
    p = cmd("rates", _cmd_rates, "OFFBOARD body rates R P Y (deg/s) with altitude hold")
    p.add_argument("roll", type=float, metavar="R")
    p.add_argument("pitch", type=float, metavar="P")
    p.add_argument("yaw", type=float, metavar="Y")
    p.add_argument("--for", dest="seconds", type=float, default=1.0, metavar="S",
                   help="simulated seconds to stream the setpoint (default 1)")
    p = cmd("param", _cmd_param, "list, get, set, save, load parameters")
    ps = p.add_subparsers(dest="param_cmd", required=True, metavar="OP")
    q = ps.add_parser("list", help="print every parameter as 'NAME VALUE'")
    q.add_argument("pattern", nargs="?", default=None, metavar="PATTERN", help="only names containing this")
    q = ps.add_parser("get", help="print one parameter")
    q.add_argument("name", metavar="NAME")
    q = ps.add_parser("set", help="set one parameter (the vehicle's reason if rejected)")
    q.add_argument("name", metavar="NAME")
    q.add_argument("value", metavar="VALUE")
    q = ps.add_parser("save", help="write every parameter as 'NAME VALUE' lines")
    q.add_argument("file", metavar="FILE")
    q = ps.add_parser("load", help="set the parameters of a 'NAME VALUE' file")
    q.add_argument("file", metavar="FILE")
    for q in ps.choices.values():
        _conn_opts(q, suppress=True)
    from gcs_tools import gcs_mission_cli
    gcs_mission_cli.add_subcommands(cmd, _conn_opts)


def run(args: argparse.Namespace) -> int:
    from gcs_tools.client import VehicleError

    op = getattr(args, "param_cmd", None) or getattr(args, "plan_cmd", None)
    name = "quad-sitl gcs " + args.gcs_cmd + (f" {op}" if op else "")
    v = None
    try:
        _, desc = _link(args)
        if getattr(args, "gcs_pre", None) is not None:
            args.gcs_pre(args)  # what can fail before connecting (reading a file)
        v = open_vehicle(args)
        return args.gcs_fn(v, args, desc)
    except GcsError as e:
        print(f"{name}: {e}", file=sys.stderr)
        return e.code
    except (VehicleError, TimeoutError) as e:
        print(f"{name}: {_reasons_once(e)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    finally:
        if v is not None:
            v.close()
