"""The plant process for many vehicles: one world (``plant.world.World``), one clock, N
simulator links (``quad-sitl plant --count N``, started by ``quad-sitl up --count N``).

Vehicle i's link is UDP 127.0.0.1:4560+I+i (its own socket, :class:`VehicleLink`: the single
plant's datagram handling, frames and link faults, ``plant.shell.loop.PlantShell``), served
by one FC process (system id 1+I+i).  The world waits for every FC's hello (up to
STARTUP_WAIT_S; one that comes later joins when it says hello), then:

Lockstep: a world step sends each vehicle its frame, waits until every *live* FC has answered
its own (re-sending a frame not answered within the re-send time-out), applies each answer to
its vehicle and integrates every vehicle one frame period.  Vehicles whose FCs run other loop
rates step at their own periods: each step takes the vehicles furthest behind.  An FC that does
not answer for FC_LOST_S (wall) is gone: its vehicle's motors spin down (commands 0) and it
falls while the others fly on; the world no longer waits for it.  It is waited for again once
an FC answers its current frame, or says hello from a new address (``quad-sitl fc --instance
i`` restarted).  While the world waits for a slow FC longer than WAIT_STANDBY_S, the FCs that
have answered are told the clock stands (a HEARTBEAT with system_status STANDBY, as while
held), so that they do not take the pause for a lost simulator; ACTIVE once it goes on.

The clock (SIM_CLOCK from any FC) holds and runs the whole world, as the single plant's: the
FCs whose clients asked get the COMMAND_ACK at the hold, the others a STANDBY heartbeat; an
ACTIVE heartbeat to all when it runs again.  Same seeds, same commands → the same flights.

Vehicles closer than the sum of their rotor radii are reported once per contact (a log line);
they do not interact.  Real time (``--realtime``): every vehicle on the wall clock at the
world's frame rate, holding its latest command.  ``--pipeline`` is for one vehicle only.
"""
from __future__ import annotations

import hashlib
import math
import select
import struct
import time

from plant.shell.loop import FC_LOST_S, RESEND_MAX_S, STALL_S, PlantShell, next_resend
from plant.world import World
from simlink import mavlink
from simlink.clock import ACK_NOW, DENY, HELD_NOW, RUN, ClockRules
from simlink.runtime import IDLE_POLL_S, PeriodStats, log_line, write_stats

STARTUP_WAIT_S = 60.0  # wall: wait this long for every FC's first hello before starting without it
WAIT_STANDBY_S = 0.1  # wall: waiting this long for a slow FC, tell the others the clock stands
COLLISION_EVERY = 5  # world steps between collision checks (10 ms at 500 Hz)
ZERO = (0.0, 0.0, 0.0, 0.0)


class VehicleLink(PlantShell):
    """One vehicle's simulator link in a world: the single plant's socket, datagram handling,
    frames and link faults; its clock requests go to the world."""

    def __init__(self, world_shell: "WorldShell", index: int, sysid: int, plant, port: int, **kw) -> None:
        self.world = world_shell
        self.index = index
        self.sysid = sysid
        self.live = False  # the world waits for this FC's answers
        self.act = None  # the answer to the frame in flight
        self.told_standby = False  # told the clock stands while the world waits for another FC
        self.ground_said = True  # a dead vehicle's touchdown reported
        self.last_act_wall = 0.0
        super().__init__(plant, port, **kw)

    # the clock state the FC's hello is answered with: the world's, or "stands" while the world
    # waits for another FC and until this FC's next frame has gone out (an ACTIVE answer before
    # that frame would have it find its last frame long ago and take the plant for lost)
    held = property(lambda self: self.world.held or self.told_standby or self in self.world._activate,
                    lambda self, v: None)

    @property
    def name(self) -> str:
        return f"vehicle {self.index} (system {self.sysid})"

    def _clock_request(self, m) -> None:
        self.world.clock_request(self, m)

    def _fc_at(self, addr) -> None:
        super()._fc_at(addr)
        self.world.fc_joined(self)

    def tell_clock(self, standing: bool) -> None:
        """A HEARTBEAT whose system_status says whether the clock stands (STANDBY) or runs."""
        if self.fc_addr is None:
            return
        st = mavlink.MAV_STATE_STANDBY if standing else mavlink.MAV_STATE_ACTIVE
        hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, st, 3)
        self._send(self._pack(hb), lossy=False)


class WorldShell(ClockRules):
    """The many-vehicle plant loop (see the module docstring)."""

    def __init__(self, world: World, ports: list[int], sysids: list[int], bind: str = "127.0.0.1",
                 speed: float = 1.0, realtime: bool = False, frame_hz: float = 500.0, hold: bool = False,
                 duration: float | None = None, link_loss: float = 0.0, seeds: list[int] | None = None,
                 link_delay_ms: float = 0.0, link_reorder: bool = False, resend_s: float | None = None,
                 log=None) -> None:
        self.world = world
        self.log = log or log_line
        self.speed = speed
        self.realtime = realtime
        self.duration_us = None if duration is None else int(round(duration * 1e6))
        self.held = hold
        self.run_until_us: int | None = None
        self.hold_requested = False
        self.askers: list[VehicleLink] = []  # links whose clients asked for the coming hold
        self._activate: list[VehicleLink] = []  # to be told the clock runs, right after their next frame
        self.last_done_us = -1
        self.stop = False
        self.exit_code = 0
        self.frames = 0
        self.run_wall_s = 0.0
        self.period = PeriodStats()  # real time: wall period of the world's frames
        self.resend_fixed = resend_s
        self.resend_s = resend_s if resend_s is not None else RESEND_MAX_S
        self.rtt_s = 0.0
        self.pending: set = set()
        self._due: list = []
        self._started = False
        self._pace_wall = 0.0
        self._pace_sim = 0
        self._pace_speed = speed
        seeds = seeds if seeds is not None else list(range(len(world)))
        self.links: list[VehicleLink] = []
        try:
            for i, (pl, port) in enumerate(zip(world.plants, ports)):
                prefix = f"plant: vehicle {i} (system {sysids[i]}): "
                self.links.append(VehicleLink(
                    self, i, sysids[i], pl, port, bind=bind, speed=speed, realtime=realtime, frame_hz=frame_hz,
                    link_loss=link_loss, seed=seeds[i], link_delay_ms=link_delay_ms, link_reorder=link_reorder,
                    resend_s=resend_s, log=lambda s, p=prefix: self.log(s.replace("plant: ", p, 1))))
        except OSError:
            for ln in self.links:
                ln.sock.close()
            raise
        self.socks = [ln.sock for ln in self.links]
        self._by_sock = {ln.sock: ln for ln in self.links}
        self._faulty = link_delay_ms > 0.0 or link_reorder

    # ------------------------------------------------------------------ the clock
    def clock_request(self, link: VehicleLink, m) -> None:
        """SIM_CLOCK from one FC: for the whole world (as ``PlantShell._clock_request``)."""
        mode = m.param1
        if self.realtime:
            link._deny_clock()
            return
        what = self.apply_clock(mode, m.param2, self.last_done_us)
        if what == ACK_NOW:
            link.last_done_us = self.last_done_us
            link._ack_clock(100)
        elif what == DENY:
            link._deny_clock()
        elif what == RUN and self.run_until_us is None:
            self._resume()  # runs freely: not an asker of the next hold's ack
        else:
            self._ask(link)
            if what == HELD_NOW:
                self._enter_hold()
            elif what == RUN:
                self._resume()

    def _ask(self, link: VehicleLink) -> None:
        if link not in self.askers:
            self.askers.append(link)

    def _enter_hold(self) -> None:
        """Hold the world: the askers get the ACCEPTED ack, every other FC a STANDBY heartbeat."""
        self.held = True
        self.run_until_us = None
        self.hold_requested = False
        for ln in self.askers:
            ln.last_done_us = self.last_done_us
            ln._ack_clock(100)
        for ln in self.links:
            if ln not in self.askers:
                ln.tell_clock(True)
        self.askers = []
        self._activate = []

    def _resume(self) -> None:
        if self.held:
            self.held = False
            self._pace_wall = time.perf_counter()
            self._pace_sim = self._time_us()
            for ln in self.links:
                ln.told_standby = False
            # each FC is told the clock runs right after its next frame, never before it: told
            # first, it would find its last frame long ago and take the plant for lost
            self._activate = list(self.links)

    def _time_us(self) -> int:
        return min(ln.plant.time_us for ln in self.links)

    # ------------------------------------------------------------------ flight controllers
    def fc_joined(self, link: VehicleLink) -> None:
        """An FC said hello from a new address (first start, or restarted): wait for it."""
        if link.live:
            return
        link.live = True
        link.last_act_wall = time.perf_counter()
        if self._started:
            self.log(f"plant: {link.name}: a flight controller said hello at t = {self._time_us() * 1e-6:.3f} s; "
                     "the world waits for it again")
            if link._frame is not None and link in self._due:
                self.pending.add(link)

    def _answer(self, link: VehicleLink, act) -> None:
        link.last_act_wall = time.perf_counter()
        if self.realtime:
            link.plant.set_commands(act.controls)
            return
        if link._frame is None or int(act.time_usec) != link._frame_t:
            return  # an answer to an earlier frame (re-sent, or a dead FC's backlog)
        link.act = act
        if link in self.pending:
            self.pending.discard(link)
        elif not link.live:
            link.live = True
            self.log(f"plant: {link.name}: the flight controller answers again at t = {link._frame_t * 1e-6:.3f} s; "
                     "the world waits for it again")

    def _lost(self, link: VehicleLink, quiet_s: float) -> None:
        link.live = False
        link.act = None
        link.ground_said = link.plant.on_ground  # a touchdown is reported if it was in the air
        link.plant.set_commands(ZERO)
        others = sum(ln.live for ln in self.links)
        self.log(f"plant: {link.name}: no actuator command for {quiet_s:.1f} s at t = "
                 f"{link.plant.time_us * 1e-6:.3f} s: its flight controller is gone; motors spin down and the "
                 f"vehicle falls; the world no longer waits for it and goes on with {others} other "
                 f"flight controller{'s' if others != 1 else ''}")

    # ------------------------------------------------------------------ receiving
    def _poll(self, timeout: float) -> None:
        """Wait up to ``timeout`` for datagrams on any link; handle every one waiting."""
        if self._faulty:
            due = []
            for ln in self.links:
                if ln._delayed:
                    ln._flush_delayed()
                    if ln._delayed:
                        due.append(min(d[0] for d in ln._delayed))
            if due:
                timeout = min(timeout, max(0.0, min(due) - time.perf_counter()))
        try:
            r, _, _ = select.select(self.socks, (), (), max(0.0, timeout))
        except InterruptedError:
            return
        for s in r:
            ln = self._by_sock[s]
            while True:
                try:
                    n, addr = s.recvfrom_into(ln._rbuf)
                except OSError:  # nothing waiting (EAGAIN), interrupted, or an ICMP error
                    break
                act = ln._received(n, addr)
                if act is not None:
                    self._answer(ln, act)

    # ------------------------------------------------------------------ loops
    def run(self) -> int:
        ports = ", ".join(str(ln.port) for ln in self.links)
        self.log(f"plant: simulator link on UDP {self.links[0].sock.getsockname()[0]} ports {ports}: a world of "
                 f"{len(self.links)} vehicles, {'real time' if self.realtime else 'lockstep'}"
                 f"{'' if self.realtime else ', speed ' + ('max' if math.isinf(self.speed) else f'{self.speed:g}')}"
                 f"{', clock held' if self.held else ''}; waiting for the flight controllers")
        try:
            if self._wait_all():
                self._started = True
                if self.realtime:
                    self._run_realtime()
                else:
                    self._run_lockstep()
        finally:
            for ln in self.links:
                self.log(f"plant: {ln.name}: stopped at t = {ln.plant.time_us * 1e-6:.3f} s; link: {ln.stats}; "
                         f"state {ln.state_digest()}")
                ln.sock.close()
            self.log(f"plant: world stopped at t = {self._time_us() * 1e-6:.3f} s; state {self.state_digest()}")
            d = {"mode": "realtime" if self.realtime else "lockstep", "vehicles": len(self.links),
                 "frames": self.frames, "sim_s": self._time_us() * 1e-6,
                 "resends": sum(ln.stats.resends for ln in self.links), "run_wall_s": self.run_wall_s}
            if self.realtime:
                d["period"] = self.period.summary()
            write_stats("plant", d)
        return self.exit_code

    def state_digest(self) -> str:
        """A short hash of every vehicle's true state (determinism checks compare it)."""
        h = hashlib.sha1()
        for ln in self.links:
            pl = ln.plant
            h.update(struct.pack("<q13d4d", pl.time_us, *pl.state, *pl.rpm))
        return h.hexdigest()[:16]

    def _wait_all(self) -> bool:
        """Until every FC has said hello (or STARTUP_WAIT_S passed); False when stopping."""
        t0 = time.perf_counter()
        told = False
        while not self.stop:
            missing = [ln for ln in self.links if ln.fc_addr is None]
            waited = time.perf_counter() - t0
            if not missing:
                self.log(f"plant: all {len(self.links)} flight controllers connected: "
                         + ", ".join(f"{ln.index} at {ln.fc_addr[0]}:{ln.fc_addr[1]}" for ln in self.links))
                return True
            if waited > STARTUP_WAIT_S:
                self.log(f"plant: no hello from vehicle{'s' if len(missing) > 1 else ''} "
                         f"{', '.join(str(ln.index) for ln in missing)} after {STARTUP_WAIT_S:.0f} s; starting "
                         "without them (each joins when its flight controller says hello)")
                return True
            if not told and waited > STALL_S:
                told = True
                self.log(f"plant: waiting for the flight controllers of vehicles "
                         f"{', '.join(f'{ln.index} (port {ln.port})' for ln in missing)}")
            self._poll(IDLE_POLL_S)
        return False

    def _await(self) -> bool:
        """Until every pending FC has answered its frame (or is declared gone); False: stopping."""
        pending = self.pending
        t_sent = t0 = time.perf_counter()
        clean = True
        told: list[VehicleLink] = []  # told the clock stands while the world waits (once a step)
        telling = True
        while pending and not self.stop:
            if self.held:  # held with the frames in flight: they complete once the world runs again
                self._poll(IDLE_POLL_S)
                t_sent = t0 = time.perf_counter()
                clean = False
                continue
            now = time.perf_counter()
            if now - t_sent >= self.resend_s:
                for ln in pending:
                    ln._send(ln._frame, lossy=True)
                    ln.stats.resends += 1
                t_sent = now
                clean = False
            waited = now - t0
            if waited > FC_LOST_S:
                for ln in sorted(pending, key=lambda x: x.index):
                    self._lost(ln, waited)
                pending.clear()
                break
            if waited > WAIT_STANDBY_S and telling:
                telling = False
                for ln in self.links:
                    if ln.live and ln not in pending:
                        ln.told_standby = True
                        ln.tell_clock(True)
                        told.append(ln)
            self._poll(max(0.0, min(self.resend_s - (now - t_sent), FC_LOST_S - waited)))
        if self.stop:
            return False
        now = time.perf_counter()
        if clean and self.resend_fixed is None:
            self.rtt_s, self.resend_s = next_resend(self.rtt_s, now - t0)
        for ln in told:
            if ln.told_standby:
                ln.told_standby = False
                if not self.held:
                    self._activate.append(ln)  # after its next frame (see _resume)
        return True

    def _run_lockstep(self) -> None:
        links = self.links
        self._pace_wall = time.perf_counter()
        self._pace_sim = self._time_us()
        t_prev = 0.0
        while not self.stop:
            if self.held:
                t_prev = 0.0
                self._poll(IDLE_POLL_S)
                continue
            t = self._time_us()
            due = self._due = [ln for ln in links if ln.plant.time_us == t]
            act = self._activate
            for ln in due:
                ln.act = None
                ln._frame = ln._build_frame()
                ln._frame_t = t
                ln._send(ln._frame, lossy=ln.live and ln not in act)
            if act:
                self._activate = [ln for ln in act if ln not in due]
                for ln in act:
                    if ln in due:
                        ln.tell_clock(False)
            self.pending = {ln for ln in due if ln.live}
            if not self._await():
                return
            for ln in due:
                pl = ln.plant
                if ln.act is not None:
                    pl.set_commands(ln.act.controls)
                pl.advance(ln.frame_dt)
                ln.last_done_us = t
                ln._frame = None
                ln.frames += 1
                if not ln.ground_said and pl.on_ground:
                    ln.ground_said = True
                    self.log(f"plant: {ln.name} on the ground at t = {pl.time_us * 1e-6:.3f} s, touchdown "
                             f"{pl.touchdown_speed:.1f} m/s" + (": CRASH" if pl.crashed else ""))
            self._due = []
            self.last_done_us = t
            self.frames += 1
            now = time.perf_counter()
            if t_prev:
                self.run_wall_s += now - t_prev
            t_prev = now
            if self.frames % COLLISION_EVERY == 0:
                self._collisions()
            if self.duration_us is not None and t >= self.duration_us:
                self.log(f"plant: --duration reached (t = {t * 1e-6:.3f} s)")
                return
            if (self.run_until_us is not None and t >= self.run_until_us) or self.hold_requested:
                self._enter_hold()
                continue
            self._pace(any(ln.live for ln in links))

    def _pace(self, anyone: bool) -> None:
        """--speed N: keep simulated time at N x wall time; with no FC left, real time at most."""
        speed = self.speed if anyone else min(self.speed, 1.0)
        t = self._time_us()
        if speed != self._pace_speed:
            self._pace_speed = speed
            self._pace_wall, self._pace_sim = time.perf_counter(), t
        if math.isinf(speed):
            return
        target = self._pace_wall + (t - self._pace_sim) * 1e-6 / speed
        ahead = target - time.perf_counter()
        if ahead > 0.0005:
            self._poll(ahead)  # answers to nothing in flight; clock requests and hellos are taken
        elif ahead < -0.25:  # far behind (stall, slow machine): do not race to catch up
            self._pace_wall, self._pace_sim = time.perf_counter(), t

    def _collisions(self) -> None:
        for c in self.world.collisions(self._time_us()):
            a, b = self.links[c.i], self.links[c.j]
            self.log(f"plant: collision: {a.name} and {b.name} {c.distance_m:.2f} m apart at t = "
                     f"{c.t_us * 1e-6:.3f} s (no physical interaction: they fly through each other)")

    def _run_realtime(self) -> None:
        links = self.links
        next_t = time.perf_counter()
        stall_said: set = set()
        for ln in links:
            ln.last_act_wall = next_t
        while not self.stop:
            dt_us = min(ln.frame_us for ln in links)
            dt = dt_us * 1e-6
            for ln in links:
                ln._send(ln._build_frame(), lossy=True)
            self.period.mark(time.perf_counter(), dt)
            self.frames += 1
            next_t += dt
            while not self.stop:
                now = time.perf_counter()
                if now >= next_t:
                    break
                self._poll(next_t - now)
            for ln in links:
                quiet = now - ln.last_act_wall
                if quiet > STALL_S and ln.index not in stall_said:
                    stall_said.add(ln.index)
                    self.log(f"plant: {ln.name}: no HIL_ACTUATOR_CONTROLS for {quiet:.1f} s: its flight controller "
                             "stalled or is not running (holding the last command)")
                elif quiet < STALL_S and ln.index in stall_said:
                    stall_said.discard(ln.index)
                    self.log(f"plant: {ln.name}: flight controller answering again")
            self.last_done_us = self._time_us()
            for ln in links:
                ln.plant.advance(dt)
            if self.frames % COLLISION_EVERY == 0:
                self._collisions()
            if self.duration_us is not None and self._time_us() >= self.duration_us:
                self.log(f"plant: --duration reached (t = {self._time_us() * 1e-6:.3f} s)")
                return
            if now - next_t > 0.25:
                next_t = time.perf_counter()  # far behind: re-anchor
