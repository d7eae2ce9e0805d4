"""``quad-sitl up --count N``: one plant process for a world of N vehicles and N flight
controllers, vehicle i (0-based) with instance I+i: simulator link 4560+I+i, system id 1+I+i,
GCS link bound at 18570+I+i and API link at 14580+I+i sending to 14540+I+i; the GCS telemetry of
every FC goes to the same ``--gcs`` address(es) (one ground station sees N vehicles).  Homes
``--spacing`` m (default 5) east of the first (``plant.world.fleet_homes``; each FC is given its
own ``--home``).  Per vehicle: ``--params I:FILE``, ``--airframe I:FILE``, ``--fault I:SPEC``,
``--api I:HOST:PORT`` (a plain value: every vehicle); ``--sim-port``, ``--gcs-port``,
``--api-port`` P (vehicle i on P+i) or P0,P1,... (one each); ``--seed`` S gives vehicle i the
noise seed S+i.

A flight controller that dies is reported with the command that restarts it; the plant spins
its vehicle's motors down, it falls, and the others fly on (``--stop-on-death``: stop
everything instead).  ``up`` ends on Ctrl-C / SIGTERM, when the plant exits (``--duration``
reached: exit 0), or with ``--stop-on-death`` when an FC dies.
"""
from __future__ import annotations

import argparse
import math
import os
import shlex
import signal
import subprocess
import sys
import time

from simlink import options
from simlink.protocol import (DEFAULT_GCS, LOOPBACK, api_bind_port, gcs_bind_port, sim_port, system_id)

from gcs_tools import forkserver
from gcs_tools import launcher as L

FLEET_ONLY = ("sim_port", "airframe", "fault")  # plant options given in their per-vehicle form
FC_PER_VEHICLE = ("instance", "sim_port", "home", "api", "gcs_port", "api_port", "params")


def one_vehicle(args: argparse.Namespace) -> str | None:
    """``up`` without --count: the per-vehicle option forms reduced to one vehicle's (a
    problem to report, or None)."""
    try:
        for k in ("sim_port", "gcs_port", "api_port"):
            if isinstance(getattr(args, k, None), tuple):
                raise ValueError(f"--{k.replace('_', '-')}: one port for one vehicle (a list needs --count)")
        for k in ("airframe", "params"):
            v = getattr(args, k, None)
            if isinstance(v, list):
                setattr(args, k, options.one_per_vehicle(v, 1, f"--{k}")[0])
    except ValueError as e:
        return str(e)
    return None


class FleetPlan:
    """The argument lists of the plant and of each FC, checked."""

    def __init__(self, args: argparse.Namespace) -> None:
        from plant.world import DEFAULT_SPACING_M, fleet_homes

        n = self.count = args.count
        if n < 1:
            raise ValueError("--count must be at least 1")
        inst = args.instance
        if inst < 0 or 1 + inst + n - 1 > 255:
            raise ValueError(f"--instance {inst} --count {n}: system ids 1+I .. I+N must be 1..255")
        spacing = DEFAULT_SPACING_M if args.spacing is None else args.spacing
        if not (math.isfinite(spacing) and spacing >= 0.0):
            raise ValueError(f"--spacing {spacing!r}: must be a distance >= 0 m")
        if args.pipeline:
            raise ValueError("--pipeline is for one vehicle (not with --count)")
        if args.tlog:
            raise ValueError("--tlog is for one vehicle (with --count, --rerun records the whole fleet)")
        if getattr(args, "rerun_web", None) is not None:
            raise ValueError("--rerun-web is for one vehicle (with --count, --rerun records the whole fleet)")
        self.recording = bool(args.rerun or args.rerun_spawn or args.rerun_connect)
        why = L.recording_error(args)
        if why:
            raise ValueError(why)
        options.speed(args.speed)
        home = options.home(args.home)
        for s in args.gcs or ():
            options.host_port(s, "--gcs")
        apis = options.per_vehicle(args.api, n, "--api")
        for lst in apis:
            for s in lst:
                options.host_port(s, "--api")
        options.link_faults(args)
        if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
            raise ValueError("--duration must be a positive number of seconds")
        params = options.one_per_vehicle(args.params, n, "--params")
        L.check_vehicle_files(options.one_per_vehicle(args.airframe, n, "--airframe"), params,
                     options.per_vehicle(args.fault, n, "--fault"))
        sims = options.fleet_ports(args.sim_port, n, lambda i: sim_port(inst + i), "--sim-port")
        gcs_ports = options.fleet_ports(args.gcs_port, n, lambda i: gcs_bind_port(inst + i), "--gcs-port")
        api_ports = options.fleet_ports(args.api_port, n, lambda i: api_bind_port(inst + i), "--api-port")
        if len(set(sims + gcs_ports + api_ports)) != 3 * n:
            raise ValueError("the vehicles' simulator, GCS and API ports must all differ")
        if args.sim_host == LOOPBACK and args.bind not in (LOOPBACK, "0.0.0.0", ""):
            args.sim_host = args.bind  # as for one vehicle: the FCs look for the plant where it binds
        self.sysids = [system_id(inst + i) for i in range(n)]
        self.plant = (L._argv(args, [k for k in L.PLANT_KEYS if k not in FLEET_ONLY])
                      + ["--count", str(n), "--spacing", repr(float(spacing)), "--sim-port", ",".join(map(str, sims))]
                      + [x for f in args.airframe or () for x in ("--airframe", f)]
                      + [x for f in args.fault or () for x in ("--fault", f)])
        common = L._argv(args, [k for k in L.FC_KEYS if k not in FC_PER_VEHICLE])
        self.fcs = []
        for i, h in enumerate(fleet_homes(home, n, spacing)):
            a = ["--instance", str(inst + i), "--sim-port", str(sims[i]), "--gcs-port", str(gcs_ports[i]),
                 "--api-port", str(api_ports[i]), "--home", ",".join(repr(float(x)) for x in h)]
            for s in apis[i]:
                a += ["--api", s]
            if params[i]:
                a += ["--params", params[i]]
            self.fcs.append(common + a)


def _start_recorder(args, plan: FleetPlan, kw: dict, stopping: dict, timeout: float = 20.0):
    """Start ``python -m gcs_tools.fleet_record`` and give each FC its port as an extra --api
    (the world starts held unless --hold: the recorder lets it run once its streams are set).
    Returns the process, or None (said why)."""
    import select
    r, w = os.pipe()
    cmd = [sys.executable, "-m", "gcs_tools.fleet_record", "--count", str(plan.count), "--ready-fd", str(w)]
    cmd += L.recorder_sinks(args)
    if args.signing_key:
        cmd += ["--signing-key", args.signing_key]
    release = not args.hold and not args.realtime
    if release:
        cmd.append("--release-clock")
    try:
        p = subprocess.Popen(cmd, pass_fds=(w,), **kw)
    finally:
        os.close(w)
    buf = b""
    deadline = time.monotonic() + timeout
    try:
        while not buf.endswith(b"\n") and time.monotonic() < deadline and not stopping["why"]:
            ready, _, _ = select.select([r], [], [], 0.2)
            if ready:
                chunk = os.read(r, 256)
                if not chunk:
                    break
                buf += chunk
    finally:
        os.close(r)
    ports = buf.decode(errors="replace").strip().split(",")
    if len(ports) != plan.count or not all(x.isdigit() for x in ports):
        code = p.poll()
        why = stopping["why"] or (f"exited with code {code}" if code is not None
                                  else f"did not report its ports within {timeout:g} s")
        print(f"quad-sitl up: the recorder (pid {p.pid}) {why}; not starting the vehicles", file=sys.stderr, flush=True)
        L.stop_processes([p], L.STOP_GRACE_S)
        return None
    for a, port in zip(plan.fcs, ports):
        a += ["--api", f"{LOOPBACK}:{port}"]
    if release:
        plan.plant.append("--hold")
    return p


def cmd_up_fleet(args: argparse.Namespace) -> int:
    try:
        plan = FleetPlan(args)
    except ValueError as e:
        print(f"quad-sitl up: {e}", file=sys.stderr)
        return 2
    base = [sys.executable, "-m", "gcs_tools.cli"]
    stopping = {"why": None}

    def _on_signal(signum, frame):
        stopping["why"] = signal.Signals(signum).name

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    kw = dict(env=L.child_env(), preexec_fn=L._pdeathsig if sys.platform.startswith("linux") else None,
              start_new_session=True)
    n = plan.count
    plant = recorder = fc_server = None
    fcs: list[subprocess.Popen] = []

    def say(text: str) -> None:
        print(f"quad-sitl up: {text}", file=sys.stderr, flush=True)

    try:
        if plan.recording:
            recorder = _start_recorder(args, plan, kw, stopping)
            if recorder is None:
                return 1
        plant = forkserver.popen(base + ["plant"] + plan.plant, "plant", **kw)
        fc_kw, fc_server = _fc_server(kw, n, say)
        for a in plan.fcs:
            fcs.append(forkserver.popen(base + ["fc"] + a, "fc", **fc_kw))
        say(f"a world of {n} vehicles: plant pid {plant.pid}, fc pids {', '.join(str(p.pid) for p in fcs)} "
            f"(systems {', '.join(map(str, plan.sysids))}); GCS telemetry of all to "
            f"{', '.join(args.gcs or [DEFAULT_GCS])}" + (f"; recorder pid {recorder.pid}" if recorder else ""))
        dead: set[int] = set()
        while True:
            if stopping["why"]:
                say(f"{stopping['why']}: stopping the plant and the {n} flight controllers")
                return 0
            code = plant.poll()
            if code is not None:
                if code == 0 and args.duration is not None:
                    say(f"--duration {args.duration:g} s reached; stopping")
                    return 0
                say(f"the plant process (pid {plant.pid}) exited with {_how(code)}; stopping the flight controllers")
                _wait_any(fcs, L.PLANT_DEATH_GRACE_S)  # they report the silent simulator link first
                return code if code > 0 else 1
            for i, p in enumerate(fcs):
                if i in dead or (code := p.poll()) is None:
                    continue
                dead.add(i)
                who = f"vehicle {i} (system {plan.sysids[i]}): the flight controller (fc) process (pid {p.pid}) " \
                      f"exited with {_how(code)}"
                if args.stop_on_death:
                    say(f"{who}; --stop-on-death: the plant lets it fall for up to {L.FC_DEATH_GRACE_S:g} s, then "
                        "everything is stopped")
                    end = time.monotonic() + L.FC_DEATH_GRACE_S
                    while time.monotonic() < end and not stopping["why"] and plant.poll() is None:
                        time.sleep(0.05)
                    return code if code > 0 else 1
                left = n - len(dead)
                others = f"{left} other vehicle{'s fly' if left != 1 else ' flies'} on"
                restart = shlex.join(a for a in plan.fcs[i] if a != "--wipe")  # a restart keeps its parameters
                say(f"{who}; the plant spins its motors down and it falls, {others}. Restart it with: "
                    f"quad-sitl fc {restart}")
            time.sleep(0.05)
    finally:
        L.stop_processes([p for p in [plant] + fcs if p is not None], L.STOP_GRACE_S)
        if fc_server is not None:
            fc_server.stop()
        if recorder is not None:  # last: it drains what the FCs sent and writes its files
            L.stop_processes([recorder], L.RECORDER_STOP_GRACE_S)


def _fc_server(kw: dict, n: int, say) -> tuple[dict, forkserver.Servers | None]:
    """N flight controllers from one import of the FC's code: a fork server of this world's
    own (``gcs_tools.forkserver``), unless one serves already (a test suite's).  The keyword
    arguments for the FCs' ``forkserver.popen`` and the server to stop (or None: each FC a
    new process, as for one vehicle)."""
    env = kw["env"]  # up's children's: the server's too
    server = forkserver.start_unless_serving(env.get(forkserver.ENV), say, ("fc",)) if n > 1 else None
    if server is None:
        return kw, None
    return dict(kw, env=dict(env, **{forkserver.ENV: server.directory})), server


def _how(code: int) -> str:
    return f"signal {signal.Signals(-code).name}" if code < 0 else f"code {code}"


def _wait_any(procs, grace_s: float) -> None:
    end = time.monotonic() + grace_s
    while time.monotonic() < end and any(p.poll() is None for p in procs):
        time.sleep(0.05)
