"""Kill a side in flight: the other notices, says so and does its documented failsafe;
``quad-sitl up`` exits non-zero naming the dead side; a restarted FC resumes the lockstep."""
import os
import re
import signal
import subprocess
import sys
import time

import pytest

from gcs_tools.client import Vehicle, free_udp_port, launch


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
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                p.kill()

def test_kill_the_plant_in_flight():
    v = launch(seed=21, speed=4)
    try:
        _fly(v)
        plant_pid, _ = _pids(v)
        since = len(v.statustexts)
        os.kill(plant_pid, signal.SIGKILL)
        t0 = time.monotonic()
        got = v.pump(3.0, until=lambda m: m.get_type() == "STATUSTEXT" and "Sensor data stale" in v.texts(since)[-1:][0]
                     if v.texts(since) else False)
        dt = time.monotonic() - t0
        assert got is not None, v.process.log_tail()
        assert dt < 0.5, f"reported after {dt:.2f} s"
        v.pump(0.2)
        assert any("blind descent" in t for t in v.texts(since)), v.texts(since)
        assert v.process.proc.wait(10) != 0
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
    sim, gcs, fc_gcs, fc_api, api = (free_udp_port() for _ in range(5))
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
        t_before = v.sim_time_s
        fc.send_signal(signal.SIGKILL)
        fc.wait()
        time.sleep(0.5)
        fc = subprocess.Popen(fc_args[:-1], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              start_new_session=True)
        v.wait_until(lambda v: v.sim_time_s > t_before + 3.0, sim_timeout_s=30.0, what="clock moving again")
        assert v.heartbeat is not None and not v.armed
        assert plant.poll() is None
    finally:
        v.close()
        _stop(fc, plant)


def test_restarted_plant_reboots_the_firmware(tmp_path):
    sim, gcs, fc_gcs, fc_api, api = (free_udp_port() for _ in range(5))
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
