"""Navigation from the ground: the mission protocol for the three stores (mission_type 0
mission, 1 fence, 2 rally) and the commands that fly a plan, as MAVSDK sends them to PX4.

- Upload: MISSION_COUNT → the vehicle asks for each item (MISSION_REQUEST_INT → MISSION_ITEM_INT,
  or a plain MISSION_REQUEST → MISSION_ITEM in degrees) as often as it asks → MISSION_ACK.  The
  count is sent again when nothing is asked within ``ack_timeout`` wall s; an ACK error raises
  :class:`MissionRejected` with the MAV_MISSION_RESULT name and the vehicle's reasons.
- Download: MISSION_REQUEST_LIST → MISSION_COUNT → MISSION_REQUEST_INT × N → MISSION_ACK.
- Clear: MISSION_CLEAR_ALL → MISSION_ACK.
- :meth:`MissionMixin.start_mission` DO_SET_MODE AUTO.MISSION (4/4); :meth:`MissionMixin.rtl`
  DO_SET_MODE AUTO.RTL (4/5); :meth:`MissionMixin.goto` COMMAND_INT DO_REPOSITION in frame 6
  (altitude above home) with p2 = 1 (change mode).
- Progress: MISSION_CURRENT (``mission_current``) and every MISSION_ITEM_REACHED
  (``items_reached``: (simulated s, seq)); :meth:`MissionMixin.wait_mission_done` waits in
  simulated time.

The protocol's waits are wall-clock (the vehicle answers with its clock held); flight waits are
simulated seconds.  Items are :class:`gcs_tools.plan_files.PlanItem` (latitude, longitude
degrees × 1e7, altitude m by the frame); uploads also take a .plan or WPL 110 file's path.
"""
from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Iterable

from simlink import mavlink
from simlink.codec import f32
from simlink.geo import latlon_to_ned

from gcs_tools.client.errors import CommandDenied, CommandUnsupported, LinkTimeout, VehicleError
from gcs_tools.plan_files import GLOBAL_FRAMES, STORE_NAMES, PlanItem, load_items

MISSION, FENCE, RALLY = (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_FENCE,
                         mavlink.MAV_MISSION_TYPE_RALLY)
NAN = float("nan")
PROTOCOL_WALL_S = 20.0  # wall: a mission transaction without progress this long is abandoned
END_GRACE_S = 1.5  # simulated: after leaving AUTO.MISSION, how long to wait for the mission's last word


def mission_result_name(r: int) -> str:
    """A MAV_MISSION_RESULT's pymavlink name ('MAV_MISSION_INVALID_PARAM5_X'), else the number."""
    e = mavlink.enums["MAV_MISSION_RESULT"].get(r)
    return e.name if e is not None else f"MAV_MISSION_RESULT {r}"


def state_name(s: int) -> str:
    e = mavlink.enums["MISSION_STATE"].get(s)
    return e.name.removeprefix("MISSION_STATE_") if e is not None else str(s)


class MissionError(VehicleError):
    """A mission operation failed."""


class MissionRejected(MissionError):
    """The vehicle answered with a MISSION_ACK error: ``result`` (MAV_MISSION_RESULT), ``texts``."""

    def __init__(self, what: str, result: int, texts: list[str]) -> None:
        self.result = result
        self.texts = list(texts)
        reason = "; ".join(dict.fromkeys(self.texts)) if self.texts else "no reason given"
        super().__init__(f"{what}: {mission_result_name(result)}: {reason}")


class MissionTimeout(MissionError, TimeoutError):
    """The mission was not done within the simulated time allowed."""


def _items(items_or_path, mission_type: int) -> list[PlanItem]:
    if isinstance(items_or_path, (str, Path)):
        return load_items(items_or_path, mission_type)
    out = []
    for k, it in enumerate(items_or_path):
        it = it if isinstance(it, PlanItem) else PlanItem(*it)
        out.append(it._replace(seq=k))
    return out


class MissionMixin:
    """Vehicle methods for plans and navigation (see the module docstring)."""

    def _mission_state_init(self) -> None:
        self.mission_current = None  # last MISSION_CURRENT
        self.items_reached: list[tuple[float, int]] = []  # (simulated s, seq) of every MISSION_ITEM_REACHED
        self._mission_started_at = 0  # index into items_reached at the last start_mission
        self._mission_done_seen = False  # a MISSION_CURRENT COMPLETE since then

    def _on_MISSION_CURRENT(self, m) -> None:
        self.mission_current = m
        if m.mission_state == mavlink.MISSION_STATE_COMPLETE:
            self._mission_done_seen = True
        elif m.mission_state == mavlink.MISSION_STATE_ACTIVE:
            self._mission_done_seen = False

    def _on_MISSION_ITEM_REACHED(self, m) -> None:
        self.items_reached.append((self.sim_time_s, m.seq))

    # ------------------------------------------------------------------ the protocol
    def _for_us(self, m, kinds: tuple[str, ...], mission_type: int) -> bool:
        if m.get_type() not in kinds or getattr(m, "mission_type", 0) != mission_type:
            return False
        ts = getattr(m, "target_system", None)
        return ts in (None, 0, self.conn.mav.srcSystem)

    def _item_msg(self, it: PlanItem, mission_type: int, as_float: bool):
        ts, tc = self._tgt()
        args = (it.seq, it.frame, it.command, it.current, it.autocontinue, float(it.param1), float(it.param2),
                float(it.param3), float(it.param4))
        if not as_float:
            return mavlink.MAVLink_mission_item_int_message(ts, tc, *args, int(it.x), int(it.y), float(it.z),
                                                            mission_type)
        x, y = (it.x * 1e-7, it.y * 1e-7) if it.frame in GLOBAL_FRAMES else (float(it.x), float(it.y))
        return mavlink.MAVLink_mission_item_message(ts, tc, *args, x, y, float(it.z), mission_type)

    def upload_plan(self, mission_type: int, items_or_path) -> int:
        """Upload items (PlanItems, 12-tuples, or a .plan / WPL 110 path) to store
        ``mission_type``; returns the count.  Raises MissionRejected on an ACK error."""
        items = _items(items_or_path, mission_type)
        ts, tc = self._tgt()
        what = f"{STORE_NAMES[mission_type]} upload ({len(items)} items)"
        n_text0 = len(self.statustexts)
        kinds = ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
        count_msg = mavlink.MAVLink_mission_count_message(ts, tc, len(items), mission_type)
        self._send(count_msg)
        asked = False
        sends = 1
        last_progress = time.monotonic()
        while True:
            m = self.pump(self.ack_timeout, until=lambda m: self._for_us(m, kinds, mission_type))
            now = time.monotonic()
            if m is None:
                if now - last_progress > PROTOCOL_WALL_S:
                    raise LinkTimeout(f"{what}: no answer for {PROTOCOL_WALL_S:g} s ({self.state()})")
                if not asked:  # the count (or the first request) was lost
                    if sends >= max(1, self.retries):
                        raise LinkTimeout(f"{what}: no MISSION_REQUEST after {sends} MISSION_COUNTs "
                                          f"({self.state()}){self._log_note()}")
                    self._send(count_msg)
                    sends += 1
                continue
            if m.get_type() == "MISSION_ACK":
                if m.type == mavlink.MAV_MISSION_ACCEPTED and (asked or not items):
                    return len(items)
                if m.type == mavlink.MAV_MISSION_ACCEPTED:  # a late ack of something earlier
                    continue
                raise MissionRejected(what, m.type, self._collect_texts(n_text0))
            asked = True
            last_progress = now
            if not 0 <= m.seq < len(items):
                self._send(mavlink.MAVLink_mission_ack_message(ts, tc, mavlink.MAV_MISSION_INVALID_SEQUENCE,
                                                               mission_type))
                raise MissionError(f"{what}: the vehicle asked for item {m.seq}, there are {len(items)}")
            self._send(self._item_msg(items[m.seq], mission_type, m.get_type() == "MISSION_REQUEST"))

    def download_plan(self, mission_type: int) -> list[PlanItem]:
        """The items of store ``mission_type`` (MISSION_REQUEST_INT for each)."""
        ts, tc = self._tgt()
        name = STORE_NAMES[mission_type]
        tries = max(1, self.retries)
        c = None
        for _ in range(tries):
            self._send(mavlink.MAVLink_mission_request_list_message(ts, tc, mission_type))
            c = self.pump(self.ack_timeout, until=lambda m: self._for_us(m, ("MISSION_COUNT", "MISSION_ACK"),
                                                                           mission_type))
            if c is not None:
                break
        if c is None:
            raise LinkTimeout(f"{name} download: no MISSION_COUNT after {tries} tries ({self.state()})")
        if c.get_type() == "MISSION_ACK":
            raise MissionRejected(f"{name} download", c.type, self._collect_texts(len(self.statustexts)))
        out: list[PlanItem] = []
        for seq in range(c.count):
            m = None
            for _ in range(tries):
                self._send(mavlink.MAVLink_mission_request_int_message(ts, tc, seq, mission_type))
                m = self.pump(self.ack_timeout, until=lambda m: self._for_us(
                    m, ("MISSION_ITEM_INT", "MISSION_ACK"), mission_type) and (m.get_type() == "MISSION_ACK"
                                                                              or m.seq == seq))
                if m is not None:
                    break
            if m is None:
                raise LinkTimeout(f"{name} download: no item {seq} of {c.count} after {tries} tries")
            if m.get_type() == "MISSION_ACK":
                raise MissionRejected(f"{name} download, item {seq}", m.type, self.texts()[-2:])
            out.append(PlanItem.from_msg(m))
        self._send(mavlink.MAVLink_mission_ack_message(ts, tc, mavlink.MAV_MISSION_ACCEPTED, mission_type))
        return out

    def clear_plan(self, mission_type: int) -> None:
        """MISSION_CLEAR_ALL of store ``mission_type`` (255: all three)."""
        ts, tc = self._tgt()
        name = STORE_NAMES.get(mission_type, "every plan")
        n_text0 = len(self.statustexts)
        for _ in range(max(1, self.retries)):
            self._send(mavlink.MAVLink_mission_clear_all_message(ts, tc, mission_type))
            a = self.pump(self.ack_timeout, until=lambda m: self._for_us(m, ("MISSION_ACK",), mission_type))
            if a is None:
                continue
            if a.type != mavlink.MAV_MISSION_ACCEPTED:
                raise MissionRejected(f"{name} clear", a.type, self._collect_texts(n_text0))
            return
        raise LinkTimeout(f"{name} clear: no MISSION_ACK after {self.retries} tries ({self.state()})")

    def upload_mission(self, items_or_path) -> int:
        """Upload the mission (items, or a .plan / WPL 110 path); returns the count."""
        return self.upload_plan(MISSION, items_or_path)

    def upload_fence(self, items_or_path) -> int:
        """Upload the geofence (fence items, or a .plan's geoFence / a WPL 110 of fence items)."""
        return self.upload_plan(FENCE, items_or_path)

    def upload_rally(self, items_or_path) -> int:
        """Upload the rally points (items, or a .plan's rallyPoints / a WPL 110 of rally items)."""
        return self.upload_plan(RALLY, items_or_path)

    def download_mission(self) -> list[PlanItem]:
        return self.download_plan(MISSION)

    def download_fence(self) -> list[PlanItem]:
        return self.download_plan(FENCE)

    def download_rally(self) -> list[PlanItem]:
        return self.download_plan(RALLY)

    def clear_mission(self) -> None:
        self.clear_plan(MISSION)

    def clear_fence(self) -> None:
        self.clear_plan(FENCE)

    def clear_rally(self) -> None:
        self.clear_plan(RALLY)

    # ------------------------------------------------------------------ flying it
    def start_mission(self):
        """DO_SET_MODE AUTO.MISSION (4/4), as MAVSDK's ``start_mission``: flies from the current
        item once armed (arming is the caller's).  :meth:`wait_mission_done` counts from here."""
        from fc_firmware.modes import Mode

        ack = self.set_mode(Mode.AUTO_MISSION)
        # what came before the ack was the previous run's; the vehicle acks right after the switch
        self._mission_started_at = len(self.items_reached)
        self._mission_done_seen = False
        return ack

    def mission_reached(self) -> list[int]:
        """The item seqs reached since the last :meth:`start_mission`, in order."""
        return [seq for _, seq in self.items_reached[self._mission_started_at:]]

    def mission_done(self) -> bool:
        """MAVSDK's rule: an item reached since the start, and either MISSION_CURRENT COMPLETE
        or the last item reached."""
        reached = self.mission_reached()
        if not reached:
            return False
        mc = self.mission_current
        total = mc.total if mc is not None and mc.total != 0xFFFF else None
        return self._mission_done_seen or (total is not None and reached[-1] == total - 1)

    def mission_progress_text(self) -> str:
        mc = self.mission_current
        where = (f"item {mc.seq} of {mc.total}, state {state_name(mc.mission_state)}" if mc is not None
                 else "no MISSION_CURRENT yet")
        return f"{where}; reached {self.mission_reached()}"

    def wait_mission_done(self, sim_timeout_s: float = 120.0, wall_timeout_s: float | None = None) -> list[int]:
        """Wait until the mission started by :meth:`start_mission` is done (:meth:`mission_done`);
        returns the seqs reached.  Raises MissionTimeout after ``sim_timeout_s`` simulated s and
        MissionError when the vehicle leaves AUTO.MISSION or disarms without finishing."""
        from fc_firmware.modes import Mode

        left_at: list[float | None] = [None]

        def done_or_left(v) -> bool:
            if v.mission_done():
                return True
            if v.mode != Mode.AUTO_MISSION or not v.armed:
                if left_at[0] is None:
                    left_at[0] = v.sim_time_s
                return v.sim_time_s - left_at[0] >= END_GRACE_S
            left_at[0] = None
            return False

        wall = wall_timeout_s if wall_timeout_s is not None else max(60.0, 10.0 * sim_timeout_s)
        t0 = self.sim_time_s
        try:
            self.wait_until(done_or_left, sim_timeout_s, wall_timeout_s=wall, what="mission done")
        except LinkTimeout:
            raise
        except TimeoutError:
            raise MissionTimeout(f"mission not done after {sim_timeout_s:g} s simulated: "
                                 f"{self.mission_progress_text()} ({self.state()})") from None
        if not self.mission_done():
            why = "disarmed" if not self.armed else f"mode {self.mode_name}"
            raise MissionError(f"mission stopped at t={self.sim_time_s:.1f} s ({self.sim_time_s - t0:.1f} s after "
                               f"the wait began): {why}; {self.mission_progress_text()} ({self.state()})")
        return self.mission_reached()

    def rtl(self):
        """DO_SET_MODE AUTO.RTL (4/5), as MAVSDK's ``return_to_launch``."""
        from fc_firmware.modes import Mode

        return self.set_mode(Mode.AUTO_RTL)

    def command_int(self, command: int, frame: int, p1: float = 0, p2: float = 0, p3: float = 0, p4: float = 0,
                    x: int = 0, y: int = 0, z: float = 0, *, what: str | None = None):
        """COMMAND_INT and its COMMAND_ACK (``ack_timeout`` wall s per try, ``retries`` tries).
        Raises CommandDenied / CommandUnsupported with the vehicle's reasons, LinkTimeout."""
        ts, tc = self._tgt()
        n_text0 = len(self.statustexts)
        ack = None
        for _ in range(max(1, self.retries)):
            self._send(mavlink.MAVLink_command_int_message(ts, tc, frame, command, 0, 0, p1, p2, p3, p4, x, y, z))
            ack = self.pump(self.ack_timeout, until=lambda m: m.get_type() == "COMMAND_ACK" and m.command == command)
            if ack is not None:
                break
        if ack is None:
            raise LinkTimeout(f"{what or command}: no COMMAND_ACK after {self.retries} tries ({self.state()})")
        if ack.result in (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_IN_PROGRESS):
            return ack
        cls = CommandUnsupported if ack.result == mavlink.MAV_RESULT_UNSUPPORTED else CommandDenied
        raise cls(command, ack.result, self._collect_texts(n_text0), what)

    def goto(self, lat: float, lon: float, alt_rel_m: float, yaw_deg: float | None = None,
             speed: float | None = None):
        """Fly to ``lat``, ``lon`` (degrees) at ``alt_rel_m`` above home and hold there:
        COMMAND_INT DO_REPOSITION, frame 6 (GLOBAL_RELATIVE_ALT_INT), p2 = 1 (change mode);
        ``yaw_deg`` heading (None: free), ``speed`` m/s ground speed (None: cruise)."""
        for name, v, lim in (("latitude", lat, 90.0), ("longitude", lon, 180.0)):
            if not (math.isfinite(v) and abs(v) <= lim):
                raise ValueError(f"goto: {name} {v!r} is not within ±{lim:g}°")
        if not math.isfinite(alt_rel_m):
            raise ValueError(f"goto: altitude {alt_rel_m!r} is not a number")
        p1 = -1.0 if speed is None else float(speed)
        p4 = NAN if yaw_deg is None else math.radians(yaw_deg)
        return self.command_int(mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, p1,
                                mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0.0, p4, int(round(lat * 1e7)),
                                int(round(lon * 1e7)), float(alt_rel_m),
                                what=f"goto {lat:.7f} {lon:.7f} {alt_rel_m:g} m")

    def home_deg(self) -> tuple[float, float, float]:
        """Home as the vehicle reports it (HOME_POSITION, asked for if not seen yet): latitude,
        longitude in degrees and altitude in m AMSL."""
        if self.home is None:
            self.request_message("HOME_POSITION")
        h = self.home
        return h.latitude * 1e-7, h.longitude * 1e-7, h.altitude / 1000.0

    def distance_to(self, lat: float, lon: float) -> float:
        """Horizontal distance, m, from the reported position (GLOBAL_POSITION_INT) to lat, lon deg."""
        n, e = latlon_to_ned(lat, lon, self.lat, self.lon)
        return math.hypot(n, e)

    def wait_position(self, lat: float, lon: float, alt_rel_m: float, tol_m: float = 1.0, alt_tol_m: float = 0.5,
                      sim_timeout_s: float = 60.0, wall_timeout_s: float = 120.0):
        """Wait until within ``tol_m`` horizontally and ``alt_tol_m`` of ``alt_rel_m`` above home."""
        return self.wait_until(lambda v: v.distance_to(lat, lon) <= tol_m and abs(v.altitude - alt_rel_m) <= alt_tol_m,
                               sim_timeout_s, wall_timeout_s=wall_timeout_s,
                               what=f"within {tol_m:g} m of {lat:.7f} {lon:.7f} {alt_rel_m:g} m")


def items_equal(a: Iterable, b: Iterable, skip_current: bool = True) -> bool:
    """Two item lists equal field by field as the wire carries them (floats as float32, NaN
    equal to NaN; the current flag skipped)."""
    a, b = list(a), list(b)
    if len(a) != len(b):
        return False
    for x, y in zip(a, b):
        for k, (u, w) in enumerate(zip(x, y)):
            if k == 3 and skip_current:
                continue
            if isinstance(u, float) or isinstance(w, float):
                u, w = f32(u), f32(w)
                if math.isnan(u) and math.isnan(w):
                    continue
            if u != w:
                return False
    return True
