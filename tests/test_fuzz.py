"""Fuzz every UDP port of a hovering vehicle with 100,000 random and mutated datagrams: no
process dies or stalls, the vehicle keeps its altitude, a valid peer is still served, and the
discarded datagrams are counted (SYS_STATUS errors_comm)."""
import math
import os
import random
import socket
import threading

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from gcs_tools.client import launch  # noqa: E402

N_DATAGRAMS = 100_000
FOREIGN_SYSID = 99  # valid frames with random payloads are addressed to another vehicle


def _valid_templates(rng: random.Random):
    """Packed frames of many message types, with random field values (valid CRC)."""
    mav = mavlink.MAVLink(None, srcSystem=200, srcComponent=1)
    out = []
    for name, cls in sorted(vars(mavlink).items()):
        if not (name.startswith("MAVLink_") and name.endswith("_message")) or cls is mavlink.MAVLink_message:
            continue
        try:
            args = []
            for fname, ftype, alen in zip(cls.fieldnames, cls.fieldtypes, cls.array_lengths):
                if fname in ("target_system", "target"):
                    v = FOREIGN_SYSID
                elif ftype == "char":
                    v = bytes(rng.randrange(32, 127) for _ in range(max(alen, 1)))
                elif ftype in ("float", "double"):
                    v = rng.choice([float("nan"), float("inf"), -1e30, rng.uniform(-1e6, 1e6)])
                else:
                    bits = int("".join(c for c in ftype if c.isdigit()) or 8)
                    v = rng.randrange(0, 2 ** bits) if ftype.startswith("uint") else rng.randrange(-2 ** (bits - 1), 2 ** (bits - 1))
                if alen and ftype != "char":
                    v = [v] * alen
                args.append(v)
            out.append(cls(*args).pack(mav))
        except Exception:
            continue
    return out


def _datagrams(rng: random.Random, templates):
    while True:
        kind = rng.randrange(6)
        t = rng.choice(templates)
        if kind == 0:  # random bytes
            yield bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
        elif kind == 1:  # bit flips (bad CRC)
            b = bytearray(t)
            for _ in range(rng.randrange(1, 4)):
                b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            yield bytes(b)
        elif kind == 2:  # truncated
            yield t[:rng.randrange(1, len(t))]
        elif kind == 3:  # wrong length field
            b = bytearray(t)
            b[1] = rng.randrange(256)
            yield bytes(b)
        elif kind == 4:  # unknown message id
            b = bytearray(t)
            b[7:10] = rng.randrange(20000, 2 ** 24).to_bytes(3, "little")
            yield bytes(b)
        else:  # a valid frame with random payload, or several glued together
            yield b"".join(rng.choice(templates) for _ in range(rng.randrange(1, 4)))


def test_fuzz_all_ports_during_hover():
    v = launch(seed=5)
    stop = threading.Event()
    sent = [0]
    try:
        v.run_until(10.0)
        v.arm_when_ready()
        v.takeoff(10.0)
        v.wait_altitude(10.0, 0.3, sim_timeout_s=30.0)
        v.wait_mode("AUTO.LOITER", sim_timeout_s=10.0)
        ports = v.process.ports
        targets = [("127.0.0.1", ports[k]) for k in ("fc_gcs", "fc_api", "sim")]
        rng = random.Random(1234)
        templates = _valid_templates(rng)
        assert len(templates) > 100
        gen = _datagrams(rng, templates)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

        def fuzz():
            import time
            while sent[0] < N_DATAGRAMS and not stop.is_set():
                for _ in range(200):
                    try:
                        sock.sendto(next(gen), targets[sent[0] % 3])
                    except OSError:
                        pass
                    sent[0] += 1
                time.sleep(0.002)  # let the vehicle read: a flood the kernel drops tests nothing

        th = threading.Thread(target=fuzz, daemon=True)
        th.start()
        alts = []
        while th.is_alive():
            v.run_for(0.5)
            alts.append(v.altitude)
            assert v.process.alive, v.process.log_tail()
        th.join()
        v.run_for(2.0)
        assert sent[0] >= N_DATAGRAMS
        assert v.process.alive, v.process.log_tail()
        assert v.armed and v.mode_name == "AUTO.LOITER"
        assert all(abs(a - 10.0) < 0.5 for a in alts), (min(alts), max(alts))
        # a valid peer is still served
        assert v.get_param("ALT_P") > 0
        v.request_message("SYS_STATUS")
        errors = v.messages["SYS_STATUS"].errors_comm
        assert errors > 10_000, errors  # most garbage arrives and is counted (kernel drops are not seen)
        m = v.messages["ATTITUDE"]
        assert all(math.isfinite(x) for x in (m.roll, m.pitch, m.yaw))
        v.land()
        v.wait_disarmed(sim_timeout_s=40.0)
    finally:
        stop.set()
        v.shutdown()
