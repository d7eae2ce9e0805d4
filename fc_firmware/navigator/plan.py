"""The three plan stores (mission_type 0 mission, 1 fence, 2 rally): their items, the checks
that refuse an item this firmware cannot fly, the current item, and the JSON form they are
stored in.

An item holds the MISSION_ITEM_INT fields: seq, frame, command, current, autocontinue,
param1..4, x = latitude and y = longitude in degrees × 1e7 (int), z altitude in m (AMSL for
frames 0/5, above home for 3/6); frame 2 (MAV_FRAME_MISSION) only for commands that take no
position, whose x and y are then plain numbers.  A refusal is the MAV_MISSION_RESULT that
names the field at fault (see :func:`check_item`).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, fields

from simlink import mavlink

MISSION, FENCE, RALLY = (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_FENCE,
                         mavlink.MAV_MISSION_TYPE_RALLY)
PLAN_TYPES = (MISSION, FENCE, RALLY)
PLAN_NAMES = {MISSION: "mission", FENCE: "fence", RALLY: "rally"}
MAX_ITEMS = 1000  # per store; a longer upload is refused with MAV_MISSION_NO_SPACE
JSON_VERSION = 1

_C = mavlink
# what each store may hold
COMMANDS = {
    MISSION: frozenset((_C.MAV_CMD_NAV_WAYPOINT, _C.MAV_CMD_NAV_LOITER_UNLIM, _C.MAV_CMD_NAV_LOITER_TIME,
                        _C.MAV_CMD_NAV_RETURN_TO_LAUNCH, _C.MAV_CMD_NAV_LAND, _C.MAV_CMD_NAV_TAKEOFF,
                        _C.MAV_CMD_NAV_DELAY, _C.MAV_CMD_DO_JUMP, _C.MAV_CMD_DO_CHANGE_SPEED)),
    FENCE: frozenset((_C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, _C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION,
                      _C.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, _C.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION)),
    RALLY: frozenset((_C.MAV_CMD_NAV_RALLY_POINT,)),
}
# commands without a position: their x, y, z mean nothing, and frame 2 (MISSION) is allowed
NO_POSITION = frozenset((_C.MAV_CMD_NAV_RETURN_TO_LAUNCH, _C.MAV_CMD_NAV_DELAY, _C.MAV_CMD_DO_JUMP,
                         _C.MAV_CMD_DO_CHANGE_SPEED))
GLOBAL_FRAMES = frozenset((_C.MAV_FRAME_GLOBAL, _C.MAV_FRAME_GLOBAL_RELATIVE_ALT, _C.MAV_FRAME_GLOBAL_INT,
                           _C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT))
POLYGONS = frozenset((_C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, _C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION))
CIRCLES = frozenset((_C.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, _C.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION))
LAT_MAX_E7 = 900_000_000
LON_MAX_E7 = 1_800_000_000

OK = mavlink.MAV_MISSION_ACCEPTED
R = mavlink  # MAV_MISSION_* results


class PlanError(ValueError):
    """A stored plan that cannot be read back (bad JSON, a field missing, an item refused)."""


@dataclass(frozen=True, slots=True)
class Item:
    """One plan item (the fields of MISSION_ITEM_INT that a plan needs)."""
    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0  # latitude, degrees × 1e7 (frame 2: param5 as is)
    y: int = 0  # longitude, degrees × 1e7 (frame 2: param6 as is)
    z: float = 0.0  # altitude, m

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        for k in ("param1", "param2", "param3", "param4", "z"):  # JSON has no NaN: null instead
            if math.isnan(d[k]):
                d[k] = None
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "Item":
        if not isinstance(d, dict):
            raise PlanError(f"an item is not a table: {d!r}")
        kw = {}
        for f in fields(cls):
            if f.name not in d:
                raise PlanError(f"item field {f.name} missing")
            v = d[f.name]
            if f.type == "float":
                if v is None:
                    v = math.nan
                elif isinstance(v, bool) or not isinstance(v, (int, float)):
                    raise PlanError(f"item field {f.name}: {v!r} is not a number")
                v = float(v)
            elif isinstance(v, bool) or not isinstance(v, int):
                raise PlanError(f"item field {f.name}: {v!r} is not an integer")
            kw[f.name] = v
        return cls(**kw)


def item_from_float(seq: int, frame: int, command: int, current: int, autocontinue: int, p1: float, p2: float,
                    p3: float, p4: float, x: float, y: float, z: float) -> Item | int:
    """An item from MISSION_ITEM's float fields (latitude/longitude in degrees), or the
    MAV_MISSION_RESULT refusing it (a position that is not finite where one is needed)."""
    if frame in GLOBAL_FRAMES and command not in NO_POSITION:
        if not math.isfinite(x) or abs(x) > 90.0:
            return R.MAV_MISSION_INVALID_PARAM5_X
        if not math.isfinite(y) or abs(y) > 180.0:
            return R.MAV_MISSION_INVALID_PARAM6_Y
        xi, yi = int(round(x * 1e7)), int(round(y * 1e7))
    else:  # no position: x and y are plain parameters
        xi = int(round(x)) if math.isfinite(x) and abs(x) < 2 ** 31 else 0
        yi = int(round(y)) if math.isfinite(y) and abs(y) < 2 ** 31 else 0
    return Item(int(seq), int(frame), int(command), int(current), int(autocontinue), float(p1), float(p2),
                float(p3), float(p4), xi, yi, float(z))


def _is_int(v: float) -> bool:
    return math.isfinite(v) and v == int(v)


def check_item(mission_type: int, it: Item, count: int) -> int:
    """MAV_MISSION_ACCEPTED if ``it`` (item ``it.seq`` of ``count``) can be flown from the
    store ``mission_type``, else the MAV_MISSION_RESULT that says why."""
    if mission_type not in COMMANDS:
        return R.MAV_MISSION_UNSUPPORTED
    if not 0 <= it.seq < count:
        return R.MAV_MISSION_INVALID_SEQUENCE
    c = it.command
    if c not in COMMANDS[mission_type]:
        return R.MAV_MISSION_UNSUPPORTED
    if it.frame not in GLOBAL_FRAMES and not (it.frame == _C.MAV_FRAME_MISSION and c in NO_POSITION):
        return R.MAV_MISSION_UNSUPPORTED_FRAME
    if c not in NO_POSITION:
        if abs(it.x) > LAT_MAX_E7:
            return R.MAV_MISSION_INVALID_PARAM5_X
        if abs(it.y) > LON_MAX_E7:
            return R.MAV_MISSION_INVALID_PARAM6_Y
        if not math.isfinite(it.z):
            return R.MAV_MISSION_INVALID_PARAM7
    p1, p2 = it.param1, it.param2
    if c == _C.MAV_CMD_NAV_WAYPOINT:  # p1 hold time s, p2 acceptance radius m; p3, p4 (yaw) may be NaN
        if not (math.isfinite(p1) and p1 >= 0.0):
            return R.MAV_MISSION_INVALID_PARAM1
        if not (math.isfinite(p2) and p2 >= 0.0):
            return R.MAV_MISSION_INVALID_PARAM2
    elif c == _C.MAV_CMD_NAV_LOITER_TIME:  # p1 time s
        if not (math.isfinite(p1) and p1 >= 0.0):
            return R.MAV_MISSION_INVALID_PARAM1
    elif c == _C.MAV_CMD_NAV_DELAY:  # p1 delay s (-1, a time of day in p2..p4, is not flown: refused)
        if not (math.isfinite(p1) and p1 >= 0.0):
            return R.MAV_MISSION_INVALID_PARAM1
    elif c == _C.MAV_CMD_DO_JUMP:  # p1 target item, p2 repeat count (-1 for ever)
        if not (_is_int(p1) and 0 <= p1 < count and p1 != it.seq):
            return R.MAV_MISSION_INVALID_PARAM1
        if not (_is_int(p2) and p2 >= -1):
            return R.MAV_MISSION_INVALID_PARAM2
    elif c == _C.MAV_CMD_DO_CHANGE_SPEED:  # p1 speed type, p2 speed m/s (-1 no change)
        if not math.isfinite(p1):
            return R.MAV_MISSION_INVALID_PARAM1
        if not (math.isfinite(p2) and p2 >= -2.0):
            return R.MAV_MISSION_INVALID_PARAM2
    elif c in POLYGONS:  # p1 vertex count
        if not (_is_int(p1) and p1 >= 3):
            return R.MAV_MISSION_INVALID_PARAM1
    elif c in CIRCLES:  # p1 radius m
        if not (math.isfinite(p1) and p1 > 0.0):
            return R.MAV_MISSION_INVALID_PARAM1
    return OK


def check_plan(mission_type: int, items: tuple[Item, ...] | list[Item]) -> int:
    """The checks over the whole plan once every item is in: each item's own, items numbered
    0..n-1, and a fence polygon's vertices as many, one after another, as each says."""
    n = len(items)
    for k, it in enumerate(items):
        if it.seq != k:
            return R.MAV_MISSION_INVALID_SEQUENCE
        r = check_item(mission_type, it, n)
        if r != OK:
            return r
    if mission_type == FENCE:
        k = 0
        while k < n:
            it = items[k]
            if it.command in POLYGONS:
                m = int(it.param1)
                group = items[k:k + m]
                if len(group) != m or any(g.command != it.command or g.param1 != it.param1 for g in group):
                    return R.MAV_MISSION_INVALID_PARAM1
                k += m
            else:
                k += 1
    return OK


@dataclass(slots=True)
class Plan:
    """One store: its items (seq 0..n-1) and the current item (mission: the one flown next)."""
    mission_type: int
    items: tuple[Item, ...] = ()
    current: int = 0

    @property
    def count(self) -> int:
        return len(self.items)

    def replace(self, items: list[Item] | tuple[Item, ...]) -> None:
        """The items of a completed upload (already checked): the current item is the one
        flagged current, else the first."""
        self.items = tuple(items)
        self.current = next((it.seq for it in self.items if it.current), 0)

    def clear(self) -> None:
        self.items = ()
        self.current = 0

    def set_current(self, seq: int) -> bool:
        """Make item ``seq`` the current one; False (nothing changed) if there is no such item."""
        if not 0 <= seq < len(self.items):
            return False
        self.current = seq
        return True

    def to_dict(self) -> dict:
        return {"mission_type": self.mission_type, "current": self.current,
                "items": [it.to_dict() for it in self.items]}

    @classmethod
    def from_dict(cls, d: dict) -> "Plan":
        if not isinstance(d, dict):
            raise PlanError(f"a plan is not a table: {d!r}")
        mt, cur, raw = d.get("mission_type"), d.get("current", 0), d.get("items")
        if mt not in PLAN_TYPES or not isinstance(raw, list) or isinstance(cur, bool) or not isinstance(cur, int):
            raise PlanError("a plan needs mission_type 0/1/2, an integer current and a list of items")
        items = tuple(Item.from_dict(x) for x in raw)
        if len(items) > MAX_ITEMS:
            raise PlanError(f"{PLAN_NAMES[mt]}: {len(items)} items, at most {MAX_ITEMS}")
        r = check_plan(mt, items)
        if r != OK:
            raise PlanError(f"{PLAN_NAMES[mt]}: refused ({mavlink.enums['MAV_MISSION_RESULT'][r].name})")
        p = cls(mt, items, 0)
        if items and not p.set_current(cur):
            raise PlanError(f"{PLAN_NAMES[mt]}: current item {cur} of {len(items)}")
        return p


class PlanSet:
    """The three stores, indexed by mission_type."""

    def __init__(self) -> None:
        self.plans = {t: Plan(t) for t in PLAN_TYPES}

    def __getitem__(self, mission_type: int) -> Plan:
        return self.plans[mission_type]

    @property
    def mission(self) -> Plan:
        return self.plans[MISSION]

    def empty(self) -> bool:
        return not any(p.items for p in self.plans.values())

    def to_json(self) -> str:
        return json.dumps({"version": JSON_VERSION,
                           "plans": {PLAN_NAMES[t]: p.to_dict() for t, p in self.plans.items()}}, indent=1)

    @classmethod
    def from_json(cls, text: str) -> "PlanSet":
        """The stores from their JSON form; PlanError (a ValueError) if it is not one."""
        try:
            data = json.loads(text)
        except ValueError as e:
            raise PlanError(f"not JSON: {e}") from None
        if not isinstance(data, dict) or data.get("version") != JSON_VERSION or not isinstance(data.get("plans"), dict):
            raise PlanError(f"not a version-{JSON_VERSION} plan file")
        ps = cls()
        for t in PLAN_TYPES:
            d = data["plans"].get(PLAN_NAMES[t])
            if d is None:
                continue
            p = Plan.from_dict(d)
            if p.mission_type != t:
                raise PlanError(f"{PLAN_NAMES[t]}: mission_type {p.mission_type}")
            ps.plans[t] = p
        return ps
