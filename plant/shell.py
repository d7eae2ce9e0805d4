"""The plant process: the plant core behind the simulator link (UDP, MAVLink 2 HIL messages).

The plant binds 127.0.0.1:4560+I and learns the flight controller's address from the first
datagram it receives (the FC says hello — HEARTBEAT + PARAM_VALUE SYS_LOOP_HZ, which sets the
frame rate — until frames flow; the plant answers each HEARTBEAT with one whose system_status
is STANDBY while its clock is held, ACTIVE otherwise).

Lockstep (default): one frame per FC tick.  A frame is ONE datagram holding HIL_SENSOR, then
HIL_GPS and BATTERY_STATUS when due, then HIL_STATE_QUATERNION (truth).  The plant waits for
HIL_ACTUATOR_CONTROLS with the frame's time_usec, applies the commands, integrates the frame
period (``Plant.advance``) and only then sends the next frame.  A frame that is not answered
within the re-send time-out (wall: 20 x the running mean round trip, clamped to 5..50 ms)
is re-sent byte for byte (the FC answers a repeated time_usec with
its previous output, without ticking), so a lost datagram costs time, never determinism.
``--speed N`` sleeps to keep simulated time at N x wall time; ``max`` never sleeps.

Pipelined lockstep (``--pipeline``): the plant sends frame k, then integrates the frame period
with the answer to frame k-1 while the FC ticks on frame k, so both compute at once (on two
CPUs, each busy-polling briefly for the other's datagram).  Every actuator command therefore
applies one frame later than in strict lockstep: one loop period of transport delay, as on a
flight controller whose outputs go out at the end of its loop.  Still deterministic: a
missing answer makes the plant re-send frames k-1 and k, and the FC holds back a frame that
comes after a missing one (it learns the mode from the plant's HEARTBEAT, custom_mode bit 1).
Hold times are then the last frame whose answer the plant applied, up to two frames behind
the plant's own time.

The clock (SIM_CLOCK, COMMAND_LONG command 31010, forwarded by the FC):
  param1 = 0 hold now, 1 run until simulated time param2 (s) then hold, 2 run free.
Holding means: after the exchange in flight completes, no new frame is sent.  On entering the
hold the plant sends COMMAND_ACK(31010, ACCEPTED, progress=100, result_param2 = time in ms of
the last frame the FC ticked on); "run free" gets no ack from the plant (the FC's IN_PROGRESS is
the answer: a late ACCEPTED could be mistaken for the next hold's).  Hold times are FC tick times: run-until T holds after the FC has ticked on the first frame
stamped >= T.

Real time (``--realtime``): the plant steps on the wall clock at the frame rate, holding the
latest actuator command, and never waits for the FC.

``--link-loss P`` drops that fraction of the outgoing sensor frames (seeded, test-only); clock
acknowledgements are never dropped.
"""
from __future__ import annotations

import gc
import hashlib
import math
import os
import random
import select
import signal
import socket
import struct
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from typing import TYPE_CHECKING  # noqa: E402

if TYPE_CHECKING:
    from plant.sim import Plant

try:  # pymavlink's own CRC backend (x25crc uses it when present)
    from fastcrc.crc16 import mcrf4xx as _crc16  # noqa: E402
except ImportError:  # pragma: no cover
    from pymavlink.generator.mavcrc import x25crc as _x25  # noqa: E402

    def _crc16(b: bytes) -> int:
        return _x25(b).crc

SIM_CLOCK = 31010
SIM_FAULT = 31011  # forwarded by the FC: see fc_firmware.mavlink_services
CLOCK_HOLD, CLOCK_RUN_UNTIL, CLOCK_RUN = 0, 1, 2
PLANT_SYSID = 1
PLANT_COMPID = 220  # MAV_COMP_ID_SIMULATOR-like; the FC does not check it
STALL_S = 2.0
REORDER_P = 0.05  # --link-reorder: the fraction of datagrams overtaken by the next one
FC_LOST_S = 1.0  # lockstep: no actuator command for this long (wall) means the FC is gone
RESEND_MIN_S, RESEND_MAX_S = 0.005, 0.05
# lockstep: busy-poll this long for the answer before blocking (env QUAD_SITL_SPIN_US)
SPIN_S = float(os.environ.get("QUAD_SITL_SPIN_US", "0")) * 1e-6
# pipelined lockstep: each side busy-polls this long for the other's datagram before blocking
# (they run in parallel on two CPUs, and a blocking cross-CPU wake-up costs ~50 µs)
PIPE_SPIN_S = float(os.environ.get("QUAD_SITL_SPIN_US", "300")) * 1e-6
PIPELINED = 1  # HEARTBEAT custom_mode bit of the plant's hello answer: lockstep is pipelined
# real time: sleep until this long before a frame is due, then busy-wait for it (env
# QUAD_SITL_RT_SPIN_US; 0 = sleep all the way: select's wake-up lateness becomes period jitter)
RT_SPIN_S = float(os.environ.get("QUAD_SITL_RT_SPIN_US", "0")) * 1e-6
# QUAD_SITL_STATS_DIR: on exit, write <dir>/plant-<pid>.json (frame counts, wall-period statistics)
STATS_DIR_ENV = "QUAD_SITL_STATS_DIR"


class PeriodStats:
    """Wall-clock period statistics of a loop in O(1) memory: |period - nominal| in a 10-µs
    histogram (0..50 ms, then an overflow bin), the maximum, and deadline misses (a period
    longer than 1.5 x nominal: that frame came late by more than half a period)."""

    BIN_S = 1e-5
    NBINS = 5000

    def __init__(self) -> None:
        self.hist = [0] * (self.NBINS + 1)
        self.n = 0
        self.max_err = 0.0
        self.misses = 0
        self.last = 0.0

    def mark(self, now: float, nominal: float) -> None:
        last = self.last
        self.last = now
        if last == 0.0:
            return
        period = now - last
        err = period - nominal
        if err < 0.0:
            err = -err
        k = int(err / self.BIN_S)
        self.hist[k if k < self.NBINS else self.NBINS] += 1
        self.n += 1
        if err > self.max_err:
            self.max_err = err
        if period > 1.5 * nominal:
            self.misses += 1

    def reset_anchor(self) -> None:
        """The loop paused on purpose (held clock, re-anchor): the next period is not counted."""
        self.last = 0.0

    def percentile_ms(self, q: float) -> float:
        if not self.n:
            return 0.0
        want = q * self.n
        acc = 0
        for k, c in enumerate(self.hist):
            acc += c
            if acc >= want:
                return min((k + 1) * self.BIN_S, self.max_err) * 1e3
        return self.max_err * 1e3

    def summary(self) -> dict:
        return {"n": self.n, "err_p50_ms": self.percentile_ms(0.5), "err_p99_ms": self.percentile_ms(0.99),
                "err_max_ms": self.max_err * 1e3, "deadline_misses": self.misses}


CPU_ENV = "QUAD_SITL_CPU"


_ALLOWED_CPUS: list | None = None


RT_PRIO_ENV = "QUAD_SITL_RT_PRIO"


def realtime_priority(env: dict | None = None) -> str:
    """Real time: run this process under SCHED_FIFO at priority $QUAD_SITL_RT_PRIO (default 10;
    0 = leave the normal scheduler), so that ordinary processes do not delay a frame.  The
    loops sleep between frames, so they take little CPU; without the privilege (not root, no
    CAP_SYS_NICE) the process stays on the normal scheduler.  Returns what happened."""
    raw = (os.environ if env is None else env).get(RT_PRIO_ENV, "10").strip() or "10"
    try:
        prio = int(raw)
    except ValueError:
        return f"${RT_PRIO_ENV}={raw!r} is not an integer: normal scheduling"
    if prio <= 0 or not hasattr(os, "sched_setscheduler"):
        return "normal scheduling"
    try:
        prio = max(os.sched_get_priority_min(os.SCHED_FIFO), min(prio, os.sched_get_priority_max(os.SCHED_FIFO)))
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        return f"SCHED_FIFO priority {prio}"
    except OSError as e:
        return f"normal scheduling (SCHED_FIFO refused: {e.strerror})"


def freeze_heap() -> None:
    """Move every object made so far (modules, pymavlink's tables, numba's compiler) out of the
    cyclic collector's reach (``gc.freeze``): the loop's later collections then scan only what
    the loop made, and a full collection no longer stalls a frame for milliseconds."""
    gc.collect()
    gc.freeze()


def apply_placement(sim_port: int, realtime: bool, env: dict | None = None, pipelined: bool = False,
                    role: str = "plant") -> int | None:
    """Process placement, $QUAD_SITL_CPU: ``auto`` (default) pins the plant and the FC of one
    vehicle to the same CPU in strict lockstep (they never run at the same time, and a same-CPU
    hand-over avoids the cross-core wake-up that dominates an exchange: ~1.4x faster measured),
    the CPU chosen by the simulator port so that parallel vehicles spread; in pipelined lockstep
    (both sides compute at once) the FC (``role="fc"``) goes to the next CPU; real time is left
    to the scheduler.  A CPU number or ``last`` pins there in all modes; ``off`` never pins.
    Returns the CPU pinned to (None: not pinned)."""
    v = (os.environ if env is None else env).get(CPU_ENV, "auto").strip().lower() or "auto"
    if v in ("off", "none") or not hasattr(os, "sched_setaffinity"):
        return None
    try:
        global _ALLOWED_CPUS
        if _ALLOWED_CPUS is None:  # as the process started: the set before any pinning of ours
            _ALLOWED_CPUS = sorted(os.sched_getaffinity(0))
        allowed = _ALLOWED_CPUS
        if len(allowed) < 2:
            return None
        if v == "auto":
            if realtime:
                return None
            cpu = allowed[(sim_port + (1 if pipelined and role == "fc" else 0)) % len(allowed)]
        elif v == "last":
            cpu = allowed[-1]
        else:
            cpu = int(v)
        if cpu not in allowed:
            return None
        os.sched_setaffinity(0, {cpu})
        return cpu
    except (ValueError, OSError):
        return None


def rss_kb(pid: int | str = "self") -> int:
    """VmRSS of a process (kB; 0 if unknown)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def write_stats(role: str, data: dict) -> None:
    """Write the run's statistics to $QUAD_SITL_STATS_DIR/<role>-<pid>.json (if set)."""
    d = os.environ.get(STATS_DIR_ENV)
    if not d:
        return
    import json
    data = dict(data, role=role, pid=os.getpid(), rss_kb=rss_kb())
    try:
        tmp = os.path.join(d, f".{role}-{os.getpid()}.tmp")
        with open(tmp, "w") as f:
            json.dump(data, f)
        os.replace(tmp, os.path.join(d, f"{role}-{os.getpid()}.json"))
    except OSError:
        pass


# ---------------------------------------------------------------------- lean codec (hot path)
# The frames of every exchange are packed and parsed with struct directly instead of through
# pymavlink's generic pack/decode; tests/test_perf_codec.py checks the bytes against pymavlink.
_HDR8 = struct.Struct("<BBBBBBHB")  # MAVLink 2 header after the magic: len, flags, seq, sys, comp, id
_U16 = struct.Struct("<H")
_SENSOR = mavlink.MAVLink_hil_sensor_message
_HSQ = mavlink.MAVLink_hil_state_quaternion_message
_ACT = mavlink.MAVLink_hil_actuator_controls_message
_SENSOR_S, _SENSOR_X = _SENSOR.unpacker, bytes((_SENSOR.crc_extra,))
_HSQ_S, _HSQ_X = _HSQ.unpacker, bytes((_HSQ.crc_extra,))
_ACT_S, _ACT_X = _ACT.unpacker, bytes((_ACT.crc_extra,))
_ACT_ID = _ACT.id


def mav2_frame(msg_id: int, crc_extra: bytes, payload: bytes, seq: int, sysid: int, compid: int) -> bytes:
    """One unsigned MAVLink 2 frame, byte for byte what pymavlink's ``pack`` makes (trailing
    zero bytes of the payload cut, at least one kept)."""
    p = payload.rstrip(b"\0") or payload[:1]
    body = _HDR8.pack(len(p), 0, 0, seq, sysid, compid, msg_id & 0xFFFF, msg_id >> 16) + p
    return b"\xfd" + body + _U16.pack(_crc16(body + crc_extra))


class Actuators:
    """HIL_ACTUATOR_CONTROLS as the plant uses it (from the lean parser)."""

    __slots__ = ("time_usec", "controls", "mode", "flags")

    def __init__(self, time_usec: int, controls, mode: int, flags: int) -> None:
        self.time_usec, self.controls, self.mode, self.flags = time_usec, controls, mode, flags

    def get_type(self) -> str:
        return "HIL_ACTUATOR_CONTROLS"


def parse_actuators(data: bytes) -> Actuators | None:
    """A datagram that is exactly one unsigned MAVLink 2 HIL_ACTUATOR_CONTROLS with a good CRC →
    its content; None for anything else (the generic parser takes it)."""
    n = len(data)
    if n < 12 or data[0] != 0xFD or data[2] or (data[7] | data[8] << 8 | data[9] << 16) != _ACT_ID:
        return None
    ln = data[1]
    if 12 + ln != n or _crc16(data[1:n - 2] + _ACT_X) != (data[n - 2] | data[n - 1] << 8):
        return None
    size = _ACT_S.size
    pl = data[10:n - 2]
    f = _ACT_S.unpack(pl + bytes(size - ln) if ln < size else pl[:size])
    return Actuators(f[0], list(f[2:18]), f[18], f[1])


def split_datagram(mav: mavlink.MAVLink, data: bytes) -> list | None:
    """Decode every MAVLink frame of one datagram; None if any part is malformed."""
    out = []
    i, n = 0, len(data)
    try:
        while i < n:
            magic = data[i]
            if magic == 0xFD:
                if i + 10 > n:
                    return None
                ln = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
            elif magic == 0xFE:
                if i + 6 > n:
                    return None
                ln = 8 + data[i + 1]
            else:
                return None
            if i + ln > n:
                return None
            m = mav.decode(bytearray(data[i:i + ln]))
            if isinstance(m, mavlink.MAVLink_unknown) or m.get_type() == "BAD_DATA":
                return None
            out.append(m)
            i += ln
    except Exception:  # pymavlink raises MAVError, struct.error, ValueError … on bad input
        return None
    return out


class LinkStats:
    __slots__ = ("rx", "rx_bad", "rx_foreign", "tx", "tx_dropped", "resends")

    def __init__(self) -> None:
        self.rx = self.rx_bad = self.rx_foreign = self.tx = self.tx_dropped = self.resends = 0

    def __str__(self) -> str:
        return (f"rx {self.rx} datagrams ({self.rx_bad} malformed, {self.rx_foreign} not from the flight "
                f"controller), tx {self.tx} ({self.tx_dropped} dropped by --link-loss), {self.resends} frames re-sent")


class PlantShell:
    """The plant process loop (see the module docstring)."""

    def __init__(self, plant: Plant, port: int, bind: str = "127.0.0.1", speed: float = 1.0,
                 realtime: bool = False, frame_hz: float = 500.0, hold: bool = False,
                 duration: float | None = None, link_loss: float = 0.0, seed: int = 0,
                 link_delay_ms: float = 0.0, link_reorder: bool = False,
                 resend_s: float | None = None, pipeline: bool = False, log=None) -> None:
        self.plant = plant
        self.frame_us = int(round(1e6 / frame_hz))
        self.frame_dt = self.frame_us * 1e-6
        self.speed = speed  # math.inf = max
        self.realtime = realtime
        self.duration_us = None if duration is None else int(round(duration * 1e6))
        self.link_loss = link_loss
        self.link_delay_s = link_delay_ms * 1e-3
        self.link_reorder = link_reorder
        self._delayed: list[tuple[float, bytes]] = []
        self.loss_rng = random.Random(seed * 7919 + 17)
        self.resend_fixed = resend_s  # None: adaptive
        self.resend_s = resend_s if resend_s is not None else RESEND_MAX_S
        self.rtt_s = 0.0
        self.log = log or (lambda s: print(s, file=sys.stderr, flush=True))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind((bind, port))
        self.sock.setblocking(False)
        self.pipeline = pipeline and not realtime
        self.spin_s = 0.0 if realtime else (PIPE_SPIN_S if self.pipeline else SPIN_S)
        self._prev_t: int | None = None  # pipelined: the frame whose answer is still to come
        self._prev_frame: bytes | None = None
        self._stash = None  # an answer that came while held (pipelined: consumed on resume)
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, PLANT_SYSID, PLANT_COMPID)
        self.rx_mav = mavlink.MAVLink(None, 0, 0)
        self.fc_addr: tuple | None = None
        self.stats = LinkStats()
        self._dropped_said = 0  # dropped datagrams last reported to the FC (SYS_STATUS errors_comm)
        self.held = hold
        self.run_until_us: int | None = None
        self.hold_requested = False
        self.last_done_us = -1  # time_usec of the last frame the FC answered
        self.stop = False
        self.exit_code = 0
        self._frame: bytes | None = None
        self._frame_t = -1
        self._pace_wall = 0.0
        self._pace_sim = 0
        self.period = PeriodStats()  # real time: wall period of the sent frames
        self.frames = 0  # frames completed (lockstep) or sent (real time)
        self.run_wall_s = 0.0  # lockstep: wall time with the clock running

    # ------------------------------------------------------------------ sending
    def _pack(self, msg) -> bytes:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        return buf

    def _send(self, data: bytes, lossy: bool) -> None:
        if self.fc_addr is None:
            return
        if lossy and self.link_loss > 0.0 and self.loss_rng.random() < self.link_loss:
            self.stats.tx_dropped += 1
            return
        if lossy and (self.link_delay_s > 0.0 or self.link_reorder):
            # test-only faults: hold the datagram back (delay), or let the next one overtake it
            due = time.perf_counter() + self.link_delay_s
            if self.link_reorder and self.loss_rng.random() < REORDER_P:
                due += self.link_delay_s + 0.003
            self._delayed.append((due, data))
            self._flush_delayed()
            return
        self._sendto(data)

    def _sendto(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.fc_addr)
            self.stats.tx += 1
        except OSError:
            pass

    def _flush_delayed(self) -> None:
        """Send the held-back datagrams whose time has come (in due order, so late ones are overtaken)."""
        if not self._delayed:
            return
        now = time.perf_counter()
        due = sorted((d for d in self._delayed if d[0] <= now), key=lambda d: d[0])
        if due:
            self._delayed = [d for d in self._delayed if d[0] > now]
            for _, data in due:
                self._sendto(data)

    def _build_frame(self) -> bytes:
        """HIL_SENSOR, [HIL_GPS, BATTERY_STATUS, RAW_RPM when due,] HIL_STATE_QUATERNION: the
        messages of ``Plant.sensor_messages`` + truth, the two every-frame ones packed lean."""
        pl = self.plant
        mav = self.mav
        seq = mav.seq
        sysid, compid = mav.srcSystem, mav.srcComponent
        parts = [mav2_frame(107, _SENSOR_X, _SENSOR_S.pack(*pl.hil_sensor_fields()), seq, sysid, compid)]
        seq = (seq + 1) & 0xFF
        if pl.gps_due or pl.batt_due or pl.esc_due:
            mav.seq = seq
            for m in pl.due_messages():
                parts.append(self._pack(m))
            seq = mav.seq
        parts.append(mav2_frame(115, _HSQ_X, _HSQ_S.pack(*pl.hil_state_quaternion_fields()), seq, sysid, compid))
        mav.seq = (seq + 1) & 0xFF
        dropped = self.stats.rx_bad + self.stats.rx_foreign
        if dropped != self._dropped_said:
            # the simulator port's dropped datagrams (malformed, or not from the FC), for the FC to
            # publish in its own SYS_STATUS errors_comm: only in a frame after the count changed
            self._dropped_said = dropped
            parts.append(self._pack(mavlink.MAVLink_sys_status_message(0, 0, 0, 0, 0, -1, -1, 0, min(dropped, 65535),
                                                                        0, 0, 0, 0)))
        return b"".join(parts)

    def _ack_clock(self, progress: int) -> None:
        t_ms = max(self.last_done_us, 0) // 1000
        ack = mavlink.MAVLink_command_ack_message(SIM_CLOCK, mavlink.MAV_RESULT_ACCEPTED, progress, t_ms, 0, 0)
        self._send(self._pack(ack), lossy=False)

    def _deny_clock(self) -> None:
        ack = mavlink.MAVLink_command_ack_message(SIM_CLOCK, mavlink.MAV_RESULT_DENIED, 0, 0, 0, 0)
        self._send(self._pack(ack), lossy=False)

    # ------------------------------------------------------------------ receiving
    def _recv(self, timeout: float):
        """Wait up to timeout for one datagram; returns the HIL_ACTUATOR_CONTROLS in it (or None)."""
        sock = self.sock
        data = None
        if self._delayed:
            self._flush_delayed()
            timeout = min(timeout, max(0.0, min(d[0] for d in self._delayed) - time.perf_counter())) \
                if self._delayed else timeout
        if self.spin_s > 0.0:  # busy-poll briefly: a blocking wake-up costs ~35 µs each way
            end = time.perf_counter() + min(self.spin_s, timeout)
            while True:
                try:
                    data, addr = sock.recvfrom(4096)
                    break
                except (BlockingIOError, InterruptedError):
                    if time.perf_counter() >= end:
                        break
                except OSError:
                    return None
        if data is None:
            try:
                r, _, _ = select.select((sock,), (), (), max(0.0, timeout))
            except InterruptedError:
                return None
            if not r:
                return None
            try:
                data, addr = sock.recvfrom(4096)
            except (BlockingIOError, InterruptedError):
                return None
            except OSError:
                return None
        return self._datagram(data, addr)

    def _datagram(self, data: bytes, addr):
        """Act on one datagram from the FC; returns the HIL_ACTUATOR_CONTROLS in it (or None)."""
        self.stats.rx += 1
        act = parse_actuators(data)
        if act is not None:  # the every-frame answer: nothing else in the datagram
            if addr != self.fc_addr:
                # another address is the FC only if it answers the frame in flight (a restarted FC)
                if self.fc_addr is not None and int(act.time_usec) != self._frame_t:
                    self.stats.rx_foreign += 1
                    return None
                self._fc_at(addr)
            return act
        msgs = split_datagram(self.rx_mav, data)
        if msgs is None:
            self.stats.rx_bad += 1
            return None
        if addr != self.fc_addr:
            # a new FC introduces itself with its hello (a HEARTBEAT of a quadrotor autopilot)
            if not any(m.get_type() == "HEARTBEAT" and m.type == mavlink.MAV_TYPE_QUADROTOR for m in msgs):
                self.stats.rx_foreign += 1
                return None
            self._fc_at(addr)
        act = None
        for m in msgs:
            t = m.get_type()
            if t == "HIL_ACTUATOR_CONTROLS":
                act = m
            elif t == "COMMAND_LONG" and m.command == SIM_CLOCK:
                self._clock_request(m)
            elif t == "COMMAND_LONG" and m.command == SIM_FAULT:
                self._fault_request(m)
            elif t == "PARAM_VALUE" and m.param_id == "SYS_LOOP_HZ":
                self._set_frame_rate(m)
            elif t == "HEARTBEAT":  # the FC's hello: answer with our clock state
                st = mavlink.MAV_STATE_STANDBY if self.held else mavlink.MAV_STATE_ACTIVE
                hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID,
                                                       0, PIPELINED if self.pipeline else 0, st, 3)
                self._send(self._pack(hb), lossy=False)
        return act

    def _fault_request(self, m) -> None:
        """SIM_FAULT forwarded by the FC: param1 kind, param2 efficiency, param3 motor, param4 time (s)."""
        from plant.faults import KINDS, FaultError, make_fault
        try:
            f = make_fault(m.param4, KINDS[int(m.param1)], m.param2, int(m.param3))
        except (FaultError, IndexError, ValueError) as e:
            self.log(f"plant: fault request refused: {e}")
            return
        self.plant.schedule_fault(f)
        self.log(f"plant: fault {f.kind}{f' motor {f.motor} = {f.value:g}' if f.kind == 'motor' else ''} "
                 f"at t = {f.t_s:.3f} s")

    def _fc_at(self, addr) -> None:
        if self.fc_addr is not None:
            self.log(f"plant: flight controller now at {addr[0]}:{addr[1]}")
        self.fc_addr = addr

    def _set_frame_rate(self, m) -> None:
        """The FC says its loop rate (hello, and on change): frames follow it from the next one."""
        v = m.param_value
        if m.param_type == mavlink.MAV_PARAM_TYPE_INT32:
            v = struct.unpack("<i", struct.pack("<f", v))[0]
        if not (math.isfinite(v) and 50 <= v <= 2000):
            return
        us = int(round(1e6 / v))
        if us != self.frame_us:
            self.frame_us = us
            self.frame_dt = us * 1e-6
            self.log(f"plant: frame rate {v:g} Hz (from the flight controller)")

    def _clock_request(self, m) -> None:
        mode = m.param1
        if self.realtime:
            self._deny_clock()
            return
        if mode == CLOCK_HOLD:
            if self.held:
                self._ack_clock(100)
            else:
                self.hold_requested = True
                self.run_until_us = None
        elif mode == CLOCK_RUN_UNTIL and math.isfinite(m.param2):
            until = int(round(m.param2 * 1e6))
            if until <= self.last_done_us:
                self.held = True
                self.run_until_us = None
                self._ack_clock(100)
            else:
                self.run_until_us = until
                self.hold_requested = False
                self._resume()
        elif mode == CLOCK_RUN:
            self.run_until_us = None
            self.hold_requested = False
            self._resume()  # no ACCEPTED ack: the FC's IN_PROGRESS is the only answer
        else:
            self._deny_clock()

    def _resume(self) -> None:
        if self.held:
            self.held = False
            self._pace_wall = time.perf_counter()
            self._pace_sim = self.plant.time_us

    # ------------------------------------------------------------------ loops
    def run(self) -> int:
        self.log(f"plant: simulator link on UDP {self.sock.getsockname()[0]}:{self.port}, "
                 f"{'real time' if self.realtime else 'lockstep'}"
                 f"{'' if self.realtime else ', speed ' + ('max' if math.isinf(self.speed) else f'{self.speed:g}')}"
                 f"{', clock held' if self.held else ''}; waiting for the flight controller")
        try:
            if self.realtime:
                self._run_realtime()
            else:
                self._run_lockstep()
        finally:
            self.log(f"plant: stopped at t = {self.plant.time_us * 1e-6:.3f} s; link: {self.stats}; "
                     f"state {self.state_digest()}")
            self.sock.close()
            write_stats("plant", self.run_stats())
        return self.exit_code

    def run_stats(self) -> dict:
        d = {"mode": "realtime" if self.realtime else "lockstep", "frames": self.frames,
             "frame_us": self.frame_us, "sim_s": self.plant.time_us * 1e-6, "resends": self.stats.resends}
        if self.realtime:
            d["period"] = self.period.summary()
        else:
            d["run_wall_s"] = self.run_wall_s
        return d

    def state_digest(self) -> str:
        """A short hash of the true state (determinism checks compare it between runs)."""
        pl = self.plant
        data = struct.pack("<q13d4d", pl.time_us, *pl.state, *pl.rpm)
        return hashlib.sha1(data).hexdigest()[:16]

    def _wait_fc(self) -> bool:
        """Until the FC has said hello; False when stopping."""
        t0 = time.perf_counter()
        told = False
        while self.fc_addr is None and not self.stop:
            self._recv(0.2)
            if not told and time.perf_counter() - t0 > STALL_S:
                told = True
                self.log(f"plant: no flight controller has said hello on UDP port {self.port} after {STALL_S:.0f} s "
                         "(is `quad-sitl fc` running with the same --sim-port?); still waiting")
        return not self.stop

    def _run_lockstep(self) -> None:
        if not self._wait_fc():
            return
        self.log(f"plant: flight controller at {self.fc_addr[0]}:{self.fc_addr[1]}")
        pl = self.plant
        self._pace_wall = time.perf_counter()
        self._pace_sim = pl.time_us
        stall_reported = False
        t_prev = 0.0  # wall time of the last completed exchange while running (0: none yet)
        while not self.stop:
            if self.held:
                t_prev = 0.0
                a = self._recv(0.2)
                if a is not None and self.pipeline:
                    self._stash = a
                continue
            if self._frame is None:
                self._frame = self._build_frame()
                self._frame_t = pl.time_us
                self._send(self._frame, lossy=True)
                t_sent = t_wait0 = time.perf_counter()
            # the answer needed now: to this frame, or (pipelined) to the one before it
            need = self._prev_t if self.pipeline else self._frame_t
            st = self._stash
            if need is None:
                act = None  # pipelined, first frame: the commands held so far apply
            elif st is not None and int(st.time_usec) == need:
                act, self._stash = st, None
            else:
                act = self._recv(max(0.0, self.resend_s - (time.perf_counter() - t_sent)))
            now = time.perf_counter()
            if need is not None and (act is None or int(act.time_usec) != need):
                if self.held or self.stop:
                    continue
                if now - t_sent >= self.resend_s:
                    if self.pipeline and self._prev_frame is not None:
                        self._send(self._prev_frame, lossy=True)
                    self._send(self._frame, lossy=True)
                    self.stats.resends += 1
                    t_sent = now
                if now - t_wait0 > FC_LOST_S and not self.held:
                    self._fall_without_fc(now - t_wait0)
                    if self.pipeline:  # restart the pipeline: the stashed answer applies from the next frame
                        self._prev_t = self._prev_frame = None
                    t_sent = t_wait0 = time.perf_counter()
                    t_prev = 0.0
                    continue
                if now - t_wait0 > STALL_S and not stall_reported:
                    stall_reported = True
                    self.log(f"plant: no HIL_ACTUATOR_CONTROLS for frame t = {self._frame_t * 1e-6:.3f} s "
                             f"for {now - t_wait0:.1f} s: the flight controller stalled or is not running "
                             f"(re-sending every {self.resend_s * 1e3:.0f} ms)")
                continue
            if stall_reported:
                self.log(f"plant: flight controller answering again after {now - t_wait0:.1f} s")
                stall_reported = False
            # the exchange for this frame is complete
            if t_sent == t_wait0 and self.resend_fixed is None and act is not None:  # a clean round trip
                rtt = now - t_sent
                self.rtt_s = rtt if self.rtt_s == 0.0 else 0.99 * self.rtt_s + 0.01 * min(rtt, 0.05)
                self.resend_s = min(RESEND_MAX_S, max(RESEND_MIN_S, 20.0 * self.rtt_s))
            if act is not None:
                pl.set_commands(act.controls)
            pl.advance(self.frame_dt)
            if self.pipeline:
                if need is not None:
                    self.last_done_us = need
                self._prev_t, self._prev_frame = self._frame_t, self._frame
            else:
                self.last_done_us = self._frame_t
            self._frame = None
            self.frames += 1
            if t_prev:
                self.run_wall_s += now - t_prev
            t_prev = now
            if self.duration_us is not None and self.last_done_us >= self.duration_us:
                self.log(f"plant: --duration reached (t = {self.last_done_us * 1e-6:.3f} s)")
                return
            if self.run_until_us is not None and self.last_done_us >= self.run_until_us:
                self.run_until_us = None
                self.held = True
                self._ack_clock(100)
                continue
            if self.hold_requested:
                self.hold_requested = False
                self.held = True
                self._ack_clock(100)
                continue
            if not math.isinf(self.speed):
                target = self._pace_wall + (pl.time_us - self._pace_sim) * 1e-6 / self.speed
                ahead = target - time.perf_counter()
                if ahead > 0.0005:
                    time.sleep(ahead)
                elif ahead < -0.25:  # far behind (stall, slow machine): do not race to catch up
                    self._pace_wall = time.perf_counter()
                    self._pace_sim = pl.time_us

    def _fall_without_fc(self, quiet_s: float) -> None:
        """The FC stopped answering: the ESCs lose their command (motors spin down), and the
        world goes on in real time, so the vehicle falls.  Frames keep going to the FC; an
        answer to the current frame resumes lockstep.  The touchdown is reported."""
        pl = self.plant
        self.log(f"plant: no actuator command for {quiet_s:.1f} s at t = {pl.time_us * 1e-6:.3f} s: the flight "
                 "controller is gone; motors spin down and the vehicle falls (real time)")
        pl.set_commands((0.0, 0.0, 0.0, 0.0))
        reported = False
        next_t = time.perf_counter()
        while not self.stop and not self.held:
            act = self._recv(max(0.0, next_t - time.perf_counter()))
            if act is not None and int(act.time_usec) == self._frame_t:
                self.log(f"plant: the flight controller answers again at t = {pl.time_us * 1e-6:.3f} s; lockstep resumed")
                self._stash = act
                return
            if time.perf_counter() < next_t:
                continue
            next_t += self.frame_dt
            pl.advance(self.frame_dt)
            self._frame = self._build_frame()
            self._frame_t = pl.time_us
            self._send(self._frame, lossy=False)
            if pl.on_ground and not reported:
                reported = True
                v = pl.touchdown_speed
                self.log(f"plant: vehicle on the ground at t = {pl.time_us * 1e-6:.3f} s, touchdown {v:.1f} m/s"
                         + (": CRASH" if pl.crashed else ""))

    def _run_realtime(self) -> None:
        if not self._wait_fc():
            return
        self.log(f"plant: flight controller at {self.fc_addr[0]}:{self.fc_addr[1]}")
        pl = self.plant
        next_t = time.perf_counter()
        last_act = time.perf_counter()
        stall_reported = False
        period = self.period
        while not self.stop:
            self._send(self._build_frame(), lossy=True)
            period.mark(time.perf_counter(), self.frame_dt)
            self.frames += 1
            next_t += self.frame_dt
            while True:
                now = time.perf_counter()
                if now >= next_t or self.stop:
                    break
                left = next_t - now
                act = self._recv(left - RT_SPIN_S if left > RT_SPIN_S else 0.0)
                if act is not None:
                    pl.set_commands(act.controls)
                    last_act = time.perf_counter()
                    if stall_reported:
                        stall_reported = False
                        self.log("plant: flight controller answering again")
            if now - last_act > STALL_S and not stall_reported:
                stall_reported = True
                self.log(f"plant: no HIL_ACTUATOR_CONTROLS for {now - last_act:.1f} s: the flight controller "
                         "stalled or is not running (holding the last command)")
            self.last_done_us = pl.time_us
            pl.advance(self.frame_dt)
            if self.duration_us is not None and pl.time_us >= self.duration_us:
                self.log(f"plant: --duration reached (t = {pl.time_us * 1e-6:.3f} s)")
                return
            if now - next_t > 0.25:
                next_t = time.perf_counter()  # far behind: re-anchor
                period.reset_anchor()


# ---------------------------------------------------------------------- entry point
def parse_speed(s: str) -> float:
    if str(s).strip().lower() == "max":
        return math.inf
    v = float(s)
    if not (v > 0.0 and math.isfinite(v)):
        raise ValueError(f"--speed must be a positive number or 'max', not {s!r}")
    return v


def parse_home(s: str | None) -> tuple[float, float, float]:
    if not s:
        from plant.sensors import DEFAULT_HOME
        return DEFAULT_HOME
    parts = [p.strip() for p in s.split(",")]
    if len(parts) != 3:
        raise ValueError(f"--home must be LAT,LON,ALT, not {s!r}")
    lat, lon, alt = (float(p) for p in parts)
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0 and math.isfinite(alt)):
        raise ValueError(f"--home {s!r}: latitude/longitude out of range")
    return lat, lon, alt


def _floats(opt: str, s: str, n: int) -> tuple[float, ...]:
    try:
        vals = tuple(float(x) for x in s.split(","))
    except ValueError:
        raise ValueError(f"{opt} {s!r}: expected {n} comma-separated numbers") from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{opt} {s!r}: expected {n} finite comma-separated numbers")
    return vals


def parse_wind(wind: str | None, turbulence: float, gusts: list[str] | None, seed: int):
    """--wind VN,VE,VD, --turbulence SIGMA, --gust T,DUR,VN,VE,VD → a plant.aero.Wind (or None)."""
    from plant.aero import Gust, Wind

    mean = _floats("--wind", wind, 3) if wind else (0.0, 0.0, 0.0)
    gs = []
    for g in gusts or ():
        t0, dur, vn, ve, vd = _floats("--gust", g, 5)
        if t0 < 0 or dur <= 0:
            raise ValueError(f"--gust {g!r}: needs T >= 0 and DUR > 0")
        gs.append(Gust(t0, dur, (vn, ve, vd)))
    if not (math.isfinite(turbulence) and turbulence >= 0.0):
        raise ValueError(f"--turbulence {turbulence!r}: must be >= 0")
    w = Wind(mean_ned=mean, turbulence_sigma=turbulence, gusts=tuple(gs), seed=seed + 7919)
    return w if w.active else None


def main(args) -> int:
    """``quad-sitl plant`` (args from gcs_tools.launcher)."""
    from plant.airframe import AirframeError, load_airframe
    from plant.faults import FaultError, parse_fault

    try:
        af = load_airframe(args.airframe) if args.airframe else None
        speed = parse_speed(args.speed)
        home = parse_home(args.home)
        wind = parse_wind(getattr(args, "wind", None), getattr(args, "turbulence", 0.0) or 0.0,
                          getattr(args, "gust", None), args.seed)
        faults = [parse_fault(f) for f in getattr(args, "fault", None) or ()]
    except (AirframeError, ValueError, FaultError) as e:
        print(f"quad-sitl plant: {e}", file=sys.stderr)
        return 2
    if not 0.0 <= (getattr(args, "link_delay", 0.0) or 0.0) <= 1000.0:
        print("quad-sitl plant: --link-delay must be in [0, 1000] ms", file=sys.stderr)
        return 2
    if not 0.0 <= args.link_loss < 1.0:
        print("quad-sitl plant: --link-loss must be in [0, 1)", file=sys.stderr)
        return 2
    port = args.sim_port if args.sim_port is not None else 4560 + args.instance
    pipeline = bool(getattr(args, "pipeline", False))
    apply_placement(port, args.realtime, pipelined=pipeline)
    frame_hz = float(getattr(args, "loop_hz", None) or 500)
    from plant.sim import Plant
    plant = Plant(af, seed=args.seed, home=home, physics_hz=1000.0, wind=wind)
    for f in faults:
        plant.schedule_fault(f)
    try:
        shell = PlantShell(plant, port, bind=args.bind, speed=speed, realtime=args.realtime,
                           frame_hz=frame_hz, hold=args.hold, duration=args.duration,
                           link_loss=args.link_loss, seed=args.seed,
                           link_delay_ms=getattr(args, "link_delay", 0.0) or 0.0,
                           link_reorder=bool(getattr(args, "link_reorder", False)), pipeline=pipeline)
    except OSError as e:
        print(f"quad-sitl plant: cannot bind UDP {args.bind}:{port}: {e.strerror}", file=sys.stderr)
        return 1

    def _stop(signum, frame):
        shell.stop = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    if args.realtime:
        shell.log(f"plant: real time, {realtime_priority()}")
    freeze_heap()
    return shell.run()
