"""The flight-controller process: the firmware core behind its MAVLink links.

Links (instance I, all UDP on 127.0.0.1 unless asked):
  simulator link — the FC "connects" to the plant at 127.0.0.1:4560+I (a socket on an ephemeral
    port; it says hello with HEARTBEAT + PARAM_VALUE SYS_LOOP_HZ until frames flow); once the
    plant answers from that very address the socket is connected to it (it then takes datagrams
    from the plant only, and sends without an address: a cheaper send per frame);
  GCS link — binds 127.0.0.1:18570+I, sends telemetry to every --gcs address (default
    127.0.0.1:14550) and to any peer that writes to it;
  API link — binds 127.0.0.1:14580+I, sends to every --api address (default 127.0.0.1:14540+I).

Loop: wait (select) on all sockets; first every datagram from the ground links (so a command
sent while the clock is held takes effect at the next tick), then at most one simulator
datagram (split by ``fc_firmware.shell.frames``): the non-IMU messages go to
``Firmware.handle_sim_message``, HIL_SENSOR ticks the firmware once and HIL_ACTUATOR_CONTROLS
goes back at once (``fc_firmware.shell.output_writer``).  A repeated time_usec is answered with
the previous output and nothing else in that datagram is used (a re-sent frame).

Parameters persist per instance in ``<state-dir>/params-<I>.json`` (the values set over
MAVLink or loaded from there; written atomically on every change); ``--params FILE`` overrides
are applied after them and are not persisted.  The uploaded plans (mission, fence, rally)
persist the same way in ``<state-dir>/plans-<I>.json``.
"""
from __future__ import annotations

import select
import time

from fc_firmware.firmware import Firmware
from fc_firmware.mavlink.link import COALESCE_S, Link
from fc_firmware.mavlink.services import Services
from fc_firmware.navigator.plan import PlanSet
from fc_firmware.shell.frames import frame_messages, ground_datagram, sim_lean_parsers, split_sim_datagram
from fc_firmware.shell.fast_frame import FastFrame
from fc_firmware.shell.fast_frame import enabled as fast_frame_enabled
from fc_firmware.shell.output_writer import OutputWriter
from fc_firmware.shell.param_store import ParamStore
from fc_firmware.shell.plan_store import PlanStore
from simlink import mavlink
from simlink.protocol import DEFAULT_HOME, PIPELINED, SIM_CLOCK
from simlink.runtime import (IDLE_POLL_S, PIPE_SPIN_S, SPIN_S, FrameSplit, PeriodStats, Spin, apply_placement, log_line,
                             write_stats)
from simlink.udp import LinkStats, poll_ready, udp_socket

STALL_S = 2.0
FAST_EVERY = 8  # lockstep: ground links and housekeeping once per this many frames at most
GAP_GIVE_UP_S = 0.5  # pipelined: a missing frame not re-sent by then is skipped (logged as stale)
PLANT_RESTART_US = 500_000  # lockstep: a frame this much older than the last tick is a new world
SIM_LOST_S = 0.3  # lockstep, clock running: no frame for this long (wall) means the plant is gone
HELLO_PERIOD_S = 0.5
class FcShell:
    """The FC process loop (see the module docstring)."""

    def __init__(self, fw: Firmware, sysid: int, sim_addr: tuple[str, int], gcs_bind: tuple[str, int],
                 api_bind: tuple[str, int], gcs_peers: list, api_peers: list,
                 home=DEFAULT_HOME, realtime: bool = False, store: ParamStore | None = None,
                 offboard_loss_s: float = 1.0, log=None, plan_store: PlanStore | None = None,
                 plans: PlanSet | None = None) -> None:
        self.fw = fw
        self.sysid = sysid
        self.realtime = realtime
        self.log = log or log_line
        self.store = store
        self.plan_store = plan_store
        self.sim_addr = sim_addr
        self.sim = udp_socket((sim_addr[0], 0))
        self._sim_connected = False  # connected to sim_addr (after the plant answered from there)
        self.sim_mav = mavlink.MAVLink(None, sysid, 1)
        self.sim_rx_mav = mavlink.MAVLink(None, 0, 0)
        self._lean_sim = sim_lean_parsers()
        self.writer = OutputWriter(fw, self.sim_mav)
        self.sim_stats = LinkStats()
        self.gcs = Link("GCS", udp_socket(gcs_bind), sysid, gcs_peers)
        self.api = Link("API", udp_socket(api_bind), sysid, api_peers)
        self.links = [self.gcs, self.api]
        self.svc = Services(fw, self.links, sysid, home, realtime=realtime, persist=self._persist,
                            forward_clock=self._to_plant, offboard_loss_s=offboard_loss_s, log=self.log,
                            plans=plans, persist_plans=self._persist_plans)
        if not realtime:  # lockstep: the telemetry of ticks less than COALESCE_S of wall time apart travels together
            self.svc.coalesce_s = COALESCE_S
        # the usual frame's ordinary tick in one compiled call (lockstep; QUAD_SITL_FAST_FRAME=0: off)
        self.compiled_frame = FastFrame(fw, self.svc, self.writer, self.sim_rx_mav) \
            if fast_frame_enabled() and not realtime else None
        self.stop = False
        self.frames = 0
        self.resent = 0
        self.last_frame_wall = 0.0
        self.got_frames = False
        self.plant_heard = False  # any datagram from the plant yet
        self.pipelined = False  # the plant said its lockstep is pipelined (HEARTBEAT custom_mode)
        self.spin = Spin(0.0 if realtime else SPIN_S)  # busy-poll for the plant's frame (lockstep)
        self._sim_ready = poll_ready(self.sim)
        self._prev_out = None  # pipelined: (time_usec, output) of the tick before the last
        self._fast = 0  # frames taken on the lockstep fast path
        self._gap_t = -1  # pipelined: a frame that came after a missing one, held back
        self._gap_wall = 0.0  # … since this wall time (monotonic s)
        self._rate = (0.0, 0.0, -1)  # loop rate (Hz), the rate before it, time_usec of the change
        self._for_plant: list = []  # commands held until the plant is there (it may start later)
        self.held = False
        self.rt_offset_us = 0  # real time only: FC clock minus plant clock after a sensor gap
        self.rt_last_plant_us = -1  # real time only: the newest plant time_usec used
        self._stall_reported = False
        self._sim_lost = False  # lockstep: the simulator went silent and the firmware was told
        self.period = PeriodStats()  # real time: wall period between tick starts (frame received)
        self.out_period = PeriodStats()  # real time: wall period between outputs sent (after each tick)
        self.tick_max_s = 0.0  # real time: longest frame-in to output-out
        self.tick_late = 0  # real time: ticks that took longer than a frame period
        self._t_rx = 0.0
        # lockstep, statistics wanted: the frame's time from the datagram read to the output sent, µs
        self.split = FrameSplit("rx_to_tick", "tick", "send", "after_send") if FrameSplit.wanted() and not realtime \
            else None

    # ------------------------------------------------------------------ plumbing
    def _persist(self, name: str, value: float) -> None:
        if self.store is None:
            return
        try:
            self.store.set(name, value, self.fw.params.definition(name).default)
        except OSError as e:
            self.log(f"fc: cannot store parameters in {self.store.path}: {e}")
            self.svc.statustext(mavlink.MAV_SEVERITY_WARNING, "Parameter storage failed")

    def _persist_plans(self, plans: PlanSet) -> None:
        if self.plan_store is None:
            return
        try:
            self.plan_store.save(plans)
        except OSError as e:
            self.log(f"fc: cannot store plans in {self.plan_store.path}: {e}")
            self.svc.statustext(mavlink.MAV_SEVERITY_WARNING, "Plan storage failed")

    def _to_plant(self, *msgs) -> None:
        if not self.plant_heard and msgs[0].get_type() == "COMMAND_LONG":
            # a clock or fault command before the plant's socket is up would be lost: keep it
            self._for_plant.extend(msgs)
            return
        parts = []
        for msg in msgs:
            parts.append(msg.pack(self.sim_mav))
            self.sim_mav.seq = (self.sim_mav.seq + 1) & 0xFF
            if msg.get_type() == "COMMAND_LONG" and msg.command == SIM_CLOCK and msg.param1 != 0.0:
                self.held = False
                self.last_frame_wall = time.monotonic()
        try:
            self.sim.sendto(b"".join(parts), self.sim_addr)
            self.sim_stats.tx += 1
        except OSError:
            self.sim_stats.tx_errors += 1

    def _try_sim(self) -> bytes | None:
        """One datagram from the simulator link if one is waiting (asked with
        ``simlink.udp.poll_ready`` first: for busy-polling)."""
        return self._read_sim() if self._sim_ready(0) else None

    def _read_sim(self) -> bytes | None:
        """One datagram from the simulator link (non-blocking; after select said it is readable)."""
        try:
            if self._sim_connected:
                return self.sim.recv(4096)
            data, addr = self.sim.recvfrom(4096)
        except OSError:  # nothing waiting (EAGAIN), interrupted, or the plant is not there (ICMP)
            return None
        if addr == self.sim_addr:  # the plant answers from where it is sent to: connect there
            try:
                self.sim.connect(self.sim_addr)
                self._sim_connected = True
            except OSError:
                pass
        return data

    def _hello(self) -> None:
        hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0,
                                               mavlink.MAV_STATE_STANDBY, 3)
        self._to_plant(hb, self.svc.param_value("SYS_LOOP_HZ"))  # one datagram

    # ------------------------------------------------------------------ simulator link
    def _sim_datagram(self, data: bytes) -> None:
        st = self.sim_stats
        st.rx += 1
        if not self.plant_heard:
            self.plant_heard = True
            if self._for_plant:
                pending, self._for_plant = self._for_plant, []
                self._to_plant(*pending)
        fw = self.fw
        cf = self.compiled_frame
        if cf is not None and self.got_frames:
            split = self.split
            prev = (fw.last_tick_us, fw.last_output) if self.pipelined else None  # the tick before, for re-sent frames
            t1 = time.perf_counter() if split is not None else 0.0
            answer = cf.answer(data)
            if answer is not None:  # the tick is done: the answer out, then the firmware's bookkeeping
                t3 = 0.0
                if split is None:
                    self._send(answer)
                else:
                    t2 = time.perf_counter()
                    self._send(answer)
                    t3 = time.perf_counter()
                    split.frame(self._t_rx, t1, t2, t3)
                cf.finish()
                if self.pipelined:
                    self._prev_out = prev
                    self._note_rate(fw.last_tick_us)
                self._ticked(split, t3)
                return
        msgs = self.split_sim(data)
        if msgs is None:
            st.rx_bad += 1
            self.svc.extra_errors += 1
            return
        sensor = None
        for m in msgs:
            if m.get_type() == "HIL_SENSOR":
                sensor = m
                break
        if sensor is not None:
            if self.realtime:
                t_plant = int(sensor.time_usec)
                if t_plant <= self.rt_last_plant_us:
                    # overtaken on the way (older than a frame already used): dropped, counted
                    self.sim_stats.rx_stale += 1
                    return
                self.rt_last_plant_us = t_plant
                # after stale ticks (frames stopped) the FC clock ran on: keep it monotonic
                if t_plant + self.rt_offset_us <= fw.last_tick_us:
                    self.rt_offset_us = fw.last_tick_us + 1000 - t_plant
                if self.rt_offset_us:
                    sensor.time_usec = t_plant + self.rt_offset_us
            elif int(sensor.time_usec) == fw.last_tick_us and fw.last_output is not None:
                self.resent += 1
                self._send_output(fw.last_output)
                return
            elif (self.pipelined and fw.last_output is not None
                  and fw.last_tick_us - PLANT_RESTART_US <= int(sensor.time_usec) < fw.last_tick_us):
                # pipelined: the plant re-sent the frame before the last one (its answer was lost),
                # or a frame this FC skipped; answer from the history, else with the newest output
                self.resent += 1
                t = int(sensor.time_usec)
                prev = self._prev_out
                out = prev[1] if prev is not None and prev[0] == t else fw.last_output
                if out.time_usec != t:
                    out = mavlink.MAVLink_hil_actuator_controls_message(t, out.controls, out.mode, out.flags)
                self._send_output(out)
                return
            elif self.pipelined and fw.last_tick_us >= 0 and self._gap(int(sensor.time_usec)):
                st.rx_stale += 1
                return
            elif int(sensor.time_usec) < fw.last_tick_us - PLANT_RESTART_US:
                # the simulated world started again (a restarted plant): so does the firmware
                self.log(f"fc: simulator time went back from {fw.last_tick_us * 1e-6:.3f} s to "
                         f"{int(sensor.time_usec) * 1e-6:.3f} s: the plant restarted; rebooting the firmware")
                fw.reboot()
                self.svc.clock_restarted()
                fw.say(mavlink.MAV_SEVERITY_WARNING, "Simulator restarted: firmware rebooted")
            frame_messages(fw, self.svc, msgs)
            if not self.got_frames:
                self.got_frames = True
                self.log(f"fc: sensor frames from the plant at {self.sim_addr[0]}:{self.sim_addr[1]}")
            if self.pipelined:
                self._prev_out = (fw.last_tick_us, fw.last_output)
            split = self.split
            if split is None:
                self._send_output(fw.tick(sensor))
            else:  # where the frame's time goes (quad-sitl bench): parse, tick, send, after the send
                t1 = time.perf_counter()
                out = fw.tick(sensor)
                t2 = time.perf_counter()
                self._send_output(out)
                t3 = time.perf_counter()
                split.frame(self._t_rx, t1, t2, t3)
            self._ticked(split, t3 if split is not None else 0.0)
            return
        for m in msgs:
            if m.get_type() == "COMMAND_ACK" and m.command == SIM_CLOCK:
                if m.result == mavlink.MAV_RESULT_ACCEPTED and m.progress == 100:
                    self.held = True
                self.svc.clock_ack(m)
            elif m.get_type() == "HEARTBEAT":  # the plant answers our hello
                self.held = m.system_status == mavlink.MAV_STATE_STANDBY
                pipelined = bool(m.custom_mode & PIPELINED) and not self.realtime
                if pipelined != self.pipelined:
                    self.pipelined = pipelined
                    self.spin = Spin(PIPE_SPIN_S if pipelined else SPIN_S)
                    cpu = apply_placement(self.sim_addr[1], self.realtime, pipelined=pipelined, role="fc")
                    self.log(f"fc: {'pipelined' if pipelined else 'strict'} lockstep"
                             f"{'' if cpu is None else f' (on CPU {cpu})'}")

    def _ticked(self, split, t_sent: float) -> None:
        """After a tick's answer went out (either way): the frame counted, the loop's statistics,
        the services' per-tick work (telemetry); with the frame split, that work timed from t_sent."""
        fw = self.fw
        self.frames += 1
        self.last_frame_wall = time.monotonic()
        if self.realtime:
            now = time.perf_counter()
            dt = 1.0 / fw.params["SYS_LOOP_HZ"]
            self.period.mark(self._t_rx, dt)  # the loop's period: start to start, as a flight controller's
            self.out_period.mark(now, dt)
            busy = now - self._t_rx
            if busy > self.tick_max_s:
                self.tick_max_s = busy
            if busy > dt:
                self.tick_late += 1
        self._sim_lost = False
        if self._stall_reported:
            self._stall_reported = False
            self.log("fc: sensor frames flowing again")
        self.svc.on_tick(fw.time_us)
        if split is not None:
            split.sums[3] += time.perf_counter() - t_sent

    def _note_rate(self, t: int) -> tuple:
        """Pipelined, each frame t (µs): the loop rate, the rate before it, and when it changed."""
        hz = self.fw.params["SYS_LOOP_HZ"]
        if hz != self._rate[0]:
            self._rate = (hz, self._rate[0] or hz, t)
        return self._rate

    def _gap(self, t: int) -> bool:
        """Pipelined: True if frame t comes after a missing one and is held back (ticking it now
        would skip a tick; the plant re-sends the missing frame and this one, in order).  The
        frame spacing allowed is 1.5 loop periods, at the slower rate for 0.5 s after a loop-rate
        change; a gap that lasts GAP_GIVE_UP_S of wall time is ticked over."""
        rate, before, since = self._note_rate(t)
        slow = min(rate, before) if t - since < 500_000 else rate
        if t - self.fw.last_tick_us <= 1.5e6 / slow:
            return False
        now = time.monotonic()
        if t != self._gap_t:
            self._gap_t, self._gap_wall = t, now
            return True
        return now - self._gap_wall < GAP_GIVE_UP_S

    def split_sim(self, data: bytes) -> list | None:
        """The messages of one simulator-link datagram (truth left undecoded unless the estimator
        uses it: a HIL_STATE_QUATERNION stream decodes the newest one when it is due)."""
        return split_sim_datagram(self.sim_rx_mav, data, not self.fw.est.params.use_truth, self._lean_sim)

    def encode_output(self, out):
        """HIL_ACTUATOR_CONTROLS → one MAVLink 2 frame (the next sequence number): the tick's own
        output by the compiled writer (a view of its buffer), any other through the codec."""
        return self.writer.frame(out)

    def _send_output(self, out) -> None:
        self._send(self.encode_output(out))

    def _send(self, buf) -> None:
        """One datagram (bytes or a buffer's view) to the plant."""
        try:
            if self._sim_connected:
                self.sim.send(buf)
            else:
                self.sim.sendto(buf, self.sim_addr)
            self.sim_stats.tx += 1
        except OSError:
            self.sim_stats.tx_errors += 1

    # ------------------------------------------------------------------ ground links
    def _drain_ground(self, link: Link, now: float) -> None:
        sock = link.sock
        while True:
            try:
                data, addr = sock.recvfrom(4096)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP errors from earlier sends (nobody at a configured address)
                continue
            ground_datagram(self.svc, link, data, addr, now, self.log)

    # ------------------------------------------------------------------ loop
    def run(self) -> int:
        fw = self.fw
        g, a = self.gcs.sock.getsockname(), self.api.sock.getsockname()
        self.log(f"fc: system {self.sysid}; simulator link to {self.sim_addr[0]}:{self.sim_addr[1]}; "
                 f"GCS link on {g[0]}:{g[1]} → {', '.join(f'{h}:{p}' for h, p in self.gcs.configured) or '-'}; "
                 f"API link on {a[0]}:{a[1]} → {', '.join(f'{h}:{p}' for h, p in self.api.configured) or '-'}"
                 f"{'; real time' if self.realtime else ''}")
        socks = [self.gcs.sock, self.api.sock, self.sim]
        last_hello = 0.0
        last_wall = time.monotonic()
        last_expire = last_wall
        self.last_frame_wall = last_wall
        loop_dt = 1.0 / fw.params["SYS_LOOP_HZ"]
        try:
            while not self.stop:
                timeout = None  # None: as the ground links need (worked out below, not on the fast path)
                r = ()
                if not self.realtime and self.got_frames and not self.held:
                    # lockstep fast path: the next frame straight off the socket (busy-polled for
                    # self.spin: a blocking wake-up costs ~35 µs), the ground links and the
                    # housekeeping below on every FAST_EVERY-th frame only.  Pipelined, this side
                    # is the slower one and the frame is mostly there already: one recv first
                    # (1.3 µs, against 2.4 for a poll and then the recv)
                    data = self._read_sim() if self.pipelined else None
                    if data is None:
                        data = self.spin.poll(self._try_sim)
                    else:
                        self.spin.done(True)
                    if data is not None:
                        self._t_rx = time.perf_counter()
                        self._sim_datagram(data)
                        self._fast += 1
                        if self._fast % FAST_EVERY:
                            continue
                        timeout = 0.0
                        socks_now = socks[:2]
                    else:
                        socks_now = socks
                else:
                    socks_now = socks
                if timeout is None:
                    timeout = 0.002 if self.svc.param_queue_active() else IDLE_POLL_S
                    if self.svc.coalesce_s and self.svc.telemetry_pending():
                        timeout = min(timeout, self.svc.coalesce_s)
                    if self.realtime and self.got_frames:
                        timeout = min(timeout, loop_dt)
                try:
                    r, _, _ = select.select(socks_now, (), (), timeout)
                except InterruptedError:
                    r = ()
                now = time.monotonic()
                if r:
                    if self.gcs.sock in r:
                        self._drain_ground(self.gcs, now)
                    if self.api.sock in r:
                        self._drain_ground(self.api, now)
                    if self.sim in r:
                        data = self._read_sim()
                        if data is not None:
                            self._t_rx = time.perf_counter()
                            self._sim_datagram(data)
                self.svc.on_wall(now, now - last_wall)
                last_wall = now
                if now - last_expire > 1.0:
                    last_expire = now
                    self.svc.expire_peers(now)
                if not self.got_frames or now - self.last_frame_wall > HELLO_PERIOD_S:
                    if now - last_hello > HELLO_PERIOD_S:
                        last_hello = now
                        self._hello()
                quiet = now - self.last_frame_wall
                if self.realtime and self.got_frames and quiet > fw.params["FS_SENS_TO"]:
                    # frames stopped in real time: keep the loop (and its failsafes) running
                    fw.tick_stale(fw.last_tick_us + int(loop_dt * 1e6))
                    self.svc.on_tick(fw.time_us)
                if (not self.realtime and self.got_frames and not self.held and not self._sim_lost
                        and quiet > SIM_LOST_S):
                    # lockstep: the plant is gone (its frames are re-sent within 50 ms when lost)
                    self._sim_lost = True
                    fw.sim_link_lost(quiet)
                    self.svc.on_tick(fw.time_us)  # says it now (STATUSTEXT), without a frame
                if quiet > STALL_S and not self.held and not self._stall_reported:
                    self._stall_reported = True
                    what = ("no sensor frame from the plant yet" if not self.got_frames
                            else f"no sensor frame for {quiet:.1f} s (last t = {fw.time_us * 1e-6:.3f} s)")
                    self.log(f"fc: {what}: the plant at {self.sim_addr[0]}:{self.sim_addr[1]} stalled or "
                             "is not running (serving the ground links, saying hello)")
        finally:
            self.log(f"fc: stopped at t = {fw.time_us * 1e-6:.3f} s after {self.frames} ticks "
                     f"({self.resent} re-sent frames answered); sim link: {self.sim_stats}; "
                     f"GCS: {self.gcs.stats}; API: {self.api.stats}")
            for s in socks:
                s.close()
            d = {"mode": "realtime" if self.realtime else "lockstep", "frames": self.frames,
                 "resent": self.resent, "sim_s": fw.time_us * 1e-6, "spin_backoffs": self.spin.backoffs,
                 "spin_waits": self.spin.waits, "spin_hits": self.spin.hits,
                 "compiled_frames": self.compiled_frame.hits if self.compiled_frame is not None else 0,
                 "compiled_estimator_only": self.compiled_frame.partial if self.compiled_frame is not None else 0}
            if self.split is not None:
                d["frame_split_us"] = self.split.summary()
            if self.realtime:
                d["period"] = self.period.summary()
                d["out_period"] = self.out_period.summary()
                d["tick_max_ms"] = self.tick_max_s * 1e3
                d["tick_late"] = self.tick_late
            write_stats("fc", d)
        return 0
