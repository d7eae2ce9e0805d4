"""Starting and stopping a vehicle from the ground: free UDP ports, :func:`launch` (``python -m
gcs_tools.cli up`` on free ports, connected and held at t = 0) and :class:`SitlProcess`."""
from __future__ import annotations

import atexit
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
import weakref

from simlink.protocol import LOOPBACK

from gcs_tools.client.errors import LinkTimeout, VehicleError
from gcs_tools.client.vehicle import Vehicle
from gcs_tools.launcher import OWNER_ENV, child_env, end_process_group, stop_processes

_RUNNING: "weakref.WeakSet[SitlProcess]" = weakref.WeakSet()  # started, not yet stopped


def free_udp_port(host: str = LOOPBACK) -> int:
    """A UDP port that was free a moment ago (bind port 0, read it, close)."""
    return free_udp_ports(1, host)[0]


def free_udp_ports(n: int, host: str = LOOPBACK) -> list[int]:
    """``n`` distinct UDP ports that were free a moment ago: all bound at once (so the kernel
    cannot hand out one twice), read, then closed.  Another program may still take one before it
    is used: :func:`launch` starts again on new ports when that happens."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            socks.append(s)
            s.bind((host, 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


class SitlProcess:
    """A running ``python -m gcs_tools.cli up`` (its own process group), its log file and the
    ports it was given (``gcs``, ``api``: the client's; ``sim``, ``fc_gcs``, ``fc_api``: bound by it).
    ``temp_dir``: a directory made for it (state, and the log unless given elsewhere), removed by
    :meth:`stop`; :func:`launch` sets it once the vehicle has started (a failed start keeps it:
    the error names the log in it)."""

    def __init__(self, proc, args: list[str], log_path: str, ports: dict[str, int], sinks=()) -> None:
        self.proc = proc
        self.args = args
        self.log_path = log_path
        self.ports = ports
        self._sinks = list(sinks)
        self.temp_dir: str | None = None
        _RUNNING.add(self)

    @property
    def pid(self) -> int:
        return self.proc.pid

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def log_tail(self, lines: int = 60) -> str:
        try:
            with open(self.log_path, "r", errors="replace") as f:
                return "".join(f.readlines()[-lines:])
        except OSError:
            return ""

    def stop(self, timeout: float = 5.0) -> int | None:
        """SIGTERM the launcher, SIGKILL it after ``timeout`` wall s; then make sure nothing of
        its process group (plant, FC) is left.  Returns its exit code."""
        p = self.proc
        _RUNNING.discard(self)
        try:
            pgid = os.getpgid(p.pid)
        except (ProcessLookupError, PermissionError):
            pgid = None
        stop_processes([p], timeout)
        if pgid is not None and pgid == p.pid:  # its own session: the children share the group id
            end_process_group(pgid)
        for s in self._sinks:
            try:
                s.close()
            except OSError:
                pass
        self._sinks.clear()
        if self.temp_dir is not None:
            shutil.rmtree(self.temp_dir, ignore_errors=True)
            self.temp_dir = None
        return p.returncode


@atexit.register
def _stop_left_over() -> None:
    """At this process's exit, every vehicle it started and did not stop is stopped (a script
    that ends without ``shutdown()``, or one launched from a thread, which PDEATHSIG cannot tie
    to the process)."""
    for sp in list(_RUNNING):
        try:
            sp.stop(2.0)
        except Exception:  # stopping the others matters more
            pass


# $QUAD_SITL_LOCKSTEP=pipelined: every one-vehicle launch() in lockstep is pipelined (``up --pipeline``),
# so that a whole test suite can be flown in pipelined lockstep; strict (the default) changes nothing
LOCKSTEP_ENV = "QUAD_SITL_LOCKSTEP"


def lockstep_args(extra_args, env: dict | None = None) -> list[str]:
    """``["--pipeline"]`` when $QUAD_SITL_LOCKSTEP is ``pipelined`` and ``extra_args`` ask for
    neither real time nor the pipeline already; else ``[]``.  Another value is a ValueError."""
    v = (os.environ if env is None else env).get(LOCKSTEP_ENV, "").strip().lower() or "strict"
    if v not in ("strict", "pipelined"):
        raise ValueError(f"${LOCKSTEP_ENV}={v!r}: strict or pipelined")
    given = {str(a) for a in extra_args}
    return ["--pipeline"] if v == "pipelined" and not given & {"--pipeline", "--realtime"} else []


def state_paths(state_dir: str | None, log_path: str | None) -> tuple[str, str, str | None]:
    """(state directory, log file, the directory made here or None) of a launch: ``state_dir``
    (made if not there yet) or a new temporary one; the log ``log_path`` or ``up.log`` in it."""
    temp_dir = None
    if state_dir is None:
        state_dir = temp_dir = tempfile.mkdtemp(prefix="quad-sitl-state-")
    os.makedirs(state_dir, exist_ok=True)
    return state_dir, log_path if log_path is not None else os.path.join(state_dir, "up.log"), temp_dir


def up_options(state_dir: str, *, wipe: bool, hold: bool, params: dict | None, params_file: str | None,
               airframe: str | None, home, link_loss: float | None, extra_args) -> list[str]:
    """The ``quad-sitl up`` options that :func:`launch` and ``launch(count=N)`` share: ``params``
    ({name: value}) written to a 'NAME VALUE' file in ``state_dir``, or ``params_file``."""
    args = []
    if wipe:
        args.append("--wipe")
    if hold:
        args.append("--hold")
    if params:
        if params_file:
            raise ValueError("give params or params_file, not both")
        params_file = os.path.join(state_dir, "params-override.txt")
        with open(params_file, "w") as f:
            f.write("".join(f"{k} {float(val)!r}\n" for k, val in params.items()))
    if params_file:
        args += ["--params", str(params_file)]
    if airframe:
        args += ["--airframe", str(airframe)]
    if home is not None:
        args += ["--home", home if isinstance(home, str) else ",".join(str(x) for x in home)]
    if link_loss:
        args += ["--link-loss", str(link_loss)]
    return args + [str(a) for a in extra_args]


def up_env(env: dict | None) -> dict:
    """The environment of a ``quad-sitl up`` child: ``env`` (or ours), unbuffered, MAVLink 2;
    launched from the main thread, ``up`` ends with this process (``gcs_tools.launcher.exit_with_owner``;
    from another thread the vehicle is stopped at this process's exit, :func:`_stop_left_over`)."""
    e = child_env(env)
    e.setdefault("PYTHONUNBUFFERED", "1")
    e["MAVLINK20"] = "1"
    if threading.current_thread() is threading.main_thread():
        e[OWNER_ENV] = str(os.getpid())
    else:
        e.pop(OWNER_ENV, None)
    return e


def launch(*, seed: int = 0, speed: str | float = "max", hold: bool = True, params: dict | None = None,
           params_file: str | None = None, airframe: str | None = None, home: tuple | str | None = None,
           link_loss: float | None = None, extra_args: list[str] | tuple = (), state_dir: str | None = None,
           wipe: bool = True, log_path: str | None = None, startup_timeout: float = 60.0,
           python: str | None = None, env: dict | None = None, signing_key_file: str | None = None,
           bind_tries: int = 3, count: int | None = None, **client_kw) -> Vehicle | list[Vehicle]:
    """Start ``python -m gcs_tools.cli up`` on free ports and return a connected :class:`Vehicle`.

    With ``count`` N it returns a list of N Vehicles in one world (``up --count N``, see
    :func:`gcs_tools.client.fleet.launch_fleet`), sharing the clock.

    The vehicle's ``process`` attribute is the :class:`SitlProcess`; ``vehicle.shutdown()``
    closes the connection and stops the processes.  With ``hold`` the simulation starts held
    at t = 0 (the client owns the clock).  ``params`` ({name: value}) are written to a
    'NAME VALUE' file passed as ``--params`` (applied before the first tick), as is ``params_file``.
    Without ``state_dir`` the state (and the log, unless ``log_path`` is given) go in a temporary
    directory that ``shutdown()`` removes.
    A port found free can be taken by another program before the plant or the FC binds it: then
    ``up`` says "cannot bind" and exits, and this starts it again on new ports, up to
    ``bind_tries`` times in all.
    """
    if count is not None:
        from gcs_tools.client.fleet import launch_fleet
        return launch_fleet(count, seed=seed, speed=speed, hold=hold, params=params, params_file=params_file,
                            airframe=airframe, home=home, link_loss=link_loss, extra_args=extra_args,
                            state_dir=state_dir, wipe=wipe, log_path=log_path, startup_timeout=startup_timeout,
                            python=python, env=env, signing_key_file=signing_key_file, bind_tries=bind_tries,
                            **client_kw)
    for attempt in range(max(1, bind_tries)):
        try:
            return _launch_once(seed=seed, speed=speed, hold=hold, params=params, params_file=params_file,
                                airframe=airframe, home=home, link_loss=link_loss, extra_args=extra_args,
                                state_dir=state_dir, wipe=wipe, log_path=log_path,
                                startup_timeout=startup_timeout, python=python, env=env,
                                signing_key_file=signing_key_file, **client_kw)
        except _PortTaken:
            if attempt + 1 >= max(1, bind_tries):
                raise
    raise AssertionError("unreachable")


def wait_started(sp: SitlProcess, vehicles: list[Vehicle], ready: str, startup_timeout: float, what: str) -> None:
    """Wait until every one of ``vehicles`` has sent a HEARTBEAT and the line ``ready`` stands in
    the log of ``sp`` (a starting ``quad-sitl up``, named ``what`` in errors).  Raises
    :class:`_PortTaken` (start again on other ports) or VehicleError if it exits first, LinkTimeout
    after ``startup_timeout`` wall seconds."""
    deadline = time.monotonic() + startup_timeout
    waiting = list(vehicles)
    one = len(vehicles) == 1
    while True:
        if not sp.alive:
            tail = sp.log_tail()
            cls = _PortTaken if "cannot bind" in tail else VehicleError
            before = "a heartbeat" if one else "every vehicle's heartbeat"
            raise cls(f"{what} exited with code {sp.proc.returncode} before {before}; log {sp.log_path}:\n{tail}")
        if time.monotonic() > deadline:
            if not waiting:
                who = f"no {ready!r} in its log"
            elif one:
                who = "no heartbeat"
            else:
                who = (f"no heartbeat from vehicle{'s' if len(waiting) > 1 else ''} "
                       f"{', '.join(str(vehicles.index(v)) for v in waiting)}")
            raise LinkTimeout(f"{what}: {who} within {startup_timeout:g} s; log {sp.log_path}:\n{sp.log_tail()}")
        for v in list(waiting):
            try:
                v.wait_heartbeat(0.5 if one else 0.2)
                waiting.remove(v)
            except LinkTimeout:
                pass
        if not waiting and ready in sp.log_tail(200):
            return
        time.sleep(0.01)


class _PortTaken(VehicleError):
    """``up`` exited before a heartbeat because a port it was given was taken."""


def _launch_once(*, seed, speed, hold, params, params_file, airframe, home, link_loss, extra_args, state_dir,
                 wipe, log_path, startup_timeout, python, env, signing_key_file, **client_kw) -> Vehicle:
    """One try of :func:`launch`."""
    if signing_key_file is not None:
        client_kw.setdefault("signing_key", signing_key_file)
        extra_args = list(extra_args) + ["--signing-key", str(signing_key_file)]
    v = Vehicle.connect(f"udpin:{LOOPBACK}:0", wait=False, **client_kw)
    sinks = []
    try:
        gcs_port = v.local_port
        api_sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # holds the API port; absorbs its traffic
        api_sink.bind((LOOPBACK, 0))
        sinks.append(api_sink)
        api_port = api_sink.getsockname()[1]
        # the simulator port and the FC's own (local) link ports, none of them the client's
        # (the client's two sockets are still bound here, so the kernel hands out neither of those)
        sim_port, fc_gcs_port, fc_api_port = free_udp_ports(3)
        # hear only this FC: a just-stopped vehicle may still be sending to a port number reused here
        v.conn.port.connect((LOOPBACK, fc_gcs_port))
        state_dir, log_path, temp_dir = state_paths(state_dir, log_path)
        args = [python or sys.executable, "-m", "gcs_tools.cli", "up", "--speed", str(speed), "--seed", str(seed),
                "--gcs", f"{LOOPBACK}:{gcs_port}", "--api", f"{LOOPBACK}:{api_port}", "--sim-port", str(sim_port),
                "--gcs-port", str(fc_gcs_port), "--api-port", str(fc_api_port), "--state-dir", str(state_dir)]
        args += up_options(state_dir, wipe=wipe, hold=hold, params=params, params_file=params_file,
                           airframe=airframe, home=home, link_loss=link_loss, extra_args=extra_args)
        args += lockstep_args(extra_args)
        e = up_env(env)
        logf = open(log_path, "ab")
        try:
            logf.write(("$ " + " ".join(args) + "\n").encode())
            logf.flush()
            proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=logf, stderr=subprocess.STDOUT, env=e,
                                    start_new_session=True)
        finally:
            logf.close()
        sp = SitlProcess(proc, args, log_path, {"gcs": gcs_port, "api": api_port, "sim": sim_port,
                                                "fc_gcs": fc_gcs_port, "fc_api": fc_api_port}, sinks)
        sinks = []
        v.process = sp
    except BaseException:
        for s in sinks:
            s.close()
        v.close()
        raise
    try:
        # the FC is up, and the plant has bound its port
        wait_started(sp, [v], "plant: simulator link on", startup_timeout, "quad-sitl up")
        if hold:
            v.hold()
    except BaseException:
        v.shutdown()
        raise
    sp.temp_dir = temp_dir  # started: the state directory made here goes at shutdown
    return v

