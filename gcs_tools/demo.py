"""``quad-sitl demo``: takeoff → hold → rate commands → land, written to demo.rrd and demo.png."""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path

from fc_firmware.modes import Mode


def fly_demo(seed: int = 1, progress=None):
    """Fly the demo script on an in-process vehicle; returns (sim, FlightLog)."""
    from gcs_tools.inproc import InProcessSim
    from gcs_tools.recording import FlightLog, record_inproc_step

    s = InProcessSim(seed=seed)
    log = FlightLog()
    n = [0]
    seen = [0]

    def each(s):
        n[0] += 1
        if n[0] % 5 == 0:  # 100 Hz of simulated time
            record_inproc_step(log, s)
        if len(s.messages) > seen[0]:
            for t, _, text in s.messages[seen[0]:]:
                log.event(t, text)
            seen[0] = len(s.messages)

    def phase(name, seconds, cond=None):
        if progress:
            progress(f"[{s.t:6.1f} s] {name}")
        if cond is None:
            s.run_for(seconds, each)
        elif not s.run_until(lambda s: (each(s), cond(s))[1], seconds):
            raise RuntimeError(f"demo: '{name}' did not complete in {seconds} s")

    phase("power on, estimator alignment", 10.0)
    ok, why = s.fw.arm()
    if not ok:
        raise RuntimeError(why)
    s.fw.takeoff(10.0)
    phase("takeoff to 10 m", 30.0, lambda s: s.fw.mode == Mode.AUTO_LOITER)
    phase("hold", 5.0)
    fw = s.fw
    for name, rates in (("roll right 30 deg/s", (30, 0, 0)), ("roll back", (-30, 0, 0)),
                        ("pitch up 30 deg/s", (0, 30, 0)), ("pitch back", (0, -30, 0)),
                        ("yaw 45 deg/s", (0, 0, 45))):
        fw.set_attitude_target(128 | 64, (1, 0, 0, 0), tuple(math.radians(v) for v in rates), 0.0)
        if fw.mode != Mode.OFFBOARD:
            fw.set_mode(Mode.OFFBOARD)
        phase(f"OFFBOARD rates: {name}", 1.0 if "yaw" not in name else 2.0)
    fw.set_mode(Mode.AUTO_LOITER)
    phase("hold", 3.0)
    fw.land_now()
    phase("land", 40.0, lambda s: not s.fw.armed)
    return s, log


def main(args) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rrd, png = out / "demo.rrd", out / "demo.png"
    t0 = time.perf_counter()
    try:
        s, log = fly_demo(args.seed, progress=lambda m: print(m, flush=True))
    except RuntimeError as e:
        print(f"quad-sitl demo: {e}", file=sys.stderr)
        return 1
    log.write(str(rrd))
    from gcs_tools.plots import flight_figure

    flight_figure(log, str(png), "quad-sitl demo flight")
    wall = time.perf_counter() - t0
    b = s.plant.battery
    print(f"\nflew {s.t:.1f} s simulated in {wall:.1f} s wall ({s.t / wall:.0f}× real time)")
    print(f"max altitude {max(log.scalars['/altitude/true'][1]):.2f} m, energy "
          f"{b.charge_used_ah * 1000:.0f} mAh, landed {'softly' if not s.plant.crashed else 'HARD (crash)'}, "
          f"{'disarmed' if not s.fw.armed else 'still armed'}")
    print(f"wrote {rrd} and {png}; open the recording with:  rerun {rrd}")
    return 0 if not s.plant.crashed and not s.fw.armed else 1


def add_subcommand(sub) -> None:
    d = sub.add_parser("demo", help="fly a demo flight and write demo.rrd + demo.png")
    d.add_argument("--out", default=".", help="output directory (default: current)")
    d.add_argument("--seed", type=int, default=1)
    d.set_defaults(func=main)
