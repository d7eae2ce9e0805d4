"""Recording end to end: ``quad-sitl up --rerun/--tlog`` (the recorder as a third process) and
``quad-sitl record`` attached to a running vehicle; the .rrd read back with rerun's RrdReader,
the .tlog with pymavlink.

Sample counts are checked against the simulated time recorded (50 Hz streams ± 20 %), never
against the wall clock.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import rerun.chunk as rc

from gcs_tools.client import free_udp_port, free_udp_ports, launch
from gcs_tools.recorder import FLIGHT_STREAMS_HZ

ROOT = Path(__file__).resolve().parents[1]
ENTITIES_50HZ = ["/world/vehicle", "/rates/roll/measured", "/altitude/true", "/motors/1/command", "/motors/1/rpm",
                 "/motors/4/rpm", "/pid/roll/p", "/pid/climb/i"]


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _cli(*args) -> list[str]:
    return [sys.executable, "-m", "gcs_tools.cli", *map(str, args)]


def _ports(tmp_path) -> list[str]:
    """`up` options that keep this vehicle off every default port."""
    gcs, api, sim, fc_gcs, fc_api = free_udp_ports(5)
    return ["--gcs", f"127.0.0.1:{gcs}", "--api", f"127.0.0.1:{api}",
            "--sim-port", sim, "--gcs-port", fc_gcs, "--api-port", fc_api,
            "--state-dir", tmp_path / "state", "--wipe"]


def _state(tmp_path) -> str:
    d = tmp_path / "state"
    d.mkdir(exist_ok=True)
    return str(d)


def read_rrd(path) -> tuple[dict[str, int], list[str]]:
    """(rows per entity, /events texts)."""
    rows: dict[str, int] = {}
    texts: list[str] = []
    for ch in rc.RrdReader(str(path)).stream():
        e = str(ch.entity_path)
        rows[e] = rows.get(e, 0) + ch.num_rows
        if e == "/events":
            b = ch.to_record_batch()
            if "TextLog:text" in b.schema.names:
                texts += [t for row in b.column("TextLog:text").to_pylist() for t in (row or [])]
    return rows, texts


def read_tlog(path) -> Counter:
    from pymavlink import mavutil
    m = mavutil.mavlink_connection(str(path))
    c: Counter = Counter()
    while True:
        msg = m.recv_match()
        if msg is None:
            break
        c[(msg.get_type(), msg.get_srcSystem())] += 1
    return c


def check_recording(rows: dict, sim_s: float, tol: float = 0.2) -> None:
    for e in ENTITIES_50HZ + ["/battery/voltage", "/events", "/world/trail", "/attitude/roll/true",
                              "/rates/roll/setpoint", "/pid/roll/p"]:
        assert rows.get(e, 0) > 0, f"{e} missing; have {sorted(rows)}"
    for e in ENTITIES_50HZ:
        assert abs(rows[e] - 50 * sim_s) <= tol * 50 * sim_s, (e, rows[e], sim_s)
    assert abs(rows["/battery/voltage"] - 10 * sim_s) <= tol * 10 * sim_s + 2, rows["/battery/voltage"]


def test_up_rerun_and_tlog_record_the_whole_flight(tmp_path):
    rrd, tlog = tmp_path / "flight.rrd", tmp_path / "flight.tlog"
    r = subprocess.run(_cli("up", "--speed", "max", "--duration", 20, "--rerun", rrd, "--tlog", tlog,
                            *_ports(tmp_path)), capture_output=True, text=True, timeout=90, env=_env())
    assert r.returncode == 0, r.stderr[-3000:]
    assert "recorder pid" in r.stderr and "lost 0 " in r.stderr and " 0 samples missing" in r.stderr, r.stderr[-3000:]
    rows, texts = read_rrd(rrd)
    check_recording(rows, 20.0, tol=0.05)  # held until the streams were set: all of it at 50 Hz
    assert "disarmed" in texts and "mode MANUAL" in texts, texts
    assert any(t.startswith("recorder: received") and "lost 0" in t for t in texts), texts
    c = read_tlog(tlog)
    # quad-sitl's FC: the flight array at 50 Hz, ATTITUDE at its default 20 Hz
    assert c[("HEARTBEAT", 1)] >= 20 and c[("DEBUG_FLOAT_ARRAY", 1)] >= 990, c.most_common(8)
    assert 390 <= c[("ATTITUDE", 1)] <= 410, c.most_common(8)
    # the recorder's own messages: a heartbeat, REQUEST_MESSAGE AUTOPILOT_VERSION, a
    # SET_MESSAGE_INTERVAL per stream, the clock's release
    assert c[("HEARTBEAT", 255)] >= 1 and c[("COMMAND_LONG", 255)] >= len(FLIGHT_STREAMS_HZ) + 2


def test_up_rerun_with_a_client_flying_the_held_clock(tmp_path):
    rrd = tmp_path / "held.rrd"
    v = launch(speed="max", hold=True, state_dir=_state(tmp_path), extra_args=["--rerun", rrd])
    try:
        v.run_for(1.0)  # the recorder does not block a held clock
        v.arm_when_ready(sim_timeout_s=10.0)
        v.takeoff(3.0)
        v.wait_until(lambda s: abs(s.altitude - 3.0) <= 0.3, sim_timeout_s=20.0, what="3 m")
        v.send_rates_dps(0.0, 0.0, 30.0)
        v.set_mode("OFFBOARD")
        v.run_for(2.0)
        v.land()
        v.wait_until(lambda s: not s.armed, sim_timeout_s=60.0, what="landed")
        t_end = v.clock_time_s
        assert "recorder pid" in Path(v.process.log_path).read_text()
    finally:
        v.shutdown()  # SIGTERM to up: plant and FC first, then the recorder writes the file
    log = Path(v.process.log_path).read_text()
    assert "quad-sitl record: SIGTERM: received" in log, log[-3000:]
    rows, texts = read_rrd(rrd)
    check_recording(rows, t_end)
    assert rows["/rates/yaw/setpoint"] > 0
    for t in ("armed", "mode AUTO.TAKEOFF", "mode OFFBOARD", "mode AUTO.LAND", "disarmed"):
        assert t in texts, (t, texts)
    # other peers' COMMAND_ACKs take sequence numbers too (lost > 0 here), but no sample is missing
    assert any("recorder: received" in t and " 0 samples missing" in t for t in texts), texts


def test_record_attaches_to_a_running_vehicle(tmp_path):
    """`record --connect` to the FC's GCS port of a vehicle whose clock a client holds; SIGINT ends it."""
    rrd, tlog = tmp_path / "attached.rrd", tmp_path / "attached.tlog"
    v = launch(speed="max", hold=True, state_dir=_state(tmp_path))
    rec = None
    try:
        v.run_for(0.5)
        rec = subprocess.Popen(_cli("record", "--connect", f"127.0.0.1:{v.process.ports['fc_gcs']}", "--out", rrd,
                                    "--tlog", tlog, "--timeout", 30), stderr=subprocess.PIPE, text=True, env=_env())
        line = rec.stderr.readline()  # "recording system 1 via ... from t = ..." once the streams are set
        assert "recording system 1" in line, line + rec.stderr.read() if rec.poll() is not None else line
        t0 = v.clock_time_s
        v.run_for(10.0)
        v.pump(0.2)
        t1 = v.clock_time_s
        rec.send_signal(signal.SIGINT)
        _, err = rec.communicate(timeout=30)
        assert rec.returncode == 0, err
        assert "SIGINT: received" in err, err
    finally:
        if rec is not None and rec.poll() is None:
            rec.kill()
            rec.wait()
        v.shutdown()
    rows, texts = read_rrd(rrd)
    check_recording(rows, t1 - t0)
    assert any("recorder: received" in t for t in texts), texts
    c = read_tlog(tlog)
    # the flight array at 50 Hz (the truth in it: no HIL_STATE_QUATERNION asked for)
    assert c[("HEARTBEAT", 1)] >= 5 and c[("DEBUG_FLOAT_ARRAY", 1)] >= 400, c.most_common(8)


def test_record_duration_and_listen(tmp_path):
    """`record --listen` on an extra --gcs address of a free-running vehicle, stopped by --duration."""
    rrd = tmp_path / "listen.rrd"
    port = free_udp_port()
    rec = subprocess.Popen(_cli("record", "--listen", f"127.0.0.1:{port}", "--out", rrd, "--duration", 3,
                                "--timeout", 60), stderr=subprocess.PIPE, text=True, env=_env())
    v = None
    try:
        v = launch(speed="5", hold=False, state_dir=_state(tmp_path),
                   extra_args=["--gcs", f"127.0.0.1:{port}"])
        _, err = rec.communicate(timeout=60)
        assert rec.returncode == 0, err
        assert "--duration 3 s reached" in err, err
    finally:
        if rec.poll() is None:
            rec.kill()
            rec.wait()
        if v is not None:
            v.shutdown()
    rows, _ = read_rrd(rrd)
    # from the moment the streams were set to 3 s later (the first samples may come at default rates)
    for e in ENTITIES_50HZ:
        assert 120 <= rows[e] <= 180, (e, rows[e])


def test_no_vehicle_and_bad_sinks_are_clear_errors(tmp_path):
    for _ in range(3):  # a free port may be taken by another test's process before `record` binds it
        port = free_udp_port()
        r = subprocess.run(_cli("record", "--listen", f"127.0.0.1:{port}", "--out", tmp_path / "x.rrd",
                                "--timeout", 1), capture_output=True, text=True, timeout=60, env=_env())
        if "Address already in use" not in r.stderr:
            break
    assert r.returncode == 1 and f"no heartbeat from 127.0.0.1:{port} (listening) within 1 s" in r.stderr, r.stderr
    r = subprocess.run(_cli("record", "--listen", f"127.0.0.1:{port}"), capture_output=True, text=True, timeout=60,
                       env=_env())
    assert r.returncode == 2 and "nothing to write" in r.stderr
    env = _env()
    env.pop("DISPLAY", None)
    env.pop("WAYLAND_DISPLAY", None)
    r = subprocess.run(_cli("up", "--rerun-spawn", *_ports(tmp_path)), capture_output=True, text=True, timeout=60,
                       env=env)
    assert r.returncode == 2 and "--rerun-spawn: no display" in r.stderr, r.stderr
    dead = free_udp_port()
    r = subprocess.run(_cli("up", "--rerun-connect", f"rerun+http://127.0.0.1:{dead}/proxy", *_ports(tmp_path)),
                       capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 2 and "no Rerun viewer at" in r.stderr, r.stderr
    r = subprocess.run(_cli("up", "--rerun", tmp_path / "no" / "dir" / "x.rrd", *_ports(tmp_path)),
                       capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 2 and "does not exist" in r.stderr, r.stderr


def test_recorder_counts_sequence_gaps_and_missing_stream_samples():
    from gcs_tools.client import mavlink
    from gcs_tools.recorder import MavlinkRecorder

    enc = mavlink.MAVLink(None, 1, 1)
    dec = mavlink.MAVLink(None, 255, 0)
    rec = MavlinkRecorder()
    rec._stream_t = {}  # as after request_streams
    for k in range(100):
        buf = mavlink.MAVLink_attitude_message(k * 20, 0, 0, 0, 0, 0, 0).pack(enc)
        enc.seq = (enc.seq + 1) % 256
        if k not in (10, 11, 50):  # three messages never arrive
            rec(dec.decode(bytearray(buf)))
    assert rec.received == 97 and rec.lost == 3 and rec.missing == 3
    assert rec.log.count("/rates/roll/measured") == 97


def test_recorder_orients_the_estimated_pose_from_attitude():
    from gcs_tools.client import mavlink
    from gcs_tools.recorder import MavlinkRecorder
    from plant.rigid_body import quat_to_euler

    rec = MavlinkRecorder()
    rec(mavlink.MAVLink_attitude_message(1000, 0.3, -0.2, 1.1, 0, 0, 0))
    rec(mavlink.MAVLink_local_position_ned_message(1000, 1.0, 2.0, -5.0, 0, 0, 0))
    ts, ps, qs = rec.log.poses["/world/estimate"]
    x, y, z, w = qs[-1]
    assert ts == [1.0] and ps == [(1.0, 2.0, -5.0)]
    # the angles as MAVLink carries them (float32): the recorder reads every message as sent
    wire = tuple(float(np.float32(a)) for a in (0.3, -0.2, 1.1))
    assert quat_to_euler(w, x, y, z) == pytest.approx(wire, abs=1e-9)


def test_recorder_joins_a_long_statustext_into_one_event():
    """A STATUSTEXT longer than 50 characters comes in chunks with one id: one event, whole."""
    from pymavlink.dialects.v20 import common as mavlink

    from gcs_tools.recorder import MavlinkRecorder
    rec = MavlinkRecorder()
    mav = mavlink.MAVLink(None, 1, 1)
    text = "Unsigned or wrongly signed message refused (signing is on)"
    chunks = [text[:50].encode(), text[50:].encode()]
    for seq, c in enumerate(chunks):
        buf = mavlink.MAVLink_statustext_message(4, c, 7, seq).pack(mav)
        rec(mav.parse_char(buf))
    rec(mav.parse_char(mavlink.MAVLink_statustext_message(6, b"short one", 0, 0).pack(mav)))
    assert [e[1] for e in rec.log.events] == [text, "short one"]
