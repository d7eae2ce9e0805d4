"""``quad-sitl plant``, ``quad-sitl fc`` and ``quad-sitl up``.

``up`` starts the plant and the flight controller as two OS processes (``python -m
gcs_tools.cli plant …`` and ``… fc …``), passes each the options that belong to it, and stops
both on Ctrl-C, SIGTERM, or when either exits: it says which side exited with what code and
exits non-zero — except when the plant ends by itself because ``--duration`` was reached, which
is a normal end (exit 0).  Children get SIGTERM if ``up`` itself dies (Linux PDEATHSIG).

Ports for instance I (simlink.protocol): simulator link 4560+I (plant binds), GCS link bound at
18570+I sending to --gcs (default 127.0.0.1:14550), API link bound at 14580+I sending to --api
(default 127.0.0.1:14540+I); system id 1+I.

Many vehicles (``up --count N``: one plant process for the world, N FCs): ``gcs_tools.fleet_up``.

Recording (``--rerun FILE.rrd``, ``--rerun-spawn``, ``--rerun-connect [URL]``, ``--rerun-web [PORT]``,
``--tlog FILE``):
``up`` starts a third child first, ``python -m gcs_tools.cli record --listen udpin:127.0.0.1:0 …``,
which binds an ephemeral port and reports it through a pipe; that address is added to the
FC's --gcs list (after the default 127.0.0.1:14550 or the --gcs given).  Unless --hold was
given (then the clock is the client's and the recorder never touches it) the plant starts
held and the recorder lets it run once it has set its stream rates, so that the whole flight
is recorded at full rate.  On the way out the plant and the FC are stopped first, then the
recorder (SIGTERM), which drains what reached it and writes its files.
"""
from __future__ import annotations

import argparse
import math
import os
import signal
import subprocess
import sys
import time

from gcs_tools import forkserver
from simlink import options
from simlink.protocol import (API_BIND_BASE, API_PEER_BASE, DEFAULT_GCS, DEFAULT_HOME, GCS_BIND_BASE, LOOPBACK,
                              SIM_PORT_BASE)
from simlink.runtime import log_line

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # the directory that holds gcs_tools/

FC_DEATH_GRACE_S = 5.0  # the plant notices in 1 s and the vehicle falls; then both are stopped
PLANT_DEATH_GRACE_S = 1.0  # the FC reports the sensor time-out before it is stopped
STOP_GRACE_S = 3.0  # plant and FC: SIGTERM, then SIGKILL after this
RECORDER_STOP_GRACE_S = 10.0  # the recorder drains its socket and writes its files


# ---------------------------------------------------------------------- child processes
def child_env(base: dict | None = None) -> dict:
    """``base`` (default os.environ) with this checkout first on PYTHONPATH, so that a child
    ``python -m gcs_tools.cli`` runs this code."""
    env = dict(os.environ if base is None else base)
    env["PYTHONPATH"] = ROOT + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def stop_processes(procs, grace_s: float) -> None:
    """SIGTERM each of ``procs`` (subprocess.Popen) still running, give them ``grace_s`` wall
    seconds together, then SIGKILL and reap each one left."""
    for p in procs:
        if p.poll() is None:
            try:
                p.send_signal(signal.SIGTERM)
            except OSError:
                pass
    deadline = time.monotonic() + grace_s
    for p in procs:
        try:
            p.wait(max(0.05, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def end_process_group(pgid: int, grace_s: float = 2.0) -> None:
    """Whatever is left of process group ``pgid``: SIGTERM, and SIGKILL what is still there
    after ``grace_s`` wall seconds (then waits up to ``grace_s`` again for it to go)."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(pgid, 0)
            os.killpg(pgid, sig)
        except (ProcessLookupError, PermissionError):
            return
        end = time.monotonic() + grace_s
        while time.monotonic() < end:
            try:
                os.killpg(pgid, 0)
            except (ProcessLookupError, PermissionError):
                break
            time.sleep(0.05)


# ---------------------------------------------------------------------- options
def _common(p: argparse.ArgumentParser, ports=int) -> None:
    p.add_argument("--instance", type=int, default=0, metavar="I",
                   help=f"vehicle instance: sim port {SIM_PORT_BASE}+I, system id 1+I, API {API_PEER_BASE}+I "
                        "(default 0)")
    p.add_argument("--sim-port", type=ports, default=None, metavar="P",
                   help=f"simulator-link UDP port (default {SIM_PORT_BASE}+I)"
                        + ("; with --count N: vehicle i on P+i, or P0,P1,... one each" if ports is not int else ""))
    p.add_argument("--realtime", action="store_true", help="both sides on the wall clock instead of lockstep")
    p.add_argument("--home", default=None, metavar="LAT,LON,ALT",
                   help="home position (deg, deg, m AMSL); default " + ",".join(f"{x:.10g}" for x in DEFAULT_HOME))
    p.add_argument("--bind", default=LOOPBACK, metavar="ADDR", help=f"address to bind (default {LOOPBACK})")


def _plant_opts(p: argparse.ArgumentParser) -> None:
    p.add_argument("--speed", default="1", metavar="N|max", help="lockstep pace: N x real time, or max (default 1)")
    p.add_argument("--seed", type=int, default=0, help="sensor-noise seed (default 0)")
    p.add_argument("--airframe", action="append", default=None, metavar="[I:]FILE",
                   help="plant airframe TOML (with --count: I:FILE for vehicle I only)")
    p.add_argument("--count", type=int, default=1, metavar="N",
                   help="N vehicles in one world: vehicle i on sim port 4560+I+i, system id 1+I+i (default 1)")
    p.add_argument("--spacing", type=float, default=None, metavar="M",
                   help="with --count: the homes M metres apart, east of the first (default 5)")
    p.add_argument("--hold", action="store_true", help="start with the simulated clock held (SIM_CLOCK)")
    p.add_argument("--pipeline", action="store_true",
                   help="pipelined lockstep: the plant integrates the next frame while the FC ticks, so each "
                        "actuator command applies one frame later (one loop period of delay); faster on 2+ CPUs")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S simulated seconds")
    p.add_argument("--link-loss", type=float, default=0.0, metavar="P",
                   help="test-only fault: drop this fraction of the plant's sensor-frame datagrams (seeded)")
    p.add_argument("--loop-hz", type=float, default=None, help=argparse.SUPPRESS)
    p.add_argument("--link-delay", type=float, default=0.0, metavar="MS",
                   help="test-only fault: delay the plant's sensor-frame datagrams by MS milliseconds")
    p.add_argument("--link-reorder", action="store_true",
                   help="test-only fault: let 5 %% of the sensor-frame datagrams be overtaken by the next one")
    p.add_argument("--wind", default=None, metavar="VN,VE,VD", help="constant wind, m/s NED (blowing towards)")
    p.add_argument("--turbulence", type=float, default=0.0, metavar="SIGMA",
                   help="seeded turbulence, 1-sigma m/s per axis (correlation 2 s)")
    p.add_argument("--gust", action="append", default=None, metavar="T,DUR,VN,VE,VD",
                   help="a 1-cos gust at T s lasting DUR s with peak (VN,VE,VD) m/s (repeatable)")
    p.add_argument("--fault", action="append", default=None, metavar="SPEC",
                   help="fault injection, e.g. motor2=0.5@30, gyro_stuck@20, baro_frozen@20, gps_lost@20 (repeatable)")


def _fc_opts(p: argparse.ArgumentParser, fleet: bool = False) -> None:
    ports = options.ports if fleet else int
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing on the GCS/API links: key file (32 bytes, 64 hex digits, or a passphrase)")
    p.add_argument("--gcs", action="append", default=None, metavar="HOST:PORT",
                   help=f"send GCS telemetry here (repeatable; default {DEFAULT_GCS})")
    p.add_argument("--api", action="append", default=None, metavar="HOST:PORT",
                   help=f"send API telemetry here (repeatable; default {LOOPBACK}:{API_PEER_BASE}+I)")
    p.add_argument("--gcs-port", type=ports, default=None, metavar="P",
                   help=f"local GCS-link port (default {GCS_BIND_BASE}+I)")
    p.add_argument("--api-port", type=ports, default=None, metavar="P",
                   help=f"local API-link port (default {API_BIND_BASE}+I)")
    p.add_argument("--sim-host", default=LOOPBACK, metavar="HOST", help=f"where the plant is (default {LOOPBACK})")
    p.add_argument("--params", default=None, metavar="[I:]FILE", action="append" if fleet else "store",
                   help="parameter overrides: TOML or 'NAME VALUE' lines, applied after the stored ones"
                        + (" (with --count: I:FILE for vehicle I only)" if fleet else ""))
    p.add_argument("--wipe", action="store_true", help="forget the stored parameters of this instance")
    p.add_argument("--state-dir", default=None, metavar="DIR",
                   help="where parameters persist (default $XDG_STATE_HOME/quad-sitl or ~/.local/state/quad-sitl)")
    p.add_argument("--com-of-loss-t", type=float, default=1.0, metavar="S",
                   help="OFFBOARD setpoint time-out, wall seconds of running clock (default 1.0)")


def _record_opts(p: argparse.ArgumentParser) -> None:
    from gcs_tools.record_cmd import DEFAULT_VIEWER_URL
    g = p.add_argument_group("recording (a third process: quad-sitl record)")
    g.add_argument("--rerun", default=None, metavar="FILE.rrd", help="record the flight to a Rerun file")
    g.add_argument("--rerun-spawn", action="store_true", help="open a Rerun viewer and stream the flight to it")
    g.add_argument("--rerun-connect", nargs="?", const=DEFAULT_VIEWER_URL, default=None, metavar="URL",
                   help=f"stream the flight to a running Rerun viewer (default URL {DEFAULT_VIEWER_URL})")
    g.add_argument("--tlog", default=None, metavar="FILE", help="write a MAVLink telemetry log of the GCS link")
    from gcs_tools.record_cmd import add_web_options
    add_web_options(g)  # --rerun-web [PORT] (on --bind), --rerun-memory-limit


PLANT_KEYS = ("instance", "sim_port", "realtime", "home", "bind", "speed", "seed", "airframe", "hold",
              "duration", "link_loss", "loop_hz", "wind", "turbulence", "gust", "fault", "link_delay", "link_reorder",
              "pipeline")
FC_KEYS = ("instance", "sim_port", "realtime", "home", "bind", "gcs", "api", "gcs_port", "api_port", "sim_host",
           "params", "wipe", "state_dir", "com_of_loss_t", "signing_key")


def _argv(args: argparse.Namespace, keys) -> list[str]:
    out: list[str] = []
    for k in keys:
        v = getattr(args, k, None)
        flag = "--" + k.replace("_", "-")
        if v is None or v is False:
            continue
        if v is True:
            out.append(flag)
        elif isinstance(v, list):
            for x in v:
                out += [flag, str(x)]
        else:
            out += [flag, str(v)]
    return out


# ---------------------------------------------------------------------- commands
def _cmd_plant(args: argparse.Namespace) -> int:
    from plant.shell.main import main
    return main(args)


def _cmd_fc(args: argparse.Namespace) -> int:
    from fc_firmware.shell.main import main
    return main(args)


def _pdeathsig() -> None:
    """SIGTERM this process when its parent dies (Linux PDEATHSIG): run in a child before exec,
    or by ``up`` itself (:func:`exit_with_owner`)."""
    try:
        import ctypes
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except Exception:
        pass


def check_vehicle_files(airframes, params, faults) -> dict:
    """Every vehicle's airframe and parameter file loads, and its faults parse (ValueError if
    not): one list entry per vehicle (None, or [] for faults: none).  Returns each parameter
    file's values, by path."""
    loaded: dict = {}
    try:
        if any(airframes):
            from plant.airframe import AirframeError, load_airframe
            try:
                for f in set(airframes) - {None}:
                    load_airframe(f)
            except AirframeError as e:
                raise ValueError(str(e)) from None
        if any(params):
            from fc_firmware.shell.param_store import ParamFileError, load_param_file
            try:
                for f in set(params) - {None}:
                    loaded[f] = load_param_file(f)
            except ParamFileError as e:
                raise ValueError(str(e)) from None
        if any(faults):
            from plant.faults import FaultError, parse_fault
            try:
                for spec in {s for specs in faults for s in specs}:
                    parse_fault(spec)
            except FaultError as e:
                raise ValueError(str(e)) from None
    except OSError as e:
        raise ValueError(str(e)) from None
    return loaded


def recording_error(args: argparse.Namespace) -> str | None:
    """What is wrong with ``up``'s recording options (a viewer to spawn or connect to, the
    directories of --rerun and --tlog), before anything starts; None: fine."""
    if getattr(args, "rerun_spawn", False) or getattr(args, "rerun_connect", None):
        from gcs_tools.record_cmd import RecordError, check_spawn, check_viewer_url
        try:
            if args.rerun_spawn:
                check_spawn()
            if args.rerun_connect:
                check_viewer_url(args.rerun_connect)
        except RecordError as e:
            return str(e)
    for opt in ("rerun", "tlog"):
        f = getattr(args, opt, None)
        if f and not os.path.isdir(os.path.dirname(os.path.abspath(f))):
            return f"--{opt}: directory {os.path.dirname(os.path.abspath(f))} does not exist"
    return None


def _validate(args: argparse.Namespace) -> str | None:
    """Check the options both children would reject, so that ``up`` fails fast and clearly."""
    try:
        options.speed(args.speed)
        options.home(args.home)
        for what in ("gcs", "api"):
            for s in getattr(args, what) or ():
                options.host_port(s, f"--{what}")
        options.link_faults(args)
    except ValueError as e:
        return str(e)
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        return "--duration must be a positive number of seconds"
    try:
        loaded = check_vehicle_files([args.airframe], [args.params], [args.fault or []])
    except ValueError as e:
        return str(e)
    why = recording_error(args)
    if why:
        return why
    vals = loaded.get(args.params, {})
    if "SYS_LOOP_HZ" in vals and args.loop_hz is None:
        args.loop_hz = vals["SYS_LOOP_HZ"]
    return None


OWNER_ENV = "QUAD_SITL_OWNER_PID"  # set by gcs_tools.client.launch(): the launching process's pid


def exit_with_owner() -> None:
    """``up`` started by a script's :func:`gcs_tools.client.launch` (``$QUAD_SITL_OWNER_PID``, the
    script's pid, from its main thread): SIGTERM when that script ends, however it ends (an
    exception, SIGKILL), so that the vehicle stops as on Ctrl-C instead of running on without an
    owner (Linux PDEATHSIG; if the owner is already gone, at once).  The variable is not passed on."""
    owner = os.environ.pop(OWNER_ENV, None)
    if not owner or not sys.platform.startswith("linux"):
        return
    _pdeathsig()
    try:
        gone = os.getppid() != int(owner)
    except ValueError:
        return
    if gone:
        os.kill(os.getpid(), signal.SIGTERM)


def _cmd_up(args: argparse.Namespace) -> int:
    from gcs_tools import fleet_up
    exit_with_owner()
    if args.count != 1:
        return fleet_up.cmd_up_fleet(args)
    problem = fleet_up.one_vehicle(args) or _validate(args)
    if problem:
        print(f"quad-sitl up: {problem}", file=sys.stderr)
        return 2
    if args.sim_host == LOOPBACK and args.bind not in (LOOPBACK, "0.0.0.0", ""):
        # the plant started here binds --bind, so the FC must look for it there (and bind its
        # own end of the simulator link there too), not on the default 127.0.0.1
        args.sim_host = args.bind
    base = [sys.executable, "-m", "gcs_tools.cli"]
    env = child_env()
    stopping = {"why": None}

    def _on_signal(signum, frame):
        stopping["why"] = signal.Signals(signum).name

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    kw = dict(env=env, preexec_fn=_pdeathsig if sys.platform.startswith("linux") else None,
              start_new_session=True)
    procs: dict[str, subprocess.Popen] = {}
    recording = bool(args.rerun or args.rerun_spawn or args.rerun_connect or args.tlog or args.rerun_web is not None)
    plant_argv, fc_argv = _argv(args, PLANT_KEYS), _argv(args, FC_KEYS)
    try:
        if recording:
            port = _start_recorder(args, base, kw, procs, stopping)
            if port is None:
                return 1
            if not args.gcs:
                fc_argv += ["--gcs", DEFAULT_GCS]  # the default stays
            fc_argv += ["--gcs", f"{LOOPBACK}:{port}"]
            if not args.hold and not args.realtime:
                plant_argv.append("--hold")  # the recorder lets it run once its streams are set
        procs["plant"] = forkserver.popen(base + ["plant"] + plant_argv, "plant", **kw)
        procs["fc"] = forkserver.popen(base + ["fc"] + fc_argv, "fc", **kw)
        log_line(f"quad-sitl up: plant pid {procs['plant'].pid}, fc pid {procs['fc'].pid}"
                 + (f", recorder pid {procs['recorder'].pid}" if "recorder" in procs else ""))
        while True:
            if stopping["why"]:
                log_line(f"quad-sitl up: {stopping['why']}: stopping the plant and the flight controller")
                return 0
            for name, p in procs.items():
                code = p.poll()
                if code is None:
                    continue
                if name == "plant" and code == 0 and args.duration is not None:
                    log_line(f"quad-sitl up: --duration {args.duration:g} s reached; stopping")
                    return 0
                others = " and the ".join(n for n in procs if n != name)
                how = f"signal {signal.Signals(-code).name}" if code < 0 else f"code {code}"
                what = {"plant": "plant", "fc": "flight controller (fc)", "recorder": "recorder"}[name]
                if name == "plant" and procs["fc"].poll() is None:
                    # the FC notices the silent simulator link (0.3 s) and says so to the ground
                    try:
                        procs["fc"].wait(PLANT_DEATH_GRACE_S)
                    except subprocess.TimeoutExpired:
                        pass
                if name == "fc" and procs["plant"].poll() is None and not args.realtime:
                    log_line(f"quad-sitl up: the {what} process (pid {p.pid}) exited with {how}; the plant lets the "
                             f"vehicle fall for up to {FC_DEATH_GRACE_S:g} s before it is stopped")
                    try:
                        procs["plant"].wait(FC_DEATH_GRACE_S)
                    except subprocess.TimeoutExpired:
                        pass
                log_line(f"quad-sitl up: the {what} process (pid {p.pid}) exited with {how}; stopping the {others}")
                return code if code > 0 else 1
            time.sleep(0.05)
    finally:
        _stop_all(procs)


def _stop_all(procs: dict) -> None:
    """Stop the plant and the FC, then (once they are gone) the recorder, so that it has
    everything the FC sent."""
    stop_processes([p for n, p in procs.items() if n != "recorder"], STOP_GRACE_S)
    if "recorder" in procs:
        stop_processes([procs["recorder"]], RECORDER_STOP_GRACE_S)


def recorder_sinks(args) -> list[str]:
    """The recorder's Rerun outputs that ``up`` passes on: ``--out``, ``--rerun-spawn``,
    ``--rerun-connect`` (to ``record`` and to the fleet's recorder alike)."""
    out = []
    if args.rerun:
        out += ["--out", args.rerun]
    if args.rerun_spawn:
        out.append("--rerun-spawn")
    if args.rerun_connect:
        out += ["--rerun-connect", args.rerun_connect]
    return out


def _start_recorder(args, base, kw, procs, stopping, timeout: float = 20.0) -> int | None:
    """Start ``record --listen udpin:127.0.0.1:0`` and return the port it bound (None on failure)."""
    import select
    r, w = os.pipe()
    cmd = base + ["record", "--listen", f"udpin:{LOOPBACK}:0", "--ready-fd", str(w), "--idle-timeout", "0",
                  "--timeout", "120"]
    cmd += recorder_sinks(args)
    if args.tlog:
        cmd += ["--tlog", args.tlog]
    if args.rerun_web is not None:
        cmd += ["--rerun-web", str(args.rerun_web), "--web-bind", args.bind,
                "--rerun-memory-limit", args.rerun_memory_limit]
    if args.signing_key:
        cmd += ["--signing-key", args.signing_key]
    if not args.hold and not args.realtime:
        cmd.append("--release-clock")
    try:
        procs["recorder"] = p = subprocess.Popen(cmd, pass_fds=(w,), **kw)
    finally:
        os.close(w)
    buf = b""
    deadline = time.monotonic() + timeout
    try:
        while not buf.endswith(b"\n"):
            left = deadline - time.monotonic()
            if left <= 0 or stopping["why"]:
                break
            ready, _, _ = select.select([r], [], [], min(left, 0.2))
            if ready:
                chunk = os.read(r, 64)
                if not chunk:  # the recorder closed the pipe without a port: it failed
                    break
                buf += chunk
    finally:
        os.close(r)
    if buf.strip().isdigit():
        return int(buf.strip())
    try:  # it closed the pipe: it is exiting
        code = p.wait(2.0)
    except subprocess.TimeoutExpired:
        code = None
    why = f"exited with code {code}" if code is not None else f"did not report its port within {timeout:g} s"
    if stopping["why"]:
        why = stopping["why"]
    log_line(f"quad-sitl up: the recorder (pid {p.pid}) {why}; not starting the vehicle")
    return None


def add_subcommands(sub) -> None:
    """Register ``plant``, ``fc`` and ``up`` on the ``quad-sitl`` sub-parser."""
    p = sub.add_parser("plant", help="run the plant process (simulator side of the HIL link)")
    _common(p, options.ports)
    _plant_opts(p)
    p.set_defaults(func=_cmd_plant)
    f = sub.add_parser("fc", help="run the flight-controller process (MAVLink GCS/API links)")
    _common(f)
    _fc_opts(f)
    f.set_defaults(func=_cmd_fc)
    u = sub.add_parser("up", help="start the plant and the flight controller as two processes")
    _common(u, options.ports)
    _plant_opts(u)
    _fc_opts(u, fleet=True)
    _record_opts(u)
    u.add_argument("--stop-on-death", action="store_true",
                   help="with --count: stop everything when one flight controller dies (default: report it, "
                        "the others fly on)")
    u.set_defaults(func=_cmd_up)
