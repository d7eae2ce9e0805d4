"""Kill a side in flight: the other notices, says so and does its documented failsafe;
``quad-sitl up`` exits non-zero naming the dead side; a restarted FC resumes the lockstep."""
import os
import re
import signal
import subprocess
import sys
import time

from pymavlink.dialects.v20 import common as mavlink

from gcs_tools.client import Vehicle, free_udp_ports, launch
from gcs_tools.launcher import stop_processes


def _pids(v):
    m = re.search(r"plant pid (\d+), fc pid (\d+)", open(v.process.log_path).read())
    assert m, v.process.log_tail()
    return int(m.group(1)), int(m.group(2))


def _fly(v, alt=15.0):
    v.run_until(10.0)
    v.arm_when_ready()
    v.takeoff(alt)
    v.wait_altitude(alt, 0.3, sim_timeout_s=30.0)
    v.run_free()


def _stop(*procs) -> None:
    """SIGTERM each process still running; SIGKILL it after 5 s."""
    stop_processes(procs, 5.0)


def _wait_text(v, since: int, pred, wall_s: float = 30.0) -> list[str]:
    """The texts since index ``since`` once one satisfies ``pred`` (``wall_s``: a hang guard)."""
    def hit(_m=None) -> bool:
        return any(pred(t) for t in v.texts(since))
    if not hit():
        v.pump(wall_s, until=hit)
    return [t for t in v.texts(since) if pred(t)]


# The lockstep plant-lost detector (fc_firmware.shell.loop.SIM_LOST_S): with the clock running, no
# sensor frame for this long (wall seconds: simulated time stands still without the plant) and
# the FC declares the sensor data stale.  Its STATUSTEXT reports the silence the FC measured when
# it fired, on the FC's own clock, so neither the delivery nor this process's scheduling is in
# it.  Allowed: one more detector period on top, for the FC loop's wake-ups (a 50 ms select) and
# a busy machine's scheduling.  A detector 3x slower (0.9 s) fails; one that never fires fails by
# the hang guard.
SIM_LOST_S = 0.3
STALE_RE = re.compile(r"Sensor data stale: no frame from the simulator for ([\d.]+) s")


def test_kill_the_plant_in_flight():
    from fc_firmware.shell import loop as shell
    assert shell.SIM_LOST_S == SIM_LOST_S  # the detector this test bounds (change both together)
    v = launch(seed=21, speed=4)
    try:
        _fly(v)
        plant_pid, _ = _pids(v)
        since = len(v.statustexts)
        os.kill(plant_pid, signal.SIGKILL)
        stale = _wait_text(v, since, STALE_RE.search)
        assert len(stale) == 1, (v.texts(since), v.process.log_tail())
        quiet = float(STALE_RE.search(stale[0]).group(1))  # ".1f" of a silence > SIM_LOST_S
        assert SIM_LOST_S - 0.05 <= quiet <= 2 * SIM_LOST_S, f"detected after {quiet} s without frames"
        # the failsafe is said right after the time-out
        assert _wait_text(v, since, lambda t: "blind descent" in t), v.texts(since)
        assert v.process.proc.wait(30) != 0
        log = v.process.log_tail()
        assert "the plant process" in log and "exited with signal SIGKILL" in log, log
    finally:
        v.shutdown()


def test_kill_the_fc_in_flight_the_vehicle_falls():
    v = launch(seed=22, speed=4)
    try:
        _fly(v, 8.0)
        _, fc_pid = _pids(v)
        os.kill(fc_pid, signal.SIGKILL)
        code = v.process.proc.wait(15)
        assert code != 0
        log = v.process.log_tail(80)
        assert "flight controller (fc) process" in log and "SIGKILL" in log, log
        assert "the flight controller is gone; motors spin down" in log, log
        assert re.search(r"vehicle on the ground at t = [\d.]+ s, touchdown [\d.]+ m/s: CRASH", log), log
    finally:
        v.shutdown()


def test_restarted_fc_resumes_the_lockstep(tmp_path):
    sim, gcs, fc_gcs, fc_api, api = free_udp_ports(5)
    env = {**os.environ, "MAVLINK20": "1"}
    base = [sys.executable, "-m", "gcs_tools.cli"]
    plant = subprocess.Popen(base + ["plant", "--sim-port", str(sim), "--speed", "5"], env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    fc_args = base + ["fc", "--sim-port", str(sim), "--gcs", f"127.0.0.1:{gcs}", "--gcs-port", str(fc_gcs),
                      "--api", f"127.0.0.1:{api}", "--api-port", str(fc_api), "--state-dir", str(tmp_path), "--wipe"]
    fc = subprocess.Popen(fc_args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                          start_new_session=True)
    v = Vehicle.connect(f"127.0.0.1:{gcs}", timeout=30.0)
    try:
        v.wait_until(lambda v: v.sim_time_s > 3.0, sim_timeout_s=30.0)
        fc.send_signal(signal.SIGKILL)
        fc.wait()
        # what the dead FC sent is all in the socket by now: take it, then note what comes after
        v.pump(0.0)
        t_before = v.sim_time_s
        after = []  # (message, simulated time) of what arrives from now on
        v.add_listener(lambda m: after.append((m, v.sim_time_s)) if m.get_type() in
                       ("HEARTBEAT", "ATTITUDE") else None)
        time.sleep(0.5)
        v.pump(0.0)
        assert not after, after  # nobody is sending
        fc = subprocess.Popen(fc_args[:-1], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              start_new_session=True)

        def heartbeats():  # the new FC's, once the clock moves on past where the old one died
            return [m for m, t in after if m.get_type() == "HEARTBEAT" and t > t_before]
        v.wait_until(lambda v: v.sim_time_s > t_before + 3.0 and heartbeats(), sim_timeout_s=30.0,
                     what="clock moving again and a heartbeat from the new FC")
        # the new FC's telemetry carries the plant's clock on from where the old one stopped
        assert any(m.get_type() == "ATTITUDE" and t > t_before for m, t in after), after[:5]
        assert not heartbeats()[-1].base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and not v.armed
        assert plant.poll() is None
    finally:
        v.close()
        _stop(fc, plant)


def test_restarted_plant_reboots_the_firmware(tmp_path):
    sim, gcs, fc_gcs, fc_api, api = free_udp_ports(5)
    env = {**os.environ, "MAVLINK20": "1"}
    base = [sys.executable, "-m", "gcs_tools.cli"]
    plant_args = base + ["plant", "--sim-port", str(sim), "--speed", "5"]
    plant = subprocess.Popen(plant_args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             start_new_session=True)
    fc = subprocess.Popen(base + ["fc", "--sim-port", str(sim), "--gcs", f"127.0.0.1:{gcs}", "--gcs-port",
                                  str(fc_gcs), "--api", f"127.0.0.1:{api}", "--api-port", str(fc_api),
                                  "--state-dir", str(tmp_path), "--wipe"],
                          env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    v = Vehicle.connect(f"127.0.0.1:{gcs}", timeout=30.0)
    try:
        v.wait_until(lambda v: v.sim_time_s > 4.0, sim_timeout_s=30.0)
        plant.send_signal(signal.SIGKILL)
        plant.wait()
        plant = subprocess.Popen(plant_args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                 start_new_session=True)
        v.wait_until(lambda v: any("Simulator restarted" in t for t in v.texts()), sim_timeout_s=60.0,
                     wall_timeout_s=30.0, what="reboot said")
        # the new world's clock in telemetry, and the rebooted firmware ready to arm again
        m = v.pump(20.0, until=lambda m: m.get_type() == "ATTITUDE" and 1000 < m.time_boot_ms < 4000)
        assert m is not None
        deadline = time.monotonic() + 30.0
        while not v.prearm_ok and time.monotonic() < deadline:
            v.pump(0.2)
        assert v.prearm_ok and fc.poll() is None
    finally:
        v.close()
        _stop(fc, plant)
