"""The plant's compiled frame (plant.frame, simlink.mav2): compiled == interpreted (the same source
under NUMBA_DISABLE_JIT=1) bit for bit, the noise consumed in the order of the Python sensor
models it replaced (a reference written here, drawing from its own Generator), and the packer
byte for byte the codec's MAVLink 2 frame."""
from __future__ import annotations

import json
import os
import random
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from plant.faults import Fault
from plant.sim import Plant
from simlink.protocol import HIL_SENSOR_BARO, HIL_SENSOR_MAG

ROOT = Path(__file__).resolve().parents[1]

# N frames of two plants (noisy with wind and every fault kind; noise-free), the shell's
# datagrams and every sensor and truth field, as hex / repr strings
_RECORD = r"""
import json, random, sys
from plant.aero import Wind
from plant.faults import Fault
from plant.shell.loop import PlantShell
from plant.sim import Plant

out = []
for seed, noise, wind in ((3, True, Wind(mean_ned=(2.0, -1.0, 0.0), turbulence_sigma=0.5, seed=4)), (5, False, None)):
    pl = Plant(seed=seed, noise=noise, wind=wind)
    pl.place(z=-5.0, rpm=5547, q=(0.99, 0.05, -0.08, 0.1), v=(1.0, -2.0, 0.5), w=(0.2, -0.1, 0.3))
    for f in (Fault(0.3, "gyro_stuck"), Fault(0.5, "baro_frozen"), Fault(0.7, "gps_lost"),
              Fault(0.6, "motor", 2, 0.6), Fault(0.9, "clear")):
        pl.schedule_fault(f)
    sh = PlantShell(pl, 0, log=lambda s: None)
    sh.mav.seq = 250  # across the sequence wrap
    rng = random.Random(seed)
    for k in range(int(sys.argv[1])):
        out.append(sh._build_frame().hex())
        out.append(repr((pl.hil_sensor_fields(), pl.hil_state_quaternion_fields(), pl.due, pl.current_a,
                         pl.accel_world, pl.state.tolist(), pl.rpm.tolist())))
        if k == 300:
            pl.place(z=-2.0, rpm=5000, w=(0.1, 0.0, -0.2))
        pl.set_commands([0.3 + 0.2 * rng.random() for _ in range(4)])
        pl.advance(0.002 if k % 7 else 0.004)
    sh.sock.close()
print(json.dumps(out))
"""


def _record(frames: int, jit: bool) -> list[str]:
    env = dict(os.environ)
    env.pop("NUMBA_DISABLE_JIT", None)
    if not jit:
        env["NUMBA_DISABLE_JIT"] = "1"
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    r = subprocess.run([sys.executable, "-c", _RECORD, str(frames)], cwd=ROOT, env=env, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_compiled_frame_equals_interpreted_bit_for_bit():
    """Exactly equal, not to a tolerance: the compiled code does the same IEEE operations in the
    same order (no fast-math, no contraction), and calls the same libm for pow, exp, cos."""
    compiled, interpreted = _record(600, True), _record(600, False)
    assert len(compiled) == len(interpreted) == 2 * 2 * 600
    for k, (a, b) in enumerate(zip(compiled, interpreted)):
        assert a == b, f"record {k} (frame {k // 2 % 600}) differs:\n compiled    {a}\n interpreted {b}"


class _Reference:
    """The noise of the sensor models as they were in Python, on its own Generator: 4096 standard
    normals at a time, ``sigma * z`` in the order biases (gyro, accel, baro), then per frame
    accel x y z, gyro x y z, mag x y z (when sampled), baro (when sampled); GPS and battery when
    their messages are made."""

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        self.buf: list[float] = []
        self.i = 0

    def normal(self, sigma: float) -> float:
        if sigma == 0.0:
            return 0.0
        if self.i >= len(self.buf):
            self.buf = self.rng.standard_normal(4096).tolist()
            self.i = 0
        self.i += 1
        return sigma * self.buf[self.i - 1]


def _check_frame(noisy: Plant, clean: Plant, ref: _Reference, bias, stuck, frozen) -> None:
    """noisy's sensors = clean's (same truth, noise off) + bias + the reference's next draws."""
    sp = noisy.af.sensors
    ba, bg, bb = bias
    assert noisy.accel == tuple(c + b + ref.normal(sp.accel_noise) for c, b in zip(clean.accel, ba))
    if not stuck:
        assert noisy.gyro == tuple(c + b + ref.normal(sp.gyro_noise) for c, b in zip(clean.gyro, bg))
    fu = noisy.fields_updated
    assert fu == clean.fields_updated
    if fu & HIL_SENSOR_MAG:
        assert noisy.mag == tuple(c + ref.normal(sp.mag_noise) for c in clean.mag)
    if fu & HIL_SENSOR_BARO and not frozen:
        hpa = clean.baro_hpa + bb + ref.normal(sp.baro_noise_hpa)
        assert noisy.baro_hpa == hpa
        assert noisy.baro_alt_m == 44330.0 * (1.0 - (hpa / 1013.25) ** 0.190284)
    assert (noisy.gps_due, noisy.batt_due, noisy.esc_due) == (clean.gps_due, clean.batt_due, clean.esc_due)
    if noisy.gps_due:
        _check_gps(noisy, ref)
    if noisy.batt_due:
        v = max(0.0, noisy.battery.voltage + ref.normal(sp.volt_noise_v))
        i = max(0.0, noisy.battery.current + ref.normal(sp.curr_noise_a))
        m = noisy.battery_status()
        assert m.voltages[0] == min(65534, int(round(v * 1000.0 / noisy.af.battery.n_cells)))
        assert m.current_battery == min(32767, int(round(i * 100)))


def _check_gps(pl: Plant, ref: _Reference) -> None:
    import math

    from simlink.geo import ned_to_latlon
    sp = pl.af.sensors
    s = pl.state.tolist()
    e = _check_gps.err.setdefault(id(pl), [0.0, 0.0, 0.0])
    a = math.exp(-1.0 / (sp.gps_rate_hz * sp.gps_noise_tau_s))
    b = math.sqrt(1.0 - a * a)
    e[0] = a * e[0] + b * ref.normal(sp.gps_pos_noise_m)
    e[1] = a * e[1] + b * ref.normal(sp.gps_pos_noise_m)
    e[2] = a * e[2] + b * ref.normal(1.5 * sp.gps_pos_noise_m)
    x = s[0] + e[0] + ref.normal(sp.gps_pos_white_m)
    y = s[1] + e[1] + ref.normal(sp.gps_pos_white_m)
    lat, lon = ned_to_latlon(x, y, pl.home[0], pl.home[1])
    alt = pl.home[2] - s[2] + e[2] + ref.normal(1.5 * sp.gps_pos_white_m)
    vn, ve, vd = (s[3 + k] + ref.normal(sp.gps_vel_noise_mps) for k in range(3))
    g = pl.hil_gps()
    assert (g.lat, g.lon, g.alt) == (int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)))
    assert (g.vn, g.ve, g.vd) == (int(round(vn * 100)), int(round(ve * 100)), int(round(vd * 100)))


_check_gps.err = {}


def test_noise_is_consumed_in_the_python_models_order():
    """Over 3000 frames (the 4096-value block refilled twice), with a stuck gyro, a frozen baro,
    lost GPS and a re-placement: every noisy reading is the noise-free one + bias + the
    reference's next draw."""
    seed = 11
    noisy, clean = Plant(seed=seed), Plant(noise=False)
    ref = _Reference(seed)
    sp = noisy.af.sensors
    bg = tuple(ref.normal(sp.gyro_bias) for _ in range(3))
    ba = tuple(ref.normal(sp.accel_bias) for _ in range(3))
    bias = (ba, bg, ref.normal(0.5))
    assert bias == (noisy.bias.accel, noisy.bias.gyro, noisy.bias.baro_hpa)
    place = dict(z=-5.0, rpm=5547, q=(0.99, 0.05, -0.08, 0.1), v=(1.0, -2.0, 0.5), w=(0.2, -0.1, 0.3))
    _check_frame(noisy, clean, ref, bias, False, False)
    for p in (noisy, clean):
        p.place(**place)
    _check_frame(noisy, clean, ref, bias, False, False)
    faults = {400: "gyro_stuck", 700: "baro_frozen", 900: "gps_lost", 1300: "clear"}
    stuck = frozen = False
    rng = random.Random(2)
    for k in range(3000):
        if k in faults:
            for p in (noisy, clean):
                Fault(0.0, faults[k]).apply(p)
            stuck = {"gyro_stuck": True, "clear": False}.get(faults[k], stuck)
            frozen = {"baro_frozen": True, "clear": False}.get(faults[k], frozen)
        if k == 2000:
            for p in (noisy, clean):
                p.place(z=-3.0, rpm=5200, w=(0.0, 0.1, 0.0))
            _check_frame(noisy, clean, ref, bias, stuck, frozen)
        cmds = [0.33 + 0.06 * rng.random() for _ in range(4)]
        for p in (noisy, clean):
            p.set_commands(cmds)
            p.advance(0.002)
        assert noisy.state.tolist() == clean.state.tolist()
        _check_frame(noisy, clean, ref, bias, stuck, frozen)
    assert ref.rng.bit_generator.state == noisy.noise.rng.bit_generator.state  # the same blocks drawn


def test_packer_matches_the_codec_frame():
    """simlink.mav2's frame (header, trailing-zero cut, CRC-16/X.25 with crc_extra) against
    simlink.codec.mav2_frame on random payloads, zeros at the end included."""
    from simlink.mav2 import HEADER, crc16_x25, finish
    from simlink.codec import crc16, mav2_frame

    rng = random.Random(4)
    buf = np.zeros(300, dtype=np.uint8)
    for k in range(500):
        n = rng.randrange(1, 100)
        payload = bytes(rng.randrange(256) if rng.random() < 0.7 else 0 for _ in range(n))
        if k % 3 == 0:
            payload = payload[: n // 2] + bytes(n - n // 2)
        msg_id, extra, seq = rng.choice((107, 115, 0, 70000)), rng.randrange(256), rng.randrange(256)
        at = rng.randrange(0, 100)
        buf[at + HEADER:at + HEADER + n] = np.frombuffer(payload, dtype=np.uint8)
        end = finish(buf, at, msg_id, extra, n, seq, 1, 51)
        assert buf[at:end].tobytes() == mav2_frame(msg_id, bytes((extra,)), payload, seq, 1, 51), k
        assert crc16_x25(buf, at + 1, at + HEADER + n, extra) == crc16(buf[at + 1:at + HEADER + n].tobytes() + bytes((extra,)))


@pytest.mark.parametrize("dt", (0.002, 0.001))
def test_frame_path_reuses_its_buffers(dt):
    """The every-frame path writes into the plant's and shell's preallocated arrays: none is
    replaced from one frame to the next."""
    from plant.shell.loop import PlantShell

    pl = Plant(seed=1)
    pl.place(z=-5.0, rpm=5547)
    sh = PlantShell(pl, 0, log=lambda s: None)
    try:
        ids = [id(x) for x in (pl.state, pl._sn, pl._sp, pl._sc, pl._tq, pl.noise.buf, pl.noise.ns, sh._fbuf)]
        for _ in range(3000):
            pl.advance(dt)
            sh._build_frame()
        assert ids == [id(x) for x in (pl.state, pl._sn, pl._sp, pl._sc, pl._tq, pl.noise.buf, pl.noise.ns, sh._fbuf)]
    finally:
        sh.sock.close()


def test_the_one_call_frame_equals_set_commands_advance_and_pack_bit_for_bit():
    """``Plant.advance_packed`` (commands, integration and the next frame in one compiled call
    where that is the whole frame) against ``set_commands`` + ``advance`` + ``pack_frame``: the same
    state, the same bytes, the same frames left to the caller (GPS, battery or ESC telemetry due),
    with commands out of range, NaN and not numbers (set_commands' checks), and with a fault
    scheduled."""
    from plant.frame import DUE_SLOW

    rng = random.Random(7)
    a, b = Plant(seed=11), Plant(seed=11)
    for pl in (a, b):
        pl.place(z=-8.0, rpm=5547, v=(0.5, -0.3, 0.1))
    buf_a, buf_b = np.zeros(512, dtype=np.uint8), np.zeros(512, dtype=np.uint8)
    packed = fallback = 0
    for k in range(3000):
        cmds = [0.36 + 0.05 * rng.uniform(-1.0, 1.0) for _ in range(4)] + [0.0] * 12
        if k % 97 == 5:
            cmds[rng.randrange(4)] = rng.choice([float("nan"), 1.7, -0.2, "x"])
        if k == 2000:
            for pl in (a, b):
                pl.schedule_fault(Fault(4.5, "motor", 2, 0.7))
        seq = k & 0xFF
        a.set_commands(cmds)
        a.advance(0.002)
        n_a = a.pack_frame(buf_a, seq, 1, 200) if not a.due & DUE_SLOW else 0
        n_b = b.advance_packed(cmds, 0.002, buf_b, seq, 1, 200)
        assert n_b == n_a, k
        assert bytes(buf_b[:n_b]) == bytes(buf_a[:n_a]), k
        assert (a.time_us, a.due, a.bad_commands) == (b.time_us, b.due, b.bad_commands), k
        assert a.state.tolist() == b.state.tolist() and a.rpm.tolist() == b.rpm.tolist(), k
        packed += n_b > 0
        fallback += n_b == 0
    assert a.efficiency[1] == 0.7 and a.bad_commands > 20
    assert packed > 2000 and fallback > 200, (packed, fallback)
