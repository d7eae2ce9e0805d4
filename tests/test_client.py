"""gcs_tools.client against a fake flight controller in a thread (no processes).

The fake speaks the parts of the interface the client relies on: heartbeats on the wall clock,
COMMAND_LONG → COMMAND_ACK (DENIED with a STATUSTEXT), the parameter protocol with PX4-style
int32 encoding (a rejected PARAM_SET answered with the old value), and SIM_CLOCK with a
simulated clock that telemetry stamps in time_boot_ms.
"""
from __future__ import annotations

import math
import os
import struct
import threading
import time

os.environ.setdefault("MAVLINK20", "1")
import pytest  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from fc_firmware.modes import Mode, mode_from_px4, px4_custom_mode  # noqa: E402
from gcs_tools.client import (CommandDenied, CommandUnsupported, ParamNotFound, ParamRejected, Vehicle,  # noqa: E402
                              decode_param, encode_param)

mav = mavutil.mavlink


def _i2f(i: int) -> float:
    return struct.unpack("<f", struct.pack("<i", i))[0]


def _f2i(f: float) -> int:
    return struct.unpack("<i", struct.pack("<f", f))[0]


class FakeFC(threading.Thread):
    """A minimal vehicle: sim time advances only by SIM_CLOCK (10 ms per frame)."""

    PARAMS = [("BAT_ARM_V", 3.6, mav.MAV_PARAM_TYPE_REAL32, 0.0, 4.4),
              ("SYS_LOOP_HZ", 500, mav.MAV_PARAM_TYPE_INT32, 250, 1000),
              ("ALT_P", 1.2, mav.MAV_PARAM_TYPE_REAL32, 0.0, 10.0)] + \
             [(f"DUMMY_{i:02d}", float(i), mav.MAV_PARAM_TYPE_REAL32, -1e9, 1e9) for i in range(20)]

    def __init__(self, port: int, drop_list_every: int = 0) -> None:
        super().__init__(daemon=True)
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
        self.values = {n: v for n, v, *_ in self.PARAMS}
        self.defs = {n: (t, lo, hi) for n, _, t, lo, hi in self.PARAMS}
        self.order = [n for n, *_ in self.PARAMS]
        self.drop_list_every = drop_list_every
        self.t_ms = 0
        self.run_to_ms: int | None = None
        self.free = False
        self.armed = False
        self.mode = Mode.MANUAL
        self.alt = 0.0
        self.climb_to = None
        self.offboard_sp = 0
        self.received: list[str] = []
        self.stop = threading.Event()

    def send(self, msg) -> None:
        self.conn.mav.send(msg)

    def text(self, s: str, sev: int = 2) -> None:
        self.send(mav.MAVLink_statustext_message(sev, s.encode()))

    def pv(self, name: str) -> None:
        t = self.defs[name][0]
        v = self.values[name]
        wire = _i2f(int(v)) if t == mav.MAV_PARAM_TYPE_INT32 else float(v)
        self.send(mav.MAVLink_param_value_message(name.encode(), wire, t, len(self.order), self.order.index(name)))

    def heartbeat(self) -> None:
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        self.send(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, base,
                                                px4_custom_mode(self.mode), mav.MAV_STATE_STANDBY, 3))

    def frame(self) -> None:
        self.t_ms += 10
        if self.climb_to is not None:
            self.alt = min(self.climb_to, self.alt + 0.03)  # 3 m/s
        self.send(mav.MAVLink_attitude_message(self.t_ms, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0))
        self.send(mav.MAVLink_global_position_int_message(self.t_ms, 0, 0, int(self.alt * 1000), int(self.alt * 1000),
                                                          0, 0, 0, 0))

    def ack(self, cmd: int, result: int, progress: int = 0, rp2: int = 0) -> None:
        self.send(mav.MAVLink_command_ack_message(cmd, result, progress, rp2, 255, 190))

    def handle(self, m) -> None:
        t = m.get_type()
        self.received.append(t)
        if t == "COMMAND_LONG":
            c = m.command
            if c == mav.MAV_CMD_COMPONENT_ARM_DISARM:
                if m.param1 == 1 and self.values["BAT_ARM_V"] > 4.0 and m.param2 != 21196:
                    self.text("Preflight Fail: battery 12.3 V below arming 12.9 V")
                    self.ack(c, mav.MAV_RESULT_DENIED)
                else:
                    self.armed = m.param1 == 1
                    self.ack(c, mav.MAV_RESULT_ACCEPTED)
            elif c == mav.MAV_CMD_NAV_TAKEOFF:
                self.climb_to = m.param7
                self.mode = Mode.AUTO_TAKEOFF
                self.ack(c, mav.MAV_RESULT_ACCEPTED)
            elif c == mav.MAV_CMD_DO_SET_MODE:
                md = mode_from_px4((int(m.param2) << 16) | (int(m.param3) << 24))
                if md == Mode.OFFBOARD and not self.offboard_sp:
                    self.ack(c, mav.MAV_RESULT_DENIED)
                    self.text("Mode OFFBOARD denied: no offboard setpoint received", 4)
                else:
                    self.mode = md
                    self.ack(c, mav.MAV_RESULT_ACCEPTED)
            elif c == 31010:
                if m.param1 == 0:
                    self.run_to_ms, self.free = None, False
                    self.ack(c, mav.MAV_RESULT_IN_PROGRESS)
                    self.ack(c, mav.MAV_RESULT_ACCEPTED, 100, self.t_ms)
                elif m.param1 == 1:
                    self.run_to_ms, self.free = int(round(m.param2 * 1000)), False
                    self.ack(c, mav.MAV_RESULT_IN_PROGRESS)
                else:
                    self.free, self.run_to_ms = True, None
                    self.ack(c, mav.MAV_RESULT_ACCEPTED)
            elif c == mav.MAV_CMD_NAV_LAND:
                self.mode = Mode.AUTO_LAND
                self.ack(c, mav.MAV_RESULT_ACCEPTED)
            elif c == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
                self.ack(c, mav.MAV_RESULT_ACCEPTED)
            else:
                self.ack(c, mav.MAV_RESULT_UNSUPPORTED)
        elif t == "SET_ATTITUDE_TARGET":
            self.offboard_sp += 1
        elif t == "PARAM_REQUEST_READ":
            name = m.param_id if m.param_index < 0 else self.order[m.param_index]
            if name in self.values:
                self.pv(name)
            else:
                self.text(f"unknown parameter {name!r}", 4)
        elif t == "PARAM_SET":
            name = m.param_id
            if name not in self.values:
                return
            ty, lo, hi = self.defs[name]
            v = _f2i(m.param_value) if ty == mav.MAV_PARAM_TYPE_INT32 else m.param_value
            if not (math.isfinite(v) and lo <= v <= hi):
                self.text(f"{name}: {v!r} outside [{lo:g}, {hi:g}]", 4)
            else:
                self.values[name] = v
            self.pv(name)
        elif t == "PARAM_REQUEST_LIST":
            for i, n in enumerate(self.order):
                if self.drop_list_every and i % self.drop_list_every == 1:
                    continue  # lost on the way: the client must ask again by index
                self.pv(n)

    def run(self) -> None:
        next_hb = 0.0
        while not self.stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 0.2
                self.heartbeat()
            m = self.conn.recv_match(blocking=True, timeout=0.005)
            while m is not None:
                if m.get_type() != "BAD_DATA":
                    self.handle(m)
                m = self.conn.recv_match(blocking=False)
            if self.free:
                self.frame()
            elif self.run_to_ms is not None:
                for _ in range(5):
                    if self.t_ms >= self.run_to_ms:
                        self.run_to_ms = None
                        self.ack(31010, mav.MAV_RESULT_ACCEPTED, 100, self.t_ms)
                        break
                    self.frame()
        self.conn.close()


@pytest.fixture
def fake():
    v = Vehicle.connect("udpin:127.0.0.1:0", wait=False, ack_timeout=0.5)
    fc = FakeFC(v.local_port)
    fc.start()
    try:
        v.wait_heartbeat(5.0)
        yield v, fc
    finally:
        fc.stop.set()
        fc.join(2.0)
        v.close()


def test_heartbeat_gives_target_and_mode(fake):
    v, fc = fake
    assert v.target_system == 1 and v.target_component == 1
    assert v.mode == Mode.MANUAL and v.mode_name == "MANUAL"
    assert not v.armed


def test_int_params_are_decoded_bytewise_and_set_round_trips(fake):
    v, fc = fake
    assert v.get_param("SYS_LOOP_HZ") == 500
    assert isinstance(v.get_param("SYS_LOOP_HZ"), int)
    assert v.set_param("SYS_LOOP_HZ", 1000) == 1000
    assert fc.values["SYS_LOOP_HZ"] == 1000
    assert v.set_param("ALT_P", 2.5) == pytest.approx(2.5)
    assert v.get_param("ALT_P") == pytest.approx(2.5)


def test_rejected_param_set_raises_with_the_vehicles_reason(fake):
    v, fc = fake
    with pytest.raises(ParamRejected, match=r"outside \[0, 4.4\]") as ei:
        v.set_param("BAT_ARM_V", 9.0)
    assert ei.value.current == pytest.approx(3.6)
    with pytest.raises(ParamNotFound, match="NOPE"):
        v.get_param("NOPE", retries=1)


def test_param_download_asks_again_for_missing_indices():
    v = Vehicle.connect("udpin:127.0.0.1:0", wait=False, ack_timeout=0.3)
    fc = FakeFC(v.local_port, drop_list_every=3)
    fc.start()
    try:
        v.wait_heartbeat(5.0)
        ps = v.params(quiet=0.3)
        assert list(ps) == fc.order
        assert ps["SYS_LOOP_HZ"] == 500 and ps["DUMMY_19"] == 19.0
    finally:
        fc.stop.set()
        fc.join(2.0)
        v.close()


def test_denied_arm_carries_the_statustext(fake):
    v, fc = fake
    v.set_param("BAT_ARM_V", 4.3)
    with pytest.raises(CommandDenied, match="below arming 12.9 V") as ei:
        v.arm()
    assert ei.value.result == mav.MAV_RESULT_DENIED
    v.arm(force=True)
    assert fc.armed


def test_long_statustext_chunks_are_joined(fake):
    v, fc = fake
    long = "Preflight Fail: battery 12.31 V below arming voltage 12.90 V (BAT_ARM_V)"
    fc.send(mav.MAVLink_statustext_message(2, long[:50].encode(), 7, 0))
    fc.send(mav.MAVLink_statustext_message(2, long[50:].encode(), 7, 1))
    v.pump(1.0, until=lambda m: m.get_type() == "STATUSTEXT" and m.chunk_seq == 1)
    assert v.texts()[-1] == long


def test_unsupported_command(fake):
    v, fc = fake
    with pytest.raises(CommandUnsupported):
        v.command_long(mav.MAV_CMD_DO_FLIGHTTERMINATION, 1)


def test_clock_run_until_and_wait_until_in_sim_time(fake):
    v, fc = fake
    v.hold()
    assert v.clock_held and v.sim_time_s == 0.0
    v.run_until(1.0)
    assert v.sim_time_s == pytest.approx(1.0)
    assert fc.t_ms == 1000
    v.run_for(0.5)
    assert fc.t_ms == 1500 and v.clock_time_s == pytest.approx(1.5)
    v.arm()
    v.takeoff(3.0)
    v.wait_altitude(3.0, 0.05, sim_timeout_s=5.0)
    # returns at the end of the 0.1 s chunk in which the condition first held
    assert 2.5 <= v.sim_time_s <= 2.7
    assert fc.t_ms % 100 == 0
    with pytest.raises(TimeoutError, match="not true after 0.5 s simulated; last state: t="):
        v.wait_until(lambda s: s.altitude > 10, sim_timeout_s=0.5)
    assert fc.t_ms == round(v.clock_time_s * 1000)


def test_offboard_needs_and_gets_the_setpoint_first(fake):
    v, fc = fake
    v.hold()
    with pytest.raises(CommandDenied, match="no offboard setpoint"):
        v.set_mode("OFFBOARD")
    v.send_rates_dps(0, 0, 10)
    v.set_mode(Mode.OFFBOARD)
    n = fc.offboard_sp
    v.run_for(2.0)  # four 0.5 s chunks, the setpoint re-sent before each
    assert fc.offboard_sp >= n + 4
    v.land()
    assert not v.setpoint_active


def test_param_encoding_helpers():
    assert decode_param(encode_param(1000, mav.MAV_PARAM_TYPE_INT32), mav.MAV_PARAM_TYPE_INT32) == 1000
    assert decode_param(encode_param(-3, mav.MAV_PARAM_TYPE_INT32), mav.MAV_PARAM_TYPE_INT32) == -3
    assert encode_param(2.5, mav.MAV_PARAM_TYPE_REAL32) == 2.5


def test_setpoints_of_two_kinds_are_resent_in_one_datagram():
    """The keep-alive resends the active setpoints while the clock runs, at times the wall clock
    chooses: an attitude with thrust and then an altitude target (which takes the thrust back)
    must reach the FC together, or for the ticks between two datagrams it flies on the thrust."""
    import socket

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.5)
    v = Vehicle.connect(f"udpout:127.0.0.1:{rx.getsockname()[1]}", wait=False, keepalive=False)
    try:
        v.target_system, v.target_component = 1, 1
        v.send_attitude_deg(0.0, 5.0, 0.0, thrust=0.23)
        v.send_position_target(z=-6.0)
        parser = mav.MAVLink(None)

        def datagrams() -> list[list]:
            out = []
            rx.settimeout(0.2)
            try:
                while True:
                    ms = [m for m in parser.parse_buffer(rx.recv(65535)) or [] if m.get_type() != "HEARTBEAT"]
                    if ms:
                        out.append(ms)
            except socket.timeout:
                return out

        assert [[m.get_type() for m in g] for g in datagrams()] == [["SET_ATTITUDE_TARGET"],
                                                                   ["SET_POSITION_TARGET_LOCAL_NED"]]
        v.resend_setpoints()
        (one,) = datagrams()
        assert [m.get_type() for m in one] == ["SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED"]
        assert one[0].thrust == pytest.approx(0.23) and one[1].z == -6.0
        assert (one[1].get_seq() - one[0].get_seq()) % 256 == 1  # numbered as mav.send numbers them
    finally:
        v.close()
        rx.close()


def test_go_silent_sends_a_last_gcs_heartbeat_and_then_none():
    """A flight out faster than the keep-alive's 1 Hz may leave the vehicle no GCS HEARTBEAT to
    have heard, and a vehicle that never heard a ground station has no link to lose (as PX4):
    going silent says the ground station was there, now, and the keep-alive then sends none."""
    import socket

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.2)
    v = Vehicle.connect(f"udpout:127.0.0.1:{rx.getsockname()[1]}", wait=False, keepalive=False)
    parser = mav.MAVLink(None)

    def heartbeats() -> list:
        out = []
        try:
            while True:
                out += [m for m in parser.parse_buffer(rx.recv(65535)) or [] if m.get_type() == "HEARTBEAT"]
        except socket.timeout:
            return out
    try:
        v.keepalive_step(0.0)
        assert [m.type for m in heartbeats()] == [mav.MAV_TYPE_GCS]
        since = v.go_silent()  # well before the next keep-alive heartbeat is due
        assert [m.type for m in heartbeats()] == [mav.MAV_TYPE_GCS]
        assert 0.0 <= since() < 0.5
        v.keepalive_step(time.monotonic() + 5.0)
        assert heartbeats() == []
        v.resume_heartbeats()
        v.keepalive_step(time.monotonic() + 5.0)
        assert [m.type for m in heartbeats()] == [mav.MAV_TYPE_GCS]
    finally:
        v.close()
        rx.close()
