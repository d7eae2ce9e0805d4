"""End to end: `quad-sitl up` (plant + FC processes) flown through gcs_tools.client and the
pytest plugin's fixtures, lockstep at max speed with the clock in the test's hands.

Every budget is simulated time; wall-clock limits are hang guards only.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
import textwrap
from importlib.metadata import entry_points
from pathlib import Path

import pytest

from fc_firmware.firmware import make_registry
from fc_firmware.modes import Mode
from gcs_tools.client import HIL_STATE_QUATERNION_ID, CommandDenied, ParamRejected

ROOT = Path(__file__).resolve().parents[1]


def _entry_point_installed() -> bool:
    return any(ep.name == "quad_sitl" for ep in entry_points(group="pytest11"))


if not _entry_point_installed():  # dev checkout, not pip-installed: load the plugin by hand
    pytest_plugins = ["gcs_tools.pytest_plugin"]


def test_takeoff_offboard_hold_and_land(vehicle):
    v = vehicle
    assert v.clock_held and v.sim_time_s == 0.0
    assert v.mode == Mode.MANUAL and not v.armed
    v.run_for(1.0)
    assert v.sim_time_s == pytest.approx(1.0)
    v.arm_when_ready(sim_timeout_s=10.0)
    assert v.armed
    v.takeoff(20.0)
    v.wait_until(lambda s: abs(s.altitude - 20.0) <= 0.3, sim_timeout_s=30.0, what="altitude 20 m")
    t_climb = v.sim_time_s
    assert 5.0 < t_climb < 20.0  # 20 m at ≤ 3 m/s
    v.run_for(2.0)
    v.wait_mode(Mode.AUTO_LOITER, sim_timeout_s=5.0)
    alt0 = v.altitude
    # OFFBOARD: zero body rates, thrust field ignored → altitude hold
    v.send_rates_dps(0.0, 0.0, 0.0, thrust=None)
    v.set_mode("OFFBOARD")
    assert v.mode == Mode.OFFBOARD
    t0 = v.clock_time_s
    v.run_for(5.0)  # ten 0.5 s chunks, the setpoint re-sent before each
    assert v.clock_time_s == pytest.approx(t0 + 5.0)
    v.pump(0.0)
    assert v.mode == Mode.OFFBOARD, v.state()  # setpoints never went stale
    assert abs(v.altitude - alt0) < 0.5, v.state()
    assert all(abs(r) < 5.0 for r in v.rates_dps), v.state()
    assert abs(v.roll) < 0.1 and abs(v.pitch) < 0.1
    v.land()
    v.wait_mode(Mode.AUTO_LAND, sim_timeout_s=1.0)
    v.wait_until(lambda s: not s.armed, sim_timeout_s=60.0, what="disarmed after landing")
    assert v.altitude < 0.5
    texts = v.texts()
    assert any("Landing detected" in t for t in texts), texts
    assert any("Disarmed" in t for t in texts), texts


def _scripted_flight(v, rows: list) -> None:
    """The same commands at the same simulated times; truth (HIL_STATE_QUATERNION) at 50 Hz."""
    def record(m) -> None:
        if m.get_type() == "HIL_STATE_QUATERNION":
            rows.append((m.time_usec, tuple(m.attitude_quaternion), m.alt, m.vz))
    v.add_listener(record)
    v.set_message_interval(HIL_STATE_QUATERNION_ID, 50.0)
    v.run_until(1.0)
    v.arm_when_ready(sim_timeout_s=10.0, step_s=0.25)
    v.takeoff(5.0)
    v.run_until(5.0)
    v.send_rates_dps(0.0, 0.0, 30.0)  # yaw at 30 deg/s, altitude hold
    v.set_mode(Mode.OFFBOARD)
    v.run_until(6.5)
    v.send_rates_dps(15.0, 0.0, 0.0)  # a roll pulse and back
    v.run_until(6.9)
    v.send_rates_dps(-15.0, 0.0, 0.0)
    v.run_until(7.3)
    v.send_attitude_deg(0.0, 5.0, 0.0, thrust=0.23)  # attitude with thrust given
    v.run_until(8.5)
    v.send_position_target(z=-6.0)  # and back to an altitude target
    v.run_until(10.0)
    v.pump(0.05)
    v.remove_listener(record)


def test_same_seed_same_commands_same_trajectory_with_and_without_link_loss(vehicle_factory):
    runs, logs = [], []
    for extra in ({}, {}, {"link_loss": 0.05}):
        v = vehicle_factory(seed=7, **extra)
        rows: list = []
        _scripted_flight(v, rows)
        runs.append(rows)
        v.shutdown()  # one pair of processes at a time
        logs.append(Path(v.process.log_path).read_text())
    a, b, c = runs
    assert len(a) == 501  # 0..10 s at 50 Hz
    assert a[0][0] == 0 and a[-1][0] == 10_000_000
    times = [r[0] for r in a]
    assert times == sorted(set(times)), "truth samples repeated or out of order"
    assert max(r[2] for r in a) - a[0][2] > 4_000  # climbed more than 4 m (alt in mm)
    assert a == b
    assert a == c, "--link-loss changed the trajectory"
    dropped = re.search(r"(\d+) dropped by --link-loss", logs[2])
    assert dropped and int(dropped.group(1)) > 0, logs[2]
    hashes = [re.findall(r"state ([0-9a-f]{16})", log) for log in logs]  # 16 digits: text may follow
    if all(hashes):  # the plant reports a hash of its final state
        assert hashes[0] == hashes[1] == hashes[2], hashes



def test_pipelined_lockstep_flies_the_same_with_and_without_link_loss(vehicle_factory):
    """--pipeline: the plant integrates the next frame while the FC ticks (commands apply one
    frame later); still deterministic, and a lost frame or answer is re-sent, never skipped.
    Half the frames lost: the frame in flight at a hold is often among them (before the plant
    answered it first, the FC ticked it after the commands given during the hold: the flights
    parted at t = 5.02 s, where OFFBOARD begins)."""
    runs, logs = [], []
    for extra in ({}, {"link_loss": 0.5}):
        v = vehicle_factory(seed=7, extra_args=["--pipeline"], **extra)
        rows: list = []
        _scripted_flight(v, rows)
        runs.append(rows)
        v.shutdown()
        logs.append(Path(v.process.log_path).read_text())
    a, c = runs
    assert "fc: pipelined lockstep" in logs[0], logs[0][-2000:]
    assert len(a) == 501 and a[-1][0] == 10_000_000
    assert max(r[2] for r in a) - a[0][2] > 4_000  # climbed more than 4 m (alt in mm)
    assert a == c, "--link-loss changed the pipelined trajectory"
    dropped = re.search(r"(\d+) dropped by --link-loss", logs[1])
    assert dropped and int(dropped.group(1)) > 0, logs[1]
    hashes = [re.findall(r"state ([0-9a-f]{16})", log) for log in logs]  # 16 digits: text may follow
    assert hashes[0] and hashes[0] == hashes[1], hashes


def test_a_lost_frame_is_re_sent_after_20_mean_round_trips_within_1_to_50_ms():
    """The README's re-send rule: 20 x the running mean of the clean round trips, at least 1 ms
    and at most 50 ms; the first round trip sets the mean, later ones move it 1 %."""
    from plant.shell.loop import next_resend
    assert next_resend(0.0, 100e-6) == (pytest.approx(100e-6), pytest.approx(2e-3))
    assert next_resend(0.0, 10e-6)[1] == pytest.approx(1e-3)  # the floor
    assert next_resend(0.0, 0.01)[1] == pytest.approx(0.05)  # the ceiling
    mean, resend = next_resend(100e-6, 200e-6)
    assert mean == pytest.approx(101e-6) and resend == pytest.approx(2.02e-3)
    assert next_resend(100e-6, 10.0)[0] == pytest.approx(0.99 * 100e-6 + 0.01 * 0.05)  # a stall counts as 50 ms


def test_param_round_trip_and_rejection(vehicle):
    v = vehicle
    reg = make_registry()
    assert v.get_param("ALT_P") == pytest.approx(reg["ALT_P"])
    assert v.set_param("ALT_P", 1.5) == pytest.approx(1.5)
    assert v.get_param("ALT_P") == pytest.approx(1.5)
    # an int parameter travels bytewise in the float field
    assert v.get_param("ALT_MODE") == 0 and isinstance(v.get_param("ALT_MODE"), int)
    assert v.set_param("ALT_MODE", 1) == 1
    assert v.get_param("ALT_MODE") == 1
    with pytest.raises(ParamRejected, match="ALT_P") as ei:
        v.set_param("ALT_P", 99.0)
    assert ei.value.current == pytest.approx(1.5)
    assert "outside" in ei.value.reason
    ps = v.params()
    assert list(ps) == reg.names()
    assert ps["ALT_P"] == pytest.approx(1.5) and ps["ALT_MODE"] == 1
    assert ps["SYS_LOOP_HZ"] == 500


def test_denied_arm_raises_with_the_vehicles_reason(vehicle):
    v = vehicle
    v.run_for(2.0)  # battery reading present, estimator converged
    v.set_param("BAT_ARM_V", 4.3)
    with pytest.raises(CommandDenied, match=r"Preflight Fail: battery .* below arming") as ei:
        v.arm()
    assert ei.value.result == 2  # MAV_RESULT_DENIED
    assert not v.armed
    v.set_param("BAT_ARM_V", 3.6)
    v.arm()
    assert v.armed
    v.disarm()


def test_takeoff_before_arming_as_qgc_does_it(vehicle):
    """Refused while the pre-arm checks fail; once they pass, NAV_TAKEOFF on the ground selects
    AUTO.TAKEOFF and the climb starts on ARM (PX4's behaviour, which QGroundControl relies on)."""
    v = vehicle
    v.run_for(1.0)
    with pytest.raises(CommandDenied, match="not converged"):
        v.takeoff(10.0)
    with pytest.raises(CommandDenied, match="no offboard setpoint"):
        v.set_mode("OFFBOARD")
    v.run_until(10.0)
    v.takeoff(6.0)
    v.wait_mode("AUTO.TAKEOFF", sim_timeout_s=1.0)
    v.run_for(2.0)
    assert not v.armed and v.altitude < 0.2
    v.arm()
    v.wait_altitude(6.0, 0.3, sim_timeout_s=20.0)


def test_takeoff_altitude_amsl_when_asked(vehicle):
    v = vehicle
    v.set_param("MIS_TKO_AMSL", 1)
    v.run_until(10.0)
    v.arm_when_ready()
    v.takeoff(488.0 + 7.0)  # home is 488 m AMSL
    v.wait_altitude(7.0, 0.3, sim_timeout_s=20.0)


OUTSIDE_TESTS = '''
import os
import pytest


def _record(vehicle, name):
    import psutil
    from gcs_tools.client.fleet import fleet_pids
    fc_parent = psutil.Process(fleet_pids(vehicle)["fc0"]).ppid()
    with open(os.path.join(os.environ["OUT_DIR"], name), "w") as f:
        f.write(str(vehicle.process.pid) + "\\n" + open(vehicle.process.log_path).read() + f"fc parent {fc_parent}\\n")


def test_fixture_works_outside_the_project(vehicle):
    _record(vehicle, "a")
    assert vehicle.clock_held
    vehicle.run_for(1.0)
    assert vehicle.sim_time_s == pytest.approx(1.0)
    assert vehicle.get_param("MIS_TAKEOFF_ALT") == pytest.approx(2.5)


@pytest.mark.sitl(seed=5, params={"MIS_TAKEOFF_ALT": 4.0})
def test_marker_picks_seed_and_params(vehicle):
    _record(vehicle, "b")
    args = vehicle.process.args
    assert args[args.index("--seed") + 1] == "5"
    assert vehicle.get_param("MIS_TAKEOFF_ALT") == pytest.approx(4.0)


def test_teardown_after_failure(vehicle):
    _record(vehicle, "c")
    assert vehicle.armed, "deliberate failure"
'''


def _pids_from(path: Path) -> list[int]:
    text = path.read_text()
    pids = [int(text.split("\n", 1)[0])]
    m = re.search(r"plant pid (\d+), fc pid (\d+)", text)
    if m:
        pids += [int(m.group(1)), int(m.group(2))]
    return pids


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is not alive
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.parametrize("forkserver", [False, True])
def test_fixtures_work_from_a_test_file_outside_tests(tmp_path, forkserver):
    """The plugin's fixtures in a project of the user's; ``--sitl-forkserver``: the vehicles'
    plants and FCs are forked by the run's own fork servers, not started by ``up``."""
    from gcs_tools.forkserver import ENV
    d = tmp_path / "elsewhere"
    d.mkdir()
    out = tmp_path / "out"
    out.mkdir()
    (d / "pytest.ini").write_text("[pytest]\n")
    (d / "test_outside.py").write_text(textwrap.dedent(OUTSIDE_TESTS))
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rfE", str(d)]
    if forkserver:
        cmd.append("--sitl-forkserver")
    if not _entry_point_installed():
        cmd[3:3] = ["-p", "gcs_tools.pytest_plugin"]
    env = {k: v for k, v in os.environ.items() if k != ENV}  # not this suite's servers
    if not _entry_point_installed():
        env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["OUT_DIR"] = str(out)
    r = subprocess.run(cmd, cwd=d, env=env, capture_output=True, text=True, timeout=180)
    report = r.stdout + r.stderr
    assert "2 passed, 1 failed" in report or "1 failed, 2 passed" in report, report
    assert "deliberate failure" in report
    assert "quad-sitl vehicle 0" in report  # the up log is attached to the failure
    for name in "abc":
        assert (out / name).exists(), report
        pids = _pids_from(out / name)
        for pid in pids:
            assert not _alive(pid), f"process {pid} of test {name} still running"
        fc_parent = int((out / name).read_text().rsplit("fc parent ", 1)[1])
        assert (fc_parent != pids[0]) if forkserver else (fc_parent == pids[0]), (name, fc_parent, pids)


def test_launch_starts_again_when_a_port_is_taken_before_the_process_binds_it(monkeypatch, tmp_path):
    """The free-port race: the first simulator port handed out is taken by the time the plant
    binds it; launch() sees "cannot bind" and starts again on new ports."""
    import socket

    import gcs_tools.client as client
    from gcs_tools.client import processes  # where launch() looks free_udp_ports up
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    real = processes.free_udp_ports
    handed = []

    def racy(n, host="127.0.0.1"):
        ports = real(n, host)
        if not handed:
            ports[0] = taken.getsockname()[1]
        handed.append(ports)
        return ports

    monkeypatch.setattr(processes, "free_udp_ports", racy)
    log = tmp_path / "up.log"
    v = client.launch(seed=1, log_path=str(log))
    try:
        assert v.process.ports["sim"] != taken.getsockname()[1]
        v.run_for(0.5)
        assert v.sim_time_s == pytest.approx(0.5)
        assert "cannot bind" in log.read_text()
    finally:
        v.shutdown()
        taken.close()


def test_quad_sitl_lockstep_pipelined_makes_every_one_vehicle_launch_pipelined(monkeypatch):
    """$QUAD_SITL_LOCKSTEP=pipelined: launch() adds ``--pipeline`` (not to a real-time or an
    already pipelined launch); the vehicle flies pipelined (the FC says so) and its clock works."""
    from gcs_tools.client import launch
    from gcs_tools.client.processes import lockstep_args
    pipe = {"QUAD_SITL_LOCKSTEP": "pipelined"}
    assert lockstep_args([], pipe) == ["--pipeline"]
    assert lockstep_args(["--realtime"], pipe) == [] and lockstep_args(["--pipeline"], pipe) == []
    assert lockstep_args([], {}) == [] and lockstep_args([], {"QUAD_SITL_LOCKSTEP": "strict"}) == []
    with pytest.raises(ValueError, match="strict or pipelined"):
        lockstep_args([], {"QUAD_SITL_LOCKSTEP": "fast"})
    monkeypatch.setenv("QUAD_SITL_LOCKSTEP", "pipelined")
    v = launch(seed=1)
    try:
        assert "--pipeline" in v.process.args
        v.run_until(1.0)
        assert v.clock_time_s == pytest.approx(1.0, abs=0.005)
        assert "fc: pipelined lockstep" in v.process.log_tail(200)
    finally:
        v.shutdown()


def test_temporary_directories_are_removed_at_shutdown(tmp_path, monkeypatch):
    """launch() without a state directory (one vehicle, and a world of two) and a scenario
    that passed leave nothing behind in the temporary directory; a state directory given is kept."""
    import json
    import tempfile

    from gcs_tools.client import launch
    from gcs_tools.client.fleet import shutdown_fleet
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    made = []
    real = tempfile.mkdtemp

    def mkdtemp(*a, **kw):  # in tmp, so that only this test's directories are counted
        made.append(real(*a, **{**kw, "dir": str(tmp)}))
        return made[-1]

    monkeypatch.setattr(tempfile, "mkdtemp", mkdtemp)
    v = launch(seed=1)
    vs = launch(seed=1, count=2)
    monkeypatch.undo()
    assert len(made) == 2 and all(os.path.exists(os.path.join(d, "up.log")) for d in made)
    v.run_for(0.1)
    v.shutdown()
    shutdown_fleet(vs)
    assert not os.listdir(tmp), os.listdir(tmp)
    kept = tmp_path / "state"
    v = launch(seed=1, state_dir=str(kept))
    v.shutdown()
    assert (kept / "up.log").exists()
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "scenario", "hover-short", "--out", str(out),
                        "--transport", "mavlink"], capture_output=True, text=True, timeout=300,
                       env=dict(os.environ, TMPDIR=str(tmp), PYTHONPATH=str(ROOT)))
    assert r.returncode == 0 and json.loads((out / "hover-short.json").read_text())["pass"], r.stderr[-2000:]
    assert not os.listdir(tmp), os.listdir(tmp)


_OWNER_SCRIPT = """
import os, signal, sys, threading
from gcs_tools.client import launch
from gcs_tools.client.fleet import fleet_pids
how = sys.argv[1]
if how == "thread":  # launched from a thread: stopped at exit (atexit), PDEATHSIG cannot tie it
    box = []
    t = threading.Thread(target=lambda: box.append(launch(seed=0)))
    t.start(); t.join()
    v = box[0]
else:
    v = launch(seed=0)
v.run_for(0.5)
pids = fleet_pids(v)
print(v.process.pid, pids["plant"], pids["fc0"], flush=True)
if how == "kill":
    os.kill(os.getpid(), signal.SIGKILL)
raise RuntimeError("the script fails without shutdown()")
"""


@pytest.mark.parametrize("how", ["raise", "kill", "thread"])
def test_a_script_that_dies_without_shutdown_takes_its_vehicle_with_it(tmp_path, how):
    """A script's launch()ed vehicle (``up``, plant, FC) does not outlive the script: an
    exception or SIGKILL (PDEATHSIG on ``up``: gcs_tools.launcher.exit_with_owner), or an exit
    without shutdown() of a vehicle launched from a thread (atexit)."""
    import psutil
    script = tmp_path / "owner.py"
    script.write_text(_OWNER_SCRIPT)
    r = subprocess.run([sys.executable, str(script), how], capture_output=True, text=True, timeout=120,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)))
    pids = [int(p) for p in r.stdout.split()]
    assert len(pids) == 3 and r.returncode != 0, (r.returncode, r.stdout, r.stderr[-2000:])
    procs = []
    for p in pids:
        try:
            procs.append(psutil.Process(p))
        except psutil.NoSuchProcess:
            pass
    gone, alive = psutil.wait_procs(procs, timeout=15)
    for p in alive:  # left running: clean up, then fail
        p.kill()
    assert not alive, f"{how}: still running after the script ended: {[p.pid for p in alive]}"
