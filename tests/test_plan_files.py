"""gcs_tools.plan_files: QGroundControl .plan and QGC WPL 110 files read into the items of the
mission, fence and rally stores, a mission written back as WPL 110, and every fault in a file
reported as a PlanFileError naming the file and the line or field."""
from __future__ import annotations

import io
import json
import math
import re

import pytest

from gcs_tools.client import items_equal
from gcs_tools.plan_files import (FENCE, MISSION, RALLY, PlanFileError, PlanItem, format_wpl, load_items,
                                  parse_plan, parse_wpl, read_plan_file, write_wpl)
from simlink import mavlink as M

NAN = float("nan")
LAT, LON = 47.397742, 8.545594


def simple(command, frame, params, auto=True, jump_id=None):
    d = {"type": "SimpleItem", "command": command, "frame": frame, "params": params, "autoContinue": auto}
    if jump_id is not None:
        d["doJumpId"] = jump_id
    return d


def plan_dict():
    return {
        "fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
        "mission": {
            "version": 2, "firmwareType": 12, "vehicleType": 2, "cruiseSpeed": 15, "hoverSpeed": 5,
            "plannedHomePosition": [LAT, LON, 488.0],
            "items": [
                simple(22, 3, [0, 0, 0, None, LAT, LON, 10], jump_id=1),
                simple(16, 3, [0.5, 1, 0, None, 47.3979, 8.5458, 12], jump_id=2),
                simple(178, 2, [1, 4.5, -1, 0, 0, 0, 0], jump_id=3),
                simple(16, 3, [0, 3, 0, 90, 47.3981, 8.5461, 15.5], auto=False, jump_id=4),
                simple(177, 2, [2, 1, 0, 0, 0, 0, 0], jump_id=5),  # DO_JUMP to doJumpId 2 → seq 1
                simple(20, 2, [0, 0, 0, 0, 0, 0, 0], jump_id=6),
            ],
        },
        "geoFence": {
            "version": 2,
            "polygons": [
                {"inclusion": True, "version": 1,
                 "polygon": [[47.3970, 8.5450], [47.3985, 8.5450], [47.3985, 8.5465], [47.3970, 8.5465]]},
                {"inclusion": False, "version": 1,
                 "polygon": [[47.3976, 8.5454], [47.3977, 8.5454], [47.3977, 8.5455]]},
            ],
            "circles": [{"inclusion": False, "version": 1, "circle": {"center": [47.3980, 8.5460], "radius": 12.5}}],
        },
        "rallyPoints": {"version": 2, "points": [[47.3982, 8.5449, 20], [47.3972, 8.5462, 25.5]]},
    }


def e7(deg: float) -> int:
    return int(round(deg * 1e7))


# ====================================================================== reading
def test_plan_mission_items_become_wire_items():
    pf = parse_plan(json.dumps(plan_dict()), "a.plan")
    m = pf.mission
    assert [it.seq for it in m] == list(range(6))
    assert [it.command for it in m] == [22, 16, 178, 16, 177, 20]
    t = m[0]
    assert (t.frame, t.x, t.y, t.z) == (3, e7(LAT), e7(LON), 10.0) and math.isnan(t.param4)
    w = m[1]
    assert (w.param1, w.param2, w.x, w.y, w.z, w.autocontinue) == (0.5, 1.0, 473979000, 85458000, 12.0, 1)
    assert m[3].autocontinue == 0 and m[3].param4 == 90.0 and m[3].z == 15.5
    s = m[2]
    assert (s.frame, s.param1, s.param2, s.param3, s.x, s.y) == (2, 1.0, 4.5, -1.0, 0, 0)
    assert m[4].param1 == 1.0 and m[4].param2 == 1.0  # DO_JUMP's doJumpId 2 is seq 1 on the wire
    assert pf.home == (LAT, LON, 488.0)
    assert all(it.current == 0 for it in m)


def test_plan_fence_polygons_and_circles():
    f = parse_plan(json.dumps(plan_dict()), "a.plan").fence
    assert len(f) == 4 + 3 + 1 and [it.seq for it in f] == list(range(8))
    inc, exc, circ = f[:4], f[4:7], f[7]
    assert all(it.command == M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION and it.param1 == 4.0 for it in inc)
    assert all(it.command == M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION and it.param1 == 3.0 for it in exc)
    assert [(it.x, it.y) for it in inc] == [(473970000, 85450000), (473985000, 85450000), (473985000, 85465000),
                                            (473970000, 85465000)]
    assert circ.command == M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION and circ.param1 == 12.5
    assert (circ.x, circ.y, circ.frame, circ.z) == (473980000, 85460000, M.MAV_FRAME_GLOBAL, 0.0)


def test_plan_rally_points():
    r = parse_plan(json.dumps(plan_dict()), "a.plan").rally
    assert [(it.seq, it.frame, it.command, it.x, it.y, it.z) for it in r] == [
        (0, 3, M.MAV_CMD_NAV_RALLY_POINT, 473982000, 85449000, 20.0),
        (1, 3, M.MAV_CMD_NAV_RALLY_POINT, 473972000, 85462000, 25.5)]


def test_plan_without_doJumpIds_keeps_the_jump_target_and_reads_version_1_items():
    d = {"fileType": "Plan", "mission": {"items": [
        {"type": "SimpleItem", "command": 16, "frame": 3, "params": [0, 2, 0, 0], "coordinate": [LAT, LON, 7],
         "autoContinue": True},
        simple(177, 2, [0, 3, 0, 0, 0, 0, 0])]}}
    m = parse_plan(json.dumps(d), "v1.plan").mission
    assert (m[0].x, m[0].y, m[0].z, m[0].param2) == (e7(LAT), e7(LON), 7.0, 2.0)
    assert m[1].param1 == 0.0 and m[1].param2 == 3.0
    assert parse_plan(json.dumps(d), "v1.plan").fence == []


WPL = ("QGC WPL 110\n"
       f"0\t1\t0\t16\t0\t0\t0\t0\t{LAT}\t{LON}\t488.0\t1\n"
       "# a comment, then a blank line\n\n"
       "1\t0\t3\t22\t0\t0\t0\tnan\t47.3977420\t8.5455940\t10\t1\n"
       "2 0 3 16 0 3 0 0 -33.8688197 151.2092955 12.5 1\n"  # spaces, a southern-hemisphere point
       "3\t0\t2\t178\t1\t4.5\t-1\t0\t0\t0\t0\t1\n"
       "4\t0\t3\t16\t0\t1.0\t0\t0\t-0.0000001\t-179.9999999\t10\t0\n")


def test_wpl_rows_are_items_row_0_included():
    m = parse_wpl(WPL, "w.txt")
    assert [it.seq for it in m] == [0, 1, 2, 3, 4]
    home = m[0]  # row 0 (home) goes up as item 0, as MAVProxy's `wp load`
    assert (home.current, home.frame, home.command, home.x, home.y, home.z) == (1, 0, 16, e7(LAT), e7(LON), 488.0)
    assert math.isnan(m[1].param4) and m[1].command == 22
    assert (m[2].x, m[2].y, m[2].z) == (-338688197, 1512092955, 12.5)
    assert (m[3].frame, m[3].command, m[3].param2, m[3].x, m[3].y) == (2, 178, 4.5, 0, 0)
    assert (m[4].x, m[4].y, m[4].autocontinue) == (-1, -1799999999, 0)


def test_wpl_round_trip_is_exact():
    m = parse_wpl(WPL, "w.txt")
    text = format_wpl(m)
    assert text.startswith("QGC WPL 110\n") and text.count("\n") == 6
    assert "\t-33.8688197\t151.2092955\t" in text and "\t-0.0000001\t-179.9999999\t" in text
    assert items_equal(parse_wpl(text, "again.txt"), m, skip_current=False)
    assert format_wpl(parse_wpl(text)) == text


def test_plan_mission_written_as_wpl_reads_back_the_same():
    m = parse_plan(json.dumps(plan_dict()), "a.plan").mission
    assert items_equal(parse_wpl(format_wpl(m)), m, skip_current=False)


def test_wpl_from_received_messages_writes_float32_values_shortest():
    mav = M.MAVLink(None, 1, 1)
    sent = M.MAVLink_mission_item_int_message(255, 190, 0, 3, 16, 1, 1, 0.1, 2.0, 0.0, NAN, e7(LAT), e7(LON), 10.1)
    msg = mav.parse_buffer(sent.pack(mav))[0]  # as received: float32 fields
    assert msg.param1 != 0.1
    row = format_wpl([msg]).splitlines()[1].split("\t")
    assert row == ["0", "1", "3", "16", "0.1", "2.0", "0.0", "nan", "47.3977420", "8.5455940", "10.1", "1"], row


def test_write_wpl_to_a_path_and_to_a_file(tmp_path):
    m = parse_wpl(WPL)
    p = tmp_path / "out.waypoints"
    write_wpl(m, p)
    assert p.read_text() == format_wpl(m)
    buf = io.StringIO()
    write_wpl(m, buf)
    assert buf.getvalue() == format_wpl(m)
    with pytest.raises(PlanFileError, match=r"no_such_dir/out\.txt: cannot write"):
        write_wpl(m, tmp_path / "no_such_dir" / "out.txt")


def test_read_plan_file_tells_the_formats_apart(tmp_path):
    p = tmp_path / "mission.plan"
    p.write_text(json.dumps(plan_dict()))
    w = tmp_path / "mission.txt"
    w.write_text(WPL)
    assert len(load_items(p)) == 6 and len(load_items(p, FENCE)) == 8 and len(load_items(p, RALLY)) == 2
    assert len(load_items(w)) == 5
    fence_wpl = tmp_path / "fence.txt"  # a WPL file of fence items goes to the store asked for
    fence_wpl.write_text("QGC WPL 110\n" + "".join(
        f"{k}\t0\t0\t5001\t3\t0\t0\t0\t{47.397 + k * 1e-3}\t8.545\t0\t1\n" for k in range(3)))
    pf = read_plan_file(fence_wpl, FENCE)
    assert pf.mission == [] and [it.command for it in pf.fence] == [5001] * 3
    assert read_plan_file(w, MISSION).fence == []


# ====================================================================== faults
WPL_BAD = [  # (file text, what the message says after "<path>:<line>: ")
    ("", r": empty file \(expected a 'QGC WPL 110' line\)"),
    ("hello\n", r":1: not a waypoint file \(expected 'QGC WPL 110', got 'hello'\)"),
    ("QGC WPL 120\n", r":1: WPL version '120': only 110 is read"),
    ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47\t8\t488\n", r":2: expected 12 fields .* got 11"),
    ("QGC WPL 110\nx\t1\t0\t16\t0\t0\t0\t0\t47\t8\t488\t1\n", r":2: index 'x' is not an integer"),
    ("QGC WPL 110\n0\t1\t0\t16.5\t0\t0\t0\t0\t47\t8\t488\t1\n", r":2: command '16.5' is not an integer"),
    ("QGC WPL 110\n0\t1\t0\t16\tabc\t0\t0\t0\t47\t8\t488\t1\n", r":2: p1 'abc' is not a number"),
    ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47\tE8\t488\t1\n", r":2: lon 'E8' is not a number"),
    ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t47\t8\t488\t1\n2\t0\t3\t16\t0\t0\t0\t0\t47\t8\t10\t1\n",
     r":3: index 2, expected 1"),
    ("QGC WPL 110\n0\t2\t0\t16\t0\t0\t0\t0\t47\t8\t488\t1\n", r":2: current 2 is not 0 or 1"),
    ("QGC WPL 110\n0\t0\t0\t16\t0\t0\t0\t0\t47\t8\t488\t7\n", r":2: autocontinue 7 is not 0 or 1"),
    ("QGC WPL 110\n0\t0\t99\t16\t0\t0\t0\t0\t47\t8\t488\t1\n", r":2: frame 99 is not a MAV_FRAME"),
    ("QGC WPL 110\n0\t0\t3\t54321\t0\t0\t0\t0\t47\t8\t10\t1\n", r":2: command 54321 is not a MAV_CMD"),
    ("QGC WPL 110\n0\t0\t3\t16\t0\t0\t0\t0\t95\t8\t10\t1\n", r":2: latitude 95.0 is not a number within ±90°"),
    ("QGC WPL 110\n0\t0\t3\t16\t0\t0\t0\t0\t47\t181\t10\t1\n", r":2: longitude 181.0 is not a number within ±180°"),
    ("QGC WPL 110\n0\t0\t3\t16\t0\t0\t0\t0\tnan\t8\t10\t1\n", r":2: latitude nan is not a number"),
    ("QGC WPL 110\n0\t0\t3\t16\t0\t0\t0\t0\t47\t8\tnan\t1\n", r":2: altitude nan is not a finite number"),
    ("QGC WPL 110\n0\t0\t2\t178\t1\t5\t0\t0\t3e9\t0\t0\t1\n", r":2: x, y \(3e\+09, 0\) do not fit MISSION_ITEM_INT"),
]


@pytest.mark.parametrize("text,msg", WPL_BAD, ids=[f"wpl{k}" for k in range(len(WPL_BAD))])
def test_bad_wpl_names_the_file_and_line(tmp_path, text, msg):
    p = tmp_path / "bad.txt"
    p.write_text(text)
    with pytest.raises(PlanFileError, match=r"^" + re.escape(str(p)) + msg) as e:
        load_items(p)
    assert isinstance(e.value, ValueError)


def _without(d, *path):
    x = d
    for k in path[:-1]:
        x = x[k]
    del x[path[-1]]
    return d


def _set(d, value, *path):
    x = d
    for k in path[:-1]:
        x = x[k]
    x[path[-1]] = value
    return d


PLAN_BAD = [  # (the file text, the message after "<path>")
    ('{"fileType": "Plan",\n "mission": {"items": [}\n}', r":2: not JSON: Expecting value"),
    (json.dumps({"mission": {"items": []}}), r": not a QGroundControl plan \(no \"fileType\": \"Plan\"\)"),
    (json.dumps(_set(plan_dict(), {"type": "ComplexItem", "complexItemType": "survey"}, "mission", "items", 2)),
     r": mission\.items\[2\]: ComplexItem \(survey\) is not supported: only SimpleItem"),
    (json.dumps(_without(plan_dict(), "mission", "items", 1, "type")),
     r": mission\.items\[1\]\.type: None: expected 'SimpleItem'"),
    (json.dumps(_without(plan_dict(), "mission", "items", 1, "command")), r": mission\.items\[1\]: 'command' missing"),
    (json.dumps(_set(plan_dict(), "16", "mission", "items", 1, "command")),
     r": mission\.items\[1\]\.command: '16' is not an integer"),
    (json.dumps(_set(plan_dict(), [0, 0, 0, 0, 47, 8], "mission", "items", 1, "params")),
     r": mission\.items\[1\]\.params: 6 values, expected 7"),
    (json.dumps(_set(plan_dict(), [0, "two", 0, 0, 47, 8, 10], "mission", "items", 1, "params")),
     r": mission\.items\[1\]\.params\[1\]: 'two' is not a number"),
    (json.dumps(_set(plan_dict(), "yes", "mission", "items", 1, "autoContinue")),
     r": mission\.items\[1\]\.autoContinue: 'yes' is not true or false"),
    (json.dumps(_set(plan_dict(), [0, 0, 0, 0, 91, 8, 10], "mission", "items", 1, "params")),
     r": mission\.items\[1\]: latitude 91\.0 is not a number within ±90°"),
    (json.dumps(_set(plan_dict(), [0, 0, 0, 0, 47, 8, None], "mission", "items", 1, "params")),
     r": mission\.items\[1\]: altitude nan is not a finite number"),
    (json.dumps(_set(plan_dict(), [9, 1, 0, 0, 0, 0, 0], "mission", "items", 4, "params")),
     r": mission\.items\[4\]\.params\[0\]: DO_JUMP to doJumpId 9: no such item"),
    (json.dumps(_set(plan_dict(), "x", "mission", "items")), r": mission\.items: 'x' is not a list"),
    (json.dumps(_set(plan_dict(), [1, 2], "geoFence", "circles", 0, "circle")),
     r": geoFence\.circles\[0\]\.circle: \[1, 2\] is not an object"),
    (json.dumps(_set(plan_dict(), [[47, 8], [47.1, 8]], "geoFence", "polygons", 0, "polygon")),
     r": geoFence\.polygons\[0\]\.polygon: 2 vertices, a polygon needs at least 3"),
    (json.dumps(_without(plan_dict(), "geoFence", "polygons", 1, "inclusion")),
     r": geoFence\.polygons\[1\]: 'inclusion' missing"),
    (json.dumps(_set(plan_dict(), ["47", 8], "geoFence", "polygons", 0, "polygon", 2)),
     r": geoFence\.polygons\[0\]\.polygon\[2\]\[0\]: '47' is not a number"),
    (json.dumps(_set(plan_dict(), 0, "geoFence", "circles", 0, "circle", "radius")),
     r": geoFence\.circles\[0\]\.circle\.radius: 0 m: a radius must be > 0"),
    (json.dumps(_set(plan_dict(), [47], "geoFence", "circles", 0, "circle", "center")),
     r": geoFence\.circles\[0\]\.circle\.center: \[47\] is not \[latitude, longitude\]"),
    (json.dumps(_set(plan_dict(), [47.1, 8.1], "rallyPoints", "points", 1)),
     r": rallyPoints\.points\[1\]: \[47\.1, 8\.1\] is not \[latitude, longitude, altitude\]"),
    (json.dumps(_set(plan_dict(), [47.1, 200, 10], "rallyPoints", "points", 0)),
     r": rallyPoints\.points\[0\]\[1\]: longitude 200\.0 is not a number within ±180°"),
]


@pytest.mark.parametrize("text,msg", PLAN_BAD, ids=[f"plan{k}" for k in range(len(PLAN_BAD))])
def test_bad_plan_names_the_file_and_field(tmp_path, text, msg):
    p = tmp_path / "bad.plan"
    p.write_text(text)
    with pytest.raises(PlanFileError, match=r"^" + re.escape(str(p)) + msg) as e:
        read_plan_file(p)
    assert isinstance(e.value, ValueError)


def test_unreadable_files(tmp_path):
    with pytest.raises(PlanFileError, match=r"nothing\.plan: cannot read: No such file or directory"):
        load_items(tmp_path / "nothing.plan")
    b = tmp_path / "binary.plan"
    b.write_bytes(b"\xff\xfe\x00QGC")
    with pytest.raises(PlanFileError, match=r"binary\.plan: cannot read: .*utf-8"):
        load_items(b)


def test_items_from_tuples_and_planitems_compare_as_the_wire_does():
    a = [PlanItem(0, 3, 16, 0, 1, 0.1, 2.0, 0.0, NAN, 1, 2, 10.1)]
    b = [(0, 3, 16, 1, 1, 0.10000000149011612, 2.0, 0.0, NAN, 1, 2, 10.100000381469727)]  # float32 values
    assert items_equal(a, b)
    assert not items_equal(a, b, skip_current=False)
    assert not items_equal(a, [(0, 3, 16, 0, 1, 0.1, 2.0, 0.0, 0.0, 1, 2, 10.1)])  # NaN is not 0
    assert not items_equal(a, a + a)
