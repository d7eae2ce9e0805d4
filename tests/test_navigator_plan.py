"""The plan stores without processes: item checks, the current item, the JSON form, and the
per-instance plan file (atomic writes shared with the parameters, corrupt files set aside)."""
from __future__ import annotations

import math

import pytest

from fc_firmware.navigator.plan import (FENCE, MISSION, OK, RALLY, Item, Plan, PlanError, PlanSet, check_item,
                                        check_plan, item_from_float)
from fc_firmware.shell.plan_store import PlanStore
from simlink import mavlink as M

LAT, LON = 473977420, 85455940


def wp(seq: int, **kw) -> Item:
    d = dict(seq=seq, frame=3, command=16, param2=3.0, param4=math.nan, x=LAT + 100 * seq, y=LON, z=10.0)
    d.update(kw)
    return Item(**d)


def test_checks_name_the_field_at_fault():
    assert check_item(MISSION, wp(0), 1) == OK
    assert check_item(MISSION, wp(0, x=900_000_001), 1) == M.MAV_MISSION_INVALID_PARAM5_X
    assert check_item(MISSION, wp(0, y=-1_800_000_001), 1) == M.MAV_MISSION_INVALID_PARAM6_Y
    assert check_item(MISSION, wp(0, z=math.nan), 1) == M.MAV_MISSION_INVALID_PARAM7
    assert check_item(MISSION, wp(0, command=999), 1) == M.MAV_MISSION_UNSUPPORTED
    assert check_item(MISSION, wp(0, frame=7), 1) == M.MAV_MISSION_UNSUPPORTED_FRAME
    assert check_item(MISSION, wp(0, frame=2), 1) == M.MAV_MISSION_UNSUPPORTED_FRAME  # a waypoint needs a position
    assert check_item(MISSION, Item(0, 2, M.MAV_CMD_DO_CHANGE_SPEED, param1=1, param2=5, param3=-1), 1) == OK
    assert check_item(MISSION, wp(3), 3) == M.MAV_MISSION_INVALID_SEQUENCE
    assert check_item(FENCE, wp(0), 1) == M.MAV_MISSION_UNSUPPORTED
    assert check_item(RALLY, Item(0, 0, 5100, x=LAT, y=LON, z=20.0), 1) == OK
    assert check_item(FENCE, Item(0, 0, 5003, param1=0.0, x=LAT, y=LON), 1) == M.MAV_MISSION_INVALID_PARAM1
    assert item_from_float(0, 3, 16, 0, 1, 0, 3, 0, 0, math.nan, 8.5, 10) == M.MAV_MISSION_INVALID_PARAM5_X
    it = item_from_float(0, 3, 16, 0, 1, 0, 3, 0, 0, 47.5, 8.5, 10)
    assert (it.x, it.y) == (475_000_000, 85_000_000)


def test_a_fence_polygon_needs_as_many_vertices_as_it_says():
    v = [Item(k, 0, 5001, param1=4.0, x=LAT + k, y=LON) for k in range(4)]
    assert check_plan(FENCE, v) == OK
    assert check_plan(FENCE, v[:3]) == M.MAV_MISSION_INVALID_PARAM1


def test_the_current_item_is_the_one_flagged_and_stays_within_the_plan():
    p = Plan(MISSION)
    p.replace([wp(0), wp(1, current=1), wp(2)])
    assert p.current == 1
    assert p.set_current(2) and p.current == 2
    assert not p.set_current(3) and p.current == 2


def test_json_round_trip_keeps_nan_and_refuses_what_cannot_be_flown():
    ps = PlanSet()
    ps[MISSION].replace([wp(0), wp(1)])
    ps[MISSION].set_current(1)
    ps[RALLY].replace([Item(0, 0, 5100, x=LAT, y=LON, z=20.0)])
    back = PlanSet.from_json(ps.to_json())
    assert back[MISSION].items[0].x == LAT and math.isnan(back[MISSION].items[1].param4)
    assert back[MISSION].current == 1 and back[RALLY].count == 1 and back[FENCE].count == 0
    bad = ps.to_json().replace(str(LAT), "950000000")
    with pytest.raises(PlanError):
        PlanSet.from_json(bad)
    with pytest.raises(PlanError):
        PlanSet.from_json("{")


def test_plan_store_saves_loads_wipes_and_sets_a_corrupt_file_aside(tmp_path):
    store = PlanStore(tmp_path, 3)
    ps = PlanSet()
    ps[MISSION].replace([wp(0), wp(1)])
    store.save(ps)
    assert store.path.name == "plans-3.json"
    back, problem = PlanStore(tmp_path, 3).load()
    assert problem is None and back[MISSION].items == ps[MISSION].items
    assert not list(tmp_path.glob("*.tmp"))
    store.path.write_text("not json")
    back, problem = PlanStore(tmp_path, 3).load()
    assert back.empty() and "unreadable" in problem
    assert (tmp_path / "plans-3.json.corrupt-1").exists() and not store.path.exists()
    store.save(ps)
    assert store.wipe() and not store.path.exists() and not store.wipe()
