"""The in-process transport: one vehicle's firmware and plant stepped in this process, with no
sockets, behind a connection the :class:`~gcs_tools.client.Vehicle` client takes as its ``conn``.

Bytes all the way, as between the two processes: the client's MAVLink 2 datagrams go to the FC's
own ground-link code (``fc_firmware.shell.frames.ground_datagram`` → ``Services``), and what the
services send comes back as the datagrams the FC would send.  The plant's sensor frame is built by
the plant shell's packer (``plant.shell.frames``) and taken apart by the FC shell's
(``split_sim_datagram``, ``frame_messages``); HIL_ACTUATOR_CONTROLS goes back written by the FC shell's
compiled writer (``fc_firmware.shell.output_writer``).

Simulated time advances only while the client waits: :meth:`InProcessLink.recv_datagram` with
nothing queued steps the world one frame (the FC ticks on the plant's frame, then the plant
integrates the frame period with its answer), unless the clock is held.  SIM_CLOCK is served here
as the plant serves it (``plant.shell.loop``): the simulation starts held at t = 0 (``hold``);
run-until T holds after the FC has ticked on the first frame stamped ≥ T, and the final ACCEPTED
ack's result_param2 is that frame's time in ms.

What the FC times in wall seconds (GCS heartbeat loss COM_DL_LOSS_T, RC loss, OFFBOARD setpoint
staleness, parameter-download pacing) runs on simulated time here; while the clock is held that
clock goes on with the wall (a held clock never counts toward a link loss, as in the processes).
The client's keep-alive (GCS HEARTBEAT at 1 Hz, offboard setpoints again at 5 Hz) runs after every
frame on the same clock (``Vehicle.keepalive_step``), without a thread.  The speed is always the
maximum: nothing waits for the wall clock.
"""
from __future__ import annotations

import argparse
import time
from collections import deque
from typing import Callable

from fc_firmware.firmware import Firmware, make_registry
from fc_firmware.mavlink.link import Link
from fc_firmware.mavlink.services import Services
from fc_firmware.shell.fast_frame import FastFrame
from fc_firmware.shell.fast_frame import enabled as fast_frame_enabled
from fc_firmware.shell.frames import frame_messages, ground_datagram, sim_lean_parsers, split_sim_datagram
from fc_firmware.shell.output_writer import OutputWriter
from plant.shell.frames import Frames
from simlink import mavlink
from simlink.codec import encode, parse_actuators
from simlink.clock import ACK_NOW, DENY, HELD_NOW, RUN, ClockRules
from simlink.protocol import DEFAULT_HOME, PLANT_COMPID, PLANT_SYSID, SIM_CLOCK, SIM_FAULT, system_id
from simlink.udp import LinkStats

PEER = ("inproc", 0)  # the client's address on the FC's GCS link
CLOCK_EPOCH_S = 1000.0  # the service clock's value at t = 0 (an arbitrary origin, as time.monotonic's)
HELD_POLL_S = 0.0005  # clock held, nothing queued: how long a repeated read waits (wall) before it says so
HELD_STEP_MAX_S = 0.1  # clock held: at most this much wall time counts per read


class InProcessError(ValueError):
    """A run that cannot be flown in process; the message says why."""


class _ClientPeer:
    """The client's end of the FC's GCS link: what the FC sends to it is queued for the client."""

    def __init__(self, queue: deque) -> None:
        self.queue = queue

    def sendto(self, data, addr) -> int:
        self.queue.append(bytes(data))
        return len(data)


class _PlantFrames(Frames):
    """The plant shell's frame builder (``plant.shell.frames.Frames``) over this process's plant."""

    def __init__(self, plant) -> None:
        self.plant = plant
        self.mav = mavlink.MAVLink(None, PLANT_SYSID, PLANT_COMPID)
        self.stats = LinkStats()
        self._dropped_said = 0
        self._init_frames()

    def _pack(self, msg) -> bytes:
        return encode(msg, self.mav)  # as the plant shell's link packs it

    def frame(self) -> bytes:
        return self._build_frame()


def _warm(scratch) -> None:
    """One frame of a scratch plant: numba compiles (or loads) the plant's kernels now, before
    the client's wall-clock hang guards run, not in the first frame the client waits for."""
    _PlantFrames(scratch).frame()
    scratch.set_commands((0.0, 0.0, 0.0, 0.0))
    scratch.advance(0.002)


class InProcessLink(ClockRules):
    """One vehicle in this process, seen as a MAVLink connection (see the module docstring).

    What :class:`~gcs_tools.client.Vehicle` uses of a pymavlink connection: ``mav`` (an encoder
    whose ``send`` comes to :meth:`write`), ``recv_datagram``, ``close``, ``address``,
    ``message_hooks``; ``keepalive_clock`` and ``add_frame_hook`` for the keep-alive.
    ``params`` ({name: value}) are set before the first tick; ``airframe`` a
    :class:`plant.airframe.Airframe`; ``wind`` a :class:`plant.aero.Wind`; ``faults`` scheduled
    plant faults; ``home`` (lat, lon deg, alt m AMSL).
    """

    def __init__(self, *, seed: int = 0, params: dict | None = None, airframe=None, wind=None, faults=(),
                 home=DEFAULT_HOME, hold: bool = True, instance: int = 0, offboard_loss_s: float = 1.0,
                 source_system: int = 255, source_component: int = 190,
                 log: Callable[[str], None] | None = None, pipeline: bool = False) -> None:
        from plant.sim import Plant

        reg = make_registry()
        if params:
            reg.update(params)
        self.fw = Firmware(reg)
        self.plant = Plant(airframe, seed=seed, home=home, physics_hz=1000.0, wind=wind)
        _warm(Plant(airframe, seed=seed, home=home, physics_hz=1000.0, wind=wind))
        for f in faults:
            self.plant.schedule_fault(f)
        self.log = log or (lambda s: None)
        self._held_s = 0.0  # wall s spent with the clock held (the service clock goes on with them)
        self._held_since: float | None = None
        self.sysid = system_id(instance)
        self._rx: deque[bytes] = deque()  # FC → client datagrams not yet read
        self.link = Link("GCS", _ClientPeer(self._rx), self.sysid, [PEER])
        self.svc = Services(self.fw, [self.link], self.sysid, home, forward_clock=self._to_plant,
                            offboard_loss_s=offboard_loss_s, log=self.log, wall=self.keepalive_clock)
        self._frames = _PlantFrames(self.plant)
        self._sim_mav = mavlink.MAVLink(None, self.sysid, 1)  # the FC's end of the simulator link
        self._writer = OutputWriter(self.fw, self._sim_mav)  # the FC shell's own
        self._sim_rx_mav = mavlink.MAVLink(None, 0, 0)
        self._fast = FastFrame(self.fw, self.svc, self._writer, self._sim_rx_mav) \
            if fast_frame_enabled() else None  # as the FC shell's
        self._lean = sim_lean_parsers()  # the FC shell's own
        self.mav = mavlink.MAVLink(self, source_system, source_component)  # the client's encoder
        self.message_hooks: list = []
        self.address = "in-process"
        self.port = None
        self._hooks: list[Callable[[float], None]] = []
        self._closed = False
        # the plant's clock (plant.shell.loop): held, run until, hold requested, last frame ticked
        self.held = hold
        self.run_until_us: int | None = None
        self.hold_requested = False
        self.last_done_us = -1
        # pipelined lockstep (``up --pipeline``): the plant integrates each frame with the answer to
        # the frame before it; that answer and its frame's time, None before the first
        self.pipeline = pipeline
        self._answer = None
        self._answer_t: int | None = None
        self._acks: list = []  # the clock's immediate answers, sent at the next read (after the FC's IN_PROGRESS)
        self.frames = 0
        self.svc.on_wall(self.keepalive_clock(), 0.0)  # the first HEARTBEAT (the clock stands still)

    # ------------------------------------------------------------------ clocks
    @property
    def time_s(self) -> float:
        """Simulated time (s) of the plant."""
        return self.plant.time_us * 1e-6

    def keepalive_clock(self) -> float:
        """The clock the ground links are watched on here (s): simulated time while the clock
        runs, plus the wall time it stood held; origin CLOCK_EPOCH_S."""
        return CLOCK_EPOCH_S + self.plant.time_us * 1e-6 + self._held_s

    def add_frame_hook(self, fn: Callable[[float], None]) -> None:
        """Call ``fn(keepalive_clock())`` after every frame (the client's keep-alive)."""
        self._hooks.append(fn)

    # ------------------------------------------------------------------ the client's side
    def write(self, buf) -> None:
        """A datagram from the client (``mav.send`` comes here): to the FC's GCS link."""
        if self._closed:
            raise OSError("in-process link closed")
        ground_datagram(self.svc, self.link, bytes(buf), PEER, self.keepalive_clock(), self.log)

    def queued(self) -> bool:
        """Datagrams (or clock answers) wait to be read: the next read steps nothing."""
        return bool(self._rx or self._acks)

    def recv_datagram(self) -> bytes | None:
        """The next datagram from the FC; with none queued, the world steps (clock running) until
        there is one or the clock holds; None if there is none (held, or closed)."""
        if self._acks:
            acks, self._acks = self._acks, []
            for a in acks:
                self.svc.clock_ack(a)
        rx = self._rx
        if rx:
            return rx.popleft()
        if self._closed:
            return None
        if self.held:
            self._held_pass()
            return rx.popleft() if rx else None
        self._held_since = None
        while not rx and not self.held:
            self.step()
        return rx.popleft() if rx else None

    def _held_pass(self) -> None:
        """Clock held, nothing queued: the FC's wall-clock housekeeping goes on (parameter
        pacing, the heartbeat while held), counted in wall time; a second empty read waits a little."""
        now = time.monotonic()
        if self._held_since is not None:
            dt = min(now - self._held_since, HELD_STEP_MAX_S)
            self._held_s += dt
            self.svc.on_wall(self.keepalive_clock(), dt)
            if not self._rx:
                time.sleep(HELD_POLL_S)
        self._held_since = now

    def close(self) -> None:
        self._closed = True
        self._rx.clear()
        self._hooks.clear()

    # ------------------------------------------------------------------ the world
    def step(self) -> None:
        """One frame: the plant's sensor frame to the FC, its tick, the actuator command back,
        the plant integrates the frame period; then the FC's per-pass housekeeping, the frame
        hooks and the clock."""
        fw, svc, pl = self.fw, self.svc, self.plant
        frame_us = int(round(1e6 / fw.params["SYS_LOOP_HZ"]))  # the plant follows the FC's loop rate
        t = pl.time_us
        data = self._frames.frame()
        answer = self._fast.answer(data) if self._fast is not None else None
        if answer is not None:  # the FC shell's compiled frame did the tick
            act = parse_actuators(bytes(answer))
            self._fast.finish()
        else:
            msgs = split_sim_datagram(self._sim_rx_mav, data, not fw.est.params.use_truth, self._lean)
            frame_messages(fw, svc, msgs)
            out = fw.tick(msgs[0])  # HIL_SENSOR comes first in a frame
            act = parse_actuators(bytes(self._writer.frame(out)))
        svc.on_tick(fw.time_us)
        if self.pipeline:  # as the plant's pipelined loop: the frame before's answer, none at first
            act, self._answer = self._answer, act
            done, self._answer_t = self._answer_t, t
        else:
            done = t
        if act is not None:
            pl.set_commands(act.controls)
        pl.advance(frame_us * 1e-6)
        if done is not None:
            self.last_done_us = done
        self.frames += 1
        now = self.keepalive_clock()
        svc.on_wall(now, frame_us * 1e-6)
        for fn in tuple(self._hooks):
            fn(now)
        if self.run_until_us is not None and self.last_done_us >= self.run_until_us:
            self.run_until_us = None
            self._enter_hold()
        elif self.hold_requested:
            self.hold_requested = False
            self._enter_hold()

    def _enter_hold(self) -> None:
        self.held = True
        self._held_since = None
        self.svc.clock_ack(self._ack())

    def _ack(self, result: int = mavlink.MAV_RESULT_ACCEPTED):
        progress, t_ms = (100, max(self.last_done_us, 0) // 1000) if result == mavlink.MAV_RESULT_ACCEPTED else (0, 0)
        return mavlink.MAVLink_command_ack_message(SIM_CLOCK, result, progress, t_ms, 0, 0)

    def _to_plant(self, msg) -> None:
        """What the FC forwards to the plant: SIM_CLOCK and SIM_FAULT (COMMAND_LONG)."""
        if msg.command == SIM_FAULT:
            self._fault(msg)
            return
        what = self.apply_clock(msg.param1, msg.param2, self.last_done_us)
        if what in (ACK_NOW, HELD_NOW):
            self._acks.append(self._ack())
        elif what == RUN:
            self.held = False
        elif what == DENY:
            self._acks.append(self._ack(mavlink.MAV_RESULT_DENIED))

    def _fault(self, m) -> None:
        """SIM_FAULT: param1 kind, param2 efficiency, param3 motor, param4 time (s), as the plant takes it."""
        from plant.faults import KINDS, FaultError, make_fault
        try:
            f = make_fault(m.param4, KINDS[int(m.param1)], m.param2, int(m.param3))
        except (FaultError, IndexError, ValueError) as e:
            self.log(f"inproc: fault request refused: {e}")
            return
        self.plant.schedule_fault(f)


# ---------------------------------------------------------------------- starting one
WORLD_OPTIONS = ("--wind", "--turbulence", "--gust", "--fault")


def world_options(extra_args, seed: int):
    """``quad-sitl up`` options of the simulated world (--wind, --turbulence, --gust, --fault) →
    (plant.aero.Wind or None, [faults]); any other option raises :class:`InProcessError`."""
    from plant.faults import FaultError, parse_fault
    from plant.shell.main import parse_wind

    p = argparse.ArgumentParser(prog="inproc", add_help=False, exit_on_error=False, allow_abbrev=False)
    p.add_argument("--wind", default=None)
    p.add_argument("--turbulence", type=float, default=0.0)
    p.add_argument("--gust", action="append", default=None)
    p.add_argument("--fault", action="append", default=None)
    try:
        ns, rest = p.parse_known_args([str(a) for a in extra_args])
    except argparse.ArgumentError as e:
        raise InProcessError(str(e)) from None
    if rest:
        raise InProcessError(f"{' '.join(rest)}: not available in process (it takes {', '.join(WORLD_OPTIONS)}); "
                             "use --transport mavlink")
    try:
        wind = parse_wind(ns.wind, ns.turbulence, ns.gust, seed)
        faults = [parse_fault(f) for f in ns.fault or ()]
    except (ValueError, FaultError) as e:
        raise InProcessError(str(e)) from None
    return wind, faults


def launch_inproc(*, seed: int = 0, params: dict | None = None, airframe: str | None = None,
                  extra_args=(), hold: bool = True, home=None, **client_kw):
    """A :class:`~gcs_tools.client.Vehicle` on an :class:`InProcessLink`: what
    :func:`gcs_tools.client.launch` gives, in this process (held at t = 0 with ``hold``).
    ``airframe`` is a TOML path; ``extra_args`` the world's options (:func:`world_options`) and
    ``--pipeline`` (pipelined lockstep, as ``up --pipeline``; also with $QUAD_SITL_LOCKSTEP=pipelined,
    as :func:`gcs_tools.client.launch`).  ``vehicle.shutdown()`` closes it."""
    from gcs_tools.client.processes import lockstep_args
    from gcs_tools.client.vehicle import Vehicle
    from plant.airframe import AirframeError, load_airframe
    from simlink import options

    try:
        extra_args = [str(a) for a in extra_args] + lockstep_args(extra_args)
    except ValueError as e:
        raise InProcessError(str(e)) from None
    pipeline = "--pipeline" in extra_args
    wind, faults = world_options([a for a in extra_args if a != "--pipeline"], seed)
    try:
        af = load_airframe(airframe) if airframe else None
        home = options.home(home) if not isinstance(home, tuple) else home
    except (AirframeError, ValueError) as e:
        raise InProcessError(str(e)) from None
    conn = InProcessLink(seed=seed, params=params, airframe=af, wind=wind, faults=faults, home=home, hold=hold,
                         pipeline=pipeline)
    v = Vehicle(conn, **client_kw)
    v.wait_heartbeat(5.0)
    return v
