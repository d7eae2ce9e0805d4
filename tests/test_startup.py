"""Start-up: the FC answers heartbeats before the plant is there, and never reports "Sensor data
stale" at boot however late the plant comes (the FC waits for the first frame; staleness is only
judged once frames have flowed).  Both sides as separate processes on free ports; the plant is
started 2.5 s (wall) after the FC's first heartbeat: a wall-clock order of events, not a speed
measurement (a slow start waits as long as it takes)."""
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from gcs_tools.client.processes import free_udp_ports
from simlink import mavlink as M

ROOT = Path(__file__).resolve().parents[1]


def _start(args, tmp):
    return subprocess.Popen([sys.executable, "-m", "gcs_tools.cli", *args], cwd=tmp, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True,
                            env=dict(os.environ, PYTHONPATH=str(ROOT)))


def _stop(p):
    if p.poll() is None:
        os.killpg(p.pid, signal.SIGTERM)
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
    return p.stdout.read() if p.stdout else ""


def test_the_fc_before_the_plant_says_no_stale_sensor_data(tmp_path):
    sim, gcs_bind, api_bind, api_peer = free_udp_ports(4)
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", api_peer))
    rx.settimeout(0.2)
    mav = M.MAVLink(None, 255, 190)
    mav.robust_parsing = True
    common = ["--sim-port", str(sim)]
    fc = _start(["fc", *common, "--state-dir", str(tmp_path), "--wipe", "--gcs-port", str(gcs_bind), "--api-port", str(api_bind),
                 "--api", f"127.0.0.1:{api_peer}", "--gcs", "127.0.0.1:9"], tmp_path)
    plant = None
    texts, beats_before, beats_after = [], 0, 0
    try:
        def read(until, done=lambda: False):
            nonlocal beats_before, beats_after
            while time.monotonic() < until and not done():
                try:
                    data = rx.recv(65535)
                except socket.timeout:
                    continue
                for m in mav.parse_buffer(data) or ():
                    if m.get_type() == "HEARTBEAT":
                        if plant is None:
                            beats_before += 1
                        else:
                            beats_after += 1
                    elif m.get_type() == "STATUSTEXT":
                        texts.append(m.text)
        # the FC alone: it answers (its first heartbeat, however slowly it starts), and waits
        read(time.monotonic() + 60.0, lambda: beats_before > 0)
        read(time.monotonic() + 2.5)
        plant = _start(["plant", *common, "--speed", "max"], tmp_path)
        # the plant started and the clock runs (a heartbeat per simulated second, at max speed many a
        # wall second), or 10 s of wall went by with the FC still waiting (the log then tells)
        read(time.monotonic() + 60.0, lambda: beats_after >= 10)
    finally:
        log = _stop(fc) + (_stop(plant) if plant is not None else "")
        rx.close()
    assert beats_before >= 2, f"no heartbeat from the FC alone; log:\n{log}"
    assert beats_after >= 1, f"no heartbeat once the plant ran; log:\n{log}"
    assert not [t for t in texts if "stale" in t.lower()], texts
    assert "stale" not in log.lower(), log
    assert "sensor frames from the plant" in log, log
