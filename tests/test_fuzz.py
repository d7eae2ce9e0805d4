"""Fuzz every UDP port of a hovering vehicle with 100,000 random and mutated datagrams, one port
after the other: no process dies or stalls, the vehicle keeps its altitude, a valid peer is still
served, and each port's discarded datagrams are counted in the FC's SYS_STATUS errors_comm."""
import math
import os
import random
import socket
import threading
import time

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
    """(datagram, malformed) pairs: random bytes, bit flips, truncations, a wrong length field and
    unknown ids are malformed; valid frames with random payloads (alone or glued) are not."""
    while True:
        kind = rng.randrange(6)
        t = rng.choice(templates)
        if kind == 0:  # random bytes
            yield bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))), True
        elif kind == 1:  # bit flips (bad CRC)
            b = bytearray(t)
            for _ in range(rng.randrange(1, 4)):
                b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            yield bytes(b), True
        elif kind == 2:  # truncated
            yield t[:rng.randrange(1, len(t))], True
        elif kind == 3:  # wrong length field
            b = bytearray(t)
            b[1] = rng.choice([x for x in range(256) if x != t[1]])
            yield bytes(b), True
        elif kind == 4:  # unknown message id
            b = bytearray(t)
            b[7:10] = rng.randrange(20000, 2 ** 24).to_bytes(3, "little")
            yield bytes(b), True
        else:  # a valid frame with random payload, or several glued together
            yield b"".join(rng.choice(templates) for _ in range(rng.randrange(1, 4))), False


def _udp_drops(port: int) -> int:
    """Datagrams the kernel dropped (receive buffer full) for the UDP socket bound to ``port``."""
    total = 0
    with open("/proc/net/udp") as f:
        next(f)
        for line in f:
            cols = line.split()
            if int(cols[1].split(":")[1], 16) == port:
                total += int(cols[-1])
    return total


def _errors_comm(v) -> int:
    v.request_message("SYS_STATUS")
    return v.messages["SYS_STATUS"].errors_comm


PER_PORT = 15_000  # each port alone, checked exactly: 3 × 15,000 × ~5/6 malformed stays under 65,535


def test_fuzz_each_port_during_hover():
    """15,000 datagrams to each port in turn, then the remaining 55,000 to all three: each port's
    garbage is counted in the FC's SYS_STATUS errors_comm (the plant reports what its simulator
    port dropped), so a port whose errors are not counted fails its own phase; the uint16 counter
    then saturates at 65,535 (it does not wrap)."""
    v = launch(seed=5)
    try:
        v.run_until(10.0)
        v.arm_when_ready()
        v.takeoff(10.0)
        v.wait_altitude(10.0, 0.3, sim_timeout_s=30.0)
        v.wait_mode("AUTO.LOITER", sim_timeout_s=10.0)
        ports = v.process.ports
        rng = random.Random(1234)
        templates = _valid_templates(rng)
        assert len(templates) > 100
        gen = _datagrams(rng, templates)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        alts = []
        sent_total = malformed_total = 0
        phases = [(("fc_gcs",), PER_PORT), (("fc_api",), PER_PORT), (("sim",), PER_PORT),
                  (("fc_gcs", "fc_api", "sim"), N_DATAGRAMS - 3 * PER_PORT)]
        for keys, n in phases:
            targets = [("127.0.0.1", ports[k]) for k in keys]
            before = _errors_comm(v)
            drops_before = sum(_udp_drops(ports[k]) for k in keys)
            stop = threading.Event()
            counts = [0, 0]

            def fuzz():
                while counts[0] < n and not stop.is_set():
                    for _ in range(100):
                        data, bad = next(gen)
                        try:
                            sock.sendto(data, targets[counts[0] % len(targets)])
                        except OSError:
                            continue
                        counts[0] += 1
                        counts[1] += bad
                    time.sleep(0.002)  # let the vehicle read: a flood the kernel drops tests nothing

            th = threading.Thread(target=fuzz, daemon=True)
            th.start()
            try:
                while th.is_alive():
                    v.run_for(0.5)
                    alts.append(v.altitude)
                    assert v.process.alive, v.process.log_tail()
            finally:
                stop.set()
                th.join()
            v.run_for(1.0)
            sent, malformed = counts
            sent_total += sent
            malformed_total += malformed
            counted = _errors_comm(v) - before
            if len(keys) > 1:
                assert _errors_comm(v) == 65535  # saturated, not wrapped
                continue
            dropped = _udp_drops(ports[keys[0]]) - drops_before
            # the simulator port drops every datagram not from the FC (valid frames included);
            # the ground ports count the malformed ones and serve the valid ones
            expected = sent if keys == ("sim",) else malformed
            assert expected - dropped - 0.01 * sent <= counted <= expected, (keys, sent, malformed, dropped, counted)
        sock.close()
        assert sent_total >= N_DATAGRAMS
        assert v.process.alive, v.process.log_tail()
        assert v.armed and v.mode_name == "AUTO.LOITER"
        assert all(abs(a - 10.0) < 0.5 for a in alts), (min(alts), max(alts))
        # a valid peer is still served
        assert v.get_param("ALT_P") > 0
        m = v.messages["ATTITUDE"]
        assert all(math.isfinite(x) for x in (m.roll, m.pitch, m.yaw))
        v.land()
        v.wait_disarmed(sim_timeout_s=40.0)
    finally:
        v.shutdown()
