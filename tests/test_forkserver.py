"""The fork servers (gcs_tools.forkserver) the suite's vehicles are forked from: a forked plant
and FC fly as new processes do, bit for bit, go with their ``up``, and report their exit codes;
a vehicle whose environment differs at import is started as new processes.

The suite's servers are started by tests/conftest.py; these tests also start their own.
"""
from __future__ import annotations

import json
import os
import re
import signal
import socket
import time

import psutil
import pytest

from gcs_tools import forkserver
from gcs_tools.client import launch
from gcs_tools.client.fleet import fleet_pids
from gcs_tools.launcher import child_env


def _ppid(pid: int) -> int:
    return psutil.Process(pid).ppid()


def _gone(pid: int, within_s: float) -> bool:
    """Gone (or a zombie: not ours to reap) within ``within_s`` wall s."""
    end = time.monotonic() + within_s
    while time.monotonic() < end:
        try:
            if psutil.Process(pid).status() == psutil.STATUS_ZOMBIE:
                return True
        except psutil.NoSuchProcess:
            return True
        time.sleep(0.05)
    return False


@pytest.fixture
def servers():
    s = forkserver.start()
    try:
        yield s
    finally:
        s.stop()
    assert not os.path.exists(s.directory)  # made for them, gone with them


def _flight(v) -> list:
    rows: list = []
    v.add_listener(lambda m: rows.append((m.time_usec, tuple(m.attitude_quaternion), m.alt, m.vz))
                   if m.get_type() == "HIL_STATE_QUATERNION" else None)
    v.set_message_interval(115, 50.0)  # HIL_STATE_QUATERNION
    v.run_until(1.0)
    v.arm_when_ready(sim_timeout_s=10.0, step_s=0.25)
    v.takeoff(5.0)
    v.run_until(6.0)
    v.pump(0.05)
    return rows


def test_a_forked_vehicle_flies_as_new_processes_do_bit_for_bit(servers, tmp_path):
    flights, parents = [], []
    for i, d in enumerate((servers.directory, None)):
        env = {k: v for k, v in os.environ.items() if k != forkserver.ENV}
        if d:
            env[forkserver.ENV] = d
        v = launch(seed=3, env=env, state_dir=str(tmp_path / f"s{i}"), log_path=str(tmp_path / f"up{i}.log"))
        try:
            pids = fleet_pids(v)
            parents.append([_ppid(pids["plant"]) == v.process.pid, _ppid(pids["fc0"]) == v.process.pid])
            flights.append(_flight(v))
        finally:
            v.shutdown()
        assert "fork server not used" not in (tmp_path / f"up{i}.log").read_text()
    assert parents == [[False, False], [True, True]], "forked: the servers' children; else up's"
    forked, new = flights
    assert len(forked) == 301 and forked[-1][0] == 6_000_000 and max(r[2] for r in forked) > forked[0][2] + 3000
    assert forked == new


def test_up_killed_takes_its_forked_plant_and_fc_and_exit_codes_are_reported(servers, tmp_path):
    env = dict(os.environ, **{forkserver.ENV: servers.directory})
    v = launch(seed=0, env=env, state_dir=str(tmp_path / "s"), log_path=str(tmp_path / "up.log"))
    try:
        pids = fleet_pids(v)
        assert _ppid(pids["fc0"]) != v.process.pid
        v.run_for(0.5)
        os.kill(v.process.pid, signal.SIGKILL)  # no chance to stop them: their pipe to up closes
        assert _gone(pids["fc0"], 10.0) and _gone(pids["plant"], 10.0)
    finally:
        v.shutdown()
    # a forked FC's exit code, as up reports it: SIGKILL, and a code of its own
    v = launch(seed=0, env=env, state_dir=str(tmp_path / "s2"), log_path=str(tmp_path / "up2.log"))
    try:
        os.kill(fleet_pids(v)["fc0"], signal.SIGKILL)
        assert v.process.proc.wait(30) != 0
    finally:
        v.shutdown()
    assert "flight controller (fc) process" in (tmp_path / "up2.log").read_text()
    assert "exited with signal SIGKILL" in (tmp_path / "up2.log").read_text()
    # and a code 0: the plant ends at --duration by itself
    v = launch(seed=0, env=env, hold=False, extra_args=["--duration", "1"], state_dir=str(tmp_path / "s3"),
               log_path=str(tmp_path / "up3.log"))
    try:
        assert v.process.proc.wait(60) == 0
    finally:
        v.shutdown()
    assert "--duration 1 s reached" in (tmp_path / "up3.log").read_text()


def test_a_child_with_another_import_environment_is_a_new_process(servers, tmp_path):
    env = dict(os.environ, **{forkserver.ENV: servers.directory, "NUMBA_OPT": "1"})
    v = launch(seed=0, env=env, state_dir=str(tmp_path / "s"), log_path=str(tmp_path / "up.log"))
    try:
        pids = fleet_pids(v)
        assert _ppid(pids["fc0"]) == v.process.pid and _ppid(pids["plant"]) == v.process.pid
        v.run_for(0.2)
    finally:
        v.shutdown()
    text = (tmp_path / "up.log").read_text()
    assert re.search(r"fc: fork server not used \(environment differs: NUMBA_OPT\)", text), text


def test_environment_difference_is_the_import_time_variables():
    base = {"PATH": "/bin", "PYTHONPATH": "/a:/b", "NUMBA_DISABLE_JIT": "0", "HOME": "/root"}
    assert forkserver.env_difference(base, dict(base, PATH="/usr/bin", HOME="/x", COLUMNS="80",
                                                 PYTHONPATH="/a:/a:/b", PYTHONUNBUFFERED="1")) == []
    assert forkserver.env_difference(base, dict(base, NUMBA_DISABLE_JIT="1", TMPDIR="/t")) == \
        ["NUMBA_DISABLE_JIT", "TMPDIR"]
    assert forkserver.env_difference(base, {k: v for k, v in base.items() if k != "PYTHONPATH"}) == ["PYTHONPATH"]


def test_a_bad_request_is_refused_and_the_server_serves_on(servers):
    path = os.path.join(servers.directory, "fc.sock")
    for msg in (b"not json", b'{"argv": ["fc"]}', b'{"argv": ["fc"], "env": [], "cwd": "/"}', b"[1]", b""):
        with socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET) as s:
            s.settimeout(10.0)
            s.connect(path)
            s.send(msg)
            reply = json.loads(s.recv(4096))
        assert "pid" not in reply and reply["error"], (msg, reply)
    # the environment up gives its children (this checkout first on PYTHONPATH), as the server's
    child, why = forkserver.fork("fc", ["--help"], dict(child_env(), **{forkserver.ENV: servers.directory}))
    assert child is not None, why
    assert child.wait(30) == 0  # `quad-sitl fc --help`, forked, exits 0
    assert all(p.poll() is None for p in servers.procs)


def test_no_server_or_a_dead_one_is_a_new_process(tmp_path):
    child, why = forkserver.fork("fc", ["--help"], {forkserver.ENV: str(tmp_path)})
    assert child is None and "fc.sock" in why
    child, why = forkserver.fork("fc", ["--help"], {})
    assert child is None and why == "no fork server"


def test_a_world_forks_its_flight_controllers_from_a_server_of_its_own(tmp_path):
    """``up --count N`` without a fork server around: the N FCs are forked from one server the
    world starts (one import of the FC's code), which goes with the world."""
    from gcs_tools.client.fleet import launch_fleet, shutdown_fleet
    env = {k: v for k, v in os.environ.items() if k != forkserver.ENV}
    vs = launch_fleet(3, seed=0, env=env, state_dir=str(tmp_path / "s"), log_path=str(tmp_path / "up.log"))
    try:
        pids, up = fleet_pids(vs[0]), vs[0].process.pid
        assert _ppid(pids["plant"]) == up  # one plant: a new process
        parents = {_ppid(pids[f"fc{i}"]) for i in range(3)}
        assert len(parents) == 1 and up not in parents, (parents, up)
        server = parents.pop()
        assert _ppid(server) == up
        vs[0].run_for(1.0)
        assert [round(v.sim_time_s, 3) for v in vs] == [1.0, 1.0, 1.0]
    finally:
        shutdown_fleet(vs)
    assert _gone(server, 10.0)
    assert "fork server not used" not in (tmp_path / "up.log").read_text()


def test_servers_are_started_unless_some_serve_and_a_failure_to_start_is_said(servers, monkeypatch):
    said = []
    assert forkserver.start_unless_serving(servers.directory, said.append) is None and not said  # those serve

    def fails(**kw):
        raise RuntimeError("the fc fork server did not start (exit code 1)")
    monkeypatch.setattr(forkserver, "start", fails)
    assert forkserver.start_unless_serving(None, said.append, ("fc",)) is None
    assert said == ["the fc fork server did not start (exit code 1): new processes instead"]
