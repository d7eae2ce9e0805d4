"""The FC's memory under a stream of ground messages: what the 30-minute soak (``quad-sitl bench
--soak``) shows as VmRSS, here as CPython's allocated blocks, in a fresh interpreter (the state of
CPython's free lists in this one depends on the tests before)."""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap

# Through the FC shell's own ground path (its GCS socket, the parser, Services.handle): the blocks
# allocated after the first 500 of each kind of message and after 3000 more.
_PROBE = textwrap.dedent("""
    import json, math, socket, sys, time
    from fc_firmware.firmware import Firmware
    from fc_firmware.shell.loop import FcShell
    from simlink import mavlink
    fc = FcShell(Firmware(), 1, ("127.0.0.1", 9), ("127.0.0.1", 0), ("127.0.0.1", 0), [], [], log=lambda s: None)
    dest = fc.gcs.sock.getsockname()
    cli = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    cli.bind(("127.0.0.1", 0))
    mav = mavlink.MAVLink(None, 255, 190)
    M = mavlink
    kinds = {
        "rates": lambda k: M.MAVLink_set_attitude_target_message(
            0, 1, 1, 128 | 64, [1, 0, 0, 0], 0.0, 0.0, math.radians(10.0 if (k // 250) % 2 else -10.0), 0.0),
        "attitude": lambda k: M.MAVLink_set_attitude_target_message(
            0, 1, 1, 7, [math.cos(0.001 * k), 0, 0, math.sin(0.001 * k)], 0.0, 0.0, 0.0, 0.5),
        "position": lambda k: M.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, M.MAV_FRAME_LOCAL_NED, 2552, 0.01 * k, 0.0, -5.0, 0, 0, 0, 0, 0, 0, 0.0, 0.0),
    }
    out = {}
    for name, make in kinds.items():
        marks = []
        for k in range(3501):
            if k in (500, 3500):
                marks.append(sys.getallocatedblocks())
            cli.sendto(make(k).pack(mav), dest)
            fc._drain_ground(fc.gcs, time.monotonic())
            try:
                while True:
                    cli.recv(65536, socket.MSG_DONTWAIT)
            except BlockingIOError:
                pass
        out[name] = marks[1] - marks[0]
    out["taken"] = fc.fw.sp.ob_have_sp
    print(json.dumps(out))
""")


def test_the_fc_keeps_no_memory_per_setpoint():
    """3000 setpoints of each kind leave the FC's allocated blocks where they were.  Made with
    tuple(generator), the setpoint's rates grew CPython's free list of 3-tuples by one per
    setpoint up to its 2000 (the soak's FC: +130-150 kB in its first 40 simulated minutes)."""
    r = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert got.pop("taken") is True  # the setpoints were taken, not refused
    for kind, blocks in got.items():
        assert blocks < 100, (kind, got)  # before: ~2000 for the rates
