"""``quad-sitl bench``: what the pieces cost on this machine, in one run.

Figures are medians over a few repeats; machines are noisy, so compare ratios within one run.
"""
from __future__ import annotations

import json
import statistics
import time


def _median_us(fn, n: int, repeats: int = 5) -> float:
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        runs.append((time.perf_counter() - t0) / n * 1e6)
    return statistics.median(runs)


def plant_step_us(n: int = 5000) -> float:
    """One 1 kHz plant step (motors, battery, drag, RK4, sensors) with the sensor messages."""
    from plant.sim import Plant

    pl = Plant(seed=1)
    pl.place(z=-10.0, rpm=5547)
    pl.set_commands([0.36] * 4)

    def step():
        pl.advance(0.001)
        pl.sensor_messages()
    return _median_us(step, n)


def _hovering_sim(loop_hz: int = 500):
    from gcs_tools.inproc import InProcessSim

    s = InProcessSim(seed=1, loop_hz=loop_hz)
    s.takeoff(10.0)
    s.run_for(8.0)
    return s


def firmware_tick_us(n: int = 5000) -> float:
    """One firmware tick in hover (estimator, controllers, mixer, monitors), plant excluded."""
    s = _hovering_sim()
    pl, fw = s.plant, s.fw
    frames = []
    for _ in range(n):
        frames.append(pl.sensor_messages()[0])
        pl.advance(s.frame_dt)
    base = frames[0].time_usec
    period = int(round(s.frame_dt * 1e6))
    it = iter(range(10 ** 9))

    def tick():
        k = next(it)
        m = frames[k % n]
        m.time_usec = base + k * period  # a fresh time each call, so every call ticks
        fw.tick(m)
    return _median_us(tick, n, repeats=3)


def inproc_rtf(seconds: float = 20.0, loop_hz: int = 500) -> float:
    """Simulated seconds per wall second of plant + firmware in one process, hovering."""
    s = _hovering_sim(loop_hz)
    t0 = time.perf_counter()
    s.run_for(seconds)
    return seconds / (time.perf_counter() - t0)


def run(seconds: float = 20.0) -> dict:
    out = {
        "plant_step_us": plant_step_us(),
        "firmware_tick_us": firmware_tick_us(),
        "inproc_rtf_500hz": inproc_rtf(seconds, 500),
        "inproc_rtf_1000hz": inproc_rtf(seconds, 1000),
    }
    return out


def main(args) -> int:
    d = run(args.seconds)
    if args.json:
        print(json.dumps(d))
        return 0
    print("quad-sitl bench (one run on this machine)")
    print(f"  plant step, 1 kHz, with sensor messages   {d['plant_step_us']:8.1f} µs")
    print(f"  firmware tick (hover)                    {d['firmware_tick_us']:8.1f} µs")
    print(f"  in-process closed loop, 500 Hz loop      {d['inproc_rtf_500hz']:8.1f} × real time")
    print(f"  in-process closed loop, 1 kHz loop       {d['inproc_rtf_1000hz']:8.1f} × real time")
    return 0


def add_subcommand(sub) -> None:
    b = sub.add_parser("bench", help="measure plant, firmware and loop speed on this machine")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per loop measurement")
    b.set_defaults(func=main)
