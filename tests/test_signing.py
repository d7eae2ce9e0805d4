"""MAVLink 2 signing end to end: with --signing-key the FC signs its telemetry, obeys clients
that sign with the key and refuses (and counts) unsigned or wrongly signed commands,
setpoints and parameter writes."""
import os
import subprocess
import sys

import pytest
from pymavlink.dialects.v20 import common as mavlink

from fc_firmware.signing import SigningKeyError, load_signing_key
from gcs_tools.client import LinkTimeout, Vehicle, launch


def test_key_file_forms(tmp_path):
    raw = tmp_path / "raw.key"
    raw.write_bytes(bytes(range(200, 232)))
    assert load_signing_key(raw) == bytes(range(200, 232))
    hexf = tmp_path / "hex.key"
    hexf.write_text("ab" * 32 + "\n")
    assert load_signing_key(hexf) == b"\xab" * 32
    pw = tmp_path / "pass.key"
    pw.write_text("correct horse battery staple\n")
    import hashlib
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


def _intruder(port, key_text=None, tmp=None):
    """A second client writing to the FC's GCS port: unsigned, or signed with another key."""
    kw = {}
    if key_text is not None:
        f = tmp / "other.key"
        f.write_text(key_text)
        kw["signing_key"] = str(f)
    return Vehicle.connect(f"udpout:127.0.0.1:{port}", wait=False, ack_timeout=0.3, retries=1, **kw)


def test_signed_client_flies_and_telemetry_is_signed(signed):
    v, _, _ = signed
    seen = []
    v.add_listener(lambda m: seen.append(m.get_signed()) if m.get_type() in ("ATTITUDE", "HEARTBEAT") else None)
    v.run_for(1.0)
    assert abs(v.altitude - 5.0) < 0.3
    assert v.set_param("ALT_P", 1.1) == pytest.approx(1.1)
    assert seen and all(seen), "telemetry not signed"


@pytest.mark.parametrize("other_key", [None, "not the vehicle's key\n"])
def test_unsigned_or_wrongly_signed_commands_are_refused(signed, tmp_path, other_key):
    v, _, ports = signed
    bad = _intruder(ports["fc_gcs"], other_key, tmp_path)
    try:
        bad.target_system = 1
        before_mode = v.mode_name
        with pytest.raises(LinkTimeout):  # no ack: the FC refused to read it
            bad.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196, what="forced DISARM")
        ts = 1
        bad._send(mavlink.MAVLink_set_attitude_target_message(0, ts, 1, 128 | 64, [1, 0, 0, 0], 5.0, 5.0, 0, 0))
        bad._send(mavlink.MAVLink_param_set_message(ts, 1, b"ALT_P", 9.0, mavlink.MAV_PARAM_TYPE_REAL32))
        v.run_for(1.0)
        assert v.armed and v.mode_name == before_mode
        assert v.get_param("ALT_P") != pytest.approx(9.0)
        v.request_message("SYS_STATUS")
        assert v.messages["SYS_STATUS"].errors_count2 >= 3  # refused for their signature
    finally:
        bad.close()


def test_gcs_command_line_with_the_key(signed):
    v, key, ports = signed
    v.set_param("ALT_P", 1.1)
    r = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "gcs", "--connect", f"127.0.0.1:{ports['fc_gcs']}",
                        "--signing-key", str(key), "param", "get", "ALT_P"],
                       capture_output=True, text=True, timeout=60, env={**os.environ, "MAVLINK20": "1"})
    assert r.returncode == 0, r.stdout + r.stderr
    assert "1.1" in r.stdout
    r = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "gcs", "--connect", f"127.0.0.1:{ports['fc_gcs']}",
                        "--timeout", "3", "param", "set", "ALT_P", "2.0"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode != 0  # without the key: no answer to the write
    assert v.get_param("ALT_P") == pytest.approx(1.1)


def test_a_forged_signature_cannot_lock_the_real_client_out():
    """A sender without the key using the client's link id and ids with a future timestamp."""
    from fc_firmware import signing
    key = b"k" * 32
    fc_tx, fc_rx = mavlink.MAVLink(None, 1, 1), mavlink.MAVLink(None, 0, 0)
    signing.enable(fc_tx, fc_rx, key, 1)
    good_tx = mavlink.MAVLink(None, 255, 190)
    signing.enable(good_tx, mavlink.MAVLink(None, 0, 0), key, 190)
    evil_tx = mavlink.MAVLink(None, 255, 190)
    signing.enable(evil_tx, mavlink.MAVLink(None, 0, 0), b"x" * 32, 190)
    evil_tx.signing.timestamp += 10 ** 9  # far in the future
    cmd = mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    with pytest.raises(Exception):
        fc_rx.decode(bytearray(cmd.pack(evil_tx)))
    assert fc_rx.decode(bytearray(cmd.pack(good_tx))).command == 400
