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


LAUNCHER_ARGV = (["up", "--seed", "3", "--pipeline", "--rerun", "x.rrd", "--count", "2", "--hold"],
                 ["plant", "--sim-port", "4570", "--speed", "4", "--wind", "3,0,0"],
                 ["fc", "--instance", "2", "--gcs", "127.0.0.1:14551", "--wipe"])


def _fresh_python(code: str, timeout: float) -> str:
    """The standard output of ``code`` run by a new interpreter on this checkout (which must
    exit 0)."""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert r.returncode == 0, r.stderr
    return r.stdout


def test_the_launcher_commands_parse_without_the_client_and_as_the_full_parser_does():
    """``up``, ``plant`` and ``fc`` (run for every vehicle: ``up`` and its two children) build
    their parser without the ground client, pymavlink's utilities, Rerun or matplotlib (a third
    of a second of each process's start-up), and parse their options exactly as the full
    parser does."""
    code = ("import sys, json; from gcs_tools.cli import build_parser\n"
            f"for argv in {LAUNCHER_ARGV!r}:\n"
            "    build_parser(argv[0]).parse_args(argv)\n"
            "print(json.dumps([m for m in ('gcs_tools.client', 'pymavlink.mavutil', 'rerun', 'matplotlib', 'numba')\n"
            "                  if m in sys.modules]))")
    assert _fresh_python(code, 60).strip() == "[]"
    from gcs_tools.cli import build_parser
    for argv in LAUNCHER_ARGV:
        lean, full = vars(build_parser(argv[0]).parse_args(argv)), vars(build_parser().parse_args(argv))
        assert lean == full and lean["command"] == argv[0], argv


def test_loading_the_kernels_does_not_import_scipy_linalg():
    """The FC's and the plant's kernels load without numba importing scipy.linalg (its BLAS
    check: a quarter of a second of each process's start); the shells run, and a later
    ``import scipy.linalg`` still works (the in-process tools that linearise the plant)."""
    code = ("import sys\n"
            "import fc_firmware.shell.main, plant.shell.main\n"
            "from gcs_tools.inproc import InProcessSim\n"
            "sim = InProcessSim(seed=1); sim.run_for(2.0)\n"
            "before = 'scipy.linalg' in sys.modules\n"
            "import scipy.linalg\n"
            "print(before, sim.fw.est.status.attitude_converged, scipy.linalg.norm([3.0, 4.0]))")
    out = _fresh_python(code, 120)
    assert out.split() == ["False", "True", "5.0"], out


def test_idle_shells_wake_often_enough_to_stop_at_once(monkeypatch):
    """A plant waiting for its FC or held, and an FC without a plant, never sleep in select()
    longer than IDLE_POLL_S (a SIGTERM only sets ``stop``; a select() in progress is resumed):
    told to stop, each loop ends at its next turn."""
    import select as select_mod
    import threading

    from fc_firmware.firmware import Firmware
    from fc_firmware.shell.loop import FcShell
    from plant.shell.loop import PlantShell
    from plant.sim import Plant
    from simlink.runtime import IDLE_POLL_S

    waits = []
    real = select_mod.select

    def timed_select(r, w, x, timeout=None):
        waits.append(timeout)
        return real(r, w, x, timeout)

    monkeypatch.setattr(select_mod, "select", timed_select)
    sim, gcs, api = free_udp_ports(3)
    plant = PlantShell(Plant(seed=1), sim, hold=True, log=lambda s: None)
    fc = FcShell(Firmware(), 1, ("127.0.0.1", free_udp_ports(1)[0]), ("127.0.0.1", gcs), ("127.0.0.1", api), [], [],
                 log=lambda s: None)
    for shell in (plant, fc):
        waits.clear()
        t = threading.Thread(target=shell.run, daemon=True)
        t.start()
        deadline = time.monotonic() + 60.0  # a hang guard only: the loop's own waits pace it
        while len(waits) < 4 and t.is_alive() and time.monotonic() < deadline:
            time.sleep(0.01)
        shell.stop = True
        t.join(10.0)
        assert not t.is_alive()
        assert len(waits) >= 4 and max(waits) <= IDLE_POLL_S, (type(shell).__name__, waits[:10])
