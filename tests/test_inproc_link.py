"""The in-process transport (``gcs_tools.inproc_link``): the client's own ``Vehicle`` drives the
firmware and plant stepped in this process: the clock advances exactly as asked and only while
the client waits, commands are obeyed or refused as over MAVLink, the ground is watched on
simulated time, and a scenario flown this way passes its own checks."""
from __future__ import annotations

import dataclasses
import time

import pytest

from fc_firmware.modes import Mode
from gcs_tools.client import CommandDenied
from gcs_tools.inproc_link import InProcessError, launch_inproc, world_options
from gcs_tools.scenarios import SCENARIOS, run
from plant.airframe import load_airframe


@pytest.fixture
def vehicle():
    v = launch_inproc(seed=3)
    try:
        yield v
    finally:
        v.shutdown()


def test_the_clock_advances_exactly_as_asked_and_only_while_the_client_waits(vehicle):
    v, link = vehicle, vehicle.conn
    assert link.time_s == 0.0 and link.frames == 0  # held at t = 0
    v.run_until(2.5)
    assert (v.clock_time_s, link.last_done_us) == (2.5, 2_500_000)  # the FC ticked on the frame at 2.5 s
    v.run_for(0.75)
    assert link.last_done_us == 3_250_000 and v.clock_time_s == 3.25
    frames = link.frames
    time.sleep(0.2)
    v.pump(0.1)  # held: reading steps nothing
    assert link.frames == frames and link.last_done_us == 3_250_000
    v.hold()  # already held: the plant's answer is the hold time
    assert v.clock_time_s == 3.25
    v.run_free()
    v.wait_until(lambda vv: vv.sim_time_s >= 4.0, sim_timeout_s=5.0)
    assert link.last_done_us >= 4_000_000


def test_commands_are_obeyed_and_refused_as_over_mavlink(vehicle):
    v = vehicle
    with pytest.raises(CommandDenied) as e:  # the estimator has not converged at power-on
        v.arm()
    assert e.value.texts  # the firmware's reason came as a STATUSTEXT
    with pytest.raises(CommandDenied, match="not provided"):
        v.set_mode(0x7F0000)  # a PX4 main mode this firmware does not have
    v.run_until(10.0)
    v.arm_when_ready(sim_timeout_s=20.0)
    assert v.armed
    v.set_param("MPC_TKO_SPEED", 2.0)
    assert v.get_param("MPC_TKO_SPEED") == 2.0
    v.takeoff(4.0)
    v.wait_altitude(4.0, 0.2, sim_timeout_s=20.0)
    v.wait_until(lambda vv: vv.mode_name == "AUTO.LOITER", 10.0)
    assert abs(v.conn.plant.altitude_m - 4.0) < 0.3  # the true altitude, not only the telemetry


def test_the_same_seed_flies_the_same_flight():
    states = []
    for _ in range(2):
        v = launch_inproc(seed=5)
        try:
            v.run_until(10.0)
            v.arm_when_ready(sim_timeout_s=20.0)
            v.takeoff(2.0)
            v.run_for(3.0)
            states.append(v.conn.plant.state.tolist())
        finally:
            v.shutdown()
    assert states[0] == states[1]
    assert states[0][2] < -1.0  # airborne (NED z)


def test_gcs_link_loss_is_timed_on_simulated_time(vehicle):
    """COM_DL_LOSS_T counts wall seconds between processes; in process it counts simulated ones."""
    v = vehicle
    v.set_param("NAV_DLL_ACT", 2)
    v.set_param("COM_DL_LOSS_T", 2.0)
    v.run_until(10.0)
    v.arm_when_ready(sim_timeout_s=20.0)
    v.takeoff(5.0)
    v.wait_until(lambda vv: vv.mode_name == "AUTO.LOITER", 20.0)
    rtl_at: list[float] = []  # simulated s at the end of the first frame the FC flies AUTO.RTL in

    def watch(_now: float) -> None:
        if not rtl_at and v.conn.fw.mode == Mode.AUTO_RTL:
            rtl_at.append(v.conn.time_s)

    v.conn.add_frame_hook(watch)
    t0 = v.conn.time_s
    v.go_silent()  # its last heartbeat, now: the clock is held, so it is heard at this instant
    v.wait_until(lambda vv: vv.mode_name == "AUTO.RTL", sim_timeout_s=10.0)
    assert 2.0 - 1e-9 <= rtl_at[0] - t0 <= 2.0 + 0.002 + 1e-9  # COM_DL_LOSS_T of silence, to the frame (2 ms)


def test_only_the_worlds_options_are_taken():
    wind, faults = world_options(["--wind", "0,5,0", "--turbulence", "1", "--gust", "40,3,0,8,0",
                                  "--fault", "motor2=0.5@30"], seed=1)
    assert wind is not None and wind.active and [f.kind for f in faults] == ["motor"]
    assert world_options([], seed=1) == (None, [])
    with pytest.raises(InProcessError, match="--link-loss 0.1: not available in process"):
        world_options(["--link-loss", "0.1"], seed=1)
    with pytest.raises(InProcessError, match="--wind"):
        world_options(["--wind", "1,2"], seed=1)


def test_a_scenario_flown_in_process_passes_its_own_checks(tmp_path):
    m = run(SCENARIOS["hover-short"], tmp_path, seed=2, record=False, transport="inproc")
    assert m["transport"] == "inproc" and m["error"] is None
    assert m["pass"], m["fail_reasons"]
    assert len(m["checks"]) >= 3 and all(c["ok"] for c in m["checks"])
    assert abs(m["final_altitude_m"] - 3.0) < 0.5 and m["telemetry_received"] > 1000
    assert (tmp_path / "hover-short.json").exists() and (tmp_path / "hover-short.png").exists()


def test_a_pace_or_a_process_option_is_refused_in_process(tmp_path):
    with pytest.raises(ValueError, match="runs at max"):
        run(SCENARIOS["hover-short"], tmp_path, speed="2", transport="inproc")
    sc = SCENARIOS["hover-short"]
    with pytest.raises(InProcessError, match="--link-loss 0.1: not available in process"):
        run(dataclasses.replace(sc, extra_args=("--link-loss", "0.1")), tmp_path, transport="inproc")


def test_every_scenario_can_be_set_up_in_process(tmp_path):
    """Each scenario's options are the world's, and its airframe loads: none is refused in process."""
    for name, sc in SCENARIOS.items():
        world_options(sc.extra_args, seed=1)
        if sc.airframe_toml:
            af = tmp_path / f"{name}.toml"
            af.write_text(sc.airframe_toml)
            load_airframe(af)
    assert {"hover-short", "mission-square", "link-loss", "gust"} <= set(SCENARIOS)


def test_pipelined_in_process_applies_each_answer_a_frame_later(monkeypatch):
    """--pipeline (or $QUAD_SITL_LOCKSTEP=pipelined): the plant integrates each frame with the
    answer to the frame before, so a hold comes one frame later than strict and the frames done
    lag the plant's time by two frame periods (one strict); another $QUAD_SITL_LOCKSTEP is refused."""
    lags = {}
    for how, args in (("strict", []), ("pipelined", ["--pipeline"]), ("env", [])):
        monkeypatch.setenv("QUAD_SITL_LOCKSTEP", "pipelined" if how == "env" else "strict")  # whatever the suite's
        v = launch_inproc(seed=1, extra_args=args)
        try:
            link = v.conn
            assert link.pipeline == (how != "strict")
            v.run_until(1.0)
            assert link.last_done_us == 1_000_000  # the hold's frame: the first done at or past 1 s
            lags[how] = link.plant.time_us - link.last_done_us
        finally:
            v.shutdown()
    assert lags == {"strict": 2_000, "pipelined": 4_000, "env": 4_000}
    monkeypatch.setenv("QUAD_SITL_LOCKSTEP", "bogus")
    with pytest.raises(InProcessError, match="strict or pipelined"):
        launch_inproc(seed=1)
