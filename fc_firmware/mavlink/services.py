"""The flight controller's MAVLink services on its GCS and API links (part of the process shell).

What a ground station or an offboard script sees: heartbeat, telemetry streams (rates in
simulated time), the parameter protocol, the command protocol, setpoints, TIMESYNC, the mission
protocol (mission, fence, rally), and the simulator-clock command SIM_CLOCK (31010) that is
forwarded to the plant.  ``Services`` puts the protocol mixins together (``params_protocol``,
``mission_protocol``, ``commands``, ``setpoints``, ``telemetry``, ``link_loss``) and owns what they
share: the links, STATUSTEXT, the dispatch of incoming messages and the per-tick / per-wall-step pacing.

Not part of the pure core: it reads the wall clock only where the ground is watched (peer
time-outs, OFFBOARD setpoint staleness, GCS and RC link loss, parameter download pacing, mission
upload re-requests and time-outs, a heartbeat fallback while the simulated clock stands still).
"""
from __future__ import annotations

import time
from typing import Callable

from fc_firmware.mavlink.commands import CommandProtocol
from fc_firmware.mavlink.flight_array import FlightArray
from fc_firmware.mavlink.link import PEER_TIMEOUT_S, Link
from fc_firmware.mavlink.link_loss import LinkLossWatch
from fc_firmware.mavlink.mission_protocol import MISSION_CURRENT_PERIOD_US, MissionProtocol
from fc_firmware.mavlink.params_protocol import ParamProtocol
from fc_firmware.mavlink.setpoints import SetpointInput
from fc_firmware.mavlink.telemetry import Telemetry
from fc_firmware.modes import Mode
from fc_firmware.navigator.plan import PlanSet
from simlink import mavlink
from simlink.codec import HIL_STATE_QUATERNION, RawFrame, encode_args, reframe
from simlink.protocol import FC_COMPID, SIM_CLOCK, phase_us

_FLIGHT_ID = mavlink.MAVLINK_MSG_ID_DEBUG_FLOAT_ARRAY


class Services(ParamProtocol, MissionProtocol, CommandProtocol, SetpointInput, Telemetry, LinkLossWatch):
    """All MAVLink services of the FC on its ground links.

    ``handle(link, addr, msg)`` acts on a message from a peer; ``on_tick(t_us)`` after every
    firmware tick sends the due streams and STATUSTEXTs; ``on_wall(now)`` (often, wall clock)
    paces parameter downloads and mission uploads, watches OFFBOARD setpoint staleness and the GCS
    and RC links, and forgets silent peers.  ``plans`` are the stored plans
    (``persist_plans(plans)`` after every change).  ``wall()`` is the clock ``on_wall``'s ``now``
    comes from (time.monotonic; the in-process link passes its simulated one).
    """

    def __init__(self, fw, links: list[Link], sysid: int, home: tuple[float, float, float],
                 realtime: bool = False, persist: Callable[[str, float], None] | None = None,
                 forward_clock: Callable[[object], None] | None = None, offboard_loss_s: float = 1.0,
                 log: Callable[[str], None] | None = None, plans: PlanSet | None = None,
                 persist_plans: Callable[[PlanSet], None] | None = None,
                 wall: Callable[[], float] = time.monotonic) -> None:
        self.fw = fw
        self.wall = wall  # the clock the ground is watched on (s): the wall, or simulated time in process
        self.links = links
        self.sysid = sysid
        self.home = home
        fw.home_amsl = home[2]
        self.realtime = realtime
        self.persist = persist or (lambda name, value: None)
        self.forward_clock = forward_clock or (lambda msg: None)
        self.offboard_loss_s = offboard_loss_s
        self.log = log or (lambda s: None)
        self.truth = None  # the plant's last HIL_STATE_QUATERNION (decoded only when used)
        self.rpm = [None] * 4  # the plant's last RAW_RPM per motor (ESC telemetry; index, frequency), forwarded
        self.flight_array = FlightArray(fw, home)  # DEBUG_FLOAT_ARRAY FLIGHT (fc_firmware.mavlink.flight_array)
        self._text_id = 0  # STATUSTEXT id of the last chunked text
        self.truth_raw: RawFrame | None = None
        self.t_us = 0
        self.last_hb_wall = 0.0
        self.coalesce_s = 0.0  # wall s the streams of successive ticks may wait (Link.queue; 0: at once)
        # the streams' and heartbeat's phase (simulated µs): vehicles of one world (system ids
        # 1, 2, ...) send on different ticks, not all on the same one
        self.phase_us = phase_us(sysid - 1)
        self.next_hb_us = self.phase_us
        for ln in links:
            ln.start_streams(self.phase_us)
        self.last_sp_wall = wall()
        self.offboard_run_s = 0.0  # wall time the clock ran since the last setpoint
        self._ticked = False
        self.extra_errors = 0  # malformed datagrams on the simulator link, FC side
        self.plant_errors = 0  # datagrams the plant dropped on the simulator port (it reports them)
        self.refused_values = 0  # commands DENIED for their values (errors_count1, with the setpoints)
        self._reject_said: dict[str, float] = {}  # sim time (s) a rejection was last reported, per kind
        self._mission_init(plans, persist_plans)
        self._link_loss_init()
        self._dispatch = {
            "HEARTBEAT": self._heartbeat_in,
            "PARAM_REQUEST_LIST": self._param_request_list,
            "PARAM_REQUEST_READ": self._param_request_read,
            "PARAM_SET": self._param_set,
            "COMMAND_LONG": self._command_long,
            "COMMAND_INT": self._command_int,
            "SET_MODE": self._set_mode_msg,
            "SET_ATTITUDE_TARGET": self._set_attitude_target,
            "SET_POSITION_TARGET_LOCAL_NED": self._set_position_target,
            "SET_POSITION_TARGET_GLOBAL_INT": self._set_position_target_global,
            "MANUAL_CONTROL": self._manual_control,
            "MISSION_COUNT": self._mission_count,
            "MISSION_ITEM_INT": self._mission_item_int,
            "MISSION_ITEM": self._mission_item,
            "MISSION_ACK": self._mission_ack_in,
            "MISSION_REQUEST_LIST": self._mission_request_list,
            "MISSION_REQUEST_INT": self._mission_request_int,
            "MISSION_REQUEST": self._mission_request,
            "MISSION_CLEAR_ALL": self._mission_clear_all,
            "MISSION_SET_CURRENT": self._mission_set_current,
            "TIMESYNC": self._timesync,
            "PING": self._ping,
        }

    # ================================================================== helpers

    def statustext(self, severity: int, text: str, link: Link | None = None, addr=None) -> None:
        """STATUSTEXT; a text longer than 50 characters goes as MAVLink 2 chunks (one id,
        chunk_seq 0, 1, ...; a chunk shorter than 50 characters ends it)."""
        raw = text.encode("ascii", "replace")
        if len(raw) <= 50:
            msgs = [mavlink.MAVLink_statustext_message(severity, raw, 0, 0)]
        else:
            self._text_id = self._text_id % 65535 + 1
            parts = [raw[i:i + 50] for i in range(0, len(raw), 50)]
            if len(parts[-1]) == 50:
                parts.append(b"")
            msgs = [mavlink.MAVLink_statustext_message(severity, c, self._text_id, k) for k, c in enumerate(parts)]
        for msg in msgs:
            for ln in ((link,) if link is not None else self.links):
                ln.send(msg, addr)

    def send_all(self, msg) -> None:
        for ln in self.links:
            ln.send(msg)

    def _for_us(self, msg) -> bool:
        ts = getattr(msg, "target_system", 0)
        if ts not in (0, self.sysid):
            return False
        tc = getattr(msg, "target_component", 0)
        return tc in (0, FC_COMPID)

    def _flush_fw_messages(self) -> list[str]:
        fw = self.fw
        if not fw.messages:
            return []
        out = fw.drain_messages()
        for sev, text in out:
            self.statustext(sev, text)
        return [t for _, t in out]

    def _bad_value(self, link, addr, reason: str) -> int:
        """A command refused for its values: counted (SYS_STATUS errors_count1), said to the
        sender as a STATUSTEXT; returns MAV_RESULT_DENIED for the ack."""
        self.refused_values += 1
        self.statustext(mavlink.MAV_SEVERITY_WARNING, reason, link, addr)
        return mavlink.MAV_RESULT_DENIED

    def unsigned_rejected(self, link, addr) -> None:
        """A datagram refused for its signature (counted in the link's stats): say so to that
        peer at most once per second of simulated time."""
        t = self.t_us * 1e-6
        key = ("unsigned", addr)
        if t - self._reject_said.get(key, -1e9) >= 1.0:
            self._reject_said[key] = t
            self.statustext(mavlink.MAV_SEVERITY_WARNING, "Unsigned or wrongly signed message refused (signing is on)", link, addr)

    def _refused(self, link, addr, reason: str) -> None:
        """The firmware refused: make sure its reason went out as a STATUSTEXT."""
        said = self._flush_fw_messages()
        if reason and reason[:50] not in said:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, reason, link, addr)

    # ================================================================== input
    def handle(self, link: Link, addr, msg, now: float) -> None:
        t = msg.get_type()
        if t not in self._dispatch:
            return
        fn = self._dispatch[t]
        if fn is None:
            return
        if not self._for_us(msg):
            link.stats.rx_ignored += 1
            return
        fn(link, addr, msg, now)

    def clock_restarted(self) -> None:
        """Simulated time began again at 0 (a restarted plant): streams and heartbeat from now."""
        self.t_us = 0
        self.next_hb_us = self.phase_us
        self.next_mission_current_us = 0
        for ln in self.links:
            ln.start_streams(self.phase_us)

    def clock_ack(self, ack) -> None:
        """The plant's answer to SIM_CLOCK: to every peer of every link."""
        for ln in self.links:
            ln.send(mavlink.MAVLink_command_ack_message(SIM_CLOCK, ack.result, ack.progress, ack.result_param2, 0, 0))

    # ------------------------------------------------------------------ per tick / per wall step
    def on_tick(self, t_us: int) -> None:
        """After a firmware tick at simulated time t_us."""
        self.t_us = t_us
        self._ticked = True
        if self.fw.messages:
            self._flush_fw_messages()
        if self.fw.mission.events:
            self.mission_progress()
        if t_us >= self.next_hb_us:
            self.next_hb_us = t_us + 1_000_000
            self._send_heartbeat()
        if t_us >= self.next_mission_current_us and self.plans.mission.items:
            self.next_mission_current_us = t_us + MISSION_CURRENT_PERIOD_US
            self.send_all(self.mission_current())
        window = self.coalesce_s
        now = self.wall() if window else 0.0
        for ln in self.links:
            if not ln.peers or t_us < ln.next_any:
                if ln.pending:  # nothing due now: what waits goes if it is old enough
                    ln.flush_aged(now, window)
                continue
            # the streams due now go out in one datagram per peer (with those waiting, coalescing)
            nd = ln.next_due
            bufs = []
            nxt_any = 1 << 62
            for mid, iv in ln.intervals.items():
                if not iv:
                    continue
                due = nd[mid]
                if t_us >= due:
                    nxt = due + iv
                    due = nd[mid] = nxt if nxt > t_us else t_us + iv
                    self._stream(ln, mid, bufs)
                if due < nxt_any:
                    nxt_any = due
            ln.next_any = nxt_any
            if bufs:
                ln.queue(b"".join(bufs), now, window)
            else:
                ln.flush_aged(now, window)

    def telemetry_pending(self) -> bool:
        """Telemetry is queued on some link (coalescing): the loop should look again within coalesce_s."""
        return any(ln.pending for ln in self.links)

    def _stream(self, ln: Link, mid: int, bufs: list) -> None:
        """The frames of stream mid, due now on link ln, appended to bufs: packed from their
        fields (no message objects) unless the link signs; the plant's truth passed on as its
        bytes (re-framed as ours) unless it was decoded."""
        if ln.signing:
            m = self.build(mid)
            if m is not None:
                bufs.extend(ln.pack(one) for one in (m if isinstance(m, list) else (m,)))
            return
        if mid == _FLIGHT_ID:  # (50 Hz for a recorder: one compiled gathering, its bytes framed)
            bufs.append(self.flight_array.frame(self.t_us, self.rpm, self.truth_ned(), ln.mav))
            return
        if mid == mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION and self.truth is None and self.truth_raw is not None:
            buf = reframe(self.truth_raw, HIL_STATE_QUATERNION, ln.mav)
            if buf is not None:
                bufs.append(buf)
                return
        f = self.fields(mid)
        if f is None:
            return
        mav = ln.mav
        if isinstance(f, list):
            bufs.extend(encode_args(cls, args, mav) for cls, args in f)
        elif isinstance(f, tuple):
            bufs.append(encode_args(f[0], f[1], mav))
        else:
            bufs.append(ln.pack(f))

    def _send_heartbeat(self) -> None:
        self.last_hb_wall = self.wall()
        self.send_all(self.heartbeat())

    def on_wall(self, now: float, dt_wall: float) -> None:
        """Often (every loop pass): pacing and watchdogs on the wall clock."""
        self._pump_params(now)
        if self.coalesce_s:
            for ln in self.links:
                ln.flush_aged(now, self.coalesce_s)
        if self._upload is not None:
            self._pump_mission(now)
        if now - self.last_hb_wall >= 1.0:  # the simulated clock stands still (held, no plant)
            self._send_heartbeat()
        fw = self.fw
        ran = self._ticked  # link time-outs count wall time only while the simulated clock runs
        if ran:
            self._ticked = False
            self.offboard_run_s += dt_wall
        if fw.mode == Mode.OFFBOARD and self.offboard_run_s > self.offboard_loss_s:
            self.log(f"fc: no OFFBOARD setpoint for {self.offboard_run_s:.1f} s (wall, clock running)")
            fw.offboard_lost()
            self._flush_fw_messages()
        self._watch_links(dt_wall, ran)

    def expire_peers(self, now: float) -> None:
        for ln in self.links:
            for a in ln.expire(now):
                self.log(f"fc: {ln.name} peer {a[0]}:{a[1]} silent for {PEER_TIMEOUT_S:.0f} s: forgotten")

