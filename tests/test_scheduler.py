"""Scheduler: task rates in simulated time, dt handed to each task, overruns, timing stats."""
import pytest

from fc_firmware.scheduler import Scheduler


@pytest.mark.parametrize("loop_hz", [250, 500, 1000])
def test_tasks_run_at_their_rates_in_sim_time(loop_hz):
    s = Scheduler()
    calls = {"fast": [], "att": [], "alt": [], "bat": []}
    s.add("fast", lambda dt: calls["fast"].append(dt))
    s.add("att", lambda dt: calls["att"].append(dt), 250)
    s.add("alt", lambda dt: calls["alt"].append(dt), 50)
    s.add("bat", lambda dt: calls["bat"].append(dt), 10)
    period = int(1e6 / loop_hz)
    for i in range(loop_hz * 2):  # 2 s
        s.run(i * period, 1.0 / loop_hz)
    assert len(calls["fast"]) == loop_hz * 2
    assert len(calls["att"]) == 500
    assert len(calls["alt"]) == 100
    assert len(calls["bat"]) == 20
    assert calls["alt"][5] == pytest.approx(0.02)
    assert calls["bat"][3] == pytest.approx(0.1)


def test_slow_ticks_count_overruns_and_dt_grows():
    s = Scheduler()
    dts = []
    t = s.add("att", dts.append, 250)
    for i in range(10):
        s.run(i * 10000, 0.01)  # 100 Hz ticks, task wants 250 Hz
    assert t.stats.runs == 10 and t.stats.overruns >= 8
    assert dts[-1] == pytest.approx(0.01)


def test_timer_gives_timing_statistics():
    clock = iter(range(1000))
    s = Scheduler(timer=lambda: next(clock) * 1e-6)
    s.add("a", lambda dt: None)
    for i in range(5):
        s.run(i * 2000, 0.002)
    st = s.stats()["a"]
    assert st["runs"] == 5 and st["mean_us"] == pytest.approx(1.0) and st["max_us"] == pytest.approx(1.0)
