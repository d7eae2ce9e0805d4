"""Many vehicles in one world (``quad-sitl up --count N``): one plant process simulating N
airframes on one clock, N flight controllers, one ground station seeing all of them.

Every world here runs in lockstep at max speed with the clock in the test's hands (the budgets
are simulated time; wall-clock limits are hang guards), except the MAVSDK one, which lets the
clock run at a modest speed because MAVSDK times out on the wall clock.
"""
from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from gcs_tools.client import free_udp_ports, launch
from gcs_tools.client.fleet import kill_fc
from simlink.geo import latlon_to_ned

ROOT = Path(__file__).resolve().parents[1]
SPACING_M = 5.0


class GcsView:
    """One pymavlink ground-station connection (``udpin``) that every FC of the world sends its
    GCS telemetry to, read by a thread: the last message of each type per system id."""

    def __init__(self, port: int) -> None:
        from pymavlink import mavutil
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=250)
        self.last: dict[tuple[int, str], object] = {}
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            m = self.conn.recv_match(blocking=True, timeout=0.1)
            if m is not None and m.get_type() != "BAD_DATA":
                self.last[(m.get_srcSystem(), m.get_type())] = m

    def systems(self) -> set[int]:
        return {s for s, t in list(self.last) if t == "HEARTBEAT"}

    def get(self, sysid: int, mtype: str):
        return self.last.get((sysid, mtype))

    def close(self) -> None:
        self._stop.set()
        self._t.join(2.0)
        self.conn.close()


@pytest.fixture(scope="module")
def world3(tmp_path_factory):
    """Three vehicles in one world, the clock held at t = 0, a GcsView and a second GCS port
    (for ``quad-sitl gcs --listen``) that every FC sends to."""
    view_port, cli_port = free_udp_ports(2)
    view = GcsView(view_port)
    d = tmp_path_factory.mktemp("world3")
    vs = launch(count=3, seed=3, state_dir=str(d), log_path=str(d / "up.log"),
                extra_args=["--gcs", f"127.0.0.1:{view_port}", "--gcs", f"127.0.0.1:{cli_port}"])
    try:
        yield vs, view, cli_port
    finally:
        for v in vs:
            v.shutdown()
        view.close()


def _gcs_cli(port: int, *args) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return subprocess.run([sys.executable, "-m", "gcs_tools.cli", "gcs", "--listen", f"127.0.0.1:{port}", *args],
                          capture_output=True, text=True, timeout=60, env=env)


def _wait(pred, wall_s: float, what: str):
    end = time.monotonic() + wall_s
    while not (v := pred()):
        if time.monotonic() > end:
            raise AssertionError(f"no {what} within {wall_s:g} s (wall)")
        time.sleep(0.05)
    return v


def test_one_gcs_sees_three_vehicles_five_metres_apart_and_flies_one(world3):
    vs, view, cli_port = world3
    assert [v.target_system for v in vs] == [1, 2, 3]  # each client hears its own FC only
    vs[0].run_until(2.0)
    _wait(lambda: view.systems() >= {1, 2, 3}, 10.0, "heartbeats of systems 1, 2, 3 on the one GCS port")
    assert view.systems() == {1, 2, 3}
    home = [_wait(lambda s=s: view.get(s, "HOME_POSITION"), 10.0, f"HOME_POSITION of {s}") for s in (1, 2, 3)]
    lat0, lon0 = home[0].latitude * 1e-7, home[0].longitude * 1e-7
    for i, h in enumerate(home):  # the homes: 5 m apart, east of the first
        n, e = latlon_to_ned(h.latitude * 1e-7, h.longitude * 1e-7, lat0, lon0)
        assert abs(n) < 0.02 and e == pytest.approx(i * SPACING_M, abs=0.02), (i, n, e)
    for s in (1, 2, 3):  # where each one says it is (its estimate: GPS noise of ~0.3 m)
        p = _wait(lambda s=s: view.get(s, "GLOBAL_POSITION_INT"), 10.0, f"GLOBAL_POSITION_INT of {s}")
        n, e = latlon_to_ned(p.lat * 1e-7, p.lon * 1e-7, lat0, lon0)
        assert abs(n) < 1.5 and e == pytest.approx((s - 1) * SPACING_M, abs=1.5), (s, n, e)

    # system 2 armed and sent up by a ground station on the shared port, picked by --sysid
    vs[1].wait_until(lambda v: v.prearm_ok, sim_timeout_s=15.0, what="pre-arm ok")
    for cmd in (("arm",), ("takeoff", "3")):
        r = _gcs_cli(cli_port, "--sysid", "2", *cmd)
        assert r.returncode == 0, (cmd, r.stdout, r.stderr)
    vs[1].wait_altitude(3.0, tol_m=0.3, sim_timeout_s=20.0)
    t = vs[0].clock_time_s
    vs[0].run_for(1.0)
    assert vs[0].clock_time_s == vs[1].clock_time_s == vs[2].clock_time_s == pytest.approx(t + 1.0)
    for v in vs:
        v.pump(0.05)
    assert vs[1].armed and vs[1].altitude == pytest.approx(3.0, abs=0.4), vs[1].state()
    for v in (vs[0], vs[2]):
        assert not v.armed and v.landed and abs(v.altitude) < 0.3, v.state()
    _wait(lambda: view.get(2, "GLOBAL_POSITION_INT").relative_alt > 2500, 5.0, "system 2 in the air on the GCS port")
    for s in (1, 3):
        assert not view.get(s, "HEARTBEAT").base_mode & 128 and abs(view.get(s, "GLOBAL_POSITION_INT").relative_alt) < 300
    _no_failsafe(vs)


def _no_failsafe(vs, since=None) -> None:
    """No FC took a hold or a pause of the world for a lost simulator."""
    for i, v in enumerate(vs):
        bad = [t for t in v.texts(since[i] if since else 0) if "stale" in t.lower() or "failsafe" in t.lower()]
        assert not bad, (v.target_system, bad)


def test_the_clock_holds_and_runs_the_whole_world(world3):
    vs, _, _ = world3
    vs[2].hold()
    for v in vs:
        v.pump(0.0)
    t0 = [v.time_boot_ms for v in vs]
    time.sleep(0.5)
    for v in vs:
        v.pump(0.2)
    assert [v.time_boot_ms for v in vs] == t0, "time moved in a held world"
    target = math.floor(max(t0) / 1000.0) + 2.0
    vs[2].run_until(target)  # asked through one vehicle, run for all
    for v in vs:
        v.pump(0.1)
        assert v.clock_held and v.clock_time_s == pytest.approx(target)
        assert abs(v.time_boot_ms / 1000.0 - target) <= 0.05, (v.target_system, v.time_boot_ms, target)
    _no_failsafe(vs)


@pytest.mark.sitl(seed=5)
def test_a_killed_fc_falls_alone_the_others_hover(fleet):
    vs = fleet
    vs[0].run_until(1.0)
    for v in vs:
        v.arm_when_ready(sim_timeout_s=15.0, step_s=0.25)
        v.takeoff(4.0)
    vs[0].wait_until(lambda _: all(abs(v.altitude - 4.0) < 0.3 for v in vs), sim_timeout_s=25.0, what="all at 4 m")
    vs[0].run_for(1.0)
    since = [len(v.statustexts) for v in vs]
    kill_fc(vs[1])
    t_kill = vs[0].clock_time_s
    vs[0].run_for(3.0)  # the world waits 1 s (wall) for the dead FC, then goes on without it
    log = vs[0].process.log_tail(200)
    assert re.search(r"vehicle 1 \(system 2\): no actuator command for [\d.]+ s at t = [\d.]+ s: its flight "
                     r"controller is gone; motors spin down", log), log
    m = re.search(r"vehicle 1 \(system 2\) on the ground at t = ([\d.]+) s, touchdown ([\d.]+) m/s", log)
    assert m, log
    assert t_kill < float(m.group(1)) < t_kill + 2.0 and float(m.group(2)) > 3.0, m.group(0)
    assert "quad-sitl up: vehicle 1 (system 2): the flight controller (fc) process" in log and "SIGKILL" in log, log
    assert vs[0].process.alive  # up goes on with the others
    for i in (0, 2):
        v = vs[i]
        v.pump(0.1)
        assert v.armed and abs(v.altitude - 4.0) < 0.3, v.state()
    _no_failsafe([vs[0], vs[2]], [since[0], since[2]])


def test_mavsdk_on_one_vehicles_api_port(tmp_path):
    mavsdk = pytest.importorskip("mavsdk", reason="MAVSDK-Python not installed")
    if not hasattr(mavsdk, "Configuration"):
        pytest.skip("this test is for MAVSDK 4.x")
    from mavsdk import ComponentType, Configuration, ConnectionResult, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.telemetry import Telemetry

    (port,) = free_udp_ports(1)
    vs = launch(count=2, seed=4, speed="8", state_dir=str(tmp_path), log_path=str(tmp_path / "up.log"),
                extra_args=["--api", f"1:127.0.0.1:{port}"])  # a second API peer for vehicle 1 only
    m = None
    try:
        home0 = None
        m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        assert m.add_any_connection(f"udpin://127.0.0.1:{port}") == ConnectionResult.SUCCESS
        vs[0].run_free()
        system = _wait(lambda: m.first_autopilot(1.0), 30.0, "an autopilot found by MAVSDK")
        assert system.get_system_id() == 2
        tel, act = Telemetry(system), Action(system)
        _wait(tel.health_all_ok, 60.0, "MAVSDK health all ok")
        home0 = vs[0].home_deg()
        pos = tel.position()
        n, e = latlon_to_ned(pos.latitude_deg, pos.longitude_deg, home0[0], home0[1])
        assert abs(n) < 1.5 and e == pytest.approx(SPACING_M, abs=1.5), (n, e)
        act.arm()
        _wait(tel.armed, 20.0, "armed (MAVSDK)")
        _wait(lambda: vs[1].pump(0.1) or vs[1].armed, 10.0, "vehicle 1 armed (client)")
        vs[0].pump(0.2)
        assert not vs[0].armed
    finally:
        if m is not None:
            m.destroy()
        for v in vs:
            v.shutdown()


def _two_vehicle_flight(vs: list, log_path: Path) -> tuple[list, str]:
    rows: list = []
    try:
        for v in vs:
            v.add_listener(lambda m, s=v.target_system: rows.append((s, m.time_usec, *m.attitude_quaternion, m.lat,
                                                                     m.lon, m.alt, m.vx, m.vy, m.vz))
                           if m.get_type() == "HIL_STATE_QUATERNION" else None)
            v.set_message_interval("HIL_STATE_QUATERNION", 50.0)
        vs[0].run_until(1.0)
        vs[0].arm_when_ready(sim_timeout_s=15.0, step_s=0.25)
        vs[0].takeoff(3.0)
        vs[1].arm_when_ready(sim_timeout_s=15.0, step_s=0.25)
        vs[1].takeoff(2.0)
        vs[1].run_until(6.0)
        for v in vs:
            v.pump(0.1)
    finally:
        for v in vs:
            v.shutdown()
    # the whole line: the processes' log lines must not interleave in up's log (one write a line)
    digest = re.search(r"^plant: world stopped at t = [\d.]+ s; state \w+$", log_path.read_text(), re.M)
    return sorted(rows), digest.group(0) if digest else ""


def test_same_seeds_same_commands_same_flights(tmp_path):
    worlds = []
    try:
        for k in "ab":  # both started first: their start-ups overlap
            (tmp_path / k).mkdir()
            worlds.append(launch(count=2, seed=9, state_dir=str(tmp_path / k), log_path=str(tmp_path / k / "up.log")))
        a, da = _two_vehicle_flight(worlds[0], tmp_path / "a" / "up.log")
        b, db = _two_vehicle_flight(worlds[1], tmp_path / "b" / "up.log")
    finally:
        for vs in worlds:
            for v in vs:
                v.shutdown()
    assert len(a) > 500 and {r[0] for r in a} == {1, 2}
    assert a == b
    assert da and da == db
    assert max(r[8] for r in a if r[0] == 1) > max(r[8] for r in a if r[0] == 2) + 500  # 3 m vs 2 m up


def test_processes_sharing_a_log_never_interleave_its_lines(tmp_path):
    """simlink.runtime.log_line, as the shells and ``up`` log: two processes writing to one
    stderr file at once leave every line whole (``print`` writes a line's text and its newline
    apart, and the other process's line could come between)."""
    code = ("import sys, time; from simlink.runtime import log_line\n"
            "t0 = float(sys.argv[2])\n"
            "while time.time() < t0: pass\n"  # both start writing at once
            "i = 0\n"
            "while time.time() < t0 + 0.5:\n    log_line(sys.argv[1] * 40 + f' {i}'); i += 1")
    path = tmp_path / "shared.log"
    with open(path, "w") as f:
        t0 = f"{time.time() + 1.5:.3f}"  # after both have started
        ps = [subprocess.Popen([sys.executable, "-c", code, tag, t0], stderr=f) for tag in "ab"]
        for p in ps:
            assert p.wait(60) == 0
    lines = path.read_text().splitlines()
    assert len(lines) > 1000
    assert all(re.fullmatch(r"(a{40}|b{40}) \d+", ln) for ln in lines)


def test_close_vehicles_are_one_collision_event_each_contact():
    from plant.world import World, fleet_homes
    home = (47.397742, 8.545594, 488.0)
    w = World.build(3, home, SPACING_M)
    assert [p.home for p in w.plants] == fleet_homes(home, 3, SPACING_M)
    assert w.contact_m[0, 1] == pytest.approx(2 * (0.335 / 2 + 0.2032 / 2))  # ~0.54 m: arms and props
    assert w.collisions() == [] and w.min_separation_m() == pytest.approx(SPACING_M)
    w.plants[1].place(z=-2.0, y=-SPACING_M + 0.3)  # 0.3 m east of vehicle 0, 2 m up: no contact yet
    assert w.collisions() == []
    w.plants[1].place(z=0.0, y=-SPACING_M + 0.3)
    (c,) = w.collisions()
    assert (c.i, c.j) == (0, 1) and c.distance_m == pytest.approx(0.3)
    assert w.collisions() == []  # still touching: reported once
    w.plants[1].place(z=0.0, y=-SPACING_M + 0.7)  # apart, but not beyond 1.5 x the contact distance
    w.plants[1].place(z=0.0, y=-SPACING_M + 0.3)
    assert w.collisions() == []
    w.plants[1].place(z=0.0, y=0.0)  # back home, then in contact again: a new event
    assert w.collisions() == []
    w.plants[2].place(z=0.0, y=-SPACING_M - 0.2)  # vehicle 2 at 4.8 m east: 0.2 m from vehicle 1
    assert [(c.i, c.j) for c in w.collisions()] == [(1, 2)]


def test_options_for_one_vehicle_are_refused_with_count(tmp_path):
    """--pipeline, --tlog and --rerun-web are one vehicle's: with --count a clear error, exit 2."""
    for extra, what in ((["--pipeline"], "--pipeline"), (["--tlog", str(tmp_path / "f.tlog")], "--tlog"),
                        (["--rerun-web", "0"], "--rerun-web")):
        r = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "up", "--count", "2", "--state-dir", str(tmp_path),
                            *extra], capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and f"{what} is for one vehicle" in r.stderr, (extra, r.returncode, r.stderr[-500:])


def test_vehicles_do_their_slower_work_on_different_frames():
    """Vehicle k samples GPS, battery and ESC telemetry (plant) and sends its streams and
    heartbeat (FC) from simulated time ``phase_us(k)`` on: the world's vehicles do not all do
    their slower work on the same frame (the FCs' real-time tick jitter came from those bursts).
    Vehicle 0, a lone vehicle, is unchanged: its phase is 0."""
    from fc_firmware.mavlink.link import Link
    from fc_firmware.mavlink.services import Services
    from gcs_tools.inproc import InProcessSim
    from plant.world import World
    from simlink import mavlink as M
    from simlink.protocol import phase_us

    w = World.build(3, (47.397742, 8.545594, 488.0), SPACING_M)
    due = [{"gps": [], "batt": [], "esc": []} for _ in range(3)]
    for _ in range(250):  # 0.5 s of 2-ms frames
        w.advance(0.002)
        for i, p in enumerate(w.plants):
            for kind in ("gps", "batt", "esc"):
                if getattr(p, kind + "_due"):
                    due[i][kind].append(p.time_us)
    for kind, period in (("gps", 100_000), ("batt", 100_000), ("esc", 20_000)):
        for i in range(3):
            assert due[i][kind] and all(t % period == phase_us(i) for t in due[i][kind]), (kind, i, due[i][kind])
        assert not set(due[0][kind]) & set(due[1][kind]) and not set(due[1][kind]) & set(due[2][kind])
    assert phase_us(0) == 0 and phase_us(1) == 2000 and phase_us(25) == 0

    s = InProcessSim(seed=1)
    first = {}
    for sysid in (1, 3):
        sent = []
        ln = Link("gcs", type("Sock", (), {"sendto": lambda self, b, a: sent.append(bytes(b))})(), sysid,
                  [("127.0.0.1", 9)])
        svc = Services(s.fw, [ln], sysid, (47.0, 8.0, 488.0))
        t = 0
        while not sent:
            svc.on_tick(t)
            t += 2000
        first[sysid] = t - 2000
        assert M.MAVLink(None, 0, 0).decode(bytearray(sent[0])).get_type() == "HEARTBEAT"
    assert first == {1: 0, 3: phase_us(2)}
