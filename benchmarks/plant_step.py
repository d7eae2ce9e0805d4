"""Cost of one plant step at 1 kHz (motors, battery, drag, RK4, sensors), plain floats.

Run: python benchmarks/plant_step.py   (prints µs per step; median of 5 runs of 5,000 steps)
"""
import statistics
import time

from plant.sim import Plant


def plant_step_us(steps: int = 5000, repeats: int = 5) -> float:
    pl = Plant(seed=1)
    pl.place(z=-10.0, rpm=5547)
    pl.set_commands([0.36, 0.36, 0.36, 0.36])
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            pl.advance(0.001)
            pl.sensor_messages()
        runs.append((time.perf_counter() - t0) / steps * 1e6)
    return statistics.median(runs)


if __name__ == "__main__":
    print(f"plant step (1 kHz, with sensor messages): {plant_step_us():.1f} µs")
