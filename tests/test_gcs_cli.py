"""``quad-sitl gcs`` end to end: the command-line ground station against a free-running vehicle
(``quad-sitl up --speed 5``, not held: the gcs commands do not own the clock).

One vehicle for the module, torn down at the end; every command is a real subprocess.  The
budgets are simulated time (the commands' own waits); wall-clock limits are hang guards only.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from gcs_tools.client import free_udp_port, launch

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def sitl():
    listen_port = free_udp_port()  # a second --gcs target, for `gcs --listen`
    v = launch(speed="5", hold=False, extra_args=["--gcs", f"127.0.0.1:{listen_port}"])
    v.listen_port = listen_port
    try:
        yield v
    finally:
        v.shutdown()


def gcs(v, *args, listen: bool = False, timeout: float = 120.0):
    link = ["--listen", f"127.0.0.1:{v.listen_port}"] if listen else ["--connect",
                                                                       f"127.0.0.1:{v.process.ports['fc_gcs']}"]
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    v.pump(0.0)  # keep the test's own link drained
    r = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "gcs", *args, *link], capture_output=True, text=True,
                       timeout=timeout, env=env)
    v.pump(0.0)
    return r


def test_no_vehicle_is_a_clear_error():
    port = free_udp_port()
    r = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "gcs", "--listen", f"127.0.0.1:{port}", "--timeout",
                        "1", "status", "--once"], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 1
    assert f"no heartbeat from 127.0.0.1:{port} (listening) within 1 s" in r.stderr


def test_status_once_both_ways(sitl):
    for listen in (False, True):
        r = gcs(sitl, "status", "--once", listen=listen)
        assert r.returncode == 0, r.stderr
        out = r.stdout
        for word in ("mode      MANUAL", "armed no", "attitude  roll", "altitude", "battery", "landed ON_GROUND"):
            assert word in out, out
        assert " V " in out and "system 1" in out


def test_param_get_set_save_load(sitl, tmp_path):
    r = gcs(sitl, "param", "get", "ALT_P")
    assert r.returncode == 0 and r.stdout.split() == ["ALT_P", "1.2"], (r.stdout, r.stderr)
    r = gcs(sitl, "param", "set", "ALT_P", "1.5")
    assert r.returncode == 0 and r.stdout.split() == ["ALT_P", "1.5"], r.stderr
    r = gcs(sitl, "param", "set", "ALT_P", "99")
    assert r.returncode == 1 and "rejected" in r.stderr and "outside" in r.stderr, r.stderr
    r = gcs(sitl, "param", "get", "NO_SUCH_PARAM")
    assert r.returncode == 1 and "NO_SUCH_PARAM" in r.stderr
    f = tmp_path / "params.txt"
    r = gcs(sitl, "param", "save", str(f))
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in f.read_text().splitlines() if not ln.startswith("#")]
    saved = dict(ln.split() for ln in lines)
    assert len(saved) > 50 and saved["ALT_P"] == "1.5" and saved["SYS_LOOP_HZ"] == "500"
    assert f"saved {len(saved)} parameters" in r.stdout
    r = gcs(sitl, "param", "list", "ALT_")
    assert r.returncode == 0 and "ALT_P 1.5" in r.stdout.splitlines()
    # load: the saved file with one change, one value out of range and one unknown name
    g = tmp_path / "edited.txt"
    g.write_text(f.read_text().replace("ALT_P 1.5", "ALT_P 1.25") + "ALT_VEL_UP 1e9\nNO_SUCH_PARAM 1\n")
    r = gcs(sitl, "param", "load", str(g))
    assert r.returncode == 1, (r.stdout, r.stderr)
    assert "1 set" in r.stdout and "2 rejected" in r.stdout, r.stdout
    assert "ALT_VEL_UP" in r.stderr and "outside" in r.stderr and "NO_SUCH_PARAM" in r.stderr, r.stderr
    assert sitl.get_param("ALT_P") == pytest.approx(1.25)
    r = gcs(sitl, "param", "load", str(f))  # back as saved: no rejects
    assert r.returncode == 0 and "1 set" in r.stdout and "0 rejected" in r.stdout, (r.stdout, r.stderr)
    assert sitl.get_param("ALT_P") == pytest.approx(1.5)


def test_arm_denied_with_reason_then_fly(sitl):
    r = gcs(sitl, "param", "set", "BAT_ARM_V", "4.3")
    assert r.returncode == 0, r.stderr
    r = gcs(sitl, "arm")
    assert r.returncode == 1
    assert "DENIED" in r.stderr and "below arming voltage" in r.stderr, r.stderr
    assert r.stderr.count("below arming voltage") == 1, r.stderr
    assert gcs(sitl, "param", "set", "BAT_ARM_V", "3.6").returncode == 0
    r = gcs(sitl, "mode", "NO_SUCH_MODE")
    assert r.returncode == 2 and "unknown mode" in r.stderr
    r = gcs(sitl, "takeoff", "3")  # on the ground, as PX4: AUTO.TAKEOFF selected, the climb waits for ARM
    assert r.returncode == 0, r.stderr
    sitl.pump(0.5)
    assert not sitl.armed and sitl.mode_name == "AUTO.TAKEOFF" and sitl.altitude < 0.3, sitl.state()
    r = gcs(sitl, "arm")
    assert r.returncode == 0 and r.stdout.strip() == "armed", r.stderr
    r = gcs(sitl, "takeoff", "3", "--wait")
    assert r.returncode == 0, r.stderr
    sitl.pump(0.2)
    assert sitl.armed and sitl.altitude > 2.5, sitl.state()
    r = gcs(sitl, "rates", "0", "0", "20", "--for", "1")
    assert r.returncode == 0, r.stderr
    assert "mode AUTO.LOITER" in r.stdout, r.stdout
    r = gcs(sitl, "status", "--once")
    assert "AUTO.LOITER" in r.stdout and "armed YES" in r.stdout, r.stdout
    r = gcs(sitl, "mode", "AUTO.LOITER")
    assert r.returncode == 0 and "mode AUTO.LOITER" in r.stdout
    r = gcs(sitl, "land", "--wait")
    assert r.returncode == 0 and "landed, disarmed" in r.stdout, (r.stdout, r.stderr)
    sitl.pump(0.2)
    assert not sitl.armed and sitl.altitude < 0.5, sitl.state()
    r = gcs(sitl, "disarm")
    assert r.returncode == 0  # disarming a disarmed vehicle is accepted
