"""Many vehicles in one world from the ground: :func:`launch_fleet` (``launch(count=N)``) starts
``python -m gcs_tools.cli up --count N`` on free ports and returns N connected Vehicles that
share the world's clock.

Vehicle i is connected to its FC's API link (``--api i:127.0.0.1:PORT``, the client's own socket,
which hears only that FC), so each Vehicle sees one system id (1+i); the GCS telemetry of all of
them goes to one sink socket (extra ``--gcs`` addresses in ``extra_args`` see all N vehicles, as a
ground station on 14550 would).  ``vehicles[k].hold()`` / ``run_until(t)`` / ``wait_until(...)``
on any of them hold and run the whole world (``gcs_tools.client.clock``).
"""
from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys

from simlink.protocol import LOOPBACK

from gcs_tools.client.errors import VehicleError
from gcs_tools.client.processes import (SitlProcess, _PortTaken, free_udp_ports, launch, state_paths, up_env,
                                        up_options, wait_started)
from gcs_tools.client.vehicle import Vehicle

PIDS_RE = re.compile(r"plant pid (\d+), fc pids? ([\d, ]+)")  # `up --count N`, or `up`
READY = "flight controllers connected"  # the world's line once every FC said hello


def launch_fleet(count: int, *, bind_tries: int = 3, **kw) -> list[Vehicle]:
    """``count`` vehicles in one world (``quad-sitl up --count N``), connected, the clock held at
    t = 0 with ``hold`` (the default); ``kw`` as :func:`gcs_tools.client.launch` (``params`` and
    ``params_file``, ``airframe``, ``seed``: vehicle i gets seed+i).  One vehicle: the plain
    two-process vehicle, in a list."""
    if count < 1:
        raise ValueError("count must be at least 1")
    if count == 1:
        return [launch(bind_tries=bind_tries, **kw)]
    for attempt in range(max(1, bind_tries)):
        try:
            return _launch_fleet_once(count, **kw)
        except _PortTaken:
            if attempt + 1 >= max(1, bind_tries):
                raise
    raise AssertionError("unreachable")


def _launch_fleet_once(n: int, *, seed=0, speed="max", hold=True, params=None, params_file=None, airframe=None,
                       home=None, link_loss=None, extra_args=(), state_dir=None, wipe=True, log_path=None,
                       startup_timeout=60.0, python=None, env=None, signing_key_file=None,
                       **client_kw) -> list[Vehicle]:
    extra_args = list(extra_args)
    if signing_key_file is not None:
        client_kw.setdefault("signing_key", signing_key_file)
        extra_args += ["--signing-key", str(signing_key_file)]
    vs: list[Vehicle] = []
    sinks = []
    try:
        for _ in range(n):
            vs.append(Vehicle.connect(f"udpin:{LOOPBACK}:0", wait=False, **client_kw))
        gcs_sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the GCS telemetry of all: absorbed
        gcs_sink.bind((LOOPBACK, 0))
        sinks.append(gcs_sink)
        ports = free_udp_ports(3 * n)  # none of them the clients' or the sink's (still bound)
        sim, fc_gcs, fc_api = ports[:n], ports[n:2 * n], ports[2 * n:]
        for v, p in zip(vs, fc_api):
            v.conn.port.connect((LOOPBACK, p))  # hear only this vehicle's FC
        state_dir, log_path, temp_dir = state_paths(state_dir, log_path)
        args = [python or sys.executable, "-m", "gcs_tools.cli", "up", "--count", str(n), "--speed", str(speed),
                "--seed", str(seed), "--gcs", f"{LOOPBACK}:{gcs_sink.getsockname()[1]}",
                "--sim-port", ",".join(map(str, sim)), "--gcs-port", ",".join(map(str, fc_gcs)),
                "--api-port", ",".join(map(str, fc_api)), "--state-dir", str(state_dir)]
        for i, v in enumerate(vs):
            args += ["--api", f"{i}:{LOOPBACK}:{v.local_port}"]
        args += up_options(state_dir, wipe=wipe, hold=hold, params=params, params_file=params_file,
                           airframe=airframe, home=home, link_loss=link_loss, extra_args=extra_args)
        e = up_env(env)
        with open(log_path, "ab") as logf:
            logf.write(("$ " + " ".join(args) + "\n").encode())
            logf.flush()
            proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=logf, stderr=subprocess.STDOUT, env=e,
                                    start_new_session=True)
        sp = SitlProcess(proc, args, log_path, {"gcs": gcs_sink.getsockname()[1], "api": [v.local_port for v in vs],
                                                "sim": sim, "fc_gcs": fc_gcs, "fc_api": fc_api}, sinks)
        sinks = []
        for i, v in enumerate(vs):
            v.process = sp
            v._fleet = vs
            v.fleet_index = i
    except BaseException:
        for s in sinks:
            s.close()
        for v in vs:
            v.close()
        raise
    try:
        wait_started(sp, vs, READY, startup_timeout, f"quad-sitl up --count {n}")
        if hold:
            vs[0].hold()
    except BaseException:
        shutdown_fleet(vs)
        raise
    sp.temp_dir = temp_dir  # started: the state directory made here goes at shutdown
    return vs


def shutdown_fleet(vehicles: list[Vehicle], timeout: float = 5.0) -> int | None:
    """Close every connection and stop the world's processes (once)."""
    code = None
    for v in vehicles:
        code = v.shutdown(timeout)
    return code


def fleet_pids(vehicle_or_process) -> dict[str, int]:
    """The pids ``up --count N`` (or ``up``) reported: {"plant": pid, "fc0": pid, "fc1": pid, ...}."""
    sp = getattr(vehicle_or_process, "process", vehicle_or_process)
    with open(sp.log_path, errors="replace") as f:
        m = PIDS_RE.search(f.read())
    if not m:
        raise VehicleError(f"no pids in {sp.log_path}:\n{sp.log_tail()}")
    out = {"plant": int(m.group(1))}
    for i, p in enumerate(x for x in m.group(2).split(",") if x.strip()):
        out[f"fc{i}"] = int(p)
    return out


def kill_fc(vehicle: Vehicle, sig: int = signal.SIGKILL) -> int:
    """Kill this vehicle's flight-controller process (a fault test); returns its pid."""
    pid = fleet_pids(vehicle)[f"fc{vehicle.fleet_index}"]
    os.kill(pid, sig)
    return pid
