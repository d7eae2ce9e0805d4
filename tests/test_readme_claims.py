"""README claims that no other test checked, one test function each.

Firmware and plant behaviour is flown in process (:class:`gcs_tools.inproc.InProcessSim`, the
same message objects as over UDP); processes are started only for what is about processes,
addresses and ports.  Every process is started on loopback (127.0.0.0/8) by the test itself and
stopped even when the test fails.  Conditions are on simulated time; wall-clock limits are hang
guards only.
"""
from __future__ import annotations

import contextlib
import math
import os
import re
import select
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

os.environ["MAVLINK20"] = "1"
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from fc_firmware.battery_monitor import BatteryLevel  # noqa: E402
from fc_firmware.modes import Mode  # noqa: E402
from gcs_tools.client import SitlProcess, free_udp_ports  # noqa: E402
from gcs_tools.inproc import InProcessSim  # noqa: E402
from plant.faults import parse_fault  # noqa: E402
from plant.shell.main import parse_wind  # noqa: E402  (the plant's --wind/--turbulence/--gust parser)

ROOT = Path(__file__).resolve().parents[1]
SIM_CLOCK = 31010
HANG_S = 60.0  # wall-clock hang guard for anything involving processes


# ====================================================================== helpers: in process
def _hover(alt_m: float, seed: int = 1, **kw) -> InProcessSim:
    s = InProcessSim(seed=seed, loop_hz=500, **kw)
    s.takeoff(alt_m)
    assert s.run_until(lambda s: s.fw.mode == Mode.AUTO_LOITER, 30.0), "takeoff never completed"
    return s


def _fault_now(s: InProcessSim, spec: str) -> None:
    f = parse_fault(spec)
    s.plant.schedule_fault(type(f)(s.t + f.t_s, f.kind, f.motor, f.value))


def _thrust_dir_world(state) -> tuple[float, float, float]:
    """The thrust direction (body −z) in world NED, from the true attitude quaternion."""
    w, x, y, z = (float(v) for v in state[6:10])
    bz = (2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y))
    return -bz[0], -bz[1], -bz[2]


# ====================================================================== helpers: processes
def _env() -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT), MAVLINK20="1", PYTHONUNBUFFERED="1")


def _udp_sockets(pid: int) -> set[tuple[str, int]]:
    """(address, port) of every UDP socket process ``pid`` holds (IPv6 ones as '[v6]hex')."""
    inodes = set()
    fd_dir = f"/proc/{pid}/fd"
    for fd in os.listdir(fd_dir):
        try:
            target = os.readlink(os.path.join(fd_dir, fd))
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(int(target[8:-1]))
    out = set()
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            parts = line.split()
            if int(parts[9]) not in inodes:
                continue
            ip_hex, port_hex = parts[1].split(":")
            if table.endswith("udp"):
                ip = socket.inet_ntoa(struct.pack("<I", int(ip_hex, 16)))
            else:
                ip = "[v6]" + ip_hex
            out.add((ip, int(port_hex, 16)))
    return out


def _child_pids(sp: SitlProcess) -> dict[str, int]:
    """The plant's and the FC's pids, from the line ``up`` prints once it has started both."""
    deadline = time.monotonic() + HANG_S
    while True:
        m = re.search(r"plant pid (\d+), fc pid (\d+)", sp.log_tail(200))
        if m:
            return {"plant": int(m.group(1)), "fc": int(m.group(2))}
        assert sp.alive, f"quad-sitl up exited with {sp.proc.returncode}:\n{sp.log_tail()}"
        assert time.monotonic() < deadline, f"up never reported its children:\n{sp.log_tail()}"
        time.sleep(0.05)


def _wait_sockets(sp: SitlProcess, pid: int, expected: set[tuple[str, int]]) -> set[tuple[str, int]]:
    """All UDP sockets of ``pid`` once it has bound the ports of ``expected`` (on whatever
    address: the caller checks the addresses), after asserting those are ``expected``."""
    deadline = time.monotonic() + HANG_S
    ports = {p for _, p in expected}
    while True:
        have = _udp_sockets(pid)
        if ports <= {p for _, p in have}:
            assert expected <= have, f"pid {pid} has UDP sockets {sorted(have)}, expected {sorted(expected)} among them"
            return have
        assert sp.alive, f"quad-sitl up exited with {sp.proc.returncode}:\n{sp.log_tail()}"
        assert time.monotonic() < deadline, f"pid {pid} has UDP sockets {sorted(have)}, expected {sorted(expected)} " \
                                            f"among them\n{sp.log_tail()}"
        time.sleep(0.05)


@contextlib.contextmanager
def _up(tmp_path: Path, *args: str):
    """``quad-sitl up --speed max --hold`` as its own session; stopped (process group and all)
    on the way out, whatever happened."""
    log = tmp_path / "up.log"
    cmd = [sys.executable, "-m", "gcs_tools.cli", "up", "--speed", "max", "--hold", "--wipe",
           "--state-dir", str(tmp_path / "state"), *args]
    with open(log, "wb") as f:
        f.write(("$ " + " ".join(cmd) + "\n").encode())
        f.flush()
        proc = subprocess.Popen(cmd, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=f, stderr=subprocess.STDOUT,
                                env=_env(), start_new_session=True)
    sp = SitlProcess(proc, cmd, str(log), {})
    try:
        yield sp
    finally:
        sp.stop()


class RawGcs:
    """A UDP socket on 127.0.0.1 that parses whatever MAVLink reaches it, with the sender's address."""

    def __init__(self, port: int = 0) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(("127.0.0.1", port))
        except OSError as e:
            self.sock.close()
            pytest.fail(f"cannot bind UDP 127.0.0.1:{port} for the test's listener ({e.strerror}): "
                        f"something else holds it; this test needs that fixed port")
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, 255, 190)
        self.got: list = []  # (message, (host, port))

    def close(self) -> None:
        self.sock.close()

    def pump(self, timeout: float) -> None:
        r, _, _ = select.select([self.sock], [], [], timeout)
        while r:
            data, addr = self.sock.recvfrom(65536)
            for m in self.mav.parse_buffer(data) or ():
                self.got.append((m, addr))
            r, _, _ = select.select([self.sock], [], [], 0)

    def send(self, addr: tuple[str, int], msg) -> None:
        self.sock.sendto(msg.pack(self.mav), addr)

    def wait(self, pred, sp: SitlProcess, what: str, since: int = 0):
        deadline = time.monotonic() + HANG_S
        i = since
        while True:
            while i < len(self.got):
                m, addr = self.got[i]
                i += 1
                if pred(m, addr):
                    return m, addr
            assert sp.alive, f"quad-sitl up exited with {sp.proc.returncode}:\n{sp.log_tail()}"
            assert time.monotonic() < deadline, f"no {what} within {HANG_S:g} s\n{sp.log_tail()}"
            self.pump(0.05)

    def run_until(self, fc: tuple[str, int], sysid: int, t_s: float, sp: SitlProcess):
        """SIM_CLOCK 'run until t_s'; returns its final ACK (ACCEPTED, result_param2 = sim ms)."""
        since = len(self.got)
        self.send(fc, self.mav.command_long_encode(sysid, 1, SIM_CLOCK, 0, 1, t_s, 0, 0, 0, 0, 0))
        ack, _ = self.wait(lambda m, a: m.get_type() == "COMMAND_ACK" and m.command == SIM_CLOCK
                           and m.result == mavlink.MAV_RESULT_ACCEPTED and m.progress == 100, sp,
                           f"SIM_CLOCK ACCEPTED (run until {t_s:g} s)", since)
        return ack


# ====================================================================== 1. addresses
def test_everything_binds_127_0_0_1_by_default(vehicle):
    """README, Security: 'Everything binds 127.0.0.1.'  Every UDP socket of the plant and of the
    FC — the simulator link, the GCS and API links and the FC's own end of the simulator link —
    is bound on 127.0.0.1 (none on the wildcard 0.0.0.0 or on IPv6)."""
    sp = vehicle.process
    pids = _child_pids(sp)
    plant = _wait_sockets(sp, pids["plant"], {("127.0.0.1", sp.ports["sim"])})
    fc = _wait_sockets(sp, pids["fc"], {("127.0.0.1", sp.ports["fc_gcs"]), ("127.0.0.1", sp.ports["fc_api"])})
    assert plant and all(ip == "127.0.0.1" for ip, _ in plant), f"plant sockets {sorted(plant)}"
    assert len(fc) >= 3 and all(ip == "127.0.0.1" for ip, _ in fc), f"FC sockets {sorted(fc)}"


def test_bind_option_moves_every_socket_and_the_vehicle_still_runs(tmp_path):
    """README, Security: '--bind ADDR' changes the address.  With ``up --bind 127.0.0.2`` (still
    loopback) every UDP socket of the plant and of the FC is on 127.0.0.2, nothing on 127.0.0.1,
    and the two sides still find each other: the simulated clock runs when asked (SIM_CLOCK sent
    to the FC's GCS port on 127.0.0.2 is acked ACCEPTED at the requested simulated time)."""
    addr = "127.0.0.2"
    sim, fc_gcs, fc_api = free_udp_ports(3, addr)
    gcs, api = RawGcs(), RawGcs()
    try:
        with _up(tmp_path, "--bind", addr, "--sim-port", str(sim), "--gcs-port", str(fc_gcs),
                 "--api-port", str(fc_api), "--gcs", f"127.0.0.1:{gcs.port}", "--api", f"127.0.0.1:{api.port}") as sp:
            pids = _child_pids(sp)
            plant = _wait_sockets(sp, pids["plant"], {(addr, sim)})
            fc = _wait_sockets(sp, pids["fc"], {(addr, fc_gcs), (addr, fc_api)})
            assert all(ip == addr for ip, _ in plant), f"plant sockets {sorted(plant)}"
            assert all(ip == addr for ip, _ in fc), f"FC sockets {sorted(fc)}"
            _, src = gcs.wait(lambda m, a: m.get_type() == "HEARTBEAT", sp, "HEARTBEAT on the GCS link")
            assert src == (addr, fc_gcs)
            ack = gcs.run_until((addr, fc_gcs), 1, 2.0, sp)
            assert ack.result_param2 == 2000, f"simulated time {ack.result_param2} ms"
            _, src = api.wait(lambda m, a: m.get_type() == "HEARTBEAT", sp, "HEARTBEAT on the API link")
            assert src == (addr, fc_api)
    finally:
        gcs.close()
        api.close()


# ====================================================================== 2. IMU stale on the ground
@pytest.mark.parametrize("how", ["frames stop", "frames without IMU fields"])
def test_imu_stale_on_the_ground_disarms(how):
    """README failsafes: 'IMU data stale (no frames, ...) → on the ground disarm'.  Armed on the
    ground, the vehicle stays armed while frames come; once they stop (or carry no IMU data) it
    disarms within FS_SENS_TO (+ 50 ms), says why, and no blind descent starts."""
    s = InProcessSim(seed=1, loop_hz=500)
    fw = s.fw
    assert s.wait_ready(10.0)
    assert fw.arm()[0] and fw.armed
    s.run_for(0.5)
    assert fw.armed and fw.land.status.landed and not fw.sensor_stale  # control: fresh IMU, still armed
    if how == "frames stop":
        s.sensor_enabled = False  # the firmware ticks without a frame (tick_stale), as the shell does
    else:
        real = s.plant.hil_sensor_fields

        def no_imu():  # HIL_SENSOR without acc/gyro (fields_updated is the 15th field)
            f = real()
            return f[:14] + (int(f[14]) & ~0x3F,) + f[15:]
        s.plant.hil_sensor_fields = no_imu
    t_stop = s.t
    assert s.run_until(lambda s: not fw.armed, 2.0), "still armed 2 s after the IMU data stopped"
    to = fw.params["FS_SENS_TO"]
    assert to <= s.t - t_stop <= to + 0.05, f"disarmed {s.t - t_stop:.3f} s after the IMU data stopped"
    assert fw.sensor_stale and not fw.blind_descent
    assert all(m == 0.0 for m in fw.motor)
    assert any("Disarmed: IMU lost on the ground" in t for t in s.texts()), s.texts()[-5:]
    assert not any("blind descent" in t for t in s.texts())
    assert s.plant.on_ground and not s.plant.crashed


# ====================================================================== 3. baro frozen in flight
def test_baro_frozen_in_flight_uses_gps_altitude_and_lands():
    """README failsafes: 'Baro output frozen in flight → baro ignored, GPS altitude in its place,
    AUTO.LAND'.  (a) The baro output stays at its 20 m value while the vehicle descends in
    AUTO.LAND, and the altitude estimate keeps tracking the true altitude (within 1.5 m, 5 σ of
    the GPS position noise) all the way down; it lands and disarms without a crash.  (b) Shifting
    the GPS altitude by +6 m after the fault shifts the estimate by that much: the estimate follows
    GPS, not the frozen baro and not the accelerometer alone."""
    s = _hover(20.0)
    fw = s.fw
    baro0 = s.plant.baro_alt_m
    _fault_now(s, "baro_frozen@0")
    t_f = s.t
    assert s.run_until(lambda s: fw.mode == Mode.AUTO_LAND, fw.params["FS_BARO_STUCK_T"] + 0.1)
    assert fw.baro_failed and s.t - t_f >= fw.params["FS_BARO_STUCK_T"]
    assert any("Baro output frozen" in t for t in s.texts())
    rec = []
    assert s.run_until(lambda s: (rec.append((s.altitude_m, fw.est.status.alt, s.plant.baro_alt_m, fw.mode,
                                              fw.armed)), not fw.armed)[1], 90.0), "not disarmed 90 s after the baro froze"
    truth, est, baro = (np.array([r[i] for r in rec]) for i in range(3))
    modes = [r[3] for r in rec if r[4]]
    assert np.all(baro == baro0), "the fault did not freeze the baro output"
    assert truth.max() > 18.0 and truth.min() < 0.05, "the vehicle did not descend from 20 m to the ground"
    air = truth > 0.5
    err = np.abs(est[air] - truth[air])
    assert err.max() < 1.5, f"estimate off the true altitude by up to {err.max():.2f} m while descending"
    assert all(m == Mode.AUTO_LAND for m in modes), "left AUTO.LAND before disarming"
    assert s.plant.on_ground and not s.plant.crashed and s.finite()

    # (b) the GPS altitude is what the estimate follows
    s = _hover(20.0)
    fw = s.fw
    _fault_now(s, "baro_frozen@0")
    offset_m = 6.0
    real = fw.handle_sim_message

    def gps_higher(m):
        if m.get_type() == "HIL_GPS" and fw.baro_failed:
            m.alt += int(offset_m * 1000)  # mm
        real(m)
    fw.handle_sim_message = gps_higher
    t_f = s.t
    rec = []
    s.run_for(7.0, lambda s: rec.append((s.t - t_f, s.altitude_m, fw.est.status.alt)))
    late = [(est - tru) for t, tru, est in rec if t >= 3.0]
    assert min(tru for t, tru, est in rec) > 3.0, "too low to judge: the vehicle reached the ground"
    mean = sum(late) / len(late)
    assert abs(mean - offset_m) < 1.5, f"estimate − truth {mean:.2f} m, GPS − truth {offset_m} m"


# ====================================================================== 4. battery EMERGENCY
def test_battery_emergency_lands_and_refuses_every_other_mode():
    """README failsafes: 'EMERGENCY → AUTO.LAND and no other mode'.  The firmware's pack capacity
    (BAT_CAPACITY) is set to 150 mAh so the hover drains it.  CRITICAL lands, and there the pilot may
    still switch away (AUTO.LOITER accepted: the control).  At EMERGENCY the mode goes to AUTO.LAND
    from AUTO.LOITER, and every other mode request, a takeoff command included, is refused with the
    battery reason while the mode stays AUTO.LAND; it lands and disarms without a crash."""
    s = _hover(20.0, params={"BAT_CAPACITY": 150.0, "COM_LOW_BAT_ACT": 2})  # CRITICAL → AUTO.LAND
    fw = s.fw
    lvl = lambda: fw.batt.status.level  # noqa: E731
    assert s.run_until(lambda s: lvl() >= BatteryLevel.CRITICAL, 120.0)
    assert lvl() == BatteryLevel.CRITICAL
    assert s.run_until(lambda s: fw.mode == Mode.AUTO_LAND, 0.5)
    ok, why = fw.set_mode(Mode.AUTO_LOITER)
    assert ok, f"CRITICAL should still let the pilot switch away: {why}"
    assert s.run_until(lambda s: lvl() == BatteryLevel.EMERGENCY, 60.0)
    assert fw.armed and not fw.land.status.landed, "landed before EMERGENCY: nothing to check"
    assert s.run_until(lambda s: fw.mode == Mode.AUTO_LAND, 0.1), f"mode {fw.mode_name} at EMERGENCY"
    assert any("Emergency battery" in t for t in s.texts())
    # give OFFBOARD and the stick modes what they would otherwise need
    assert fw.set_position_target(0b111111111011, 0, 0, -20.0, 0, 0, 0)
    assert fw.manual_control(0, 0, 500, 0)
    others = [m for m in Mode if m != Mode.AUTO_LAND]
    assert len(others) == 11  # AUTO.RTL, AUTO.MISSION, POSCTL and POSCTL.ORBIT included

    def refused_all():
        for m in others:
            ok, why = fw.set_mode(m)
            assert not ok and "battery emergency" in why, f"{m.name}: accepted={ok} ({why})"
            assert fw.mode == Mode.AUTO_LAND
        ok, why = fw.takeoff(20.0)
        assert not ok and "battery" in why, f"takeoff: accepted={ok} ({why})"
        assert fw.mode == Mode.AUTO_LAND
    refused_all()
    s.run_for(3.0)
    assert fw.armed and fw.mode == Mode.AUTO_LAND
    refused_all()  # still, later in the descent
    assert s.run_until(lambda s: not fw.armed, 90.0), "did not land and disarm"
    assert s.plant.on_ground and not s.plant.crashed


# ====================================================================== 5. bad --airframe file
BAD_AIRFRAMES = {
    "unknown key": ("[body]\nmass_kg = 0.8\nmass_kgx = 1.0\n", "mass_kgx"),
    "wrong type": ("[battery]\ncapacity_ah = \"big\"\n", "capacity_ah"),
    "missing file": (None, "cannot read"),
    "not UTF-8": (b"\xff\xfe[body]\nmass_kg = 1.0\n", None),
    "zero mass": ("[body]\nmass_kg = 0\n", "mass_kg"),
    "negative resistance": ("[battery]\nr_series_ohm = -0.1\n", "r_series_ohm"),
}


@pytest.mark.parametrize("case,command", [(case, command) for case in BAD_AIRFRAMES for command in ("up", "plant")])
def test_bad_airframe_file_stops_up_and_plant_naming_file_and_key(tmp_path, command, case):
    """README, Bad input: 'A bad ... --airframe file stops the process with an error naming the
    file and the ... key'.  ``up`` refuses it itself before starting any child (exit 2, its own
    'quad-sitl up:' message, no 'plant pid'), and ``plant`` exits 2 with the same naming."""
    text, key = BAD_AIRFRAMES[case]
    path = tmp_path / "bad-airframe.toml"
    if isinstance(text, bytes):
        path.write_bytes(text)
    elif text is not None:
        path.write_text(text)
    sim, fc_gcs, fc_api, gcs, api = free_udp_ports(5)
    cmd = [sys.executable, "-m", "gcs_tools.cli", command, "--airframe", str(path), "--speed", "max",
           "--sim-port", str(sim)]
    if command == "up":
        cmd += ["--gcs-port", str(fc_gcs), "--api-port", str(fc_api),
                "--gcs", f"127.0.0.1:{gcs}", "--api", f"127.0.0.1:{api}",
                "--state-dir", str(tmp_path / "state")]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=HANG_S, env=_env(),
                       stdin=subprocess.DEVNULL)
    assert r.returncode == 2, f"exit {r.returncode}\n{r.stderr}"
    assert f"quad-sitl {command}: {path}" in r.stderr, r.stderr
    if key is not None:
        assert key in r.stderr, r.stderr
    assert "Traceback" not in r.stderr, r.stderr
    if command == "up":
        assert "plant pid" not in r.stderr, f"up started its children before refusing the file:\n{r.stderr}"


# ====================================================================== 6. wind, turbulence, gusts
def test_constant_wind_tilts_into_the_wind_while_position_is_held():
    """README: '--wind VN,VE,VD' (NED, the direction the air moves: plant.aero drags against
    v − v_wind).  A 5 m/s wind towards the north-west (3, −4, 0) in AUTO.LOITER: the vehicle holds
    its position (within 1.5 m of where it took off, mean drift < 0.1 m/s) and its thrust leans into
    the wind, towards the south-east, by atan(½ρv²AC_d / mg) = 2.37° (±15 %, direction ±15°)."""
    wind = parse_wind("3,-4,0", 0.0, None, 1)
    s = _hover(20.0, wind=wind)
    rec = []
    s.run_for(20.0, lambda s: rec.append((s.t, *(float(v) for v in s.plant.state[0:6]),
                                          *_thrust_dir_world(s.plant.state))))
    a = np.array(rec)
    late = a[a[:, 0] >= a[-1, 0] - 10.0]
    assert np.hypot(a[:, 1], a[:, 2]).max() < 1.5, "position not held against the wind"
    drift = np.hypot(late[:, 4].mean(), late[:, 5].mean())
    assert drift < 0.1, f"drifting with the wind at {drift:.2f} m/s"
    tn, te, td = late[:, 7].mean(), late[:, 8].mean(), late[:, 9].mean()
    tilt = math.degrees(math.atan2(math.hypot(tn, te), -td))
    af = s.plant.af
    drag = 0.5 * af.aero.rho * 25.0 * af.aero.area_m2 * af.aero.cd
    expected = math.degrees(math.atan(drag / (af.body.mass_kg * af.body.g_mps2)))
    assert tilt == pytest.approx(expected, rel=0.15), f"tilt {tilt:.2f}°, drag balance {expected:.2f}°"
    heading = math.degrees(math.atan2(te, tn))
    upwind = math.degrees(math.atan2(4.0, -3.0))  # into the wind: opposite the air's motion
    assert abs((heading - upwind + 180.0) % 360.0 - 180.0) < 15.0, f"leans towards {heading:.0f}°, upwind {upwind:.0f}°"


def _turbulent_flight(turb_seed: int | None, secs: float = 12.0) -> np.ndarray:
    wind = parse_wind(None, 2.0, None, turb_seed) if turb_seed is not None else None
    s = InProcessSim(seed=1, loop_hz=500, wind=wind)  # the same sensor noise in every flight
    s.takeoff(10.0)
    rec = []
    s.run_for(secs, lambda s: rec.append(s.plant.state.copy()))
    return np.array(rec)


def test_turbulence_is_seeded_and_has_its_sigma():
    """README: '--turbulence SIGMA' (seeded).  The same seed gives the same flight bit for bit; a
    different turbulence seed (same sensor noise) a different one; turbulence moves the vehicle
    (differs from calm air); and the wind it makes has SIGMA as its standard deviation per axis
    (±10 %, 2000 s of samples)."""
    a, b, c, calm = (_turbulent_flight(k) for k in (5, 5, 6, None))
    assert np.array_equal(a, b), "the same seed gave different flights"
    assert np.abs(a[:, 0:3] - c[:, 0:3]).max() > 0.05, "another seed gave the same flight"
    assert np.abs(a[:, 0:3] - calm[:, 0:3]).max() > 0.05, "turbulence did not move the vehicle"
    w = parse_wind(None, 2.0, None, 5)
    dt = 0.05
    v = np.array([w.velocity(i * dt, dt) for i in range(40_000)])[400:]  # past the 0-start transient
    assert v.std(axis=0) == pytest.approx([2.0, 2.0, 2.0], rel=0.10)


def test_turbulence_correlation_time_in_the_plant_is_2_s():
    """`--turbulence SIGMA ... (correlation 2 s)`: with the noise made negligible, a turbulence state
    of 1 m/s decays to e^-1 after 2 s of the plant's simulated time at the default 500 Hz frames."""
    from plant.sim import Plant
    w = parse_wind(None, 1e-12, None, 1)
    w._state = [1.0, 1.0, 1.0]
    p = Plant(noise=False, wind=w)
    for _ in range(1000):
        p.advance(0.002)  # 2 s of 500 Hz frames, as the lockstep and InProcessSim step it
    assert w._state[0] == pytest.approx(math.exp(-1.0), rel=0.05)


def test_gust_deviates_the_flight_during_its_window_and_not_before():
    """README: '--gust T,DUR,VN,VE,VD' (1 − cos) and the gust scenario's figures: an 8 m/s gust
    towards the east at 40 s for 3 s, hovering at 20 m in AUTO.LOITER.  Until T the flight is bit
    for bit the calm one; the first difference comes within a frame after T; in the gust the
    vehicle rolls to about −7° (README; ±1.5°) against it and the altitude stays within 0.06 m of
    20 m (README 0.03 m in its two-process run).  The gust profile itself is 1 − cos: 0 at T,
    the peak at T + DUR/2, 0 from T + DUR."""
    gust = ("40,3,0,8,0",)
    w = parse_wind(None, 0.0, list(gust), 1)
    assert w.velocity(39.999, 0.001) == (0.0, 0.0, 0.0)
    assert w.velocity(40.0, 0.001) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    assert w.velocity(41.5, 0.001) == pytest.approx((0.0, 8.0, 0.0))
    assert w.velocity(40.75, 0.001) == pytest.approx((0.0, 4.0, 0.0))
    assert w.velocity(43.0, 0.001) == (0.0, 0.0, 0.0)

    def fly(wind):
        s = InProcessSim(seed=1, loop_hz=500, wind=wind)
        s.run_for(10.0)  # as the scenario: 10 s on the ground before arming
        s.takeoff(20.0)
        assert s.run_until(lambda s: s.fw.mode == Mode.AUTO_LOITER, 30.0)
        rec = []
        s.run_until(lambda s: (rec.append((s.t, *s.plant.state[0:3], *s.plant.euler)), s.t >= 50.0)[1], 60.0)
        return np.array(rec)
    calm = fly(None)
    g = fly(parse_wind(None, 0.0, list(gust), 1))
    n = min(len(calm), len(g))
    assert n > 100 and np.allclose(calm[:n, 0], g[:n, 0])
    differs = np.any(calm[:n, 1:] != g[:n, 1:], axis=1)
    assert differs.any(), "the gust changed nothing"
    t_first = calm[np.argmax(differs), 0]
    assert 40.0 < t_first <= 40.0 + 0.0041, f"first difference at t = {t_first:.4f} s"
    win = (g[:, 0] >= 40.0) & (g[:, 0] <= 44.0)
    roll = np.degrees(g[win, 4])
    assert roll.min() == pytest.approx(-7.0, abs=1.5), f"roll in the gust down to {roll.min():.2f}°"
    assert np.abs(np.degrees(calm[win, 4])).max() < 3.0  # the calm flight does not roll that far
    alt_err = np.abs(-g[(g[:, 0] >= 40.0) & (g[:, 0] <= 50.0), 3] - 20.0).max()
    assert alt_err < 0.06, f"altitude off 20 m by {alt_err:.3f} m in the gust"


# ====================================================================== 7. --instance I
def test_instance_sets_ports_and_system_id(tmp_path):
    """README, Processes: '--instance I': the plant binds 127.0.0.1:4560+I, the FC binds
    18570+I (GCS) and 14580+I (API) and sends API telemetry to 127.0.0.1:14540+I; system id 1+I.
    Instance 37 (ports 4597, 18607, 14617, API to 14577; system id 38), no port options given
    (only --gcs, so that nothing goes to a ground station on 14550)."""
    inst = 37
    sim, fc_gcs, fc_api, api_dst, sysid = 4560 + inst, 18570 + inst, 14580 + inst, 14540 + inst, 1 + inst
    for p in (sim, fc_gcs, fc_api):
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            probe.bind(("127.0.0.1", p))
        except OSError as e:
            pytest.fail(f"UDP 127.0.0.1:{p} (instance {inst}) is taken ({e.strerror}): another vehicle with "
                        f"--instance {inst} is running?")
        finally:
            probe.close()
    api = RawGcs(api_dst)  # fails clearly if taken
    gcs = RawGcs()
    try:
        with _up(tmp_path, "--instance", str(inst), "--gcs", f"127.0.0.1:{gcs.port}") as sp:
            pids = _child_pids(sp)
            plant = _wait_sockets(sp, pids["plant"], {("127.0.0.1", sim)})
            fc = _wait_sockets(sp, pids["fc"], {("127.0.0.1", fc_gcs), ("127.0.0.1", fc_api)})
            assert ("127.0.0.1", sim) in plant and ("127.0.0.1", fc_gcs) in fc and ("127.0.0.1", fc_api) in fc
            hb, _ = gcs.wait(lambda m, a: m.get_type() == "HEARTBEAT", sp, "HEARTBEAT on the GCS link")
            assert hb.get_srcSystem() == sysid, f"system id {hb.get_srcSystem()}, expected {sysid}"
            ack = gcs.run_until(("127.0.0.1", fc_gcs), sysid, 3.0, sp)
            assert ack.get_srcSystem() == sysid and ack.result_param2 == 3000
            gcs.pump(0.2)
            api.pump(0.2)
            for name, link, src in (("GCS", gcs, fc_gcs), ("API", api, fc_api)):
                hbs = [(m, a) for m, a in link.got if m.get_type() == "HEARTBEAT"]
                assert len(hbs) >= 2, f"{name}: {len(hbs)} heartbeats in 3 simulated s"
                assert {m.get_srcSystem() for m, _ in hbs} == {sysid}, f"{name}: system ids"
                assert {m.get_srcComponent() for m, _ in hbs} == {1}
                assert {a for _, a in hbs} == {("127.0.0.1", src)}, f"{name}: sent from {({a for _, a in hbs})}"
    finally:
        gcs.close()
        api.close()


def test_the_suite_starts_with_the_project_byte_compiled_and_its_kernels_cached():
    """The README's set-up: before the tests, tests/conftest.py byte-compiles every module of the
    four packages (also those no test has imported yet), has the FC's and the plant's kernels in
    numba's on-disk cache, and starts the two fork servers the vehicles are forked from."""
    import importlib.util
    import os

    from gcs_tools import forkserver
    assert forkserver.serving(os.environ.get(forkserver.ENV)), os.environ.get(forkserver.ENV)
    for pkg in ("simlink", "fc_firmware", "plant", "gcs_tools"):
        for py in (ROOT / pkg).rglob("*.py"):
            assert Path(importlib.util.cache_from_source(str(py))).exists(), py
    for pkg in ("fc_firmware", "plant"):
        assert list((ROOT / pkg).rglob("__pycache__/*.nbi")), pkg
