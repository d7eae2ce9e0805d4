"""The plant process: the plant core behind the simulator link (UDP, MAVLink 2 HIL messages).

The plant binds 127.0.0.1:4560+I and learns the flight controller's address from the first
datagram it receives (the FC says hello — HEARTBEAT + PARAM_VALUE SYS_LOOP_HZ, which sets the
frame rate — until frames flow; the plant answers each HEARTBEAT with one whose system_status
is STANDBY while its clock is held, ACTIVE otherwise).

Lockstep (default): one frame per FC tick.  A frame is ONE datagram holding HIL_SENSOR, then
HIL_GPS and BATTERY_STATUS when due, then HIL_STATE_QUATERNION (truth).  The plant waits for
HIL_ACTUATOR_CONTROLS with the frame's time_usec, applies the commands, integrates the frame
period (``Plant.advance``) and only then sends the next frame.  A frame that is not answered
within the re-send time-out (wall: 20 x the running mean round trip, clamped to 1..50 ms)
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

import math
import os
import random
import struct
import time
from typing import TYPE_CHECKING

from plant.shell.frames import Frames
from plant.shell.link import SimLinkIO
from simlink import mavlink
from simlink.codec import parse_actuators, split_datagram
from simlink.clock import ACK_NOW, DENY, HELD_NOW, RUN, ClockRules
from simlink.protocol import PIPELINED, PLANT_COMPID, PLANT_SYSID, SIM_CLOCK, SIM_FAULT
from simlink.runtime import IDLE_POLL_S, PIPE_SPIN_S, SPIN_S, FrameSplit, PeriodStats, Spin, log_line, write_stats
from simlink.udp import LinkStats, udp_socket

if TYPE_CHECKING:
    from plant.sim import Plant

STALL_S = 2.0
FC_LOST_S = 1.0  # lockstep: no actuator command for this long (wall) means the FC is gone
# lockstep: a frame not answered within 20 round trips (the mean of the clean ones) is re-sent, not
# sooner than MIN nor later than MAX; a re-sent frame the FC already ticked is answered again
RESEND_MIN_S, RESEND_MAX_S = 0.001, 0.05
# real time: sleep until this long before a frame is due, then busy-wait for it (env
# QUAD_SITL_RT_SPIN_US; 0 = sleep all the way: select's wake-up lateness becomes period jitter)
RT_SPIN_S = float(os.environ.get("QUAD_SITL_RT_SPIN_US", "0")) * 1e-6


def next_resend(rtt_mean_s: float, rtt_s: float) -> tuple[float, float]:
    """(running mean round trip, re-send time-out), both wall s, after a clean round trip of
    ``rtt_s``: the mean moves 1 % towards it (the first sets it; one past 50 ms counts as 50 ms),
    the time-out is 20 x the mean, clamped to RESEND_MIN_S..RESEND_MAX_S."""
    mean = rtt_s if rtt_mean_s == 0.0 else 0.99 * rtt_mean_s + 0.01 * min(rtt_s, 0.05)
    return mean, min(RESEND_MAX_S, max(RESEND_MIN_S, 20.0 * mean))


class PlantShell(SimLinkIO, Frames, ClockRules):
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
        self.log = log or log_line
        self._bind_sim(udp_socket((bind, port)))
        self.pipeline = pipeline and not realtime
        self.spin = Spin(0.0 if realtime else (PIPE_SPIN_S if self.pipeline else SPIN_S))  # busy-poll for the FC
        self._prev_t: int | None = None  # pipelined: the frame whose answer is still to come
        self._prev_frame: bytes | None = None
        self._stash = None  # an answer that came while held (pipelined: consumed on resume)
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, PLANT_SYSID, PLANT_COMPID)
        self.rx_mav = mavlink.MAVLink(None, 0, 0)
        self.fc_addr: tuple | None = None
        self.stats = LinkStats()
        self._dropped_said = 0  # dropped datagrams last reported to the FC (SYS_STATUS errors_comm)
        self._init_frames()
        self.held = hold
        self.run_until_us: int | None = None
        self.hold_requested = False
        self.last_done_us = -1  # time_usec of the last frame the FC answered
        self.stop = False
        self.exit_code = 0
        self._frame: bytes | None = None
        self._next_frame: bytes | None = None  # lockstep: the next frame, packed with the integration
        self._frame_t = -1
        self._pace_wall = 0.0
        self._pace_sim = 0
        self.period = PeriodStats()  # real time: wall period of the sent frames
        self.frames = 0  # frames completed (lockstep) or sent (real time)
        self.run_wall_s = 0.0  # lockstep: wall time with the clock running
        # lockstep at --speed max, statistics wanted: the FC's answer read → the next frame sent, µs
        self.split = FrameSplit("rx_to_send", "send") if FrameSplit.wanted() and not self.realtime \
            and math.isinf(self.speed) else None

    def _datagram(self, data: bytes, addr):
        """Act on one datagram from the FC; returns the HIL_ACTUATOR_CONTROLS in it (or None)."""
        self.stats.rx += 1
        act = parse_actuators(data)
        if act is not None:  # the every-frame answer: nothing else in the datagram
            return self._answer_from(act, addr)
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

    def _answer_from(self, act, addr):
        """The every-frame answer act, from addr, if addr is the FC's; another address is the FC
        only if it answers the frame in flight (a restarted FC); else counted, None."""
        if addr != self.fc_addr:
            if self.fc_addr is not None and int(act.time_usec) != self._frame_t:
                self.stats.rx_foreign += 1
                return None
            self._fc_at(addr)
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
        what = self.apply_clock(mode, m.param2, self.last_done_us)
        if what in (ACK_NOW, HELD_NOW):
            self._ack_clock(100)
        elif what == RUN:
            self._resume()
        elif what == DENY:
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

    def _enter_hold(self) -> None:
        """Hold the clock and say so (COMMAND_ACK progress 100).  Pipelined, the frame in flight
        (sent, its answer not applied yet) is answered first, re-sent as need be, and its answer
        kept for the next frame: the FC has then ticked every frame sent before the hold is
        acknowledged, so commands given while held act from the same tick whether or not that
        frame was lost on the way (it used to be ticked after them when it was)."""
        if self.pipeline and self._prev_frame is not None:  # (_prev_t is set with it)
            t, frame = self._prev_t, self._prev_frame
            t0 = t_sent = time.perf_counter()
            while not self.stop and not (self._stash is not None and int(self._stash.time_usec) == t):
                now = time.perf_counter()
                if now - t0 > FC_LOST_S:  # the FC is gone: hold anyway (the next frame finds out)
                    break
                if now - t_sent >= self.resend_s:
                    self._send(frame, lossy=True)
                    self.stats.resends += 1
                    t_sent = now
                a = self._recv(max(0.0, self.resend_s - (time.perf_counter() - t_sent)))
                if a is not None:
                    self._stash = a
        self.held = True
        self._ack_clock(100)

    def run_stats(self) -> dict:
        d = {"mode": "realtime" if self.realtime else "lockstep", "frames": self.frames,
             "frame_us": self.frame_us, "sim_s": self.plant.time_us * 1e-6, "resends": self.stats.resends,
             "spin_backoffs": self.spin.backoffs, "spin_waits": self.spin.waits, "spin_hits": self.spin.hits}
        if self.realtime:
            d["period"] = self.period.summary()
        else:
            d["run_wall_s"] = self.run_wall_s
            if self.split is not None:
                d["frame_split_us"] = self.split.summary()
        return d

    def _wait_fc(self) -> bool:
        """Until the FC has said hello; False when stopping."""
        t0 = time.perf_counter()
        told = False
        while self.fc_addr is None and not self.stop:
            self._recv(IDLE_POLL_S, idle=True)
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
                self._next_frame = None  # packed before the hold: the world may change while held
                a = self._recv(IDLE_POLL_S, idle=True)
                if a is not None and self.pipeline:
                    self._stash = a
                continue
            if self._frame is None:
                if self._next_frame is None:
                    self._frame = self._build_frame()
                else:  # packed with the integration (_advance_with)
                    self._frame, self._next_frame = self._next_frame, None
                    self.mav.seq = (self.mav.seq + 2) & 0xFF
                self._frame_t = pl.time_us
                t1 = time.perf_counter() if self.split is not None else 0.0
                self._send(self._frame, lossy=True)
                t_sent = t_wait0 = time.perf_counter()
                if self.split is not None and t_prev:  # the answer read (t_prev) → this frame packed, then sent
                    self.split.frame(t_prev, t1, t_sent)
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
                self.rtt_s, self.resend_s = next_resend(self.rtt_s, now - t_sent)
            if act is not None:
                self._advance_with(act.controls)
            else:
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
                self._enter_hold()
                continue
            if self.hold_requested:
                self.hold_requested = False
                self._enter_hold()
                continue
            if not math.isinf(self.speed):
                target = self._pace_wall + (pl.time_us - self._pace_sim) * 1e-6 / self.speed
                ahead = target - time.perf_counter()
                if ahead > 0.0005:
                    time.sleep(ahead)
                elif ahead < -0.25:  # far behind (stall, slow machine): do not race to catch up
                    self._pace_wall = time.perf_counter()
                    self._pace_sim = pl.time_us

    def _advance_with(self, cmds) -> None:
        """Lockstep: the frame integrated with the FC's commands, and the next frame packed in the
        same compiled call (``Plant.advance_packed``; numbered from the link's sequence, which the
        loop advances when it sends it) unless something else is due in it or a dropped-datagram
        count is to be said.  The loop sends that one next, or drops it if it holds first."""
        mav = self.mav
        n = self.plant.advance_packed(cmds, self.frame_dt, self._fbuf_u8, mav.seq, mav.srcSystem, mav.srcComponent,
                                      pack=self.stats.dropped == self._dropped_said)
        if n:
            self._next_frame = self._fmv[:n].tobytes()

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
