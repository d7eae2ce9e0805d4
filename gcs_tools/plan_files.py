"""Plan files on the ground: QGroundControl ``.plan`` (JSON) and QGC WPL 110 (text), read into
the items of the three stores (mission_type 0 mission, 1 fence, 2 rally), and a downloaded
plan written back as WPL 110.

An item (:class:`PlanItem`) holds the MISSION_ITEM_INT fields: seq, frame, command, current,
autocontinue, param1..4, x = latitude and y = longitude in degrees × 1e7 (int) for the global
frames (MAV_FRAME_GLOBAL*; other frames: x, y as plain integers), z altitude in m (AMSL for
frames 0/5, above home for 3/6).

- ``.plan``: ``mission.items`` of type SimpleItem (command, frame, params [p1..p7] with null for
  NaN, autoContinue; DO_JUMP's p1 a ``doJumpId``, turned into the target's seq); ComplexItems
  (surveys, corridor scans) are refused.  ``geoFence.polygons`` (inclusion, polygon of
  [lat, lon]) become NAV_FENCE_POLYGON_VERTEX_* items (p1 the vertex count) and
  ``geoFence.circles`` (circle.center [lat, lon], circle.radius m, inclusion)
  NAV_FENCE_CIRCLE_* items (p1 the radius), in frame 0 with z 0; ``rallyPoints.points``
  [lat, lon, alt] become NAV_RALLY_POINT items in frame 3 (alt above home), as QGC sends them.
- WPL 110: a ``QGC WPL 110`` line, then per item ``index current frame command p1 p2 p3 p4 lat
  lon alt autocontinue`` (tab- or space-separated).  Every row is an item, row 0 (home, by
  convention) included: it goes up as item 0, as MAVProxy's ``wp load`` does.

Every fault is a :class:`PlanFileError` (a ValueError) naming the file and the line or field.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Iterable, NamedTuple

from simlink import mavlink

MISSION, FENCE, RALLY = (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_FENCE,
                         mavlink.MAV_MISSION_TYPE_RALLY)
STORE_NAMES = {MISSION: "mission", FENCE: "fence", RALLY: "rally"}
WPL_HEADER = "QGC WPL 110"
GLOBAL_FRAMES = frozenset(k for k, e in mavlink.enums["MAV_FRAME"].items() if e.name.startswith("MAV_FRAME_GLOBAL"))
KNOWN_FRAMES = frozenset(k for k, e in mavlink.enums["MAV_FRAME"].items()
                         if not e.name.endswith("_ENUM_END") and "RESERVED" not in e.name)
KNOWN_COMMANDS = frozenset(k for k, e in mavlink.enums["MAV_CMD"].items() if not e.name.endswith("_ENUM_END"))
INT32_MAX = 0x7FFFFFFF


class PlanFileError(ValueError):
    """A plan file that cannot be read (the message names the file and the line or field)."""


class PlanItem(NamedTuple):
    """One item of a store, as MISSION_ITEM_INT carries it (see the module docstring)."""
    seq: int
    frame: int
    command: int
    current: int = 0
    autocontinue: int = 1
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: int = 0  # latitude, degrees × 1e7 (global frames)
    y: int = 0  # longitude, degrees × 1e7 (global frames)
    z: float = 0.0  # altitude, m

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7

    @classmethod
    def from_msg(cls, m) -> "PlanItem":
        """From a MISSION_ITEM_INT message."""
        return cls(m.seq, m.frame, m.command, m.current, m.autocontinue, m.param1, m.param2, m.param3, m.param4,
                   m.x, m.y, m.z)


@dataclass
class PlanFile:
    """What a file holds: the items of each store and the planned home (lat, lon deg, alt m AMSL)."""
    path: str
    mission: list[PlanItem] = field(default_factory=list)
    fence: list[PlanItem] = field(default_factory=list)
    rally: list[PlanItem] = field(default_factory=list)
    home: tuple[float, float, float] | None = None

    def items(self, mission_type: int) -> list[PlanItem]:
        return {MISSION: self.mission, FENCE: self.fence, RALLY: self.rally}[mission_type]


# ---------------------------------------------------------------------- shared checks
def _err(where: str, text: str) -> PlanFileError:
    return PlanFileError(f"{where}: {text}")


def _deg_e7(v: float, limit: float, what: str, where: str) -> int:
    if not math.isfinite(v) or abs(v) > limit:
        raise _err(where, f"{what} {v!r} is not a number within ±{limit:g}°")
    return int(round(v * 1e7))


def make_item(seq: int, frame: int, command: int, current: int, autocontinue: int, params: list[float],
              where: str) -> PlanItem:
    """An item from p1..p7 as files hold them: p5, p6 latitude, longitude in degrees in the
    global frames (both 0: no position), plain numbers otherwise; p7 altitude m.  NaN is kept
    in p1..p4 and read as 0 in p5..p7 of an item without a position."""
    if frame not in KNOWN_FRAMES:
        raise _err(where, f"frame {frame} is not a MAV_FRAME")
    if command not in KNOWN_COMMANDS:
        raise _err(where, f"command {command} is not a MAV_CMD")
    p = [float(v) for v in params]
    lat, lon, alt = p[4], p[5], p[6]
    if frame in GLOBAL_FRAMES and not (lat == 0.0 and lon == 0.0):
        x = _deg_e7(lat, 90.0, "latitude", where)
        y = _deg_e7(lon, 180.0, "longitude", where)
        if not math.isfinite(alt):
            raise _err(where, f"altitude {alt!r} is not a finite number")
    else:  # no position: plain integers (NaN as 0)
        x, y = (int(round(v)) if math.isfinite(v) else 0 for v in (lat, lon))
        if abs(x) > INT32_MAX or abs(y) > INT32_MAX:
            raise _err(where, f"x, y ({lat:g}, {lon:g}) do not fit MISSION_ITEM_INT")
    return PlanItem(seq, frame, command, current, autocontinue, p[0], p[1], p[2], p[3], x, y,
                    alt if math.isfinite(alt) else 0.0)


def _xy_out(it: PlanItem) -> tuple[str, str]:
    """x, y as file text: exact degrees for the global frames, else integers."""
    if it.frame in GLOBAL_FRAMES:
        return _e7_text(it.x), _e7_text(it.y)
    return str(int(it.x)), str(int(it.y))


def _e7_text(v: int) -> str:
    s = "-" if v < 0 else ""
    a = abs(int(v))
    return f"{s}{a // 10_000_000}.{a % 10_000_000:07d}"


def _num_text(v: float) -> str:
    """The shortest text that reads back as the same float32 (the wire's precision)."""
    import numpy as np
    v = float(v)
    if math.isnan(v):
        return "nan"
    return str(np.float32(v)) if abs(v) < 3.4e38 else repr(v)


# ---------------------------------------------------------------------- WPL 110
def parse_wpl(text: str, path: str = "<text>") -> list[PlanItem]:
    """The items of a QGC WPL 110 text (every row, row 0 included)."""
    lines = text.splitlines()
    first = next((k for k, ln in enumerate(lines) if ln.strip()), None)
    if first is None:
        raise PlanFileError(f"{path}: empty file (expected a '{WPL_HEADER}' line)")
    head = lines[first].strip()
    if head.split()[:2] != ["QGC", "WPL"]:
        raise PlanFileError(f"{path}:{first + 1}: not a waypoint file (expected '{WPL_HEADER}', got {head[:40]!r})")
    if head.split()[2:3] != ["110"]:
        raise PlanFileError(f"{path}:{first + 1}: WPL version {' '.join(head.split()[2:]) or '(none)'!r}: "
                            f"only 110 is read")
    items: list[PlanItem] = []
    for n, line in enumerate(lines[first + 1:], first + 2):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        where = f"{path}:{n}"
        f = s.split()
        if len(f) != 12:
            raise _err(where, f"expected 12 fields (index current frame command p1 p2 p3 p4 lat lon alt "
                              f"autocontinue), got {len(f)}")
        ints = {}
        for k, name in ((0, "index"), (1, "current"), (2, "frame"), (3, "command"), (11, "autocontinue")):
            try:
                ints[name] = int(f[k])
            except ValueError:
                try:  # some writers put 1.0
                    v = float(f[k])
                    if not v.is_integer():
                        raise ValueError
                    ints[name] = int(v)
                except ValueError:
                    raise _err(where, f"{name} {f[k]!r} is not an integer") from None
        nums = []
        for k, name in zip(range(4, 11), ("p1", "p2", "p3", "p4", "lat", "lon", "alt")):
            try:
                nums.append(float(f[k]))
            except ValueError:
                raise _err(where, f"{name} {f[k]!r} is not a number") from None
        if ints["index"] != len(items):
            raise _err(where, f"index {ints['index']}, expected {len(items)} (rows numbered 0, 1, ... in order)")
        for name in ("current", "autocontinue"):
            if ints[name] not in (0, 1):
                raise _err(where, f"{name} {ints[name]} is not 0 or 1")
        items.append(make_item(len(items), ints["frame"], ints["command"], ints["current"], ints["autocontinue"],
                               nums, where))
    return items


def format_wpl(items: Iterable) -> str:
    """Items (PlanItem or anything with MISSION_ITEM_INT's fields) as QGC WPL 110 text."""
    out = [WPL_HEADER]
    for it in items:
        it = it if isinstance(it, PlanItem) else PlanItem.from_msg(it)
        x, y = _xy_out(it)
        row = [str(it.seq), str(it.current), str(it.frame), str(it.command),
               *(_num_text(v) for v in (it.param1, it.param2, it.param3, it.param4)), x, y, _num_text(it.z),
               str(it.autocontinue)]
        out.append("\t".join(row))
    return "\n".join(out) + "\n"


def write_wpl(items: Iterable, dest: str | Path | IO[str]) -> None:
    """Write items as a QGC WPL 110 file (a path or an open text file)."""
    text = format_wpl(items)
    if hasattr(dest, "write"):
        dest.write(text)
        return
    try:
        Path(dest).write_text(text, encoding="utf-8")
    except OSError as e:
        raise PlanFileError(f"{dest}: cannot write: {e.strerror or e}") from None


# ---------------------------------------------------------------------- QGC .plan
def _num(v, where: str, null_ok: bool = True) -> float:
    if v is None and null_ok:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _err(where, f"{v!r} is not a number")
    return float(v)


def _int(v, where: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise _err(where, f"{v!r} is not an integer")
    return v


_KIND_NAMES = {int: "an integer", list: "a list", dict: "an object", bool: "true or false", (int, float): "a number"}


def _get(d: dict, key: str, where: str, kind: type | tuple):
    if not isinstance(d, dict) or key not in d:
        raise _err(where, f"'{key}' missing")
    v = d[key]
    if not isinstance(v, kind) or (isinstance(v, bool) and kind is not bool):
        raise _err(f"{where}.{key}", f"{v!r} is not {_KIND_NAMES[kind]}")
    return v


def _latlon(v, where: str) -> tuple[int, int]:
    if not isinstance(v, list) or len(v) < 2:
        raise _err(where, f"{v!r} is not [latitude, longitude]")
    return (_deg_e7(_num(v[0], where + "[0]", False), 90.0, "latitude", where + "[0]"),
            _deg_e7(_num(v[1], where + "[1]", False), 180.0, "longitude", where + "[1]"))


def _mission_items(raw: list, path: str) -> list[PlanItem]:
    items: list[PlanItem] = []
    jump_ids: dict[int, int] = {}  # doJumpId → seq
    for k, d in enumerate(raw):
        where = f"{path}: mission.items[{k}]"
        if not isinstance(d, dict):
            raise _err(where, "not an object")
        kind = d.get("type")
        if kind == "ComplexItem":
            raise _err(where, f"ComplexItem ({d.get('complexItemType', 'unknown kind')}) is not supported: "
                              f"only SimpleItem; convert it to waypoints in QGroundControl first")
        if kind != "SimpleItem":
            raise _err(where + ".type", f"{kind!r}: expected 'SimpleItem'")
        command = _int(_get(d, "command", where, int), where + ".command")
        frame = _int(_get(d, "frame", where, int), where + ".frame")
        auto = d.get("autoContinue", True)
        if not isinstance(auto, bool):
            raise _err(where + ".autoContinue", f"{auto!r} is not true or false")
        params = _get(d, "params", where, list)
        if "coordinate" in d and len(params) == 4:  # version 1 items: params p1..p4, coordinate [lat, lon, alt]
            c = d["coordinate"]
            if not isinstance(c, list) or len(c) != 3:
                raise _err(where + ".coordinate", f"{c!r} is not [latitude, longitude, altitude]")
            params = params + c
        if len(params) != 7:
            raise _err(where + ".params", f"{len(params)} values, expected 7 (p1..p4, latitude, longitude, altitude)")
        p = [_num(v, f"{where}.params[{j}]") for j, v in enumerate(params)]
        seq = len(items)
        jid = d.get("doJumpId")
        if jid is not None:
            jump_ids[_int(jid, where + ".doJumpId")] = seq
        items.append(make_item(seq, frame, command, 0, int(auto), p, where))
    if jump_ids:  # DO_JUMP targets are doJumpIds in the file, seq numbers on the wire
        for k, it in enumerate(items):
            if it.command == mavlink.MAV_CMD_DO_JUMP:
                target = it.param1
                if not (math.isfinite(target) and int(target) in jump_ids):
                    raise _err(f"{path}: mission.items[{k}].params[0]", f"DO_JUMP to doJumpId {target:g}: no such item")
                items[k] = it._replace(param1=float(jump_ids[int(target)]))
    return items


def _fence_items(gf: dict, path: str) -> list[PlanItem]:
    items: list[PlanItem] = []
    where = f"{path}: geoFence"
    if not isinstance(gf, dict):
        raise _err(where, "not an object")
    polys = gf.get("polygons", [])
    if not isinstance(polys, list):
        raise _err(where + ".polygons", "not a list")
    for k, poly in enumerate(polys):
        w = f"{where}.polygons[{k}]"
        inc = _get(poly, "inclusion", w, bool)
        pts = _get(poly, "polygon", w, list)
        if len(pts) < 3:
            raise _err(w + ".polygon", f"{len(pts)} vertices, a polygon needs at least 3")
        cmd = (mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION if inc
               else mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION)
        for j, pt in enumerate(pts):
            x, y = _latlon(pt, f"{w}.polygon[{j}]")
            items.append(PlanItem(len(items), mavlink.MAV_FRAME_GLOBAL, cmd, 0, 1, float(len(pts)), 0.0, 0.0, 0.0,
                                  x, y, 0.0))
    circles = gf.get("circles", [])
    if not isinstance(circles, list):
        raise _err(where + ".circles", "not a list")
    for k, c in enumerate(circles):
        w = f"{where}.circles[{k}]"
        inc = _get(c, "inclusion", w, bool)
        circ = _get(c, "circle", w, dict)
        x, y = _latlon(_get(circ, "center", w + ".circle", list), w + ".circle.center")
        r = _num(_get(circ, "radius", w + ".circle", (int, float)), w + ".circle.radius", False)
        if not (math.isfinite(r) and r > 0):
            raise _err(w + ".circle.radius", f"{r:g} m: a radius must be > 0")
        cmd = mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION if inc else mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
        items.append(PlanItem(len(items), mavlink.MAV_FRAME_GLOBAL, cmd, 0, 1, r, 0.0, 0.0, 0.0, x, y, 0.0))
    return items


def _rally_items(rp: dict, path: str) -> list[PlanItem]:
    where = f"{path}: rallyPoints"
    pts = _get(rp, "points", where, list) if isinstance(rp, dict) else None
    if pts is None:
        raise _err(where, "not an object")
    items = []
    for k, pt in enumerate(pts):
        w = f"{where}.points[{k}]"
        if not isinstance(pt, list) or len(pt) != 3:
            raise _err(w, f"{pt!r} is not [latitude, longitude, altitude]")
        x, y = _latlon(pt, w)
        alt = _num(pt[2], w + "[2]", False)
        if not math.isfinite(alt):
            raise _err(w + "[2]", f"altitude {alt!r} is not finite")
        items.append(PlanItem(k, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, mavlink.MAV_CMD_NAV_RALLY_POINT, 0, 1,
                              0.0, 0.0, 0.0, 0.0, x, y, alt))
    return items


def parse_plan(text: str, path: str = "<text>") -> PlanFile:
    """The three stores of a QGroundControl .plan (JSON) text."""
    try:
        d = json.loads(text)
    except ValueError as e:
        line = getattr(e, "lineno", None)
        raise PlanFileError(f"{path}:{line}: not JSON: {getattr(e, 'msg', e)}" if line
                            else f"{path}: not JSON: {e}") from None
    if not isinstance(d, dict) or d.get("fileType") != "Plan":
        raise PlanFileError(f"{path}: not a QGroundControl plan (no \"fileType\": \"Plan\")")
    out = PlanFile(path)
    m = d.get("mission")
    if m is not None:
        if not isinstance(m, dict):
            raise _err(f"{path}: mission", "not an object")
        out.mission = _mission_items(_get(m, "items", f"{path}: mission", list), path)
        home = m.get("plannedHomePosition")
        if isinstance(home, list) and len(home) == 3 and all(isinstance(v, (int, float)) for v in home):
            out.home = (float(home[0]), float(home[1]), float(home[2]))
    if d.get("geoFence") is not None:
        out.fence = _fence_items(d["geoFence"], path)
    if d.get("rallyPoints") is not None:
        out.rally = _rally_items(d["rallyPoints"], path)
    return out


# ---------------------------------------------------------------------- either
def read_plan_file(path: str | Path, mission_type: int = MISSION) -> PlanFile:
    """A .plan or WPL 110 file (told apart by content).  A WPL file's rows go to the store
    ``mission_type`` (a fence or rally WPL, as MAVProxy saves them, holds those items)."""
    p = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise PlanFileError(f"{p}: cannot read: {getattr(e, 'strerror', None) or e}") from None
    if text.lstrip().startswith("{"):
        return parse_plan(text, p)
    out = PlanFile(p)
    items = parse_wpl(text, p)
    if mission_type == MISSION:
        out.mission = items
    elif mission_type == FENCE:
        out.fence = items
    elif mission_type == RALLY:
        out.rally = items
    else:
        raise ValueError(f"mission_type {mission_type}: 0, 1 or 2")
    return out


def load_items(path: str | Path, mission_type: int = MISSION) -> list[PlanItem]:
    """The items of store ``mission_type`` from a .plan or WPL 110 file."""
    return read_plan_file(path, mission_type).items(mission_type)
