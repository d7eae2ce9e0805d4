"""The two-process vehicle end to end: ``quad-sitl up`` started as a real process, the plant and
the FC as its children, real UDP on loopback, pymavlink's mavutil as the ground station.

Every test picks free ports (bind port 0, close), passes them explicitly and starts again on new
ports if one was taken in between (the process says "cannot bind"); it uses --speed max unless it
tests pacing, and kills what it started in the fixture's teardown.  Timeouts are hang guards
only: conditions are checked on simulated time (time_boot_ms) or on the vehicle's state, never on
wall-clock speed.
"""
from __future__ import annotations

import os
import select
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

os.environ["MAVLINK20"] = "1"
import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from gcs_tools.launcher import stop_processes  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
M = mavutil.mavlink
SIM_CLOCK = 31010
PX4_OFFBOARD = 6 << 16
PX4_STABILIZED = 7 << 16
PX4_LOITER = (4 << 16) | (3 << 24)
PX4_LAND = (4 << 16) | (6 << 24)


def free_ports(n: int) -> list[int]:
    """n distinct ports that were free a moment ago (all bound at once, then closed)."""
    from gcs_tools.client import free_udp_ports
    return free_udp_ports(n)


def f_to_i(v: float) -> int:
    return struct.unpack("<i", struct.pack("<f", v))[0]


def i_to_f(v: int) -> float:
    return struct.unpack("<f", struct.pack("<i", v))[0]


class Vehicle:
    """One ``quad-sitl up`` process and a mavutil GCS connection to it."""

    def __init__(self, log_path: Path, state_dir: Path, *extra: str) -> None:
        self.gcs_port, self.sim_port, self.fc_gcs_port, self.fc_api_port, self.api_dst = free_ports(5)
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{self.gcs_port}", source_system=255,
                                               source_component=190)
        self.log_path = log_path
        self.log = open(log_path, "w")
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        self.cmd = [sys.executable, "-m", "gcs_tools.cli", "up", "--speed", "max",
                    "--sim-port", str(self.sim_port), "--gcs", f"127.0.0.1:{self.gcs_port}",
                    "--gcs-port", str(self.fc_gcs_port), "--api-port", str(self.fc_api_port),
                    "--api", f"127.0.0.1:{self.api_dst}", "--state-dir", str(state_dir), *extra]
        self.proc = subprocess.Popen(self.cmd, cwd=ROOT, env=env, stdout=self.log, stderr=subprocess.STDOUT)
        self.msgs: list = []
        self.last_hb = None
        self.stream = None  # callable sending a setpoint, called while waiting
        self._next_stream = 0.0

    # ------------------------------------------------------------------ receiving
    def pump(self, timeout: float = 0.02) -> None:
        r, _, _ = select.select([self.conn.fd], [], [], timeout)
        while True:
            m = self.conn.recv_msg()
            if m is None:
                break
            if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1:
                self.last_hb = m
            self.msgs.append(m)
        if self.stream is not None and time.monotonic() >= self._next_stream:
            self._next_stream = time.monotonic() + 0.02
            self.stream()

    def mark(self) -> int:
        self.pump(0)
        return len(self.msgs)

    def wait(self, type_: str, cond=lambda m: True, timeout: float = 20.0, since: int = 0):
        i = since
        deadline = time.monotonic() + timeout
        while True:
            while i < len(self.msgs):
                m = self.msgs[i]
                i += 1
                if m.get_type() == type_ and cond(m):
                    return m
            if time.monotonic() > deadline:
                break
            assert self.proc.poll() is None, f"quad-sitl up exited with {self.proc.returncode}:\n{self.output()}"
            self.pump()
        raise AssertionError(f"no matching {type_} within {timeout} s\n{self.output()[-3000:]}")

    def texts(self, since: int = 0) -> list[str]:
        return [m.text for m in self.msgs[since:] if m.get_type() == "STATUSTEXT"]

    def output(self) -> str:
        self.log.flush()
        return self.log_path.read_text(errors="replace")

    def sim_ms(self) -> int:
        """Latest simulated time seen in telemetry (ms)."""
        for m in reversed(self.msgs):
            if m.get_type() in ("ATTITUDE", "SYSTEM_TIME", "GLOBAL_POSITION_INT"):
                return m.time_boot_ms
        return 0

    def wait_sim(self, seconds: float, timeout: float = 30.0) -> None:
        """Until telemetry shows `seconds` more of simulated time."""
        t0 = self.sim_ms()
        self.wait("ATTITUDE", lambda m: m.time_boot_ms >= t0 + seconds * 1000, timeout=timeout, since=self.mark())

    # ------------------------------------------------------------------ sending
    def heartbeat(self, timeout: float = 20.0):
        return self.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1, timeout)

    def command(self, command: int, *params: float, timeout: float = 10.0):
        p = list(params) + [0.0] * (7 - len(params))
        i = self.mark()
        self.conn.mav.command_long_send(1, 1, command, 0, *p)
        return self.wait("COMMAND_ACK", lambda m: m.command == command, timeout, since=i), i

    def command_int(self, command: int, frame: int, *params: float, z: float = 0.0, timeout: float = 10.0):
        p = list(params) + [0.0] * (4 - len(params))
        i = self.mark()
        self.conn.mav.command_int_send(1, 1, frame, command, 0, 0, *p, 0, 0, z)
        return self.wait("COMMAND_ACK", lambda m: m.command == command, timeout, since=i), i

    def clock(self, mode: int, t: float = 0.0, timeout: float = 30.0):
        """SIM_CLOCK: returns the final ACK (hold reached) for mode 0/1."""
        i = self.mark()
        self.conn.mav.command_long_send(1, 1, SIM_CLOCK, 0, mode, t, 0, 0, 0, 0, 0)
        first = self.wait("COMMAND_ACK", lambda m: m.command == SIM_CLOCK, timeout, since=i)
        assert first.result == M.MAV_RESULT_IN_PROGRESS
        if mode == 2:
            return first
        return self.wait("COMMAND_ACK", lambda m: m.command == SIM_CLOCK and m.result == M.MAV_RESULT_ACCEPTED
                         and m.progress == 100, timeout, since=i)

    def param_set(self, name: str, value: float, ptype: int = M.MAV_PARAM_TYPE_REAL32):
        i = self.mark()
        self.conn.mav.param_set_send(1, 1, name.encode(), value, ptype)
        return self.wait("PARAM_VALUE", lambda m: m.param_id == name, since=i), i

    def param_get(self, name: str):
        i = self.mark()
        self.conn.mav.param_request_read_send(1, 1, name.encode(), -1)
        return self.wait("PARAM_VALUE", lambda m: m.param_id == name, since=i)

    def request(self, msg_id: int, type_: str):
        i = self.mark()
        self.conn.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, msg_id, 0, 0, 0, 0, 0, 0)
        return self.wait(type_, since=i)

    def arm_when_ready(self, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while True:
            ack, _ = self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            if ack.result == M.MAV_RESULT_ACCEPTED:
                return
            assert time.monotonic() < deadline, f"arming never accepted: {self.texts()[-5:]}"
            self.wait_sim(0.5)

    def close(self) -> int | None:
        try:
            stop_processes([self.proc], 10.0)
        finally:
            self.conn.close()
            self.log.close()
        return self.proc.returncode


BIND_TRIES = 3  # a port picked free can be taken before the process binds it: start again


def _bound(v: Vehicle, timeout: float = 60.0) -> bool:
    """Wait until both children have bound their ports (True), or `up` exited because a port was
    taken (False); any other early exit fails the test."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        out = v.output()
        if "plant: simulator link on" in out and "fc: system" in out:
            return True
        if v.proc.poll() is not None:
            if "cannot bind" in out:
                return False
            return True  # exited for another reason: the test's own checks say why
        time.sleep(0.02)
    raise AssertionError(f"quad-sitl up did not bind its ports within {timeout} s:\n{v.output()}")


def run_up(tmp_path: Path, *extra: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    """``quad-sitl up`` on free ports to completion; again on new ports if one was taken."""
    for _ in range(BIND_TRIES):
        sim, fc_gcs, fc_api, gcs, api = free_ports(5)
        r = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "up", "--sim-port", str(sim),
                            "--gcs-port", str(fc_gcs), "--api-port", str(fc_api),
                            "--gcs", f"127.0.0.1:{gcs}", "--api", f"127.0.0.1:{api}",
                            "--state-dir", str(tmp_path), *extra], cwd=ROOT, capture_output=True, text=True,
                           timeout=timeout, env=dict(os.environ, PYTHONPATH=str(ROOT)))
        if "cannot bind" not in r.stderr:
            break
    return r


@pytest.fixture
def vehicle(tmp_path):
    """vehicle(*extra_args, state_dir=None) starts one; all are stopped at teardown."""
    started: list[Vehicle] = []

    def start(*extra: str, state_dir: Path | None = None) -> Vehicle:
        for _ in range(BIND_TRIES):
            v = Vehicle(tmp_path / f"up-{len(started)}.log", state_dir or (tmp_path / "state"), *extra)
            started.append(v)
            if _bound(v):
                break
            v.close()
        return v

    yield start
    for v in started:
        v.close()


# ====================================================================== tests
def test_heartbeat_identifies_a_px4_quadrotor(vehicle):
    v = vehicle()
    hb = v.heartbeat()
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == M.MAV_COMP_ID_AUTOPILOT1
    assert hb.type == M.MAV_TYPE_QUADROTOR
    assert hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == M.MAV_STATE_STANDBY
    av = v.request(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, "AUTOPILOT_VERSION")
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    v.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND)
    v.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_3D_GYRO)
    ack, _ = v.command_int(M.MAV_CMD_REQUEST_MESSAGE, M.MAV_FRAME_GLOBAL, M.MAVLINK_MSG_ID_HOME_POSITION)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    home = v.wait("HOME_POSITION")
    assert abs(home.latitude - 473977420) < 2 and abs(home.altitude - 488000) < 2


def test_full_parameter_download_sends_every_index_once(vehicle):
    v = vehicle("--hold")
    v.heartbeat()
    i = v.mark()
    v.conn.mav.param_request_list_send(1, 1)
    first = v.wait("PARAM_VALUE", since=i)
    count = first.param_count
    assert count > 50
    deadline = time.monotonic() + 20
    while sum(1 for m in v.msgs[i:] if m.get_type() == "PARAM_VALUE") < count and time.monotonic() < deadline:
        v.pump()
    v.pump(0.2)  # nothing more should come
    pv = [m for m in v.msgs[i:] if m.get_type() == "PARAM_VALUE"]
    assert sorted(m.param_index for m in pv) == list(range(count))
    assert all(m.param_count == count for m in pv)
    names = [m.param_id for m in pv]
    assert len(set(names)) == count and "SYS_LOOP_HZ" in names
    loop = next(m for m in pv if m.param_id == "SYS_LOOP_HZ")
    assert loop.param_type == M.MAV_PARAM_TYPE_INT32 and f_to_i(loop.param_value) == 500
    tko = next(m for m in pv if m.param_id == "MIS_TAKEOFF_ALT")
    assert tko.param_type == M.MAV_PARAM_TYPE_REAL32 and tko.param_value == pytest.approx(2.5)
    # read by index gives the same parameter
    j = v.mark()
    v.conn.mav.param_request_read_send(1, 1, b"", tko.param_index)
    m = v.wait("PARAM_VALUE", since=j)
    assert m.param_id == "MIS_TAKEOFF_ALT" and m.param_index == tko.param_index


def test_param_set_round_trip_and_rejections_keep_the_old_value(vehicle):
    v = vehicle("--hold")
    v.heartbeat()
    m, _ = v.param_set("MPC_TKO_SPEED", 2.25)
    assert m.param_value == pytest.approx(2.25)
    assert v.param_get("MPC_TKO_SPEED").param_value == pytest.approx(2.25)
    # int parameter, PX4's bytewise INT32 encoding both ways
    m, _ = v.param_set("BAT_V_SCALE_EN", i_to_f(1), M.MAV_PARAM_TYPE_INT32)
    assert m.param_type == M.MAV_PARAM_TYPE_INT32 and f_to_i(m.param_value) == 1
    # NaN and out of range: answered with the old value, and a STATUSTEXT says why
    m, i = v.param_set("MPC_TKO_SPEED", float("nan"))
    assert m.param_value == pytest.approx(2.25)
    v.wait("STATUSTEXT", lambda s: "MPC_TKO_SPEED" in s.text, since=i)
    m, i = v.param_set("MPC_TKO_SPEED", 100.0)
    assert m.param_value == pytest.approx(2.25)
    v.wait("STATUSTEXT", lambda s: "outside" in s.text, since=i)
    m, i = v.param_set("BAT_N_CELLS", 2.5)  # not an integer (sent as a float)
    assert f_to_i(m.param_value) == 3
    # unknown: a STATUSTEXT, no crash
    i = v.mark()
    v.conn.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, M.MAV_PARAM_TYPE_REAL32)
    v.wait("STATUSTEXT", lambda s: "unknown" in s.text, since=i)
    assert v.param_get("MPC_TKO_SPEED").param_value == pytest.approx(2.25)


def test_changed_parameter_survives_a_restart_and_wipe_forgets_it(vehicle, tmp_path):
    state = tmp_path / "persist"
    v = vehicle("--hold", state_dir=state)
    v.heartbeat()
    v.param_set("MPC_TKO_SPEED", 1.75)
    assert v.close() == 0
    assert (state / "params-0.json").exists()
    v2 = vehicle("--hold", state_dir=state)
    v2.heartbeat()
    assert v2.param_get("MPC_TKO_SPEED").param_value == pytest.approx(1.75)
    v2.close()
    v3 = vehicle("--hold", "--wipe", state_dir=state)
    v3.heartbeat()
    assert v3.param_get("MPC_TKO_SPEED").param_value == pytest.approx(3.0)
    v3.close()
    # a corrupt store: renamed aside, defaults, and the FC says so
    (state / "params-0.json").write_text("{not json")
    v4 = vehicle("--hold", state_dir=state)
    v4.heartbeat()
    assert v4.param_get("MPC_TKO_SPEED").param_value == pytest.approx(3.0)
    assert list(state.glob("params-0.json.corrupt-*"))
    v4.clock(1, 0.1)  # one tick: the STATUSTEXT queued at start goes out
    v4.wait("STATUSTEXT", lambda s: "corrupt" in s.text)
    assert "unreadable" in v4.output()


def test_unknown_command_is_unsupported_and_bad_input_is_survived(vehicle):
    v = vehicle("--hold")
    v.heartbeat()
    ack, _ = v.command(M.MAV_CMD_DO_SET_SERVO, 1, 1500)
    assert ack.result == M.MAV_RESULT_UNSUPPORTED
    ack, _ = v.command_int(M.MAV_CMD_DO_SET_SERVO, M.MAV_FRAME_GLOBAL, 1, 1500)
    assert ack.result == M.MAV_RESULT_UNSUPPORTED
    # garbage, a truncated frame and a bad CRC on the GCS link
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    good = M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(M.MAVLink(None, 255, 190))
    for junk in (b"\x00\x01garbage", good[:7], good[:-1] + bytes([good[-1] ^ 0xFF]), b"\xfd" + bytes(300)):
        s.sendto(junk, ("127.0.0.1", v.fc_gcs_port))
    s.close()
    ack, _ = v.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_SYS_STATUS)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    st = v.wait("SYS_STATUS", lambda m: m.errors_comm >= 4)
    assert st.errors_comm >= 4
    # SET_MESSAGE_INTERVAL: a bad interval is denied with a reason
    ack, i = v.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -5)
    assert ack.result == M.MAV_RESULT_DENIED
    v.wait("STATUSTEXT", lambda s: "interval" in s.text, since=i)
    i = v.mark()
    v.conn.mav.mission_request_list_send(1, 1)
    assert v.wait("MISSION_COUNT", since=i).count == 0
    # TIMESYNC: answered with the simulated time in ns (the firmware's clock); an answer is not
    v.clock(1, 1.5)
    i = v.mark()
    v.conn.mav.timesync_send(0, 12345)
    assert v.wait("TIMESYNC", lambda m: m.ts1 == 12345, since=i).tc1 == 1_500_000_000
    v.conn.mav.timesync_send(777, 54321)
    v.pump(0.3)
    assert not [m for m in v.msgs[i:] if m.get_type() == "TIMESYNC" and m.ts1 == 54321]
    assert v.proc.poll() is None


def test_arming_is_refused_with_a_reason(vehicle, tmp_path):
    params = tmp_path / "high_arm_v.params"
    params.write_text("# arming needs a full pack\nBAT_ARM_V 4.4\n")
    v = vehicle("--hold", "--params", str(params))
    v.heartbeat()
    # clock held at 0: no sensor data yet
    ack, i = v.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == M.MAV_RESULT_DENIED
    v.wait("STATUSTEXT", lambda s: "Preflight Fail" in s.text, since=i)
    assert v.param_get("BAT_ARM_V").param_value == pytest.approx(4.4)
    v.clock(1, 6.0)
    ack, i = v.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == M.MAV_RESULT_DENIED
    v.wait("STATUSTEXT", lambda s: "Preflight Fail: battery" in s.text, since=i)
    hb = v.request(M.MAVLINK_MSG_ID_HEARTBEAT, "HEARTBEAT")
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED


def test_bad_params_file_is_a_clear_error(tmp_path):
    bad = tmp_path / "bad.params"
    bad.write_text("MPC_TKO_SPEED 2\nNO_SUCH 1\n")
    r = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "up", "--params", str(bad)], cwd=ROOT,
                       capture_output=True, text=True, timeout=30, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert r.returncode == 2
    assert str(bad) in r.stderr and "line 2" in r.stderr and "NO_SUCH" in r.stderr
    bad.write_text("MPC_TKO_SPEED 99\n")
    r = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "up", "--params", str(bad)], cwd=ROOT,
                       capture_output=True, text=True, timeout=30, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert r.returncode == 2 and "line 1" in r.stderr and "outside" in r.stderr


@pytest.mark.parametrize("cmd, want", [
    (["up", "--link-delay", "5000"], "quad-sitl up: --link-delay must be in [0, 1000] ms"),
    (["up", "--link-loss", "1.5"], "quad-sitl up: --link-loss must be in [0, 1)"),
    (["up", "--count", "2", "--link-loss", "-0.1"], "quad-sitl up: --link-loss must be in [0, 1)"),
    (["plant", "--link-delay", "-1"], "quad-sitl plant: --link-delay must be in [0, 1000] ms"),
    (["plant", "--count", "2", "--link-loss", "1"], "quad-sitl plant: --link-loss must be in [0, 1)"),
])
def test_link_faults_out_of_range_are_a_clear_error(cmd, want):
    r = subprocess.run([sys.executable, "-m", "gcs_tools.cli", *cmd, "--duration", "1"], cwd=ROOT,
                       capture_output=True, text=True, timeout=60, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert r.returncode == 2 and r.stderr.strip().splitlines()[-1] == want, r.stderr


def test_a_bad_fault_is_refused_by_up_before_anything_starts():
    r = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "up", "--fault", "motor9=0.5@3", "--duration", "1"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert r.returncode == 2 and r.stderr.strip() == "quad-sitl up: motor fault: motor 9 is not 1..4", r.stderr


def test_set_mode_changes_the_heartbeat_custom_mode(vehicle):
    v = vehicle()
    v.heartbeat()
    ack, _ = v.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 7, 0)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    v.wait("HEARTBEAT", lambda m: m.custom_mode == PX4_STABILIZED, since=v.mark())
    # a mode this firmware does not have (AUTO.FOLLOW_TARGET) is denied with a reason
    ack, i = v.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 7)
    assert ack.result == M.MAV_RESULT_DENIED
    v.wait("STATUSTEXT", lambda s: "mode" in s.text.lower(), since=i)


def test_takeoff_offboard_rates_and_land(vehicle):
    v = vehicle()
    v.heartbeat()
    v.arm_when_ready()
    ack, _ = v.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, float("nan"), 0, 0, 20.0)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    v.wait("HEARTBEAT", lambda m: m.custom_mode == PX4_LOITER, timeout=60)
    v.wait_sim(3.0)
    g = v.wait("GLOBAL_POSITION_INT", since=v.mark())
    assert abs(g.relative_alt - 20000) < 300, g
    # OFFBOARD: body rates, thrust ignored → the altitude controller holds the height
    mask = 128 | 64

    def rates():
        v.conn.mav.set_attitude_target_send(0, 1, 1, mask, [1, 0, 0, 0], 0.0, 0.0, 0.3, 0.0)

    v.stream = rates
    v.wait_sim(0.5)
    ack, _ = v.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0)
    assert ack.result == M.MAV_RESULT_ACCEPTED, v.texts()[-5:]
    v.wait("HEARTBEAT", lambda m: m.custom_mode == PX4_OFFBOARD, since=v.mark())
    i = v.mark()
    v.wait_sim(3.0)
    att = [m for m in v.msgs[i:] if m.get_type() == "ATTITUDE"]
    assert sum(m.yawspeed for m in att[-10:]) / 10 == pytest.approx(0.3, abs=0.1)
    gps = [m for m in v.msgs[i:] if m.get_type() == "GLOBAL_POSITION_INT"]
    assert all(abs(m.relative_alt - 20000) < 1000 for m in gps)
    assert v.last_hb.custom_mode == PX4_OFFBOARD  # the stream kept it in OFFBOARD
    ack, _ = v.command(M.MAV_CMD_NAV_LAND)
    v.stream = None
    assert ack.result == M.MAV_RESULT_ACCEPTED
    v.wait("HEARTBEAT", lambda m: m.custom_mode == PX4_LAND, since=v.mark())
    v.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, timeout=90, since=v.mark())
    g = v.wait("GLOBAL_POSITION_INT", since=v.mark())
    assert abs(g.relative_alt) < 500
    v.wait("EXTENDED_SYS_STATE", lambda m: m.landed_state == M.MAV_LANDED_STATE_ON_GROUND, since=v.mark())
    assert any("Landing detected" in t for t in v.texts())


def test_sim_clock_hold_and_run_until(vehicle):
    v = vehicle("--hold")
    v.heartbeat()
    ack = v.clock(1, 2.0)
    assert ack.result_param2 == 2000
    t1 = v.request(M.MAVLINK_MSG_ID_SYSTEM_TIME, "SYSTEM_TIME").time_boot_ms
    time.sleep(0.3)
    i = v.mark()
    t2 = v.request(M.MAVLINK_MSG_ID_SYSTEM_TIME, "SYSTEM_TIME").time_boot_ms
    assert t1 == t2 == 2000
    assert all(m.time_boot_ms <= 2000 for m in v.msgs[i:] if hasattr(m, "time_boot_ms"))
    # a command while held takes effect at the next tick
    ack, _ = v.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 7, 0)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    ack = v.clock(1, 3.5)
    assert ack.result_param2 == 3500
    assert v.request(M.MAVLINK_MSG_ID_SYSTEM_TIME, "SYSTEM_TIME").time_boot_ms == 3500
    # run free, then hold now
    v.clock(2)
    v.wait_sim(1.0)
    ack = v.clock(0)
    held = ack.result_param2
    assert held >= 4500
    time.sleep(0.2)
    assert v.request(M.MAVLINK_MSG_ID_SYSTEM_TIME, "SYSTEM_TIME").time_boot_ms == held
    # run-until a time already passed holds at once; a bad request is denied
    assert v.clock(1, 1.0).result_param2 == held
    ack, _ = v.command(SIM_CLOCK, 7)
    assert ack.result == M.MAV_RESULT_DENIED


def _scripted_flight(v: Vehicle) -> tuple:
    """Hold, run to 4 s, arm, take off to 5 m, run to 9 s: the state then."""
    v.heartbeat()
    v.clock(1, 4.0)
    ack, _ = v.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == M.MAV_RESULT_ACCEPTED, v.texts()[-3:]
    ack, _ = v.command_int(M.MAV_CMD_NAV_TAKEOFF, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, z=5.0)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    v.clock(1, 9.0)
    lp = v.request(M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, "LOCAL_POSITION_NED")
    at = v.request(M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, "ATTITUDE_QUATERNION")
    assert lp.time_boot_ms == 9000 and lp.z < -3.0
    return (lp.x, lp.y, lp.z, lp.vx, lp.vy, lp.vz, at.q1, at.q2, at.q3, at.q4)


def test_same_seed_and_commands_give_the_same_flight_even_with_link_loss(vehicle):
    a = _scripted_flight(vehicle("--hold", "--seed", "7"))
    b = _scripted_flight(vehicle("--hold", "--seed", "7", "--link-loss", "0.05"))
    assert a == b
    # and the same flight as the cores stepped together in one process (the wire rounds the
    # sensor values to float32, so equal to a tolerance, not bit for bit)
    from gcs_tools.inproc import InProcessSim
    s = InProcessSim(seed=7)
    for _ in range(2001):  # the FC has ticked on the frames 0 .. 4.000 s
        s.step()
    assert s.fw.arm()[0] and s.fw.takeoff(5.0)[0]
    for _ in range(2500):  # .. 9.000 s
        s.step()
    e = s.fw.est.status
    assert s.fw.time_us == 9_000_000
    assert a == pytest.approx((e.x, e.y, e.z, e.vx, e.vy, e.vz, e.qw, e.qx, e.qy, e.qz), abs=1e-3)


def test_duration_ends_up_by_itself(tmp_path):
    r = run_up(tmp_path, "--duration", "5", "--speed", "max")
    assert r.returncode == 0, r.stderr
    assert "--duration" in r.stderr and "t = 5.000 s" in r.stderr


@pytest.mark.parametrize("victim", ["fc", "plant"])
def test_killing_one_side_stops_up_and_names_it(vehicle, victim):
    v = vehicle()
    v.heartbeat()
    out = v.output()
    pids = dict(plant=int(out.split("plant pid ")[1].split(",")[0]), fc=int(out.split("fc pid ")[1].split()[0]))
    os.kill(pids[victim], signal.SIGKILL)
    code = v.proc.wait(30)
    assert code != 0
    text = v.output()
    assert ("flight controller (fc)" if victim == "fc" else "the plant process") in text and "SIGKILL" in text
    other = pids["plant" if victim == "fc" else "fc"]
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            os.kill(other, 0)
        except ProcessLookupError:
            break
        time.sleep(0.05)
    else:
        pytest.fail("the other child is still running")


def test_stream_rates_are_in_simulated_time_and_settable(vehicle):
    v = vehicle("--hold")
    v.heartbeat()
    v.clock(1, 1.0)
    ack, _ = v.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 100_000)  # 10 Hz
    assert ack.result == M.MAV_RESULT_ACCEPTED
    ack, _ = v.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, 200_000)  # truth 5 Hz
    assert ack.result == M.MAV_RESULT_ACCEPTED
    ack, _ = v.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_VFR_HUD, -1)  # off
    assert ack.result == M.MAV_RESULT_ACCEPTED
    i = v.mark()
    v.clock(1, 3.0)
    v.pump(0.2)
    got = v.msgs[i:]
    att = [m for m in got if m.get_type() == "ATTITUDE"]
    assert 19 <= len(att) <= 21 and all(1000 < m.time_boot_ms <= 3000 for m in att)
    truth = [m for m in got if m.get_type() == "HIL_STATE_QUATERNION"]
    assert 9 <= len(truth) <= 11 and abs(truth[-1].alt - 488000) < 100
    assert not [m for m in got if m.get_type() == "VFR_HUD"]
    ack, _ = v.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, float("nan"))
    assert ack.result == M.MAV_RESULT_DENIED


def test_offboard_setpoint_loss_is_timed_on_the_running_wall_clock(vehicle):
    v = vehicle("--hold", "--com-of-loss-t", "0.3")
    v.heartbeat()
    v.clock(1, 3.0)
    v.conn.mav.set_attitude_target_send(0, 1, 1, 128 | 64, [1, 0, 0, 0], 0.0, 0.0, 0.0, 0.0)
    ack, _ = v.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0)
    assert ack.result == M.MAV_RESULT_ACCEPTED, v.texts()[-3:]
    time.sleep(0.6)  # held: wall time passes, the clock does not; not a loss
    v.clock(1, 3.02)
    assert v.request(M.MAVLINK_MSG_ID_HEARTBEAT, "HEARTBEAT").custom_mode == PX4_OFFBOARD
    i = v.mark()
    v.clock(2)  # run free without setpoints: lost after 0.3 s of wall time
    v.wait("HEARTBEAT", lambda m: m.custom_mode == PX4_LOITER, since=i)
    v.wait("STATUSTEXT", lambda s: "Offboard setpoints lost" in s.text, since=i)


def _sim_over_wall(v: Vehicle, wall_s: float) -> float:
    """Simulated seconds per wall second over ``wall_s`` of wall time, from ATTITUDE time_boot_ms
    (sampled when each datagram arrived)."""
    a = v.wait("ATTITUDE", since=v.mark())
    t0 = time.monotonic()
    last = a
    while time.monotonic() - t0 < wall_s:
        v.pump(0.01)
        for m in reversed(v.msgs):
            if m.get_type() == "ATTITUDE":
                last = m
                break
    wall = time.monotonic() - t0
    return (last.time_boot_ms - a.time_boot_ms) / 1000.0 / wall


def test_realtime_mode_runs_on_the_wall_clock_and_denies_the_clock(vehicle):
    v = vehicle("--realtime")
    v.heartbeat()
    v.wait("ATTITUDE")
    i = v.mark()
    v.conn.mav.command_long_send(1, 1, SIM_CLOCK, 0, 1, 100.0, 0, 0, 0, 0, 0)
    ack = v.wait("COMMAND_ACK", lambda m: m.command == SIM_CLOCK, since=i)
    assert ack.result == M.MAV_RESULT_DENIED
    # simulated time is wall time: 1.0 within what a loaded VM's scheduling can shift in 3 s
    assert 0.8 <= _sim_over_wall(v, 3.0) <= 1.1


@pytest.mark.parametrize("speed", [2, 5])
def test_speed_paces_the_lockstep_clock(vehicle, speed):
    v = vehicle("--speed", str(speed))  # replaces the fixture's --speed max (the last one counts)
    v.heartbeat()
    v.wait_sim(0.5)
    ratio = _sim_over_wall(v, 3.0)
    # paced: never faster than asked (a free-running pair here goes ≥ 10×); slower only by what a
    # loaded machine loses
    assert 0.5 * speed <= ratio <= 1.1 * speed, ratio


def test_any_peer_on_the_gcs_and_api_links_is_served(vehicle):
    v = vehicle()
    v.heartbeat()
    peers = [mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=sysid, source_component=191)
             for port, sysid in ((v.fc_gcs_port, 254), (v.fc_api_port, 253))]
    try:
        for c in peers:
            c.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            c.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_SERVO, 0, 0, 0, 0, 0, 0, 0, 0)
            ack = c.recv_match(type="COMMAND_ACK", blocking=True, timeout=10)
            assert ack is not None and ack.result == M.MAV_RESULT_UNSUPPORTED and ack.target_system == c.source_system
            hb = c.recv_match(type="HEARTBEAT", blocking=True, timeout=10)  # telemetry now comes here too
            assert hb is not None and hb.get_srcSystem() == 1
        # a command for another system is not ours: no answer
        i = v.mark()
        v.conn.mav.command_long_send(9, 1, M.MAV_CMD_DO_SET_SERVO, 0, 0, 0, 0, 0, 0, 0, 0)
        v.conn.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_SYSTEM_TIME, 0, 0, 0, 0, 0, 0)
        v.wait("SYSTEM_TIME", since=i)
        v.pump(0.1)
        assert not [m for m in v.msgs[i:] if m.get_type() == "COMMAND_ACK" and m.command == M.MAV_CMD_DO_SET_SERVO]
    finally:
        for c in peers:
            c.close()
