"""``quad-sitl bench``: what the pieces cost on this machine, in one run.

Figures are medians over a few repeats; machines are noisy, so compare ratios within one run.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time

from gcs_tools.ceiling import add_ratios, same_core_round_trip_us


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


def codec_us(n: int = 3000) -> dict:
    """MAVLink per exchanged frame, as the two shells do it: the plant's sensor frame
    (HIL_SENSOR [+ HIL_GPS, BATTERY_STATUS, RAW_RPM when due] + HIL_STATE_QUATERNION) encoded and
    split on the FC side (truth left undecoded, as the FC does when nobody uses it), and
    HIL_ACTUATOR_CONTROLS encoded by the FC and decoded by the plant."""
    from fc_firmware.firmware import Firmware
    from fc_firmware.shell.loop import FcShell
    from plant.shell.loop import PlantShell
    from plant.sim import Plant

    pl = Plant(seed=1)
    pl.place(z=-10.0, rpm=5547)
    ps = PlantShell(pl, 0, log=lambda s: None)
    fc = FcShell(Firmware(), 1, ("127.0.0.1", 9), ("127.0.0.1", 0), ("127.0.0.1", 0), [], [],
                 log=lambda s: None)
    try:
        frames = []
        for _ in range(100):
            pl.advance(0.002)
            frames.append(ps._build_frame())
        out = fc.fw._output(1000)  # the FC's own newest output: what its compiled writer takes
        addr = ("127.0.0.1", 9)
        ps.fc_addr = addr
        k = [0]

        def enc_frames(m: int) -> float:  # the plant moves on between frames (sensors come due)
            acc = 0.0
            pc = time.perf_counter
            for _ in range(m):
                pl.advance(0.002)
                t0 = pc()
                ps._build_frame()
                acc += pc() - t0
            return acc / m * 1e6

        def dec_frame():
            k[0] += 1
            fc.split_sim(frames[k[0] % 100])

        def enc_out():
            fc.encode_output(out)

        # the plant reads the answer where recvfrom_into put it (its frame path: PlantShell._received)
        act = bytes(fc.encode_output(out))
        ps._rbuf[:len(act)] = act
        if ps._received(len(act), addr) is None:
            raise RuntimeError("bench: the plant did not take the FC's answer")

        def dec_out():
            ps._received(len(act), addr)

        r = {"encode_frame_us": statistics.median(enc_frames(n) for _ in range(5)), "decode_frame_us": _median_us(dec_frame, n),
             "encode_actuators_us": _median_us(enc_out, n), "decode_actuators_us": _median_us(dec_out, n)}
        r["codec_per_frame_us"] = sum(r.values())
        r["frame_bytes"] = sum(len(f) for f in frames) / len(frames)
        return r
    finally:
        ps.sock.close()
        for sock in (fc.sim, fc.gcs.sock, fc.api.sock):
            sock.close()


# ---------------------------------------------------------------------- the two processes
def _launch(stats_dir: str | None = None, **kw):
    from gcs_tools.client import launch

    env = dict(os.environ)
    if stats_dir:
        env["QUAD_SITL_STATS_DIR"] = stats_dir
    return launch(seed=1, env=env, **kw)


def _read_stats(d: str) -> dict:
    out = {}
    for name in os.listdir(d):
        if name.endswith(".json"):
            with open(os.path.join(d, name)) as f:
                data = json.load(f)
            out[data["role"]] = data
    return out


def scripted_flight(v, seconds: float = 60.0) -> None:
    """Takeoff, hold, OFFBOARD rate commands, land, on the held clock (times scale with seconds)."""
    from fc_firmware.modes import Mode

    k = seconds / 60.0
    v.run_until(1.0 * k)
    v.arm_when_ready(sim_timeout_s=10.0, step_s=0.25)
    v.takeoff(10.0)
    v.run_until(15.0 * k)
    v.send_rates_dps(0.0, 0.0, 30.0)  # yaw at 30 deg/s, altitude hold
    v.set_mode(Mode.OFFBOARD)
    v.run_until(25.0 * k)
    v.send_rates_dps(15.0, 0.0, 0.0)
    v.run_until(26.0 * k)
    v.send_rates_dps(-15.0, 0.0, 0.0)
    v.run_until(27.0 * k)
    v.send_rates_dps(0.0, 0.0, 0.0)
    v.run_until(35.0 * k)
    v.land()
    v.run_until(seconds)


def lockstep_rtf(seconds: float = 60.0, recorder: bool = False, pipeline: bool = False) -> dict:
    """The scripted flight on two processes, lockstep at --speed max, this process the GCS;
    ``pipeline``: pipelined lockstep (``up --pipeline``)."""
    with tempfile.TemporaryDirectory(prefix="quad-sitl-bench-") as d:
        t_up = time.perf_counter()
        v = _launch(d, speed="max", hold=True, extra_args=["--pipeline"] if pipeline else [])
        out = {"startup_s": time.perf_counter() - t_up}  # `up` started → the FC's first heartbeat heard
        try:
            rec = None
            t0, c0 = time.perf_counter(), time.process_time()
            if recorder:
                from gcs_tools.recorder import MavlinkRecorder
                rec = MavlinkRecorder()
                v.add_listener(rec)
                rec.request_streams(v)
            scripted_flight(v, seconds)
            wall = time.perf_counter() - t0
            if rec is not None:
                rec.sync()  # the rows it kept back, logged: part of its cost
            # this process's CPU (the GCS peer: client, recorder, keep-alive) per simulated second
            cpu = time.process_time() - c0
            out.update(rtf=seconds / wall, wall_s=wall, gcs_cpu_ms_per_sim_s=1e3 * cpu / seconds)
            if rec is not None:
                t1 = time.perf_counter()
                rec.log.write(os.path.join(d, "flight.rrd"))
                out["write_s"] = time.perf_counter() - t1
                out["recorded_msgs"] = rec.received
                out["lost_msgs"] = rec.lost
        finally:
            t_down = time.perf_counter()
            v.shutdown()
            out["shutdown_s"] = time.perf_counter() - t_down  # SIGTERM → every process gone
        stats = _read_stats(d)
        st = stats.get("plant", {})
        if st.get("run_wall_s"):
            out["plant_rtf_running"] = st["sim_s"] / st["run_wall_s"]
        split = frame_split(st, stats.get("fc", {}))
        if split:
            out["frame_split_us"] = split
        return out


def frame_split(plant: dict, fc: dict) -> dict:
    """Where a lockstep frame's wall time went (mean µs per frame, from the two sides'
    statistics): the frame (the plant's running wall time per frame), the plant's part (the FC's
    answer read → the next frame packed, and its send) and the FC's (the frame read → the tick,
    the tick, the output's send; and its work after the send, which in strict lockstep overlaps
    the plant's), and what is left: the datagrams' way between the sides, both reads and the
    busy-polls' latency.  {} without both sides' figures."""
    p, f = plant.get("frame_split_us"), fc.get("frame_split_us")
    if not p or not f or not plant.get("frames") or not plant.get("run_wall_s"):
        return {}
    out = {"frame": 1e6 * plant["run_wall_s"] / plant["frames"],
           "plant_rx_to_send": p["rx_to_send"], "plant_send": p["send"],
           "fc_rx_to_tick": f["rx_to_tick"], "fc_tick": f["tick"], "fc_send": f["send"],
           "fc_after_send": f["after_send"]}
    busy = sum(out[k] for k in ("plant_rx_to_send", "plant_send", "fc_rx_to_tick", "fc_tick", "fc_send"))
    out["transit"] = out["frame"] - busy
    return {k: round(v, 2) for k, v in out.items()}


def _cpu_s(pid: int) -> float:
    """User + system CPU of process ``pid`` so far, s (/proc)."""
    from gcs_tools.forkserver import proc_stat
    fields = proc_stat(pid)
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def startup_forked(n: int = 3) -> dict:
    """A vehicle's start-up (``launch()``: ``up`` started → the FC's heartbeat heard) with its
    plant and FC forked from fork servers (``gcs_tools.forkserver``, as the test suite and
    ``--sitl-forkserver`` have them) and as new processes, ``n`` of each interleaved: the least
    wall time of each, and the median CPU the plant and the FC used until then."""
    from gcs_tools import forkserver
    from gcs_tools.client import launch
    from gcs_tools.client.fleet import fleet_pids
    own = {k: v for k, v in os.environ.items() if k != forkserver.ENV}
    got: dict = {True: [], False: []}
    servers = forkserver.start()
    try:
        for _ in range(max(1, n)):
            for forked in (False, True):
                t0 = time.perf_counter()
                v = launch(seed=1, env=dict(own, **({forkserver.ENV: servers.directory} if forked else {})), hold=True)
                wall = time.perf_counter() - t0
                try:
                    pids = fleet_pids(v)
                    cpu = _cpu_s(pids["plant"]) + _cpu_s(pids["fc0"])
                finally:
                    v.shutdown()
                got[forked].append((wall, cpu))
    finally:
        servers.stop()
    out = {}
    for forked, key in ((False, "startup_new"), (True, "startup_forked")):
        out[f"{key}_s"] = min(w for w, _ in got[forked])
        out[f"{key}_cpu_s"] = statistics.median(c for _, c in got[forked])
    return out


def realtime_stats(seconds: float = 60.0) -> dict:
    """--realtime for `seconds` of wall time, hovering: the plant's and FC's wall-period statistics."""
    with tempfile.TemporaryDirectory(prefix="quad-sitl-bench-") as d:
        v = _launch(d, speed="1", hold=False, extra_args=["--realtime"])
        t0 = time.monotonic()
        try:
            try:
                v.arm_when_ready(sim_timeout_s=10.0)
                v.takeoff(5.0)
            except Exception as e:  # still measure the loop
                print(f"bench: real time: {e}", file=sys.stderr)
            while time.monotonic() - t0 < seconds:
                v.pump(0.1)
        finally:
            v.shutdown()
        st = _read_stats(d)
    out = {}
    for role in ("plant", "fc"):
        s = st.get(role, {})
        p = s.get("period", {})
        for k2, val in p.items():
            out[f"{role}_{k2}"] = val
        if role == "fc" and s:
            for k2, val in s.get("out_period", {}).items():  # the outputs' period: the tick's own time varies too
                out[f"fc_out_{k2}"] = val
            out["fc_tick_max_ms"] = s.get("tick_max_ms")
            out["fc_tick_late"] = s.get("tick_late")
    return out


def _paired_costs(without: list, with_: list) -> list:
    """Per round, 100 × (1 − the real-time factor with the recorder / without it), %."""
    return [round(100.0 * (1.0 - b["rtf"] / a["rtf"]), 2) for a, b in zip(without, with_)]


def run(seconds: float = 20.0, flight_s: float = 60.0, realtime_s: float = 60.0, repeats: int = 5) -> dict:
    """Every measurement of one run; real-time factors also as fractions of the machine's own
    ceiling (``gcs_tools.ceiling``), which is what carries from one machine to another.  The
    lockstep flights (strict, pipelined, each with and without the recorder), the in-process loop
    and the ceiling's round trip are interleaved ``repeats`` times (the round trip once more at the
    end) and each figure is the best of its repeats."""
    out = {
        "plant_step_us": plant_step_us(),
        "firmware_tick_us": firmware_tick_us(),
    }
    out.update(codec_us())
    # the four lockstep flights, interleaved `repeats` times; each figure is the best of its
    # repeats (on a shared VM a single pair differs by ±15 % from one run to the next)
    kinds = {"strict": {}, "strict_rec": {"recorder": True}, "pipe": {"pipeline": True},
             "pipe_rec": {"recorder": True, "pipeline": True}}
    runs: dict = {k: [] for k in kinds}
    # the ceiling's round trip is measured before each repeat and once at the end, and the best
    # (least) taken, as the flights' figures are the best of theirs: one noisy moment would make
    # every ratio of the run flatter (a round trip of 39 µs instead of 21 µs at the end of a run)
    round_trips = []
    inproc: dict = {500: [], 1000: []}  # the in-process loop, the best of as many runs
    for _ in range(max(1, repeats)):
        round_trips.append(same_core_round_trip_us())
        for hz, got in inproc.items():
            got.append(inproc_rtf(seconds, hz))
        for k, kw in kinds.items():
            runs[k].append(lockstep_rtf(flight_s, **kw))
    for hz, got in inproc.items():
        out[f"inproc_rtf_{hz}hz"] = max(got)
    out["inproc_rtf_500hz_all"] = [round(x, 1) for x in inproc[500]]
    ls, lr, lp, lpr = (max(runs[k], key=lambda r: r["rtf"]) for k in kinds)
    out["lockstep_repeats"] = max(1, repeats)
    out["lockstep_rtf_all"] = [round(r["rtf"], 2) for r in runs["strict"]]
    out["lockstep_rtf_recorder_all"] = [round(r["rtf"], 2) for r in runs["strict_rec"]]
    out["pipelined_rtf_all"] = [round(r["rtf"], 2) for r in runs["pipe"]]
    out["pipelined_rtf_recorder_all"] = [round(r["rtf"], 2) for r in runs["pipe_rec"]]
    out["lockstep_rtf"] = ls["rtf"]
    out["lockstep_frame_split_us"] = ls.get("frame_split_us", {})  # the best strict flight's frame, in parts
    out["lockstep_plant_rtf_running"] = ls.get("plant_rtf_running")
    out["lockstep_rtf_recorder"] = lr["rtf"]
    # the recorder's cost: of each round's pair (the flights with and without it, one after the
    # other), the median; the best of each kind taken apart would pair a lucky moment with a
    # busy one (on a noisy VM the two bests' ratio swung by ±8 points from one run to the next)
    out["recorder_cost_pct_all"] = _paired_costs(runs["strict"], runs["strict_rec"])
    out["recorder_cost_pct"] = statistics.median(out["recorder_cost_pct_all"])
    out["recorder_write_s"] = lr.get("write_s")
    out["recorder_msgs"] = lr.get("recorded_msgs")
    out["recorder_lost_msgs"] = lr.get("lost_msgs")
    # the GCS peer's CPU per simulated second, strict, least of the repeats (CPU time is less
    # disturbed by a noisy machine than the wall): without and with the recorder, and the difference
    cpu, cpu_rec = (min(r["gcs_cpu_ms_per_sim_s"] for r in runs[k]) for k in ("strict", "strict_rec"))
    out["gcs_cpu_ms_per_sim_s"] = cpu
    out["gcs_cpu_ms_per_sim_s_recorder"] = cpu_rec
    out["recorder_cpu_ms_per_sim_s"] = cpu_rec - cpu
    # a vehicle's start-up (warm cache: `up` started → heartbeats heard) and stop, least of the launches
    every = [r for k in kinds for r in runs[k]]
    out["startup_s"] = min(r["startup_s"] for r in every)
    out["shutdown_s"] = min(r["shutdown_s"] for r in every)
    out["pipelined_rtf"] = lp["rtf"]
    out["pipelined_rtf_recorder"] = lpr["rtf"]
    out["pipelined_recorder_cost_pct_all"] = _paired_costs(runs["pipe"], runs["pipe_rec"])
    out["pipelined_recorder_cost_pct"] = statistics.median(out["pipelined_recorder_cost_pct_all"])
    if realtime_s > 0:
        for k, val in realtime_stats(realtime_s).items():
            out["realtime_" + k] = val
    out.update(startup_forked(repeats))
    out["placement"] = os.environ.get("QUAD_SITL_CPU", "auto")
    round_trips.append(same_core_round_trip_us())
    out["same_core_round_trip_us_all"] = [round(r, 2) for r in round_trips]
    add_ratios(out, min(round_trips))
    return out


def main(args) -> int:
    if args.sweep is not None:
        from gcs_tools import sweep_bench
        engines = tuple(e for e in args.sweep_engines.split(",") if e)
        if not engines or any(e not in ("local", "ray") for e in engines):
            print(f"quad-sitl bench: --sweep-engines {args.sweep_engines!r}: local, ray or local,ray", file=sys.stderr)
            return 2
        try:
            d = sweep_bench.run(args.sweep or "battery-endurance", args.sweep_seeds, args.sweep_transport, engines)
        except RuntimeError as e:
            print(f"quad-sitl bench: {e}", file=sys.stderr)
            return 1
        if args.json:
            print(json.dumps(d))
        else:
            sweep_bench.print_table(d)
        return 0
    if args.fleet is not None:
        from gcs_tools import fleet_bench
        try:
            counts = fleet_bench.parse_counts(args.fleet)
        except ValueError as e:
            print(f"quad-sitl bench: {e}", file=sys.stderr)
            return 2
        if not 0 <= args.fleet_realtime <= 64:
            print("quad-sitl bench: --fleet-realtime must be 0..64", file=sys.stderr)
            return 2
        d = fleet_bench.run(counts, args.seconds, args.fleet_realtime)
        if args.json:
            print(json.dumps(d))
        else:
            fleet_bench.print_table(d)
        return 0
    if args.soak:
        from gcs_tools import bench_soak
        d = bench_soak.soak(args.soak_minutes)
        if args.json:
            print(json.dumps(d))
        else:
            bench_soak.print_soak(d)
        return 0
    s = args.seconds
    d = run(s, flight_s=60.0 if s >= 20 else max(3.0, s * 3), realtime_s=60.0 if s >= 20 else s,
            repeats=5 if s >= 20 else 1)
    if args.json:
        print(json.dumps(d))
        return 0
    f = lambda k, fmt="8.1f": format(d[k], fmt) if isinstance(d.get(k), (int, float)) else "       -"  # noqa: E731
    print("quad-sitl bench (one run on this machine)")
    print(f"  plant step, 1 kHz, with sensor messages   {f('plant_step_us')} µs")
    print(f"  firmware tick (hover)                    {f('firmware_tick_us')} µs")
    print(f"  MAVLink encode+decode per frame          {f('codec_per_frame_us')} µs  (frame "
          f"{f('encode_frame_us', '.1f')} + {f('decode_frame_us', '.1f')}, actuators "
          f"{f('encode_actuators_us', '.1f')} + {f('decode_actuators_us', '.1f')})")
    print(f"  in-process closed loop, 500 Hz loop      {f('inproc_rtf_500hz')} × real time (the best of {d.get('inproc_rtf_500hz_all')})")
    print(f"  in-process closed loop, 1 kHz loop       {f('inproc_rtf_1000hz')} × real time")
    print(f"  two processes, lockstep, scripted flight {f('lockstep_rtf')} × real time "
          f"(plant while running {f('lockstep_plant_rtf_running', '.1f')}×)")
    print(f"    with the Rerun recorder                {f('lockstep_rtf_recorder')} × real time "
          f"(cost {f('recorder_cost_pct', '.1f')} %: the median of the rounds' {d.get('recorder_cost_pct_all')}; "
          f"write {f('recorder_write_s', '.2f')} s)")
    sp = d.get("lockstep_frame_split_us") or {}
    if sp:
        print(f"    its frame, {sp['frame']:.1f} µs: plant {sp['plant_rx_to_send']:.1f} + send {sp['plant_send']:.1f}, "
              f"FC frame read → tick {sp['fc_rx_to_tick']:.1f} + tick {sp['fc_tick']:.1f} + send {sp['fc_send']:.1f} "
              f"(then {sp['fc_after_send']:.1f} after the send), between the sides {sp['transit']:.1f} µs")
    print(f"    the GCS peer's CPU per simulated second {f('gcs_cpu_ms_per_sim_s', '.2f')} ms, with the recorder "
          f"{f('gcs_cpu_ms_per_sim_s_recorder', '.2f')} ms (the recorder's own {f('recorder_cpu_ms_per_sim_s', '.2f')} ms)")
    print(f"  two processes, pipelined lockstep        {f('pipelined_rtf')} × real time "
          f"(with the recorder {f('pipelined_rtf_recorder', '.1f')}×, cost {f('pipelined_recorder_cost_pct', '.1f')} %: "
          f"the median of {d.get('pipelined_recorder_cost_pct_all')})")
    print(f"  lockstep figures: the best of {d.get('lockstep_repeats', 1)} interleaved flights each "
          f"(strict {d.get('lockstep_rtf_all')}, with the recorder {d.get('lockstep_rtf_recorder_all')}; "
          f"pipelined {d.get('pipelined_rtf_all')}, with the recorder {d.get('pipelined_rtf_recorder_all')})")
    print(f"  a vehicle's start-up (heartbeats heard)  {f('startup_s', '8.2f')} s, stop {f('shutdown_s', '.2f')} s "
          "(warm cache, least of the launches)")
    print(f"    forked from fork servers               {f('startup_forked_s', '8.2f')} s, the plant's and FC's CPU "
          f"{f('startup_forked_cpu_s', '.2f')} s (new processes {f('startup_new_s', '.2f')} s, "
          f"{f('startup_new_cpu_s', '.2f')} s of CPU)")
    print(f"  the machine's ceiling: same-CPU round trip {f('same_core_round_trip_us', '.1f')} µs "
          f"(the least of {d.get('same_core_round_trip_us_all')}) → "
          f"{f('ceiling_rtf', '.0f')}× real time at zero compute; strict lockstep "
          f"{100 * d.get('lockstep_ceiling_frac', 0):.1f} %, pipelined {100 * d.get('pipelined_ceiling_frac', 0):.1f} %, "
          f"in-process {d.get('inproc_ceiling_ratio', 0):.2f}× of it")
    print(f"  real time 500 Hz, plant period error     p50 {f('realtime_plant_err_p50_ms', '.3f')} "
          f"p99 {f('realtime_plant_err_p99_ms', '.3f')} max {f('realtime_plant_err_max_ms', '.2f')} ms, "
          f"misses {d.get('realtime_plant_deadline_misses', '-')}")
    print(f"  real time 500 Hz, FC tick period error   p50 {f('realtime_fc_err_p50_ms', '.3f')} "
          f"p99 {f('realtime_fc_err_p99_ms', '.3f')} max {f('realtime_fc_err_max_ms', '.2f')} ms, "
          f"misses {d.get('realtime_fc_deadline_misses', '-')}, late ticks {d.get('realtime_fc_tick_late', '-')}")
    print(f"  real time 500 Hz, FC output period error p50 {f('realtime_fc_out_err_p50_ms', '.3f')} "
          f"p99 {f('realtime_fc_out_err_p99_ms', '.3f')} max {f('realtime_fc_out_err_max_ms', '.2f')} ms "
          f"(tick start to start above; output to output here)")
    return 0


def add_subcommand(sub) -> None:
    b = sub.add_parser("bench", help="measure plant, firmware, codec, loop and link speed on this machine")
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.add_argument("--seconds", type=float, default=20.0,
                   help="simulated seconds per in-process measurement (default 20; below 20 the flights and the "
                        "real-time run shrink too, for a quick check)")
    b.add_argument("--soak", action="store_true", help="only the memory soak: a 30-minute simulated flight")
    b.add_argument("--soak-minutes", type=float, default=30.0, help=argparse.SUPPRESS)
    b.add_argument("--fleet", nargs="?", const="", default=None, metavar="N[,N...]",
                   help="only many vehicles in one world: aggregate simulated vehicle-seconds per wall second in "
                        "lockstep at max speed for each N (default 1,2,5,10); --seconds simulated s each")
    b.add_argument("--fleet-realtime", type=int, default=0, metavar="N",
                   help="with --fleet: also N vehicles hovering in real time (period errors of the world and "
                        "its FCs over --seconds, at least 10, of wall time)")
    b.add_argument("--sweep", nargs="?", const="", default=None, metavar="SCENARIO",
                   help="only the sweep's scaling: --sweep-seeds runs of SCENARIO (default battery-endurance) on "
                        "the pool with 1 and 2 jobs and on a local Ray with 2; simulated s per wall s, the 1 -> 2 "
                        "jobs ratio and Ray's cost per run")
    b.add_argument("--sweep-seeds", default="1-4", metavar="A-B", help="with --sweep: the seeds (default 1-4)")
    b.add_argument("--sweep-transport", choices=("inproc", "mavlink"), default="inproc",
                   help="with --sweep: the runs' transport (default inproc)")
    b.add_argument("--sweep-engines", default="local,ray", metavar="E[,E]",
                   help="with --sweep: local (1 and 2 jobs), ray (2 CPUs), or both (default)")
    b.set_defaults(func=main)
