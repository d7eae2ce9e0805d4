"""The mission protocol (mission, fence, rally) against the real two processes: uploads and
downloads, refusals that keep the stored plan, out-of-order and abandoned uploads, two
uploaders at once, the current item and MISSION_CURRENT, persistence across a restart.

The ground side is raw pymavlink messages: through the ``vehicle`` fixture's own connection
(system 255, component 190) or through a second UDP socket with a system id of its own
(:class:`RawGcs`), both talking to the FC's GCS port.  Wall-clock limits are hang guards, except
where the protocol's own timing (re-request after ~250 ms, give up after ~5 s) is what is tested.
"""
from __future__ import annotations

import math
import socket
import time

import pytest

from gcs_tools.client import launch
from simlink import mavlink as M

MISSION, FENCE, RALLY = 0, 1, 2
HOME_E7 = (473977420, 85455940)  # the default home, degrees × 1e7
NAN = float("nan")


# ====================================================================== the ground side
class VehicleGcs:
    """The fixture's connection as a plain message pipe."""

    def __init__(self, v) -> None:
        self.v = v
        self.sysid, self.compid = 255, 190

    def send(self, msg) -> None:
        self.v._send(msg)

    def recv(self, pred, timeout: float):
        return self.v.pump(timeout, until=pred)


class RawGcs:
    """A second ground station: its own UDP socket and system id, writing to the FC's GCS port."""

    def __init__(self, v, sysid: int, compid: int = 190) -> None:
        self.sysid, self.compid = sysid, compid
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.dst = ("127.0.0.1", v.process.ports["fc_gcs"])
        self.tx = M.MAVLink(None, sysid, compid)
        self.rx = M.MAVLink(None, 0, 0)
        self.tx.robust_parsing = self.rx.robust_parsing = True
        self.seen: list = []  # every message received

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.tx), self.dst)

    def recv(self, pred, timeout: float):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                data = self.sock.recv(65535)
            except socket.timeout:
                continue
            for m in self.rx.parse_buffer(data) or ():
                self.seen.append(m)
                if pred(m):
                    return m
        return None

    def close(self) -> None:
        self.sock.close()


def _is(kind: str, mt: int | None = None):
    return lambda m: m.get_type() == kind and (mt is None or m.mission_type == mt)


def _protocol_msg(mt: int):
    return lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK") and m.mission_type == mt


# ====================================================================== items
def wp(seq: int, dn: int = 0, de: int = 0, alt: float = 10.0, hold: float = 0.0, radius: float = 3.0) -> tuple:
    """(seq, frame, command, current, autocontinue, p1..p4, x, y, z) of a waypoint near home."""
    return (seq, 3, 16, 0, 1, hold, radius, 0.0, NAN, HOME_E7[0] + dn, HOME_E7[1] + de, alt)


def mission_items() -> list[tuple]:
    return [(0, 3, 22, 0, 1, 0.0, 0.0, 0.0, NAN, HOME_E7[0], HOME_E7[1], 10.0),  # takeoff
            wp(1, 1000, 0, 12.0, 0.5, 1.0),
            (2, 2, 178, 0, 1, 1.0, 4.5, -1.0, 0.0, 0, 0, 0.0),                  # DO_CHANGE_SPEED, frame MISSION
            wp(3, 1000, 1500, 15.0),
            (4, 3, 19, 0, 1, 5.0, 0.0, 2.0, NAN, HOME_E7[0], HOME_E7[1] + 1500, 15.0),  # loiter 5 s
            (5, 2, 177, 0, 1, 1.0, 2.0, 0.0, 0.0, 0, 0, 0.0),                   # DO_JUMP to 1, twice
            (6, 2, 20, 0, 1, 0.0, 0.0, 0.0, 0.0, 0, 0, 0.0)]                    # RTL


def fence_items() -> list[tuple]:
    d = 3000
    poly = [(HOME_E7[0] - d, HOME_E7[1] - d), (HOME_E7[0] + d, HOME_E7[1] - d),
            (HOME_E7[0] + d, HOME_E7[1] + d), (HOME_E7[0] - d, HOME_E7[1] + d)]
    items = [(k, 0, 5001, 0, 1, 4.0, 0.0, 0.0, 0.0, x, y, 0.0) for k, (x, y) in enumerate(poly)]
    items.append((4, 0, 5004, 0, 1, 25.0, 0.0, 0.0, 0.0, HOME_E7[0] + 500, HOME_E7[1], 0.0))  # circle exclusion
    return items


def rally_items() -> list[tuple]:
    return [(0, 3, 5100, 0, 1, 0.0, 0.0, 0.0, 0.0, HOME_E7[0] + 800, HOME_E7[1] - 400, 20.0),
            (1, 3, 5100, 0, 1, 0.0, 0.0, 0.0, 0.0, HOME_E7[0] - 600, HOME_E7[1] + 900, 25.0)]


ITEMS = {MISSION: mission_items, FENCE: fence_items, RALLY: rally_items}


def item_int(g, it: tuple, mt: int, target=(1, 1)):
    return M.MAVLink_mission_item_int_message(target[0], target[1], *it, mt)


def same(a: tuple, b: tuple, skip_current: bool = True) -> bool:
    """Items equal field by field (NaN equal to NaN; the current flag is the vehicle's)."""
    for k, (x, y) in enumerate(zip(a, b)):
        if k == 3 and skip_current:
            continue
        if isinstance(x, float) and math.isnan(x):
            if not (isinstance(y, float) and math.isnan(y)):
                return False
        elif x != y:
            return False
    return len(a) == len(b)


def fields(m) -> tuple:
    return (m.seq, m.frame, m.command, m.current, m.autocontinue, m.param1, m.param2, m.param3, m.param4,
            m.x, m.y, m.z)


# ====================================================================== the protocol, client side
def upload(g, mt: int, items: list[tuple], timeout: float = 10.0, send_item=None) -> int:
    """MISSION_COUNT, then every item asked for; the MISSION_ACK type."""
    g.send(M.MAVLink_mission_count_message(1, 1, len(items), mt))
    return answer(g, mt, items, timeout, send_item)


def answer(g, mt: int, items: list[tuple], timeout: float = 10.0, send_item=None) -> int:
    """Every item asked for, until the MISSION_ACK: its type."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = g.recv(_protocol_msg(mt), deadline - time.monotonic())
        if m is None:
            break
        assert m.target_system == g.sysid and m.target_component == g.compid, m
        if m.get_type() == "MISSION_ACK":
            return m.type
        assert m.get_type() == "MISSION_REQUEST_INT", m  # PX4 always asks with MISSION_REQUEST_INT
        (send_item or (lambda seq: g.send(item_int(g, items[seq], mt))))(m.seq)
    raise AssertionError(f"no MISSION_ACK within {timeout} s")


def download(g, mt: int, use_int: bool = True, timeout: float = 10.0) -> list[tuple]:
    """MISSION_REQUEST_LIST → MISSION_COUNT, then every item (MISSION_REQUEST_INT or MISSION_REQUEST)."""
    g.send(M.MAVLink_mission_request_list_message(1, 1, mt))
    c = g.recv(_is("MISSION_COUNT", mt), timeout)
    assert c is not None, "no MISSION_COUNT"
    assert c.target_system == g.sysid and c.target_component == g.compid
    out = []
    kind = "MISSION_ITEM_INT" if use_int else "MISSION_ITEM"
    for seq in range(c.count):
        req = (M.MAVLink_mission_request_int_message if use_int else M.MAVLink_mission_request_message)
        g.send(req(1, 1, seq, mt))
        m = g.recv(lambda m: _is(kind, mt)(m) and m.seq == seq, timeout)
        assert m is not None, f"no {kind} {seq}"
        out.append(fields(m))
    g.send(M.MAVLink_mission_ack_message(1, 1, M.MAV_MISSION_ACCEPTED, mt))
    return out


def assert_plan(g, mt: int, want: list[tuple]) -> None:
    got = download(g, mt)
    assert len(got) == len(want), (got, want)
    for a, b in zip(got, want):
        assert same(a, b), (a, b)


def mission_current(g, timeout: float = 5.0, after=None):
    """The next MISSION_CURRENT (after ``after()`` is sent, when given)."""
    if after is not None:
        after()
    m = g.recv(_is("MISSION_CURRENT"), timeout)
    assert m is not None, "no MISSION_CURRENT"
    return m


@pytest.fixture(scope="module")
def one_vehicle():
    """One vehicle for the module (held at t = 0, speed max), torn down at the end."""
    v = launch()
    try:
        yield v
    finally:
        v.shutdown()


@pytest.fixture
def vehicle(one_vehicle):
    """The module's vehicle as a fresh one for each test: every store cleared (MISSION_CLEAR_ALL
    of all types, acknowledged, and the MISSION_CURRENT it causes taken), what waits drained,
    and the test's listeners gone after it."""
    v = one_vehicle
    v.pump(0.0)
    v._send(M.MAVLink_mission_clear_all_message(1, 1, M.MAV_MISSION_TYPE_ALL))
    ack = v.pump(5.0, until=_is("MISSION_ACK", M.MAV_MISSION_TYPE_ALL))
    assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED, ack
    v.pump(0.3, until=_is("MISSION_CURRENT"))  # said at once when a plan was cleared: not the test's
    listeners = v._listeners
    try:
        yield v
    finally:
        v._listeners = listeners


@pytest.fixture
def gcs(vehicle):
    return VehicleGcs(vehicle)


# ====================================================================== tests
@pytest.mark.parametrize("mt", [MISSION, FENCE, RALLY], ids=["mission", "fence", "rally"])
def test_upload_then_download_gives_the_same_items(gcs, mt):
    items = ITEMS[mt]()
    assert upload(gcs, mt, items) == M.MAV_MISSION_ACCEPTED
    assert_plan(gcs, mt, items)
    for other in {MISSION, FENCE, RALLY} - {mt}:  # three separate stores
        assert download(gcs, other) == []


def test_plain_mission_item_upload_and_mission_request_download_in_degrees(gcs):
    items = mission_items()[:4]

    def send_float(seq: int) -> None:
        it = items[seq]
        pos = it[2] not in (178, 177, 20)
        x, y = (it[9] * 1e-7, it[10] * 1e-7) if pos else (float(it[9]), float(it[10]))
        gcs.send(M.MAVLink_mission_item_message(1, 1, *it[:9], x, y, it[11], MISSION))

    assert upload(gcs, MISSION, items, send_item=send_float) == M.MAV_MISSION_ACCEPTED
    got = download(gcs, MISSION, use_int=False)
    assert len(got) == len(items)
    f32_deg = 4e-6  # MISSION_ITEM's float32 latitude: one step at 47° is 3.8e-6°
    for a, b in zip(got, items):
        assert same(a[:9], b[:9]) and a[11] == b[11], (a, b)
        pos = b[2] != 178
        assert a[9] == pytest.approx(b[9] * 1e-7 if pos else b[9], abs=f32_deg)
        assert a[10] == pytest.approx(b[10] * 1e-7 if pos else b[10], abs=f32_deg)
    ints = download(gcs, MISSION)  # and as integers (degrees × 1e7)
    for a, b in zip(ints, items):
        assert same(a[:9], b[:9]) and a[11] == b[11], (a, b)
        assert abs(a[9] - b[9]) <= f32_deg * 1e7 and abs(a[10] - b[10]) <= f32_deg * 1e7, (a, b)
    assert ints[0][3] == 1 and not any(a[3] for a in ints[1:])  # item 0 is the current one


BAD_ITEMS = [  # (what, mission_type, item, float message?, the ACK)
    ("NaN latitude", MISSION, (1, 3, 16, 0, 1, 0.0, 3.0, 0.0, NAN, NAN, 8.5, 10.0), True,
     M.MAV_MISSION_INVALID_PARAM5_X),
    ("latitude 95", MISSION, wp(1)[:9] + (950000000, HOME_E7[1], 10.0), False, M.MAV_MISSION_INVALID_PARAM5_X),
    ("longitude 181", RALLY, (1, 3, 5100, 0, 1, 0.0, 0.0, 0.0, 0.0, HOME_E7[0], 1810000000, 20.0), False,
     M.MAV_MISSION_INVALID_PARAM6_Y),
    ("NaN altitude", MISSION, wp(1)[:11] + (NAN,), False, M.MAV_MISSION_INVALID_PARAM7),
    ("command 999", MISSION, (1, 3, 999, 0, 1, 0.0, 0.0, 0.0, 0.0, HOME_E7[0], HOME_E7[1], 10.0), False,
     M.MAV_MISSION_UNSUPPORTED),
    ("waypoint in the fence store", FENCE, wp(1), False, M.MAV_MISSION_UNSUPPORTED),
    ("frame 7", MISSION, (1, 7, 16, 0, 1, 0.0, 3.0, 0.0, NAN, HOME_E7[0], HOME_E7[1], 10.0), False,
     M.MAV_MISSION_UNSUPPORTED_FRAME),
    ("waypoint in frame MISSION", MISSION, (1, 2, 16, 0, 1, 0.0, 3.0, 0.0, NAN, 0, 0, 10.0), False,
     M.MAV_MISSION_UNSUPPORTED_FRAME),
    ("NaN hold time", MISSION, wp(1, hold=NAN), False, M.MAV_MISSION_INVALID_PARAM1),
    ("jump beyond the end", MISSION, (1, 2, 177, 0, 1, 9.0, 1.0, 0.0, 0.0, 0, 0, 0.0), False,
     M.MAV_MISSION_INVALID_PARAM1),
    ("circle radius 0", FENCE, (1, 0, 5003, 0, 1, 0.0, 0.0, 0.0, 0.0, HOME_E7[0], HOME_E7[1], 0.0), False,
     M.MAV_MISSION_INVALID_PARAM1),
]


def test_an_item_that_cannot_be_flown_gets_its_ack_error_and_the_stored_plan_is_kept(gcs):
    good = {mt: ITEMS[mt]() for mt in (MISSION, FENCE, RALLY)}
    for mt, items in good.items():
        assert upload(gcs, mt, items) == M.MAV_MISSION_ACCEPTED
    for what, mt, bad, as_float, want in BAD_ITEMS:
        items = [good[mt][0], bad, (2,) + good[mt][-1][1:]]

        def send(seq: int) -> None:
            it = items[seq]
            if as_float and seq == 1:
                gcs.send(M.MAVLink_mission_item_message(1, 1, *it, mt))
            else:
                gcs.send(item_int(gcs, it, mt))

        assert upload(gcs, mt, items, send_item=send) == want, what
        assert_plan(gcs, mt, good[mt])  # unchanged
    for mt, items in good.items():
        assert_plan(gcs, mt, items)


def test_count_0_clears_and_a_count_beyond_the_limit_is_refused(gcs, vehicle):
    items = mission_items()
    assert upload(gcs, MISSION, items) == M.MAV_MISSION_ACCEPTED
    for n in (65535, 1001):
        gcs.send(M.MAVLink_mission_count_message(1, 1, n, MISSION))
        ack = gcs.recv(_protocol_msg(MISSION), 5.0)
        assert ack is not None and ack.get_type() == "MISSION_ACK" and ack.type == M.MAV_MISSION_NO_SPACE, ack
    assert_plan(gcs, MISSION, items)
    gcs.send(M.MAVLink_mission_count_message(1, 1, 0, MISSION))
    ack = gcs.recv(_protocol_msg(MISSION), 5.0)
    assert ack.get_type() == "MISSION_ACK" and ack.type == M.MAV_MISSION_ACCEPTED
    assert download(gcs, MISSION) == []
    mc = vehicle.messages["MISSION_CURRENT"]
    assert (mc.total, mc.mission_state) == (0xFFFF, M.MISSION_STATE_NO_MISSION)


def test_items_out_of_order_are_asked_for_again(gcs):
    items = mission_items()
    sent = []
    when = []

    def send(seq: int) -> None:
        sent.append(seq)
        when.append(time.monotonic())
        if len(sent) == 1:  # asked for 0: answer with 2, then 1
            gcs.send(item_int(gcs, items[2], MISSION))
            gcs.send(item_int(gcs, items[1], MISSION))
            return
        gcs.send(item_int(gcs, items[seq], MISSION))
        if seq == 3:  # a duplicate of an item already in is dropped
            gcs.send(item_int(gcs, items[2], MISSION))

    assert upload(gcs, MISSION, items, send_item=send) == M.MAV_MISSION_ACCEPTED
    assert sent[:2] == [0, 0], sent  # item 2 out of order: 0 asked for again
    assert when[1] - when[0] < 0.15, when  # at once, not after the ~250 ms re-request
    assert_plan(gcs, MISSION, items)


def test_an_upload_abandoned_half_way_times_out_with_an_error_and_keeps_the_old_plan(gcs):
    old = mission_items()
    assert upload(gcs, MISSION, old) == M.MAV_MISSION_ACCEPTED
    new = [wp(k, 100 * k) for k in range(4)]
    gcs.send(M.MAVLink_mission_count_message(1, 1, len(new), MISSION))
    t0 = time.monotonic()
    asked = []
    ack = None
    while time.monotonic() - t0 < 12.0:
        m = gcs.recv(_protocol_msg(MISSION), 1.0)
        if m is None:
            continue
        if m.get_type() == "MISSION_ACK":
            ack = m
            break
        asked.append((m.seq, time.monotonic() - t0))
        if m.seq < 2 and not any(s == m.seq for s, _ in asked[:-1]):
            gcs.send(item_int(gcs, new[m.seq], MISSION))  # items 0 and 1, then silence
    elapsed = time.monotonic() - t0
    assert ack is not None, asked
    assert ack.type in (M.MAV_MISSION_OPERATION_CANCELLED, M.MAV_MISSION_ERROR), ack
    assert 4.5 <= elapsed <= 8.0, elapsed  # ~5 s without progress
    again = [t for s, t in asked if s == 2]
    assert len(again) >= 10, asked  # item 2 asked for again every ~250 ms
    gaps = [b - a for a, b in zip(again, again[1:])]
    assert 0.15 < sum(gaps) / len(gaps) < 0.5, gaps
    assert_plan(gcs, MISSION, old)


def test_a_second_uploader_is_refused_while_the_first_completes(vehicle):
    a, b = RawGcs(vehicle, 201), RawGcs(vehicle, 202, 1)
    try:
        old = rally_items()
        assert upload(a, RALLY, old) == M.MAV_MISSION_ACCEPTED
        first, second = mission_items(), [wp(k, 50 * k) for k in range(3)]
        a.send(M.MAVLink_mission_count_message(1, 1, len(first), MISSION))
        r = a.recv(_protocol_msg(MISSION), 5.0)
        assert r.get_type() == "MISSION_REQUEST_INT" and r.seq == 0
        a.send(item_int(a, first[0], MISSION))
        r = a.recv(_protocol_msg(MISSION), 5.0)
        assert r.get_type() == "MISSION_REQUEST_INT" and r.seq == 1
        # B starts its own upload (and a clear) in the middle of A's: both refused
        for mt in (MISSION, FENCE):
            b.send(M.MAVLink_mission_count_message(1, 1, len(second), mt))
            ack = b.recv(_protocol_msg(mt), 5.0)
            assert ack is not None and ack.get_type() == "MISSION_ACK", ack
            assert ack.type == M.MAV_MISSION_DENIED and (ack.target_system, ack.target_component) == (202, 1)
        b.send(M.MAVLink_mission_clear_all_message(1, 1, RALLY))
        ack = b.recv(_is("MISSION_ACK", RALLY), 5.0)
        assert ack.type == M.MAV_MISSION_DENIED
        b.send(item_int(b, second[1], MISSION))  # B's item is not A's
        a.send(item_int(a, first[1], MISSION))
        assert answer(a, MISSION, first) == M.MAV_MISSION_ACCEPTED  # A goes on and completes
        assert_plan(b, MISSION, first)
        assert_plan(b, RALLY, old)
        assert download(b, FENCE) == []
        # the answers to A went to A's address only
        assert not [m for m in b.seen if m.get_type().startswith("MISSION_") and getattr(m, "target_system", 0) == 201]
        # now that A is done, B may upload
        assert upload(b, MISSION, second) == M.MAV_MISSION_ACCEPTED
        assert_plan(a, MISSION, second)
    finally:
        a.close()
        b.close()


def test_a_second_uploader_does_not_disturb_an_upload_item_by_item(vehicle):
    """A's upload goes on item by item (no restart) while B is refused in between."""
    a, b = RawGcs(vehicle, 201), RawGcs(vehicle, 202)
    try:
        first = mission_items()
        interfered = []

        def send(seq: int) -> None:
            if seq == 3 and not interfered:
                b.send(M.MAVLink_mission_count_message(1, 1, 2, MISSION))
                interfered.append(b.recv(_protocol_msg(MISSION), 5.0))
                b.send(item_int(b, wp(3, 7777), MISSION))  # a stray item from B with A's next seq
            a.send(item_int(a, first[seq], MISSION))

        assert upload(a, MISSION, first, send_item=send) == M.MAV_MISSION_ACCEPTED
        assert interfered[0].get_type() == "MISSION_ACK" and interfered[0].type == M.MAV_MISSION_DENIED
        assert_plan(b, MISSION, first)
    finally:
        a.close()
        b.close()


def test_set_current_and_do_set_mission_current_change_mission_current(gcs, vehicle):
    items = [wp(k, 200 * k) for k in range(4)]
    assert upload(gcs, MISSION, items) == M.MAV_MISSION_ACCEPTED
    mc = mission_current(gcs)
    assert (mc.seq, mc.total, mc.mission_state) == (0, 4, M.MISSION_STATE_NOT_STARTED)
    mc = mission_current(gcs, after=lambda: gcs.send(M.MAVLink_mission_set_current_message(1, 1, 2)))
    assert (mc.seq, mc.total) == (2, 4)
    assert download(gcs, MISSION)[2][3] == 1  # the current flag follows
    mc = mission_current(gcs, after=lambda: gcs.send(M.MAVLink_mission_set_current_message(1, 1, 9)))
    assert mc.seq == 2  # no item 9: unchanged
    # MAVProxy's `wp set N`: DO_SET_MISSION_CURRENT, answered with a COMMAND_ACK
    for p1, result, seq in ((3.0, M.MAV_RESULT_ACCEPTED, 3), (4.0, M.MAV_RESULT_DENIED, 3),
                            (NAN, M.MAV_RESULT_DENIED, 3), (1.0, M.MAV_RESULT_ACCEPTED, 1)):
        gcs.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MISSION_CURRENT, 0, p1, 0, 0, 0, 0, 0, 0))
        got: dict = {}
        while not ("COMMAND_ACK" in got and ("MISSION_CURRENT" in got or result != M.MAV_RESULT_ACCEPTED)):
            m = gcs.recv(lambda m: m.get_type() == "MISSION_CURRENT" or (
                m.get_type() == "COMMAND_ACK" and m.command == M.MAV_CMD_DO_SET_MISSION_CURRENT), 5.0)
            assert m is not None, (p1, got)
            got[m.get_type()] = m
        assert got["COMMAND_ACK"].result == result, (p1, got)
        if result == M.MAV_RESULT_ACCEPTED:
            assert got["MISSION_CURRENT"].seq == seq
    vehicle.run_for(1.5)
    assert vehicle.messages["MISSION_CURRENT"].seq == 1


def test_mission_current_at_1_hz_with_the_count_as_total_and_0xffff_after_a_clear(gcs, vehicle):
    seen = []
    vehicle.add_listener(lambda m: seen.append((vehicle.sim_time_s, m)) if m.get_type() == "MISSION_CURRENT" else None)
    vehicle.run_for(3.0)
    assert seen == []  # no plan: nothing periodic
    items = mission_items()
    assert upload(gcs, MISSION, items) == M.MAV_MISSION_ACCEPTED
    vehicle.pump(0.3)
    assert seen and seen[-1][1].total == len(items)  # at once, on the change
    n0 = len(seen)
    vehicle.run_for(10.0)
    periodic = seen[n0:]
    assert 9 <= len(periodic) <= 11, [round(t, 2) for t, _ in periodic]
    assert all(m.total == len(items) and m.seq == 0 for _, m in periodic)
    gcs.send(M.MAVLink_mission_clear_all_message(1, 1, MISSION))
    ack = gcs.recv(_is("MISSION_ACK", MISSION), 5.0)
    assert ack.type == M.MAV_MISSION_ACCEPTED
    mc = mission_current(gcs)
    assert (mc.total, mc.mission_state) == (0xFFFF, M.MISSION_STATE_NO_MISSION)
    assert download(gcs, MISSION) == []
    n1 = len(seen)
    vehicle.run_for(3.0)
    assert len(seen) == n1  # no plan any more: nothing periodic


def test_clear_all_of_every_store(gcs):
    for mt in (MISSION, FENCE, RALLY):
        assert upload(gcs, mt, ITEMS[mt]()) == M.MAV_MISSION_ACCEPTED
    gcs.send(M.MAVLink_mission_clear_all_message(1, 1, FENCE))
    assert gcs.recv(_is("MISSION_ACK", FENCE), 5.0).type == M.MAV_MISSION_ACCEPTED
    assert download(gcs, FENCE) == [] and len(download(gcs, RALLY)) == len(rally_items())
    gcs.send(M.MAVLink_mission_clear_all_message(1, 1, M.MAV_MISSION_TYPE_ALL))
    assert gcs.recv(_is("MISSION_ACK", M.MAV_MISSION_TYPE_ALL), 5.0).type == M.MAV_MISSION_ACCEPTED
    assert all(download(gcs, mt) == [] for mt in (MISSION, FENCE, RALLY))


def test_plans_survive_a_restart_and_wipe_forgets_them(vehicle_factory, tmp_path):
    state = tmp_path / "persist"
    v = vehicle_factory(state_dir=str(state), wipe=False)
    g = VehicleGcs(v)
    assert upload(g, MISSION, mission_items()) == M.MAV_MISSION_ACCEPTED
    assert upload(g, FENCE, fence_items()) == M.MAV_MISSION_ACCEPTED
    g.send(M.MAVLink_mission_set_current_message(1, 1, 3))
    assert mission_current(g).seq == 3
    assert (state / "plans-0.json").exists()
    v.shutdown()

    v2 = vehicle_factory(state_dir=str(state), wipe=False)
    g2 = VehicleGcs(v2)
    assert_plan(g2, MISSION, mission_items())
    assert_plan(g2, FENCE, fence_items())
    assert download(g2, RALLY) == []
    v2.run_for(1.5)
    mc = v2.messages["MISSION_CURRENT"]
    assert (mc.seq, mc.total) == (3, len(mission_items()))
    v2.shutdown()

    v3 = vehicle_factory(state_dir=str(state), wipe=True)
    g3 = VehicleGcs(v3)
    assert all(download(g3, mt) == [] for mt in (MISSION, FENCE, RALLY))
    assert not (state / "plans-0.json").exists()
    v3.shutdown()

    # a corrupt store: set aside, no plans, and the FC says so
    (state / "plans-0.json").write_text('{"version": 1, "plans": {"mission": {"items": [')
    v4 = vehicle_factory(state_dir=str(state), wipe=False)
    g4 = VehicleGcs(v4)
    v4.run_for(1.0)
    assert list(state.glob("plans-0.json.corrupt-*"))
    assert any("Stored plans corrupt" in t for t in v4.texts()), v4.texts()
    assert download(g4, MISSION) == []
