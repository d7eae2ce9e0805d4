"""GCS link loss (NAV_DLL_ACT after COM_DL_LOSS_T), RC loss (NAV_RCL_ACT after COM_RC_LOSS_T) over
the two processes, and COM_LOW_BAT_ACT at the CRITICAL battery level in process.

Link losses are timed in wall seconds while the simulated clock runs (fc_firmware.mavlink.link_loss):
the client's keep-alive thread sends a GCS HEARTBEAT at 1 Hz wall; ``go_silent()`` sends a last one
and then none while the test goes on reading telemetry."""
from __future__ import annotations

import time

import pytest

from fc_firmware.battery_monitor import BatteryLevel
from fc_firmware.mavlink.services import Services
from fc_firmware.modes import Mode
from gcs_tools.inproc import InProcessSim
from plant.faults import parse_fault
from simlink import mavlink

LOSS_T = 2.0  # s, COM_DL_LOSS_T in these tests
SHORT = {"RTL_RETURN_ALT": 20.0, "RTL_DESCEND_ALT": 10.0}
LOST = "Connection to ground station lost"


def _hover(v, alt: float = 5.0) -> None:
    v.run_until(10.0)
    v.arm_when_ready()
    v.takeoff(alt)
    v.wait_mode(Mode.AUTO_LOITER, sim_timeout_s=20.0)


def test_gcs_silent_for_com_dl_loss_t_wall_seconds_returns_home_and_regained_keeps_the_mode(vehicle_factory):
    v = vehicle_factory(params={"NAV_DLL_ACT": 2, "COM_DL_LOSS_T": LOSS_T, **SHORT})
    _hover(v)
    v.go_silent()  # its last heartbeat, now
    t0_wall, t0_sim = time.monotonic(), v.clock_time_s
    seen: dict[str, tuple[float, float]] = {}

    def watch(m) -> None:
        t = m.get_type()
        if t == "HEARTBEAT" and v.mode == Mode.AUTO_RTL:
            seen.setdefault("mode", (time.monotonic(), v.sim_time_s))
        elif t == "STATUSTEXT" and v.statustexts and v.statustexts[-1].text == "Failsafe: GCS link lost: AUTO.RTL":
            seen.setdefault("text", (time.monotonic(), v.sim_time_s))
    v.add_listener(watch)
    v.run_free()  # max-speed lockstep: simulated time runs far faster than wall time
    v.wait_until(lambda v: "mode" in seen and "text" in seen, sim_timeout_s=1000.0, wall_timeout_s=LOSS_T + 10.0,
                 what="AUTO.RTL on GCS loss")
    v.hold()
    (w_mode, s_mode), (w_text, s_text) = seen["mode"], seen["text"]
    figs = (f"last GCS HEARTBEAT → AUTO.RTL heartbeat {w_mode - t0_wall:.2f} s wall / {s_mode - t0_sim:.1f} s "
            f"simulated; → STATUSTEXT {w_text - t0_wall:.2f} s wall / {s_text - t0_sim:.1f} s simulated")
    print(figs)
    # never before COM_DL_LOSS_T wall seconds; after it, as soon as the loaded machine lets both sides run
    assert LOSS_T <= w_text - t0_wall <= LOSS_T + 1.5, figs
    assert LOSS_T <= w_mode - t0_wall <= LOSS_T + 1.6, figs
    assert s_mode - t0_sim > LOSS_T, figs  # max speed runs faster than real time: not timed in simulated s
    texts = v.texts()
    assert LOST in texts and texts.index(LOST) < texts.index("Failsafe: GCS link lost: AUTO.RTL"), texts
    # heartbeats again: said, and the vehicle stays in AUTO.RTL (the pilot switches back)
    v.resume_heartbeats()
    v.wait_until(lambda v: "GCS connection regained" in v.texts(), sim_timeout_s=5.0, what="regained")
    v.run_for(1.0)
    assert v.mode == Mode.AUTO_RTL and v.armed, v.state()


def test_no_false_alarm_with_1hz_heartbeats_at_max_speed_nor_with_the_clock_held(vehicle_factory):
    v = vehicle_factory(params={"NAV_DLL_ACT": 2, "COM_DL_LOSS_T": LOSS_T})
    _hover(v)
    since = len(v.statustexts)
    t0_sim, t0_wall = v.clock_time_s, time.monotonic()
    # ≥ 60 simulated s, and long enough on the wall that the 1 Hz heartbeats are what keeps the link
    while v.clock_time_s - t0_sim < 60.0 or time.monotonic() - t0_wall < 3.0 * LOSS_T:
        v.run_for(20.0)
    sim_s, wall_s = v.clock_time_s - t0_sim, time.monotonic() - t0_wall
    print(f"{sim_s:.0f} s simulated in {wall_s:.1f} s wall ({sim_s / wall_s:.0f}× real time)")
    # a heartbeat every wall second is > COM_DL_LOSS_T simulated s apart: a watchdog on simulated
    # time would fire here
    assert sim_s / wall_s > LOSS_T, "max speed too slow to tell wall from simulated time"
    assert v.mode == Mode.AUTO_LOITER and v.armed, v.state()
    assert LOST not in v.texts(since), v.texts(since)
    # the clock held for longer than COM_DL_LOSS_T without a heartbeat: no alarm
    v.go_silent()
    v.pump(1.5 * LOSS_T)
    v.resume_heartbeats()
    v.send_heartbeat()
    v.run_for(1.0)
    assert v.mode == Mode.AUTO_LOITER and v.armed, v.state()
    assert LOST not in v.texts(since), v.texts(since)


@pytest.mark.parametrize("mode", ["POSCTL", "ALTCTL"])
def test_sticks_stop_in_a_stick_mode_rc_loss_returns_home(vehicle_factory, mode):
    v = vehicle_factory()  # NAV_RCL_ACT 2 (RTL) and COM_RC_LOSS_T 0.5 s by default, as PX4
    _hover(v, 8.0)
    v.set_mode(mode)  # (the client's set_mode stops any setpoint stream: sticks after it)
    v.manual_control(0, 0, 500, 0, stream=True)  # centred sticks at 5 Hz wall
    v.run_for(3.0)
    assert v.mode_name == mode, v.state()
    since = len(v.statustexts)
    v.clear_setpoints()  # the sticks stop after this last one
    v.manual_control(0, 0, 500, 0)
    t0 = time.monotonic()
    v.wait_until(lambda v: v.mode == Mode.AUTO_RTL, sim_timeout_s=60.0, wall_timeout_s=10.0, what="RC loss RTL")
    dt = time.monotonic() - t0
    print(f"last MANUAL_CONTROL → AUTO.RTL in {dt:.2f} s wall (the clock held between chunks)")
    assert dt >= 0.5  # COM_RC_LOSS_T of running clock, and the held time on top
    texts = v.texts(since)
    assert "Manual control lost" in texts and "Failsafe: RC lost: AUTO.RTL" in texts, texts
    # sticks again: said, the mode stays; stopping them outside a stick mode is said, not acted on
    since = len(v.statustexts)
    v.manual_control(0, 0, 500, 0)
    v.wait_until(lambda v: "Manual control regained" in v.texts(since), sim_timeout_s=5.0, what="regained")
    v.wait_until(lambda v: "Manual control lost" in v.texts(since), sim_timeout_s=60.0, wall_timeout_s=10.0)
    v.run_for(1.0)
    assert v.mode == Mode.AUTO_RTL and v.armed, v.state()


SMALL_PACK = {"BAT_CAPACITY": 50.0, "BAT_LOW_THR": 0.5, "BAT_CRIT_THR": 0.4}  # CRITICAL ~7 s after takeoff


@pytest.mark.parametrize("act, at_critical", [(0, Mode.AUTO_LOITER), (2, Mode.AUTO_LAND), (3, Mode.AUTO_RTL)],
                         ids=["0-warn", "2-land", "3-rtl"])
def test_com_low_bat_act_decides_what_critical_does_and_emergency_always_lands(act, at_critical):
    s = InProcessSim(seed=1, params={**SMALL_PACK, **SHORT, "COM_LOW_BAT_ACT": act})
    fw = s.fw
    s.takeoff(5.0)
    assert s.run_until(lambda s: fw.mode == Mode.AUTO_LOITER, 30.0)
    assert s.run_until(lambda s: fw.batt.status.level >= BatteryLevel.CRITICAL, 60.0)
    assert fw.batt.status.level == BatteryLevel.CRITICAL
    s.run_for(0.1)
    assert fw.mode == at_critical and fw.armed, (fw.mode_name, s.texts())
    what = {0: "warning only", 2: "landing", 3: "returning"}[act]
    assert any(t.startswith("Critical battery") and t.endswith(what) for t in s.texts()), s.texts()
    if act != 2:  # still in the air at EMERGENCY: AUTO.LAND whatever COM_LOW_BAT_ACT
        assert s.run_until(lambda s: fw.batt.status.level == BatteryLevel.EMERGENCY, 60.0)
        assert fw.armed and not fw.land.status.landed
        s.run_for(0.1)
        assert fw.mode == Mode.AUTO_LAND, (fw.mode_name, s.texts())


# ---------------------------------------------------------------------- the services layer in process
class _Link:
    name = "GCS"


GCS_HB = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                           mavlink.MAV_STATE_ACTIVE, 3)


def _with_services(**params) -> tuple[InProcessSim, Services]:
    """A hovering in-process vehicle with the FC's MAVLink services on no link: the test plays
    the shell, giving each pass a wall step of its choosing."""
    s = InProcessSim(seed=1, params=params)
    svc = Services(s.fw, [], 1, (47.0, 8.0, 488.0))
    s.takeoff(5.0)
    assert s.run_until(lambda s: s.fw.mode == Mode.AUTO_LOITER, 30.0)
    return s, svc


def _passes(s, svc, n: int, dt_wall: float = 0.01, ticking: bool = True) -> None:
    """n shell passes of dt_wall wall s each, with one firmware tick per pass (or none: held)."""
    for _ in range(n):
        if ticking:
            s.step()
            svc.on_tick(s.fw.time_us)
        svc.on_wall(0.0, dt_wall)


def _events(s) -> list[str]:
    return [t for _, t in s.fw.events]


def test_gcs_loss_only_after_a_heartbeat_was_seen_and_only_in_running_wall_time():
    s, svc = _with_services(NAV_DLL_ACT=3, COM_DL_LOSS_T=LOSS_T)
    _passes(s, svc, 300)  # 3 s wall with no GCS ever heard: no link to lose
    assert s.fw.mode == Mode.AUTO_LOITER and LOST not in _events(s)
    svc.handle(_Link(), ("127.0.0.1", 1), GCS_HB, 0.0)
    _passes(s, svc, 500, ticking=False)  # 5 s wall with the clock held: not counted
    _passes(s, svc, 190)  # 1.9 s running
    assert s.fw.mode == Mode.AUTO_LOITER and LOST not in _events(s)
    _passes(s, svc, 15)  # past 2 s running
    assert s.fw.mode == Mode.AUTO_LAND and "Failsafe: GCS link lost: AUTO.LAND" in _events(s), _events(s)
    svc.handle(_Link(), ("127.0.0.1", 1), GCS_HB, 0.0)
    _passes(s, svc, 5)
    assert "GCS connection regained" in _events(s) and s.fw.mode == Mode.AUTO_LAND


def test_rtl_refused_without_a_position_estimate_falls_back_to_land():
    s, svc = _with_services(NAV_DLL_ACT=2, COM_DL_LOSS_T=LOSS_T)
    s.plant.schedule_fault(parse_fault(f"gps_lost@{s.t:.3f}"))
    assert s.run_until(lambda s: not s.fw.est.status.xy_valid, 30.0)
    svc.handle(_Link(), ("127.0.0.1", 1), GCS_HB, 0.0)
    _passes(s, svc, 250)
    ev = _events(s)
    assert s.fw.mode == Mode.AUTO_LAND and "Failsafe: GCS link lost: AUTO.LAND" in ev, ev
    assert any(t.startswith("Failsafe AUTO.RTL refused") for t in ev), ev


def test_a_new_ground_peer_gets_a_heartbeat_at_once():
    """The FC answers a new peer's first datagram with a HEARTBEAT to that peer (it need not wait up
    to a second for the 1 Hz one, which a held clock times on the wall); a peer it knows gets none."""
    from fc_firmware.mavlink.link import Link
    from fc_firmware.shell.frames import ground_datagram

    s = InProcessSim(seed=1)
    sent = []
    ln = Link("gcs", type("Sock", (), {"sendto": lambda self, b, a: sent.append((bytes(b), a))})(), 1, [])
    svc = Services(s.fw, [ln], 1, (47.0, 8.0, 488.0))
    peer = ("127.0.0.1", 14551)
    gcs = mavlink.MAVLink(None, 255, 190)
    hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3).pack(gcs)
    ground_datagram(svc, ln, hb, peer, 0.0, lambda text: None)
    assert [a for _, a in sent] == [peer]
    m = mavlink.MAVLink(None, 0, 0).decode(bytearray(sent[0][0]))
    assert m.get_type() == "HEARTBEAT" and m.autopilot == mavlink.MAV_AUTOPILOT_PX4
    ground_datagram(svc, ln, hb, peer, 0.5, lambda text: None)
    assert len(sent) == 1  # known now: the 1 Hz heartbeat is enough
