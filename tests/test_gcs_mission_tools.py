"""The ground tools for navigation end to end: the client's plan methods and flight commands
(gcs_tools.client.mission) and the ``quad-sitl gcs`` mission / fence / rally / goto / rtl
commands (gcs_tools.gcs_mission_cli), over the two real processes.

- The protocol details the real FC does not show (a plain MISSION_REQUEST, a re-request, a lost
  MISSION_COUNT, an ACK error) against a scripted fake vehicle on a UDP socket.
- Uploads of a .plan and a WPL 110 file, download equal to the upload, clear, fence and rally,
  a refused item: on a held vehicle (the ``vehicle`` fixture).
- A flight in lockstep (one vehicle, tests in order): a three-waypoint mission flown by
  start_mission + wait_mission_done with its MISSION_ITEM_REACHED sequence, goto arriving within
  1 m, rtl landing and disarming at home.
- The CLI as subprocesses against a free-running vehicle (``up --speed 5``), as test_gcs_cli.

Flight budgets are simulated seconds; wall-clock limits are hang guards.
"""
from __future__ import annotations

import json
import math
import os
import re
import socket
import subprocess
import sys
import threading
import time
from importlib.metadata import entry_points
from pathlib import Path

import pytest

from fc_firmware.modes import Mode
from gcs_tools.client import (LinkTimeout, MissionError, MissionRejected, MissionTimeout, Vehicle, items_equal,
                              launch)
from gcs_tools.plan_files import PlanItem, format_wpl, load_items, parse_wpl
from simlink import mavlink as M
from simlink.geo import ned_to_latlon

if not any(ep.name == "quad_sitl" for ep in entry_points(group="pytest11")):
    pytest_plugins = ["gcs_tools.pytest_plugin"]

ROOT = Path(__file__).resolve().parents[1]
NAN = float("nan")
LAT0, LON0 = 47.397742, 8.545594  # the default home
SHORT_RTL = {"RTL_RETURN_ALT": 15.0, "RTL_DESCEND_ALT": 10.0}


def at(north: float, east: float) -> tuple[float, float]:
    """Latitude, longitude (deg) ``north``, ``east`` m from the default home."""
    return ned_to_latlon(north, east, LAT0, LON0)


def wp(seq: int, north: float, east: float, alt: float = 10.0) -> PlanItem:
    """A waypoint (frame 3, no hold, reached within 1 m)."""
    lat, lon = at(north, east)
    return PlanItem(seq, 3, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 1.0, 0.0, NAN, round(lat * 1e7), round(lon * 1e7), alt)


SQUARE = [(20.0, 0.0), (20.0, 20.0), (0.0, 20.0)]  # m north, east: three waypoints 20 m apart


def plan_file(path: Path) -> Path:
    """A QGC .plan: the three waypoints at 10 m, a square inclusion fence 100 m across with a
    circle exclusion, and two rally points."""
    items = [{"type": "SimpleItem", "command": 16, "frame": 3, "autoContinue": True, "doJumpId": k + 1,
              "params": [0, 1, 0, None, *at(n, e), 10]} for k, (n, e) in enumerate(SQUARE)]
    fence = [list(at(n, e)) for n, e in ((-50, -50), (50, -50), (50, 50), (-50, 50))]
    d = {"fileType": "Plan", "version": 1,
         "mission": {"version": 2, "firmwareType": 12, "items": items, "plannedHomePosition": [LAT0, LON0, 488]},
         "geoFence": {"version": 2, "polygons": [{"inclusion": True, "polygon": fence, "version": 1}],
                      "circles": [{"inclusion": False, "circle": {"center": list(at(-30, -30)), "radius": 5},
                                   "version": 1}]},
         "rallyPoints": {"version": 2, "points": [[*at(10, -10), 20], [*at(-10, 10), 25]]}}
    path.write_text(json.dumps(d, indent=1))
    return path


def wpl_file(path: Path) -> Path:
    """A WPL 110 file: home row 0, a takeoff, a speed change, two waypoints, RTL."""
    rows = [(0, 1, 0, 16, 0, 0, 0, 0, LAT0, LON0, 488.0, 1),
            (1, 0, 3, 22, 0, 0, 0, NAN, LAT0, LON0, 10.0, 1),
            (2, 0, 2, 178, 1, 3.5, -1, 0, 0, 0, 0, 1),
            (3, 0, 3, 16, 2, 1, 0, NAN, *at(15, 5), 12.0, 1),
            (4, 0, 3, 16, 0, 3, 0, 45, *at(-5, 15), 8.5, 1),
            (5, 0, 2, 20, 0, 0, 0, 0, 0, 0, 0, 1)]
    path.write_text("QGC WPL 110\n" + "".join("\t".join(str(v) for v in r) + "\n" for r in rows))
    return path


# ====================================================================== a scripted vehicle
class FakeVehicle(threading.Thread):
    """A vehicle on a UDP socket: a PX4 HEARTBEAT every 50 ms wall to the client's port, and
    ``script(fake, msg)`` for every message from the client (``seen`` keeps them all)."""

    def __init__(self, client_port: int, script) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.02)
        self.dst = ("127.0.0.1", client_port)
        self.mav = M.MAVLink(None, 1, 1)
        self.mav.robust_parsing = True
        self.script = script
        self.seen: list = []
        self.stop = threading.Event()
        self.state: dict = {}

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.dst)

    def run(self) -> None:
        next_hb = 0.0
        while not self.stop.is_set():
            if time.monotonic() >= next_hb:
                next_hb = time.monotonic() + 0.05
                self.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 3, 3))
            try:
                data = self.sock.recv(65535)
            except OSError:
                continue
            for m in self.mav.parse_buffer(data) or ():
                if m.get_type() == "HEARTBEAT":
                    continue
                self.seen.append(m)
                self.script(self, m)

    def kinds(self) -> list[str]:
        return [m.get_type() for m in self.seen]


@pytest.fixture
def fake():
    made = []

    def make(script):
        v = Vehicle.connect("udpin:127.0.0.1:0", wait=False, ack_timeout=0.3, retries=3)
        f = FakeVehicle(v.local_port, script)
        f.start()
        made.append((v, f))
        v.wait_heartbeat(5.0)
        return v, f
    yield make
    for v, f in made:
        f.stop.set()
        f.join(2.0)
        v.close()
        f.sock.close()


ITEMS3 = [wp(k, n, e) for k, (n, e) in enumerate(SQUARE)]


def _req(f, seq, plain=False, mission_type=0):
    cls = M.MAVLink_mission_request_message if plain else M.MAVLink_mission_request_int_message
    f.send(cls(255, 190, seq, mission_type))


def test_upload_answers_plain_requests_in_degrees_and_re_requests(fake):
    def script(f, m):
        t = m.get_type()
        if t == "MISSION_COUNT":
            _req(f, 0, plain=True)  # a plain MISSION_REQUEST: answered with a float MISSION_ITEM
        elif t == "MISSION_ITEM" and m.seq == 0:
            _req(f, 0)  # item 0 asked for again (as after a loss), now with MISSION_REQUEST_INT
        elif t == "MISSION_ITEM_INT" and m.seq < 2:
            _req(f, m.seq + 1)
        elif t == "MISSION_ITEM_INT" and m.seq == 2:
            f.send(M.MAVLink_mission_ack_message(255, 190, M.MAV_MISSION_ACCEPTED, 0))

    v, f = fake(script)
    assert v.upload_mission(ITEMS3) == 3
    assert f.kinds() == ["MISSION_COUNT", "MISSION_ITEM", "MISSION_ITEM_INT", "MISSION_ITEM_INT", "MISSION_ITEM_INT"]
    c, plain = f.seen[0], f.seen[1]
    assert (c.count, c.mission_type, c.target_system, c.target_component) == (3, 0, 1, 1)
    assert plain.x == pytest.approx(ITEMS3[0].x * 1e-7, abs=4e-6) and plain.y == pytest.approx(ITEMS3[0].y * 1e-7,
                                                                                               abs=4e-6)
    assert items_equal([PlanItem.from_msg(m) for m in f.seen[2:]], ITEMS3)


def test_upload_sends_the_count_again_when_nothing_is_asked(fake):
    def script(f, m):
        if m.get_type() == "MISSION_COUNT":
            f.state["counts"] = f.state.get("counts", 0) + 1
            if f.state["counts"] >= 2:  # the first count was "lost"
                _req(f, 0, mission_type=2)
        elif m.get_type() == "MISSION_ITEM_INT":
            f.send(M.MAVLink_mission_ack_message(255, 190, M.MAV_MISSION_ACCEPTED, 2))

    v, f = fake(script)
    assert v.upload_rally([ITEMS3[0]]) == 1
    assert f.kinds() == ["MISSION_COUNT", "MISSION_COUNT", "MISSION_ITEM_INT"] and f.seen[0].mission_type == 2


def test_upload_ack_error_names_the_result_and_the_reason(fake):
    def script(f, m):
        if m.get_type() == "MISSION_COUNT":
            _req(f, 0, mission_type=1)
        elif m.get_type() == "MISSION_ITEM_INT":
            f.send(M.MAVLink_statustext_message(M.MAV_SEVERITY_WARNING, b"Fence upload refused: item 0 bad"))
            f.send(M.MAVLink_mission_ack_message(255, 190, M.MAV_MISSION_INVALID_PARAM5_X, 1))

    v, f = fake(script)
    with pytest.raises(MissionRejected, match=r"^fence upload \(1 items\): MAV_MISSION_INVALID_PARAM5_X: "
                                              r"Fence upload refused: item 0 bad$") as e:
        v.upload_fence([ITEMS3[0]])
    assert e.value.result == M.MAV_MISSION_INVALID_PARAM5_X


def test_upload_to_a_silent_vehicle_is_a_link_timeout(fake):
    v, f = fake(lambda f, m: None)
    with pytest.raises(LinkTimeout, match=r"mission upload \(3 items\): no MISSION_REQUEST after 3 MISSION_COUNTs"):
        v.upload_mission(ITEMS3)
    assert f.kinds() == ["MISSION_COUNT"] * 3


def test_goto_sends_do_reposition_frame_6_and_checks_its_arguments(fake):
    def script(f, m):
        if m.get_type() == "COMMAND_INT":
            f.send(M.MAVLink_command_ack_message(m.command, M.MAV_RESULT_ACCEPTED))

    v, f = fake(script)
    v.goto(47.5, -8.25, 12.5, yaw_deg=90.0, speed=3.0)
    c = f.seen[-1]
    assert (c.command, c.frame, c.param1, c.param2, c.x, c.y, c.z) == (
        M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 3.0, 1.0, 475000000, -82500000, 12.5)
    assert c.param4 == pytest.approx(math.pi / 2)
    v.goto(47.5, 8.5, 10.0)
    assert f.seen[-1].param1 == -1.0 and math.isnan(f.seen[-1].param4)  # cruise speed, yaw free
    n = len(f.seen)
    for bad in ((95.0, 8.0, 10.0), (47.0, 181.0, 10.0), (47.0, 8.0, NAN)):
        with pytest.raises(ValueError, match=r"^goto: (latitude|longitude|altitude)"):
            v.goto(*bad)
    assert len(f.seen) == n  # nothing sent


# ====================================================================== the stores, real FC
def test_plan_and_wpl_uploads_download_the_same_and_clear(vehicle, tmp_path):
    v = vehicle
    plan = plan_file(tmp_path / "square.plan")
    assert v.upload_mission(plan) == 3
    assert items_equal(v.download_mission(), load_items(plan))
    assert v.upload_fence(plan) == 5 and v.upload_rally(plan) == 2
    assert items_equal(v.download_fence(), load_items(plan, 1))
    assert items_equal(v.download_rally(), load_items(plan, 2))
    wpl = wpl_file(tmp_path / "mission.txt")
    assert v.upload_mission(wpl) == 6  # row 0 (home) included
    got = v.download_mission()
    assert items_equal(got, parse_wpl(wpl.read_text()))
    assert got[0].current == 1 and got[0].command == 16 and got[0].z == 488.0
    assert format_wpl(got) == format_wpl(parse_wpl(wpl.read_text()))  # written back, the same file
    v.clear_mission()
    assert v.download_mission() == []
    assert len(v.download_fence()) == 5 and len(v.download_rally()) == 2  # three separate stores
    v.clear_fence()
    assert v.download_fence() == [] and len(v.download_rally()) == 2
    assert v.upload_rally([]) == 0 and v.download_rally() == []  # a count of 0 clears the store


def test_a_refused_item_raises_with_its_result_and_keeps_the_plan(vehicle):
    v = vehicle
    v.upload_mission(ITEMS3)
    bad = ITEMS3[:1] + [ITEMS3[1]._replace(command=M.MAV_CMD_DO_SET_SERVO)]
    with pytest.raises(MissionRejected, match=r"^mission upload \(2 items\): MAV_MISSION_UNSUPPORTED: .*item 1"):
        v.upload_mission(bad)
    assert items_equal(v.download_mission(), ITEMS3)


# ====================================================================== flying, lockstep
@pytest.fixture(scope="module")
def flying():
    v = launch(seed=7, params=SHORT_RTL)
    try:
        v.run_until(2.0)
        yield v
    finally:
        v.shutdown()


def test_mission_flown_with_its_items_reached_in_order(flying):
    v = flying
    v.upload_mission(ITEMS3)
    v.arm_when_ready(30.0)
    v.start_mission()
    assert v.mode == Mode.AUTO_MISSION
    with pytest.raises(MissionTimeout, match=r"mission not done after 0\.5 s simulated: item 0 of 3, state "
                                             r"(NOT_STARTED|ACTIVE); reached \[\]"):
        v.wait_mission_done(0.5)
    v.set_mode(Mode.AUTO_LOITER)  # leaving AUTO.MISSION before the end is an error ...
    with pytest.raises(MissionError, match=r"mission stopped .*: mode AUTO\.LOITER; item 0 of 3, state PAUSED"):
        v.wait_mission_done(20.0)
    t0 = v.sim_time_s
    v.start_mission()  # ... and the mission resumes
    assert v.wait_mission_done(90.0) == [0, 1, 2]
    times = [t for t, _ in v.items_reached]
    assert times == sorted(times) and times[0] > t0
    mc = v.mission_current
    assert (mc.seq, mc.total, mc.mission_state) == (2, 3, M.MISSION_STATE_COMPLETE)
    lat, lon = at(*SQUARE[-1])
    assert v.distance_to(lat, lon) < 1.5 and abs(v.altitude - 10.0) < 0.8, v.state()
    v.run_for(2.0)  # it holds there
    assert v.distance_to(lat, lon) < 1.5 and v.mode == Mode.AUTO_MISSION and v.armed


def test_goto_arrives_within_1m_and_holds(flying):
    v = flying
    lat, lon = at(-15.0, 5.0)
    v.goto(lat, lon, 12.0, yaw_deg=90.0)
    v.run_for(1.1)  # the next HEARTBEAT
    assert v.mode == Mode.AUTO_LOITER
    v.wait_position(lat, lon, 12.0, tol_m=1.0, alt_tol_m=0.5, sim_timeout_s=40.0)
    v.run_for(3.0)
    assert v.distance_to(lat, lon) < 1.0 and abs(v.altitude - 12.0) < 0.5, v.state()
    assert abs(math.degrees(v.yaw) - 90.0) < 5.0, v.state()


def test_rtl_lands_and_disarms_at_home(flying):
    v = flying
    v.rtl()
    v.run_for(1.1)
    assert v.mode == Mode.AUTO_RTL
    v.wait_disarmed(120.0)
    assert v.distance_to(LAT0, LON0) < 1.5 and v.altitude < 0.5, v.state()


# ====================================================================== the command line
@pytest.fixture(scope="module")
def sitl():
    v = launch(speed="5", hold=False, seed=3, params=SHORT_RTL)
    try:
        yield v
    finally:
        v.shutdown()


def gcs(v, *args, timeout: float = 120.0):
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    v.pump(0.0)
    r = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "gcs", *args, "--connect",
                        f"127.0.0.1:{v.process.ports['fc_gcs']}"], capture_output=True, text=True, timeout=timeout,
                       env=env)
    v.pump(0.0)
    return r


def test_cli_upload_download_clear_fence_rally(sitl, tmp_path):
    plan = plan_file(tmp_path / "square.plan")
    r = gcs(sitl, "mission", "upload", str(plan))
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == (f"uploaded 3 mission items from {plan}; the file also has 5 fence items "
                                f"(`gcs fence upload FILE`), 2 rally items (`gcs rally upload FILE`)"), r.stdout
    r = gcs(sitl, "mission", "download")
    assert r.returncode == 0 and r.stdout.startswith("QGC WPL 110\n"), r.stderr
    assert items_equal(parse_wpl(r.stdout), load_items(plan))
    wpl = wpl_file(tmp_path / "m.txt")
    assert gcs(sitl, "mission", "upload", str(wpl)).returncode == 0
    out = tmp_path / "down.txt"
    r = gcs(sitl, "mission", "download", str(out))
    assert r.returncode == 0 and r.stdout.strip() == f"saved 6 mission items to {out}", (r.stdout, r.stderr)
    assert items_equal(parse_wpl(out.read_text()), parse_wpl(wpl.read_text()))
    r = gcs(sitl, "mission", "clear")
    assert r.returncode == 0 and r.stdout.strip() == "mission cleared"
    assert gcs(sitl, "mission", "download").stdout == "QGC WPL 110\n"
    r = gcs(sitl, "fence", "upload", str(plan))
    assert r.returncode == 0 and r.stdout.startswith(f"uploaded 5 fence items from {plan}; the file also has 3 "
                                                     f"mission items"), r.stdout
    assert items_equal(sitl.download_fence(), load_items(plan, 1))
    assert gcs(sitl, "rally", "upload", str(plan)).returncode == 0
    assert items_equal(sitl.download_rally(), load_items(plan, 2))
    r = gcs(sitl, "fence", "clear")
    assert r.returncode == 0 and sitl.download_fence() == [] and len(sitl.download_rally()) == 2
    bad = tmp_path / "bad.txt"
    bad.write_text("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t95\t8\t488\t1\n")
    r = gcs(sitl, "mission", "upload", str(bad))
    assert r.returncode == 2 and r.stderr.strip() == (f"quad-sitl gcs mission upload: {bad}:2: latitude 95.0 is not "
                                                      f"a number within ±90°"), r.stderr
    assert "Traceback" not in r.stderr


def test_cli_mission_goto_rtl(sitl):
    r = gcs(sitl, "goto", *map(str, at(10, 0)), "10")
    assert r.returncode == 1 and "DENIED" in r.stderr and "disarmed" in r.stderr, r.stderr
    r = gcs(sitl, "mission", "start")
    assert r.returncode == 1 and "no mission uploaded" in r.stderr, r.stderr
    sitl.upload_mission(ITEMS3)
    assert gcs(sitl, "takeoff", "10").returncode == 0
    r = gcs(sitl, "arm")
    assert r.returncode == 0, r.stderr
    r = gcs(sitl, "mission", "start", "--wait", "--timeout-sim", "120")
    assert r.returncode == 0, r.stderr
    want = ["mission started: mode AUTO.MISSION", "mission done: items reached 0 1 2"]
    assert r.stdout.splitlines() == want, r.stdout
    lat, lon = at(-10.0, 10.0)
    r = gcs(sitl, "goto", f"{lat:.7f}", f"{lon:.7f}", "8", "--wait")
    assert r.returncode == 0, r.stderr
    m = re.search(r"there: ([\d.]+) m off, ([\d.]+) m above home", r.stdout)
    assert m and float(m[1]) <= 1.0 and abs(float(m[2]) - 8.0) <= 0.5, r.stdout
    r = gcs(sitl, "rtl", "--wait")
    assert r.returncode == 0 and r.stdout.splitlines() == ["returning to launch", "landed, disarmed"], (r.stdout,
                                                                                                          r.stderr)
    sitl.pump(0.3)
    assert not sitl.armed and sitl.distance_to(LAT0, LON0) < 1.5, sitl.state()
