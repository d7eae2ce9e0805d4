"""``quad-sitl bench --fleet [N,...]``: many vehicles in one world (``up --count N``), lockstep at
--speed max, each vehicle taking off to 5 m and hovering on the shared held clock; reports the
aggregate simulated vehicle-seconds per wall second (N x simulated s / wall s) for each N
(default 1, 2, 5, 10), and the world's own real-time factor.  N = 1 is the plain two-process
vehicle.  Like every bench figure it depends on the machine (and on what else runs on it)."""
from __future__ import annotations

import json
import os
import sys
import tempfile
import time

DEFAULT_COUNTS = (1, 2, 5, 10)


def parse_counts(s: str | None) -> tuple[int, ...]:
    """'--fleet' alone: the default counts; '--fleet 3' or '--fleet 1,4,8'."""
    if s is None or s == "":
        return DEFAULT_COUNTS
    try:
        counts = tuple(int(x) for x in str(s).split(","))
    except ValueError:
        raise ValueError(f"--fleet {s!r}: expected N or N1,N2,...") from None
    if not counts or any(not 1 <= n <= 64 for n in counts):
        raise ValueError(f"--fleet {s!r}: each count must be 1..64")
    return counts


def _take_off(vs, sim_timeout_s: float) -> None:
    """Every vehicle armed as soon as it is ready and taking off to 5 m."""
    for v in vs:
        v.arm_when_ready(sim_timeout_s=sim_timeout_s, step_s=0.25)
        v.takeoff(5.0)


def fleet_rtf(n: int, seconds: float = 20.0) -> dict:
    """``n`` vehicles: arm each, take off to 5 m, run the world to ``seconds`` simulated; the wall
    time of the run after the arming (t = 2 s on)."""
    from gcs_tools.client import launch
    from gcs_tools.client.fleet import shutdown_fleet

    with tempfile.TemporaryDirectory(prefix="quad-sitl-bench-fleet-") as d:
        env = dict(os.environ, QUAD_SITL_STATS_DIR=d)
        os.makedirs(os.path.join(d, "state"))
        t0 = time.perf_counter()
        log_path = os.path.join(d, "up.log")
        vs = launch(count=n, seed=1, speed="max", hold=True, env=env, startup_timeout=120.0,
                    state_dir=os.path.join(d, "state"), log_path=log_path)
        startup = time.perf_counter() - t0
        try:
            vs[0].run_until(1.0)
            _take_off(vs, 10.0)
            vs[0].run_until(2.0)
            t1 = time.perf_counter()
            vs[0].run_until(max(3.0, seconds))
            wall = time.perf_counter() - t1
            for v in vs:
                v.pump(0.05)
            airborne = sum(1 for v in vs if v.armed and v.altitude > 1.0)
        finally:
            shutdown_fleet(vs)
        with open(log_path, errors="replace") as f:
            log = f.read()
        lost = log.count("its flight controller is gone")
        if airborne != n or lost:
            print(f"quad-sitl bench --fleet {n}: {airborne} of {n} vehicles airborne, {lost} flight controllers "
                  f"lost; the plant's log:\n" + "\n".join(x for x in log.splitlines() if x.startswith("plant:")),
                  file=sys.stderr)
        sim = max(3.0, seconds) - 2.0
        out = {"vehicles": n, "sim_s": sim, "wall_s": wall, "rtf": sim / wall, "vehicle_s_per_s": n * sim / wall,
               "startup_s": startup, "airborne": airborne, "fc_lost": lost}
        plant = [json.load(open(os.path.join(d, f))) for f in os.listdir(d)
                 if f.startswith("plant-") and f.endswith(".json")]
        if plant and plant[0].get("run_wall_s"):
            out["plant_rtf_running"] = plant[0]["sim_s"] / plant[0]["run_wall_s"]
        return out


def fleet_realtime(n: int, seconds: float = 30.0) -> dict:
    """``n`` vehicles in real time (``up --count n --realtime``), each armed and hovering at 5 m
    for ``seconds`` of wall time: the world's frame-period error (p50, p99, max, misses) and the
    worst FC's tick-period error."""
    from gcs_tools.client import launch
    from gcs_tools.client.fleet import shutdown_fleet

    with tempfile.TemporaryDirectory(prefix="quad-sitl-bench-fleet-rt-") as d:
        env = dict(os.environ, QUAD_SITL_STATS_DIR=d)
        os.makedirs(os.path.join(d, "state"))
        vs = launch(count=n, seed=1, speed="1", hold=False, env=env, startup_timeout=120.0,
                    state_dir=os.path.join(d, "state"), extra_args=["--realtime"])
        try:
            _take_off(vs, 20.0)
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:
                for v in vs:
                    v.pump(0.01)
            airborne = sum(1 for v in vs if v.armed and v.altitude > 1.0)
        finally:
            shutdown_fleet(vs)
        stats = [json.load(open(os.path.join(d, f))) for f in os.listdir(d) if f.endswith(".json")]
    plant = [s["period"] for s in stats if s.get("role") == "plant" and "period" in s]
    fcs = [s["period"] for s in stats if s.get("role") == "fc" and "period" in s]
    out = {"vehicles": n, "wall_s": seconds, "airborne": airborne, "fcs_reporting": len(fcs)}
    if plant:
        p = plant[0]
        out.update({f"world_{k}": p[k] for k in ("err_p50_ms", "err_p99_ms", "err_max_ms", "deadline_misses")})
    if fcs:
        out["fc_err_p99_ms_worst"] = max(f["err_p99_ms"] for f in fcs)
        out["fc_deadline_misses"] = sum(f["deadline_misses"] for f in fcs)
    return out


def run(counts=DEFAULT_COUNTS, seconds: float = 20.0, realtime: int = 0) -> dict:
    """The lockstep table for ``counts``; with ``realtime`` N, also N vehicles in real time."""
    out = {"fleet": [fleet_rtf(n, seconds) for n in counts]}
    if realtime:
        out["fleet_realtime"] = fleet_realtime(realtime, max(10.0, seconds))
    return out


def print_table(d: dict) -> None:
    print("quad-sitl bench --fleet: one world, lockstep at --speed max, every vehicle hovering at 5 m")
    print(f"  {'vehicles':>8} {'sim s':>6} {'wall s':>7} {'world × real time':>18} {'vehicle-s / wall s':>19} "
          f"{'start-up s':>10}")
    for r in d["fleet"]:
        print(f"  {r['vehicles']:>8d} {r['sim_s']:>6.1f} {r['wall_s']:>7.2f} {r['rtf']:>18.2f} "
              f"{r['vehicle_s_per_s']:>19.2f} {r['startup_s']:>10.1f}"
              + ("" if r["airborne"] == r["vehicles"] else f"   ({r['airborne']} airborne!)"))
    rt = d.get("fleet_realtime")
    if rt:
        print(f"  real time, {rt['vehicles']} vehicles hovering for {rt['wall_s']:.0f} s ({rt['airborne']} airborne): "
              f"world frame-period error p50 {rt.get('world_err_p50_ms', float('nan')):.3f} "
              f"p99 {rt.get('world_err_p99_ms', float('nan')):.3f} max {rt.get('world_err_max_ms', float('nan')):.2f} ms, "
              f"misses {rt.get('world_deadline_misses', '-')}; worst FC p99 {rt.get('fc_err_p99_ms_worst', float('nan')):.3f} ms")
