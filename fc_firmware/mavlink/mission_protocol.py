"""The mission protocol on the ground links, as PX4 serves it, for the three stores
(mission_type 0 mission, 1 fence, 2 rally; :mod:`fc_firmware.navigator.plan`).

- Upload: MISSION_COUNT → MISSION_REQUEST_INT(seq) → MISSION_ITEM_INT (or a plain float
  MISSION_ITEM) … → MISSION_ACK after the last item.  An item not answered is asked for again
  every RETRY_S wall seconds; after GIVE_UP_S without progress the upload ends with
  MAV_MISSION_OPERATION_CANCELLED.  An item that cannot be flown ends it with the
  MAV_MISSION_RESULT naming the fault.  Either way the stored plan is kept: a plan is replaced
  only when every item is in and checked.  One upload at a time: a MISSION_COUNT or
  MISSION_CLEAR_ALL (of any store) from another sender meanwhile is refused
  (MAV_MISSION_DENIED); a MISSION_COUNT from the same sender starts over.
  Count 0 clears the store; a count above MAX_ITEMS is refused (MAV_MISSION_NO_SPACE).
- Download: MISSION_REQUEST_LIST → MISSION_COUNT; MISSION_REQUEST_INT / MISSION_REQUEST(seq) →
  MISSION_ITEM_INT / MISSION_ITEM (the client drives it and acks at the end).
- MISSION_CLEAR_ALL (one store, or all with mission_type 255) → MISSION_ACK.
- MISSION_SET_CURRENT and COMMAND_LONG DO_SET_MISSION_CURRENT (in ``commands``) set the current
  mission item; MISSION_CURRENT(seq, total, mission_state, mission_mode) goes to every peer on
  every change and (``Services.on_tick``) at 1 Hz of simulated time while a mission exists.
Every answer goes to the sender's address, addressed to its system and component.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

from fc_firmware.modes import Mode
from fc_firmware.navigator.plan import (GLOBAL_FRAMES, MAX_ITEMS, MISSION, NO_POSITION, OK, PLAN_NAMES, PLAN_TYPES,
                                        Item, PlanSet, check_item, check_plan, item_from_float)
from simlink import mavlink

RETRY_S = 0.25  # wall: an item requested and not received is asked for again
GIVE_UP_S = 5.0  # wall: an upload without progress this long is abandoned
ALL_TYPES = mavlink.MAV_MISSION_TYPE_ALL
MISSION_CURRENT_PERIOD_US = 1_000_000
NO_MISSION_TOTAL = 0xFFFF


def _result_name(r: int) -> str:
    return mavlink.enums["MAV_MISSION_RESULT"][r].name.removeprefix("MAV_MISSION_")


@dataclass(slots=True)
class _Upload:
    """An upload in progress: who sends it, what store, the items in so far."""
    link: object
    addr: tuple
    sysid: int
    compid: int
    mission_type: int
    count: int
    next_wall: float  # when the item wanted is asked for again
    progress_wall: float  # the last time it moved on
    items: list = field(default_factory=list)

    def same_sender(self, link, addr, msg) -> bool:
        return (link is self.link and addr == self.addr and msg.get_srcSystem() == self.sysid
                and msg.get_srcComponent() == self.compid)


class MissionProtocol:
    """Mixin of :class:`fc_firmware.mavlink.services.Services`: the mission messages."""

    def _mission_init(self, plans: PlanSet | None, persist_plans: Callable[[PlanSet], None] | None) -> None:
        self.plans = plans if plans is not None else PlanSet()
        self.persist_plans = persist_plans or (lambda plans: None)
        self._upload: _Upload | None = None
        self._upload_done: tuple | None = None  # (link, addr, sysid, compid, type, last seq): its ack again
        self.next_mission_current_us = 0
        self.fw.plans = self.plans  # the navigator flies these
        self.fw.mission.refresh_state()

    # ------------------------------------------------------------------ answers
    def _mission_ack(self, link, addr, sysid: int, compid: int, result: int, mission_type: int) -> None:
        link.send(mavlink.MAVLink_mission_ack_message(sysid, compid, result, mission_type), addr)

    def _ack_to(self, link, addr, msg, result: int, mission_type: int) -> None:
        self._mission_ack(link, addr, msg.get_srcSystem(), msg.get_srcComponent(), result, mission_type)

    def _request_item(self, up: _Upload, now: float) -> None:
        up.next_wall = now + RETRY_S
        up.link.send(mavlink.MAVLink_mission_request_int_message(up.sysid, up.compid, len(up.items),
                                                                 up.mission_type), up.addr)

    def _end_upload(self, result: int, why: str = "") -> None:
        up = self._upload
        self._upload = None
        self._mission_ack(up.link, up.addr, up.sysid, up.compid, result, up.mission_type)
        if result != OK:
            what = f"{PLAN_NAMES[up.mission_type].capitalize()} upload refused: {why or _result_name(result)}"
            self.log(f"fc: {what} (from {up.addr[0]}:{up.addr[1]} sys {up.sysid}); the stored plan is kept")
            self.statustext(mavlink.MAV_SEVERITY_WARNING, what[:50], up.link, up.addr)

    # ------------------------------------------------------------------ MISSION_CURRENT
    def mission_current(self):
        """MISSION_CURRENT as of now (total 0xFFFF and NO_MISSION when there is no mission)."""
        plan = self.plans.mission
        in_mission = self.fw.mode == Mode.AUTO_MISSION
        if not plan.items:
            return mavlink.MAVLink_mission_current_message(0, NO_MISSION_TOTAL, mavlink.MISSION_STATE_NO_MISSION,
                                                           1 if in_mission else 2)
        return mavlink.MAVLink_mission_current_message(plan.current, plan.count, self.fw.mission.state,
                                                       1 if in_mission else 2)

    def mission_progress(self) -> None:
        """After a tick: what the navigator did (items reached, a new current item) goes out."""
        ev = self.fw.mission.events
        changed = False
        while ev:
            kind, seq = ev.popleft()
            if kind == "reached":
                self.mission_item_reached(seq)
            changed = True
        if changed:
            self.mission_changed()

    def mission_changed(self) -> None:
        """The mission or its current item changed: MISSION_CURRENT to every peer now."""
        self.send_all(self.mission_current())
        self.next_mission_current_us = self.t_us + MISSION_CURRENT_PERIOD_US

    def mission_item_reached(self, seq: int) -> None:
        """The navigator reached mission item ``seq``: MISSION_ITEM_REACHED to every peer."""
        self.send_all(mavlink.MAVLink_mission_item_reached_message(seq))

    def _plans_changed(self, mission_type: int) -> None:
        self.persist_plans(self.plans)
        if mission_type in (MISSION, ALL_TYPES):
            self.fw.mission.plan_changed()
            self.fw.mission.events.clear()
            self.mission_changed()

    # ------------------------------------------------------------------ upload
    def _mission_count(self, link, addr, msg, now) -> None:
        mt, n = msg.mission_type, msg.count
        if mt not in PLAN_TYPES:
            self._ack_to(link, addr, msg, mavlink.MAV_MISSION_UNSUPPORTED, mt)
            return
        up = self._upload
        if up is not None and not up.same_sender(link, addr, msg):
            self.log(f"fc: {PLAN_NAMES[mt]} upload from {addr[0]}:{addr[1]} sys {msg.get_srcSystem()} refused: "
                     f"an upload from sys {up.sysid} is in progress")
            self._ack_to(link, addr, msg, mavlink.MAV_MISSION_DENIED, mt)
            return
        self._upload = None  # the same sender starts over
        self._upload_done = None
        if n == 0:
            self.plans[mt].clear()
            self._ack_to(link, addr, msg, OK, mt)
            self._plans_changed(mt)
            return
        if n > MAX_ITEMS:
            self._ack_to(link, addr, msg, mavlink.MAV_MISSION_NO_SPACE, mt)
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Upload refused: {n} items, at most {MAX_ITEMS}", link, addr)
            return
        self._upload = _Upload(link, addr, msg.get_srcSystem(), msg.get_srcComponent(), mt, n, now, now)
        self._request_item(self._upload, now)

    def _upload_for(self, link, addr, msg):
        """The upload this item belongs to (None: not part of one; the ack again if it is the
        last item of an upload just completed, whose ack was lost)."""
        up = self._upload
        if up is not None and up.same_sender(link, addr, msg) and msg.mission_type == up.mission_type:
            return up
        done = self._upload_done
        if done is not None and done == (link, addr, msg.get_srcSystem(), msg.get_srcComponent(),
                                         msg.mission_type, msg.seq):
            self._ack_to(link, addr, msg, OK, msg.mission_type)
        else:
            link.stats.rx_ignored += 1
        return None

    def _mission_item_int(self, link, addr, msg, now) -> None:
        up = self._upload_for(link, addr, msg)
        if up is None or not self._in_order(up, msg, now):
            return
        it = Item(msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1, msg.param2,
                  msg.param3, msg.param4, msg.x, msg.y, msg.z)
        self._take_item(up, it, now)

    def _mission_item(self, link, addr, msg, now) -> None:
        """A plain MISSION_ITEM (latitude and longitude as float degrees)."""
        up = self._upload_for(link, addr, msg)
        if up is None or not self._in_order(up, msg, now):
            return
        it = item_from_float(msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, msg.param1,
                             msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        if isinstance(it, int):
            self._end_upload(it, f"item {msg.seq} {_result_name(it)}")
            return
        self._take_item(up, it, now)

    def _in_order(self, up: _Upload, msg, now: float) -> bool:
        """True if ``msg`` is the item asked for; one further on makes us ask again at once,
        one already in (a duplicate) is dropped."""
        want = len(up.items)
        if msg.seq == want:
            return True
        if msg.seq > want:
            self._request_item(up, now)
        return False

    def _take_item(self, up: _Upload, it: Item, now: float) -> None:
        r = check_item(up.mission_type, it, up.count)
        if r != OK:
            self._end_upload(r, f"item {it.seq} {_result_name(r)}")
            return
        up.items.append(it)
        up.progress_wall = now
        if len(up.items) < up.count:
            self._request_item(up, now)
            return
        r = check_plan(up.mission_type, up.items)
        if r != OK:
            self._end_upload(r)
            return
        if up.mission_type == MISSION:  # a position item outside the geofence (GF_ACTION 2..5)
            why = self.fw.geofence.check_mission(up.items, self.fw.nav_origin or self.home[:2])
            if why is not None:
                self._end_upload(mavlink.MAV_MISSION_DENIED, why)
                return
        self.plans[up.mission_type].replace(up.items)
        self._upload_done = (up.link, up.addr, up.sysid, up.compid, up.mission_type, up.count - 1)
        self.log(f"fc: {PLAN_NAMES[up.mission_type]} of {up.count} items uploaded from {up.addr[0]}:{up.addr[1]}")
        self._end_upload(OK)
        self._plans_changed(up.mission_type)

    def _pump_mission(self, now: float) -> None:
        """Often (wall clock): ask again for an item that did not come; give up after GIVE_UP_S."""
        up = self._upload
        if up is None or now < up.next_wall:
            return
        if now - up.progress_wall > GIVE_UP_S:
            self._end_upload(mavlink.MAV_MISSION_OPERATION_CANCELLED,
                             f"no item {len(up.items)} for {GIVE_UP_S:g} s")
            return
        self._request_item(up, now)

    def _mission_ack_in(self, link, addr, msg, now) -> None:
        """MISSION_ACK from a client: the end of its download, or an upload it cancels."""
        up = self._upload
        if (up is not None and up.same_sender(link, addr, msg) and msg.mission_type == up.mission_type
                and msg.type != OK):
            self.log(f"fc: {PLAN_NAMES[up.mission_type]} upload cancelled by the sender ({_result_name(msg.type)})")
            self._upload = None

    # ------------------------------------------------------------------ download
    def _mission_request_list(self, link, addr, msg, now) -> None:
        mt = msg.mission_type
        if mt not in PLAN_TYPES:
            self._ack_to(link, addr, msg, mavlink.MAV_MISSION_UNSUPPORTED, mt)
            return
        link.send(mavlink.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                        self.plans[mt].count, mt), addr)

    def _stored_item(self, link, addr, msg) -> Item | None:
        mt = msg.mission_type
        if mt not in PLAN_TYPES:
            self._ack_to(link, addr, msg, mavlink.MAV_MISSION_UNSUPPORTED, mt)
            return None
        plan = self.plans[mt]
        if not 0 <= msg.seq < plan.count:
            self._ack_to(link, addr, msg, mavlink.MAV_MISSION_INVALID_SEQUENCE, mt)
            return None
        return plan.items[msg.seq]

    def _mission_request_int(self, link, addr, msg, now) -> None:
        it = self._stored_item(link, addr, msg)
        if it is None:
            return
        cur = int(msg.mission_type == MISSION and it.seq == self.plans.mission.current)
        link.send(mavlink.MAVLink_mission_item_int_message(
            msg.get_srcSystem(), msg.get_srcComponent(), it.seq, it.frame, it.command, cur, it.autocontinue,
            it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, msg.mission_type), addr)

    def _mission_request(self, link, addr, msg, now) -> None:
        """A plain MISSION_REQUEST: answered with a float MISSION_ITEM (degrees)."""
        it = self._stored_item(link, addr, msg)
        if it is None:
            return
        cur = int(msg.mission_type == MISSION and it.seq == self.plans.mission.current)
        if it.frame in GLOBAL_FRAMES and it.command not in NO_POSITION:
            x, y = it.x * 1e-7, it.y * 1e-7
        else:
            x, y = float(it.x), float(it.y)
        link.send(mavlink.MAVLink_mission_item_message(
            msg.get_srcSystem(), msg.get_srcComponent(), it.seq, it.frame, it.command, cur, it.autocontinue,
            it.param1, it.param2, it.param3, it.param4, x, y, it.z, msg.mission_type), addr)

    # ------------------------------------------------------------------ clear, current
    def _mission_clear_all(self, link, addr, msg, now) -> None:
        mt = msg.mission_type
        if mt not in PLAN_TYPES and mt != ALL_TYPES:
            self._ack_to(link, addr, msg, mavlink.MAV_MISSION_UNSUPPORTED, mt)
            return
        up = self._upload
        if up is not None:  # one transaction at a time, as for MISSION_COUNT
            if not up.same_sender(link, addr, msg):
                self._ack_to(link, addr, msg, mavlink.MAV_MISSION_DENIED, mt)
                return
            self._upload = None  # the uploader itself clears: its upload ends
        for t in (PLAN_TYPES if mt == ALL_TYPES else (mt,)):
            self.plans[t].clear()
        self._upload_done = None
        self._ack_to(link, addr, msg, OK, mt)
        self._plans_changed(mt)

    def set_mission_current(self, seq: int) -> bool:
        """Make mission item ``seq`` current; False if there is no such item.  MISSION_CURRENT
        goes out either way (the unchanged one after a refusal, as PX4 does)."""
        ok = self.plans.mission.set_current(seq)
        if ok:
            self.persist_plans(self.plans)
            self.fw.mission.plan_changed()
            self.fw.mission.events.clear()
        self.mission_changed()
        return ok

    def _mission_set_current(self, link, addr, msg, now) -> None:
        if not self.set_mission_current(msg.seq):
            self.statustext(mavlink.MAV_SEVERITY_WARNING,
                            f"Set current: no mission item {msg.seq} (of {self.plans.mission.count})", link, addr)

    def _do_set_mission_current(self, link, addr, p1: float) -> int:
        """COMMAND_LONG DO_SET_MISSION_CURRENT (MAVProxy's ``wp set N``): p1 the item, -1 no
        change; the COMMAND_ACK result."""
        if p1 == -1.0:
            self.mission_changed()
            return mavlink.MAV_RESULT_ACCEPTED
        if not (math.isfinite(p1) and p1 == int(p1) and self.set_mission_current(int(p1))):
            return self._bad_value(link, addr, f"Set current: no mission item {p1:g} (of {self.plans.mission.count})")
        return mavlink.MAV_RESULT_ACCEPTED
