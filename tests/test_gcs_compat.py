"""Real ground software against a real two-process vehicle: MAVSDK 4.x and MAVProxy.

Each test starts ``python -m gcs_tools.cli up`` (plant + FC in lockstep, the clock running
freely at a modest speed: these tools time out on the wall clock) on free loopback ports in its
own process group, and always tears it down.  Every wait is on what the tool reports; wall-clock
limits are generous hang guards only.

- MAVSDK 4.x (the native binding, ``pip install mavsdk``): listens on the API link
  (``udpin://127.0.0.1:PORT``, the FC sends to ``--api``), discovers the autopilot, waits for
  health, downloads the parameters, sets the takeoff altitude, arms, takes off, lands; and
  MAVSDK's own example (issue 13): the clock held at power-on until MAVSDK watches, then an ARM
  the moment the health is all ok must be accepted.
- MAVProxy, headless: its command line read from a pipe (``--non-interactive`` reads no input
  at all), its stdout parsed: heartbeat and mode, ``param fetch``, ``param set``, modes,
  ``arm throttle``.
"""
from __future__ import annotations

import contextlib
import importlib.util
import os
import queue
import re
import struct
import subprocess
import sys
import threading
import time

import pytest

from gcs_tools.client import free_udp_ports
from gcs_tools.launcher import end_process_group, stop_processes

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SPEED = "6"  # times real time; lockstep simply runs slower on a loaded machine
HOME = (47.397742, 8.545594, 488.0)


def _f32(v: float) -> float:
    return struct.unpack("<f", struct.pack("<f", float(v)))[0]


def _registry():
    from fc_firmware.firmware import make_registry
    return make_registry()


class Sitl:
    """``quad-sitl up`` on free ports, in its own process group; ``stop()`` always kills it."""

    def __init__(self, tmp: str, hold: bool = False) -> None:
        self.api, self.gcs, fc_gcs, fc_api, sim = free_udp_ports(5)
        self.fc_gcs = fc_gcs
        self.log_path = os.path.join(tmp, "up.log")
        args = [sys.executable, "-m", "gcs_tools.cli", "up", "--speed", SPEED, "--seed", "1",
                "--home", ",".join(str(x) for x in HOME),
                "--api", f"127.0.0.1:{self.api}", "--gcs", f"127.0.0.1:{self.gcs}",
                "--gcs-port", str(fc_gcs), "--api-port", str(fc_api),
                "--sim-port", str(sim), "--state-dir", tmp, "--wipe"] + (["--hold"] if hold else [])
        env = dict(os.environ, PYTHONUNBUFFERED="1", MAVLINK20="1")
        env["PYTHONPATH"] = ROOT + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        with open(self.log_path, "wb") as log:
            self.proc = subprocess.Popen(args, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=log,
                                         stderr=subprocess.STDOUT, env=env, start_new_session=True)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def log_tail(self, n: int = 3000) -> str:
        try:
            with open(self.log_path, errors="replace") as f:
                return f.read()[-n:]
        except OSError:
            return ""

    def run_free(self) -> None:
        """Let a clock started held (``hold``) run at ``SPEED``: SIM_CLOCK 2 on the FC's GCS port
        (until the FC acknowledges it)."""
        from pymavlink import mavutil
        from simlink.protocol import SIM_CLOCK
        c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{self.fc_gcs}", source_system=254, source_component=190)
        try:
            for _ in range(20):
                c.mav.command_long_send(1, 1, SIM_CLOCK, 0, 2, 0, 0, 0, 0, 0, 0)
                ack = c.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
                while ack is not None and ack.command != SIM_CLOCK:
                    ack = c.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
                if ack is not None:
                    return
            raise AssertionError(f"SIM_CLOCK run: no COMMAND_ACK; log:\n{self.log_tail()}")
        finally:
            c.close()

    def stop(self) -> None:
        _kill_group(self.proc, grace=10.0)


def _kill_group(proc: subprocess.Popen, grace: float) -> None:
    """Stop ``proc`` (SIGTERM, SIGKILL after ``grace`` s), then whatever is left of its group."""
    stop_processes([proc], grace)
    end_process_group(proc.pid)


def _wait(pred, timeout: float, what: str, state=lambda: "", period: float = 0.05):
    """Poll ``pred`` until it returns a true value (hang guard ``timeout`` s of wall time)."""
    deadline = time.monotonic() + timeout
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() > deadline:
            raise AssertionError(f"no {what} within {timeout:.0f} s (wall); {state()}")
        time.sleep(period)


# ====================================================================== MAVSDK 4.x
def _mavsdk4():
    mavsdk = pytest.importorskip("mavsdk", reason="MAVSDK-Python not installed (pip install 'mavsdk>=4')")
    if not hasattr(mavsdk, "Configuration"):
        pytest.skip(f"mavsdk {getattr(mavsdk, '__version__', '?')} is the gRPC wrapper (<4); this test is for 4.x")
    return mavsdk


@contextlib.contextmanager
def mavsdk_system(sitl: "Sitl", guard_s: float):
    """MAVSDK on the vehicle's API link: yields its first autopilot (a ``mavsdk.System``).  A guard
    stops the vehicle after ``guard_s`` wall seconds, so a blocking MAVSDK call cannot outlive it;
    on the way out MAVSDK is destroyed and the vehicle stopped, failure or not."""
    from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk

    m = None
    guard = threading.Timer(guard_s, sitl.stop)
    guard.daemon = True
    guard.start()
    try:
        m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        assert m.add_any_connection(f"udpin://127.0.0.1:{sitl.api}") == ConnectionResult.SUCCESS
        system = None
        deadline = time.monotonic() + 60.0
        while system is None and time.monotonic() < deadline and sitl.alive():
            system = m.first_autopilot(2.0)
        assert system is not None, f"MAVSDK discovered no autopilot; log:\n{sitl.log_tail()}"
        yield system
    finally:
        guard.cancel()
        if m is not None:
            m.destroy()
        sitl.stop()


def mavsdk_takeoff_to_hold(tel, act, alt_m: float, state) -> None:
    """MAVSDK: once health_all_ok, set the takeoff altitude, arm, take off and wait for HOLD there."""
    from mavsdk.plugins.telemetry import FlightMode

    _wait(lambda: tel.health_all_ok(), 60.0, "health ok", state)
    act.set_takeoff_altitude(alt_m)
    act.arm()
    act.takeoff()
    _wait(lambda: tel.flight_mode() == FlightMode.HOLD and abs(tel.position().relative_altitude_m - alt_m) < 0.3,
          60.0, f"HOLD at {alt_m:g} m", state)


def test_mavsdk_takeoff_hold_land(tmp_path):
    _mavsdk4()
    from mavsdk import Autopilot
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.param import Param
    from mavsdk.plugins.telemetry import FixType, FlightMode, Telemetry

    reg = _registry()
    sitl = Sitl(str(tmp_path))
    with mavsdk_system(sitl, 100.0) as system:
        assert system.get_system_id() == 1
        assert system.autopilot_type() == Autopilot.PX4

        tel, act, par = Telemetry(system), Action(system), Param(system)
        texts: list[str] = []
        modes: list = []
        tel.subscribe_status_text(lambda st, _ud: texts.append(st.text))
        tel.subscribe_flight_mode(lambda fm, _ud: modes.append(fm) if not modes or modes[-1] != fm else None)

        def state() -> str:
            return (f"health {vars(tel.health())}, mode {tel.flight_mode().name}, armed {tel.armed()}, "
                    f"in_air {tel.in_air()}, rel alt {tel.position().relative_altitude_m:.2f}; "
                    f"texts {texts[-8:]}; log:\n{sitl.log_tail(1500)}")

        # what MAVSDK wants before flying: local/global position, home, armable
        def ready() -> bool:
            h = tel.health()
            return (h.is_local_position_ok and h.is_global_position_ok and h.is_home_position_ok
                    and h.is_armable and h.is_gyrometer_calibration_ok and h.is_accelerometer_calibration_ok
                    and h.is_magnetometer_calibration_ok)

        _wait(ready, 60.0, "health ok", state)
        assert tel.health_all_ok()
        home = tel.home()
        assert home.latitude_deg == pytest.approx(HOME[0], abs=1e-5)
        assert home.longitude_deg == pytest.approx(HOME[1], abs=1e-5)
        assert home.absolute_altitude_m == pytest.approx(HOME[2], abs=0.5)
        gps = _wait(lambda: (g := tel.gps_info()).fix_type == FixType.FIX_3D and g, 20.0, "GPS 3-D fix", state)
        assert gps.num_satellites > 0

        # the whole parameter set, PX4 int32 bytewise encoding decoded as MAVSDK does it
        allp = par.get_all_params()
        ints = {p.name: p.value for p in allp.int_params}
        floats = {p.name: p.value for p in allp.float_params}
        assert not allp.custom_params
        assert set(ints) | set(floats) == set(reg.names()), "MAVSDK's parameter set differs from the FC's"
        assert len(ints) + len(floats) == len(reg)
        assert set(ints) == {n for n in reg.names() if reg.definition(n).kind == "int"}
        for n, v in ints.items():
            assert v == int(reg[n]), (n, v, reg[n])
        for n, v in floats.items():
            assert v == pytest.approx(_f32(reg[n]), rel=1e-6, abs=1e-30), (n, v, reg[n])
        assert par.get_param_int("SYS_LOOP_HZ") == int(reg["SYS_LOOP_HZ"])

        act.set_takeoff_altitude(8.0)  # PARAM_SET MIS_TAKEOFF_ALT
        assert act.get_takeoff_altitude() == pytest.approx(8.0)
        assert par.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(8.0)

        act.arm()
        _wait(tel.armed, 20.0, "armed", state)
        act.takeoff()
        _wait(lambda: tel.flight_mode() == FlightMode.TAKEOFF or FlightMode.TAKEOFF in modes, 20.0,
              "TAKEOFF mode", state)
        _wait(lambda: tel.in_air(), 30.0, "in_air", state)
        _wait(lambda: tel.flight_mode() == FlightMode.HOLD, 60.0, "HOLD after the takeoff", state)
        assert tel.position().relative_altitude_m == pytest.approx(8.0, abs=0.8), state()
        seen = [fm for fm in modes if fm in (FlightMode.TAKEOFF, FlightMode.HOLD)]
        assert seen[:2] == [FlightMode.TAKEOFF, FlightMode.HOLD], modes
        _wait(lambda: abs(tel.position().relative_altitude_m - 8.0) < 0.3, 30.0, "8 m held", state)
        assert tel.in_air() and tel.armed()

        bat = tel.battery()
        assert 9.0 < bat.voltage_v < 12.8, vars(bat)
        assert 0.0 < bat.remaining_percent <= 100.0, vars(bat)
        assert bat.current_battery_a > 5.0, vars(bat)  # hovering draws ~14 A

        act.land()
        _wait(lambda: FlightMode.LAND in modes, 20.0, "LAND mode", state)
        _wait(lambda: not tel.in_air(), 90.0, "on the ground", state)
        _wait(lambda: not tel.armed(), 60.0, "auto disarm", state)
        assert abs(tel.position().relative_altitude_m) < 0.5
        assert any("Takeoff detected" in t for t in texts) and any("Landing detected" in t for t in texts), texts


def test_mavsdk_arms_the_moment_health_all_ok(tmp_path):
    """MAVSDK's own example (takeoff_and_land): wait until the health is all ok, arm at once.
    The clock starts held at power-on and runs once MAVSDK watches, so the ARM goes out at the
    first instant the health shows (the vehicle then at 1/SPEED of that instant's wall time)."""
    _mavsdk4()
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    sitl = Sitl(str(tmp_path), hold=True)
    with mavsdk_system(sitl, 100.0) as system:
        tel, act = Telemetry(system), Action(system)
        texts: list[str] = []
        tel.subscribe_status_text(lambda st, _ud: texts.append(st.text))
        ok = threading.Event()

        def on_health(h, _ud) -> None:  # the example's condition, everything but is_armable
            if (h.is_global_position_ok and h.is_home_position_ok and h.is_local_position_ok
                    and h.is_gyrometer_calibration_ok and h.is_accelerometer_calibration_ok
                    and h.is_magnetometer_calibration_ok):
                ok.set()

        tel.subscribe_health(on_health)
        assert not tel.health_all_ok()  # held at power-on: nothing healthy yet
        sitl.run_free()

        def state() -> str:
            return (f"health {vars(tel.health())}, mode {tel.flight_mode().name}, armed {tel.armed()}, "
                    f"texts {texts[-8:]}; log:\n{sitl.log_tail(1500)}")

        assert ok.wait(60.0), f"health never all ok; {state()}"
        act.arm()  # at once: raises ActionError (COMMAND_DENIED) if the vehicle refuses
        assert not any("Preflight Fail" in t for t in texts), texts
        _wait(tel.armed, 20.0, "armed", state)
        act.takeoff()  # MIS_TAKEOFF_ALT, 2.5 m
        _wait(lambda: tel.in_air(), 30.0, "in_air", state)
        _wait(lambda: tel.flight_mode() == FlightMode.HOLD, 60.0, "HOLD after the takeoff", state)
        act.land()
        _wait(lambda: not tel.in_air(), 90.0, "on the ground", state)
        _wait(lambda: not tel.armed(), 60.0, "auto disarm", state)


# ====================================================================== MAVProxy
class MavProxy:
    """MAVProxy as a user runs it, its command line fed through a pipe, its output read back."""

    PROMPT = re.compile(r"^(?:[A-Z0-9_.()]+> )+")
    # the prompt is redrawn as output comes: it can also land after a line's text, before its newline
    # ("SYS_LOOP_HZ      500MANUAL> ", seen once in CI)
    TRAILING_PROMPT = re.compile(r"(?:[A-Z][A-Z0-9_.()]*> )+$")

    def __init__(self, master_port: int, tmp: str) -> None:
        args = [sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpin:127.0.0.1:{master_port}",
                "--state-basedir", tmp, "--source-system", "255"]
        self.proc = subprocess.Popen(args, cwd=tmp, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, bufsize=1, start_new_session=True,
                                     env=dict(os.environ, PYTHONUNBUFFERED="1"))
        self.lines: list[str] = []
        self.q: queue.Queue = queue.Queue()
        self.pos = 0
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            line = self.TRAILING_PROMPT.sub("", self.PROMPT.sub("", line.rstrip("\n")))
            self.lines.append(line)

    def send(self, cmd: str) -> int:
        """Send one command line; returns (and sets ``pos`` to) the index of the first line after it."""
        self.pos = len(self.lines)
        self.proc.stdin.write(cmd + "\n")
        self.proc.stdin.flush()
        return self.pos

    def param(self, name: str, want: float | None = None, timeout: float = 20.0) -> float:
        """``param show NAME`` (again, until it shows ``want`` when given): the value MAVProxy holds."""
        deadline = time.monotonic() + timeout
        while True:
            v = float(self.expect(rf"^{name}\s+(\S+)", 10.0, since=self.send(f"param show {name}"))[1])
            if want is None or v == pytest.approx(want) or time.monotonic() > deadline:
                return v
            time.sleep(0.3)

    def expect(self, pattern: str, timeout: float = 30.0, since: int | None = None) -> re.Match:
        rx = re.compile(pattern)
        i = self.pos if since is None else since
        deadline = time.monotonic() + timeout
        while True:
            while i < len(self.lines):
                mt = rx.search(self.lines[i])
                i += 1
                if mt:
                    self.pos = i
                    return mt
            if self.proc.poll() is not None and i >= len(self.lines):
                raise AssertionError(f"MAVProxy exited ({self.proc.returncode}) before /{pattern}/:\n{self.tail()}")
            if time.monotonic() > deadline:
                raise AssertionError(f"MAVProxy printed no /{pattern}/ within {timeout:.0f} s:\n{self.tail()}")
            time.sleep(0.05)

    def tail(self, n: int = 40) -> str:
        return "\n".join(self.lines[-n:])

    def stop(self) -> None:
        try:
            self.proc.stdin.close()  # EOF on its command line: MAVProxy stops
        except OSError:
            pass
        _kill_group(self.proc, grace=5.0)


@pytest.fixture(scope="module")
def mavproxy(tmp_path_factory):
    if importlib.util.find_spec("MAVProxy") is None:
        pytest.skip("MAVProxy not installed (pip install MAVProxy)")
    tmp = str(tmp_path_factory.mktemp("mavproxy"))
    sitl = Sitl(tmp)
    mp = None
    try:
        mp = MavProxy(sitl.gcs, tmp)  # MAVProxy binds the port the FC sends its GCS link to
        mp.sitl = sitl
        mp.expect(r"Detected vehicle 1:1", 60.0, since=0)
        yield mp
    finally:
        if mp is not None:
            mp.stop()
        sitl.stop()


def test_mavproxy_heartbeat_params_arm_mode(mavproxy):
    mp = mavproxy
    reg = _registry()
    n = len(reg)
    # the heartbeat: a PX4 quadrotor, its mode decoded from the PX4 custom_mode
    mp.expect(r"\bMode MANUAL\b", 30.0, since=0)
    mp.send("status HEARTBEAT")
    hb = mp.expect(r"HEARTBEAT \{type : (\d+), autopilot : (\d+), base_mode : (\d+), custom_mode : (\d+)")
    assert (int(hb[1]), int(hb[2]), int(hb[4])) == (2, 12, 1 << 16)  # QUADROTOR, PX4, MANUAL

    # the parameter download (MAVProxy also fetched once on connecting)
    mp.send("param fetch")
    mp.expect(r"Requested parameter list")
    got = mp.expect(r"Received (\d+) parameters", 60.0)
    assert int(got[1]) == n, mp.tail()

    # a float and a PX4 int32 parameter, shown and written as MAVProxy does it for PX4
    assert mp.param("MIS_TAKEOFF_ALT") == pytest.approx(reg["MIS_TAKEOFF_ALT"])
    assert mp.param("SYS_LOOP_HZ") == reg["SYS_LOOP_HZ"]  # int32, bytewise on the wire
    mp.send("param set MIS_TAKEOFF_ALT 6")
    assert mp.param("MIS_TAKEOFF_ALT", want=6.0) == pytest.approx(6.0), mp.tail()
    mp.send("param set MC_AIRMODE 1")  # the FC answers with what it stored (the old value if refused)
    assert mp.param("MC_AIRMODE", want=1.0) == 1.0, mp.tail()

    # modes: DO_SET_MODE with PX4's main/sub mode (what `mode NAME` would send if it worked)
    for cmd, name in (("long DO_SET_MODE 1 2 0", "ALTCTL"),   # custom | main ALTCTL
                      ("long DO_SET_MODE 1 4 3", "LOITER"),   # AUTO.LOITER: PX4's HOLD (MAVProxy says LOITER)
                      ("long DO_SET_MODE 1 1 0", "MANUAL")):
        at = mp.send(cmd)
        mp.expect(r"Got COMMAND_ACK: DO_SET_MODE: ACCEPTED", 20.0, since=at)
        mp.expect(rf"\bMode {name}\b", 20.0, since=at)

    # arming and disarming
    at = mp.send("arm throttle")
    mp.expect(r"Got COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED", 20.0, since=at)
    mp.expect(r"^ARMED$", 20.0, since=at)
    at = mp.send("disarm")
    mp.expect(r"Got COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED", 20.0, since=at)
    mp.expect(r"^DISARMED$", 20.0, since=at)


def test_mavproxy_mode_by_name(mavproxy):
    """``mode ALTCTL``: MAVProxy's mode command for a PX4 vehicle."""
    mp = mavproxy
    start = mp.send("mode ALTCTL")
    mp.expect(r"\bMode ALTCTL\b|required argument is not a float|Unknown mode", 20.0, since=start)
    text = "\n".join(mp.lines[start:])
    if "required argument is not a float" in text:
        # MAVProxy's cmd_mode passes pymavlink's px4_map entry, a (base, main, sub) tuple, as the mode
        # number to set_mode(); set_mode_px4() puts the tuple into COMMAND_LONG param1 and the packer
        # refuses: nothing is sent.  The vehicle is not involved (see the DO_SET_MODE test above).
        pytest.xfail("MAVProxy/pymavlink: `mode NAME` for PX4 fails before sending (px4_map tuple as param1)")
    assert "Mode ALTCTL" in text, text
