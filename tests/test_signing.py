"""MAVLink 2 signing end to end: with --signing-key the FC signs its telemetry, obeys clients
that sign with the key and refuses (counts in SYS_STATUS errors_count2, and answers with a
STATUSTEXT) unsigned or wrongly signed commands, setpoints and parameter writes; unsigned
HEARTBEAT and RADIO_STATUS are still read; ``quad-sitl record --signing-key`` records a signed
vehicle.

The counts are checked exactly, per case, as increments: SYS_STATUS is asked for
(REQUEST_MESSAGE, clock held) before and after a case, and the FC reads the datagrams that
reached its GCS port in order, so the answer counts everything sent before the request.
Nothing here waits for a fixed wall time except as a hang guard."""
import hashlib
import os
import select
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink

from gcs_tools.client import LinkTimeout, Vehicle, launch
from simlink.signing import SigningKeyError, load_signing_key, signing_timestamp
from test_record import read_rrd

ROOT = Path(__file__).resolve().parents[1]
REFUSED = "Unsigned or wrongly signed message refused"
HANG_S = 30.0  # wall-clock hang guard for things that come at once


def test_key_file_forms(tmp_path):
    raw = tmp_path / "raw.key"
    raw.write_bytes(bytes(range(200, 232)))
    assert load_signing_key(raw) == bytes(range(200, 232))
    hexf = tmp_path / "hex.key"
    hexf.write_text("ab" * 32 + "\n")
    assert load_signing_key(hexf) == b"\xab" * 32
    pw = tmp_path / "pass.key"
    pw.write_text("correct horse battery staple\n")
    assert load_signing_key(pw) == hashlib.sha256(b"correct horse battery staple").digest()
    (tmp_path / "empty.key").write_text("\n")
    with pytest.raises(SigningKeyError, match="empty"):
        load_signing_key(tmp_path / "empty.key")
    with pytest.raises(SigningKeyError, match="cannot read"):
        load_signing_key(tmp_path / "missing.key")


@pytest.fixture(scope="module")
def signed(tmp_path_factory):
    d = tmp_path_factory.mktemp("signing")
    key = d / "vehicle.key"
    key.write_text("quad-sitl test passphrase\n")
    v = launch(seed=8, signing_key_file=str(key))
    try:
        v.run_until(10.0)
        v.arm_when_ready()
        v.takeoff(5.0)
        v.wait_mode("AUTO.LOITER", sim_timeout_s=20.0)
        yield v, key, v.process.ports
    finally:
        v.shutdown()


def errors_count2(v) -> int:
    """SYS_STATUS errors_count2 now: the FC's answer to REQUEST_MESSAGE.  The clock is held, so
    no streamed SYS_STATUS can come in between; the FC builds the answer after reading every
    datagram that reached its GCS port before the request (one socket, read in order)."""
    assert v.clock_held
    v.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_SYS_STATUS, what="REQUEST_MESSAGE SYS_STATUS")
    m = v.pump(HANG_S, until=lambda m: m.get_type() == "SYS_STATUS")
    assert m is not None, "no SYS_STATUS after REQUEST_MESSAGE"
    return m.errors_count2


class Peer:
    """A bare UDP peer of the FC's GCS port, without the client library's heartbeats: sends
    exactly what it is given, unsigned or signed with ``key``; reads everything it receives with
    a key-less parser (which takes signed frames without checking them)."""

    def __init__(self, port: int, key: bytes | None = None, link_id: int = 7) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.connect(("127.0.0.1", port))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.tx = mavlink.MAVLink(None, 255, 190)
        if key is not None:
            self.tx.signing.secret_key = key
            self.tx.signing.sign_outgoing = True
            self.tx.signing.link_id = link_id
            self.tx.signing.timestamp = signing_timestamp()
        self.rx = mavlink.MAVLink(None, 0, 0)
        self.got: list = []

    def send(self, msg) -> None:
        self.sock.send(msg.pack(self.tx))
        self.tx.seq = (self.tx.seq + 1) % 256

    def drain(self) -> list:
        """Everything that has reached the socket (nothing waited for)."""
        while True:
            try:
                data = self.sock.recv(65535)
            except (BlockingIOError, InterruptedError):
                return self.got
            except OSError:  # ICMP from an earlier send
                continue
            self.got += [m for m in (self.rx.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]

    def wait_for(self, pred, wall_s: float = HANG_S):
        """The first message received (already, or within ``wall_s``: a hang guard) for which pred holds."""
        deadline = time.monotonic() + wall_s
        seen = 0
        while True:
            self.drain()
            for m in self.got[seen:]:
                if pred(m):
                    return m
            seen = len(self.got)
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            select.select([self.sock], [], [], min(left, 0.1))

    def types(self) -> set[str]:
        return {m.get_type() for m in self.drain()}

    def texts(self) -> list[str]:
        """STATUSTEXTs received, MAVLink 2 chunks (same id) joined."""
        out, parts = [], {}
        for m in self.drain():
            if m.get_type() != "STATUSTEXT":
                continue
            t = m.text if isinstance(m.text, str) else bytes(m.text).decode("ascii", "replace")
            t = t.rstrip("\0")
            if not m.id:
                out.append(t)
                continue
            parts.setdefault(m.id, []).append(t)
            if len(t) < 50:
                out.append("".join(parts.pop(m.id)))
        return out

    def refusals(self) -> int:
        return sum(REFUSED in t for t in self.texts())

    def close(self) -> None:
        self.sock.close()


def _signed_frame(m) -> bool:
    """The frame carries a signature (MAVLINK_IFLAG_SIGNED; a key-less parser does not check it)."""
    buf = bytes(m.get_msgbuf())
    return buf[0] == 0xFD and bool(buf[2] & 1) and len(buf) == 12 + buf[1] + 13


def _gcs_heartbeat():
    return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                             mavlink.MAV_STATE_ACTIVE, 3)


def test_signed_client_flies_and_telemetry_is_signed(signed):
    v, _, _ = signed
    n0 = errors_count2(v)
    seen = []
    v.add_listener(lambda m: seen.append(m.get_signed()) if m.get_type() in ("ATTITUDE", "HEARTBEAT") else None)
    v.run_for(1.0)
    assert abs(v.altitude - 5.0) < 0.3
    assert v.set_param("ALT_P", 1.1) == pytest.approx(1.1)
    assert seen and all(seen), "telemetry not signed"
    assert errors_count2(v) == n0, "a correctly signed client's messages were counted as refused"


@pytest.mark.parametrize("other_key", [None, "not the vehicle's key\n"], ids=["unsigned", "wrong-key"])
def test_unsigned_or_wrongly_signed_commands_are_refused(signed, other_key):
    v, _, ports = signed
    bad = Peer(ports["fc_gcs"], None if other_key is None else hashlib.sha256(other_key.encode()).digest())
    try:
        before_mode = v.mode_name
        alt_p = v.get_param("ALT_P")
        n0 = errors_count2(v)
        bad.send(mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                      0, 21196, 0, 0, 0, 0, 0))  # forced DISARM
        bad.send(mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 128 | 64, [1, 0, 0, 0], 5.0, 5.0, 0, 0))
        bad.send(mavlink.MAVLink_param_set_message(1, 1, b"ALT_P", 9.0, mavlink.MAV_PARAM_TYPE_REAL32))
        # one refusal counted per message refused for its signature
        assert errors_count2(v) - n0 == 3
        # the FC answered nothing but the refusal (once: at most one per peer per simulated second),
        # and did not make the sender a peer (no telemetry)
        assert bad.refusals() == 1, bad.texts()
        got = bad.types()
        assert not got & {"COMMAND_ACK", "PARAM_VALUE", "ATTITUDE", "HEARTBEAT"}, got
        v.run_for(1.5)
        assert v.armed and v.mode_name == before_mode
        assert v.get_param("ALT_P") == pytest.approx(alt_p) and alt_p != pytest.approx(9.0)
        # more than a simulated second later the next refusal is said again
        bad.send(mavlink.MAVLink_param_request_read_message(1, 1, b"ALT_P", -1))
        assert errors_count2(v) - n0 == 4
        assert bad.refusals() == 2, bad.texts()
        assert "PARAM_VALUE" not in bad.types()
    finally:
        bad.close()


def test_a_client_without_the_key_reads_but_cannot_command(signed):
    """The client library without the key: the signed telemetry reads (heartbeat, texts), a
    command gets no ack (LinkTimeout) and the refusal arrives as a STATUSTEXT."""
    v, _, ports = signed
    n0 = errors_count2(v)
    bad = Vehicle.connect(f"udpout:127.0.0.1:{ports['fc_gcs']}", timeout=HANG_S, ack_timeout=0.5, retries=1)
    try:
        assert bad.target_system == 1 and bad.armed  # its unsigned heartbeats made it a peer
        with pytest.raises(LinkTimeout):
            bad.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196, what="forced DISARM")
        assert errors_count2(v) - n0 == 1  # the one try (retries=1); its heartbeats are not counted
        if not any(REFUSED in t for t in bad.texts()):
            bad.pump(HANG_S, until=lambda m: any(REFUSED in t for t in bad.texts()))
        assert sum(REFUSED in t for t in bad.texts()) == 1, bad.texts()
        v.run_for(0.5)
        assert v.armed
    finally:
        bad.close()


def test_unsigned_heartbeat_and_radio_status_are_still_read(signed):
    """A new peer that sends only an unsigned HEARTBEAT, or only an unsigned RADIO_STATUS, is
    read: the FC serves it its (signed) telemetry, counts nothing and refuses nothing.  The
    control, a peer sending only an unsigned PARAM_REQUEST_READ, is refused and not served."""
    v, _, ports = signed
    hb, radio, control = (Peer(ports["fc_gcs"]) for _ in range(3))
    try:
        n0 = errors_count2(v)
        hb.send(_gcs_heartbeat())
        radio.send(mavlink.MAVLink_radio_status_message(200, 190, 100, 90, 80, 0, 0))
        control.send(mavlink.MAVLink_param_request_read_message(1, 1, b"ALT_P", -1))
        assert errors_count2(v) - n0 == 1  # the control's request only
        v.run_for(0.2)
        for p in (hb, radio):
            att = p.wait_for(lambda m: m.get_type() == "ATTITUDE")
            assert att is not None, f"peer {p.port} not served: {p.types()}"
            assert att.get_srcSystem() == 1 and _signed_frame(att)
            assert p.refusals() == 0, p.texts()
        # everything for the control went out before the ticks whose ATTITUDE the others have now
        assert control.refusals() == 1, control.texts()
        assert not control.types() & {"ATTITUDE", "HEARTBEAT", "PARAM_VALUE"}, control.types()
        log = Path(v.process.log_path).read_text(errors="replace")
        for p in (hb, radio):
            assert f"GCS peer 127.0.0.1:{p.port}" in log, v.process.log_tail()
        assert f"GCS peer 127.0.0.1:{control.port}" not in log
        assert errors_count2(v) - n0 == 1
    finally:
        for p in (hb, radio, control):
            p.close()


def test_gcs_command_line_with_the_key(signed):
    v, key, ports = signed
    v.set_param("ALT_P", 1.1)
    r = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "gcs", "--connect", f"127.0.0.1:{ports['fc_gcs']}",
                        "--signing-key", str(key), "param", "get", "ALT_P"],
                       capture_output=True, text=True, timeout=60, env={**os.environ, "MAVLINK20": "1"})
    assert r.returncode == 0, r.stdout + r.stderr
    assert "1.1" in r.stdout
    n0 = errors_count2(v)
    r = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "gcs", "--connect", f"127.0.0.1:{ports['fc_gcs']}",
                        "--timeout", "3", "param", "set", "ALT_P", "2.0"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode != 0  # without the key: no answer to the write
    assert v.get_param("ALT_P") == pytest.approx(1.1)
    assert errors_count2(v) - n0 >= 1  # its requests (as many as the client's tries) refused


def _record(*args) -> list[str]:
    return [sys.executable, "-m", "gcs_tools.cli", "record", *map(str, args)]


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["PYTHONUNBUFFERED"] = "1"
    env["MAVLINK20"] = "1"
    return env


def test_record_with_the_key(signed, tmp_path):
    """`record --connect --signing-key`: its stream requests are obeyed (none refused, none
    counted; the truth stream, sent only on request, is in the file) and it records telemetry."""
    v, key, ports = signed
    rrd = tmp_path / "signed.rrd"
    n0 = errors_count2(v)
    rec = subprocess.Popen(_record("--connect", f"127.0.0.1:{ports['fc_gcs']}", "--signing-key", key, "--out", rrd,
                                   "--timeout", 60, "--idle-timeout", 0), stderr=subprocess.PIPE, text=True,
                           env=_env())
    try:
        line = rec.stderr.readline()  # "recording system 1 via ..." once its streams are set
        assert "recording system 1" in line, line + (rec.stderr.read() if rec.poll() is not None else "")
        t0 = v.clock_time_s
        v.run_for(2.0)
        t1 = v.clock_time_s
        assert errors_count2(v) == n0, "the signed recorder's messages were refused"
        rec.terminate()
        _, err = rec.communicate(timeout=60)
        assert rec.returncode == 0, err
        assert "SIGTERM: received" in err, err
    finally:
        if rec.poll() is None:
            rec.kill()
            rec.wait()
    rows, texts = read_rrd(rrd)
    assert not [t for t in texts if "refused" in t], texts
    for e in ("/world/vehicle", "/altitude/true", "/rates/roll/measured", "/motors/1/command", "/attitude/roll/estimate"):
        # 50 Hz streams over the simulated time recorded (±20 %)
        assert abs(rows.get(e, 0) - 50 * (t1 - t0)) <= 0.2 * 50 * (t1 - t0), (e, rows.get(e), t1 - t0, sorted(rows))


def test_record_without_the_key_or_with_a_wrong_one(signed, tmp_path):
    """Without the key the recorder still reads the signed telemetry, but every stream request
    it sends is refused and counted; with a wrong key it cannot read the telemetry at all."""
    from gcs_tools.recorder import STREAMS_HZ, MavlinkRecorder

    v, _, ports = signed
    n0 = errors_count2(v)
    bad = Vehicle.connect(f"udpout:127.0.0.1:{ports['fc_gcs']}", timeout=HANG_S, ack_timeout=0.3, retries=1)
    try:
        recorder = MavlinkRecorder()
        bad.add_listener(recorder)
        recorder.request_streams(bad, wall_timeout=1.0)
        # its REQUEST_MESSAGE AUTOPILOT_VERSION unanswered (so the standard streams), these all at
        # once, every one refused for its signature; with no answer at all the recorder does not
        # ask again one by one (that took ~45 s), it records the default streams
        assert errors_count2(v) - n0 == len(STREAMS_HZ) + 1
        events = [text for _, text, _ in recorder.log.events]
        assert any("no answer to any stream request" in t for t in events), events
        assert not [t for t in events if t.startswith("recorder: stream ")], events
        n_before = recorder.received
        v.run_for(0.2)
        assert bad.pump(HANG_S, until=lambda m: m.get_type() == "ATTITUDE") is not None
        assert recorder.received > n_before
    finally:
        bad.close()
    other = tmp_path / "other.key"
    other.write_text("not the vehicle's key\n")
    r = subprocess.run(_record("--connect", f"127.0.0.1:{ports['fc_gcs']}", "--signing-key", other,
                               "--out", tmp_path / "x.rrd", "--timeout", 3), capture_output=True, text=True,
                       timeout=120, env=_env())
    assert r.returncode == 1 and "no heartbeat" in r.stderr, r.stderr
    assert errors_count2(v) - n0 == len(STREAMS_HZ) + 1  # it sent only heartbeats (read, not counted)


def test_a_forged_signature_cannot_lock_the_real_client_out():
    """A sender without the key using the client's link id and ids with a future timestamp."""
    from simlink import signing
    key = b"k" * 32
    fc_tx, fc_rx = mavlink.MAVLink(None, 1, 1), mavlink.MAVLink(None, 0, 0)
    signing.enable(fc_tx, fc_rx, key, 1)
    good_tx = mavlink.MAVLink(None, 255, 190)
    signing.enable(good_tx, mavlink.MAVLink(None, 0, 0), key, 190)
    evil_tx = mavlink.MAVLink(None, 255, 190)
    signing.enable(evil_tx, mavlink.MAVLink(None, 0, 0), b"x" * 32, 190)
    evil_tx.signing.timestamp += 10 ** 9  # far in the future
    cmd = mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    with pytest.raises(mavlink.MAVError, match="Invalid signature"):
        fc_rx.decode(bytearray(cmd.pack(evil_tx)))
    assert signing.rejected(fc_rx) == 1
    assert fc_rx.decode(bytearray(cmd.pack(good_tx))).command == 400
    assert signing.rejected(fc_rx) == 1
