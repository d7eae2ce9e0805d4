"""``quad-sitl demo``: a two-process vehicle in lockstep flies takeoff → hold → rate commands →
land through the MAVLink client; the recorder writes demo.rrd, and demo.png/demo.json beside it."""
from __future__ import annotations

import sys
from pathlib import Path

from gcs_tools.scenarios import Scenario, add_web_options, run, start_web


def fly_demo(v, ctx) -> None:
    ctx.say(v, "power on: estimator and gyro-bias alignment on the ground")
    v.run_until(10.0)
    v.arm_when_ready(sim_timeout_s=20.0)
    ctx.say(v, "armed; takeoff to 10 m")
    v.takeoff(10.0)
    v.wait_mode("AUTO.LOITER", sim_timeout_s=30.0)
    ctx.say(v, "hold")
    v.run_for(5.0)
    for text, rates, secs in (("roll right 30 deg/s", (30, 0, 0), 1.0), ("roll back", (-30, 0, 0), 1.0),
                              ("pitch up 30 deg/s", (0, 30, 0), 1.0), ("pitch back", (0, -30, 0), 1.0),
                              ("yaw 45 deg/s", (0, 0, 45), 2.0)):
        ctx.say(v, f"OFFBOARD body rates: {text}")
        v.send_rates_dps(*rates)
        if v.mode_name != "OFFBOARD":
            v.set_mode("OFFBOARD")
        v.run_for(secs)
    v.send_rates_dps(0, 0, 0)
    v.run_for(0.5)
    ctx.say(v, "hold")
    v.set_mode("AUTO.LOITER")
    v.run_for(3.0)
    ctx.say(v, "land")
    v.land()
    v.wait_disarmed(sim_timeout_s=60.0)
    ctx.say(v, "landed and disarmed")
    ctx.mark(v, "end")


def _expect(m):
    ev = " | ".join(m.get("events", []))
    return [(m.get("final_altitude_m", 9.0) < 0.2, "on the ground at the end"),
            ("Disarmed" in ev, "disarmed by the land detector"),
            (not m.get("crashed"), "no crash"),
            (abs(m.get("max_altitude_m", 0.0) - 10.0) < 0.5, "reached 10 m")]


DEMO = Scenario("demo", "takeoff to 10 m, hold, OFFBOARD roll/pitch/yaw rates, land", fly_demo, expect=_expect)


def main(args) -> int:
    out = Path(args.out)
    web = start_web(args, "quad-sitl demo")
    try:
        m = run(DEMO, out, args.speed, args.seed, progress=lambda s: print(s, flush=True), web=web)
    finally:
        if web is not None:
            web.close()
    sim = m["marks_s"].get("end", 0.0)
    print(f"\nflew {sim:.1f} s simulated in {m['wall_s']:.1f} s wall "
          f"({sim / m['wall_s']:.0f}× real time, two processes in lockstep)")
    print(f"max altitude {m.get('max_altitude_m', float('nan')):.2f} m, charge used "
          f"{m.get('charge_used_mah', float('nan')):.0f} mAh, telemetry {m['telemetry_received']} messages "
          f"({m['telemetry_lost']} lost)")
    if m["fail_reasons"]:
        print("FAILED: " + "; ".join(m["fail_reasons"]), file=sys.stderr)
    print(f"wrote {out / 'demo.rrd'}, {out / 'demo.png'} and {out / 'demo.json'}; "
          f"open the recording with:  rerun {out / 'demo.rrd'}")
    return 0 if m["pass"] else 1


def add_subcommand(sub) -> None:
    d = sub.add_parser("demo", help="fly a demo flight (two processes, lockstep) and write demo.rrd + demo.png")
    d.add_argument("--out", default=".", help="output directory (default: current)")
    d.add_argument("--seed", type=int, default=1)
    d.add_argument("--speed", default="max", help="lockstep pace: N (× real time) or max (default)")
    add_web_options(d)
    d.set_defaults(func=main)
