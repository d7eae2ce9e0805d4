"""``quad-sitl bench --soak``: a long simulated flight under ground traffic and garbage, and the
memory (VmRSS) of the plant and the FC over it."""
from __future__ import annotations

import math
import os
import time

from gcs_tools.bench import _launch


def _roles(v) -> dict[str, int]:
    """{'plant': pid, 'fc': pid} of a launched vehicle (as its `up` process reported them)."""
    from gcs_tools.client.fleet import fleet_pids
    pids = fleet_pids(v)
    return {"plant": pids["plant"], "fc": pids["fc0"]}


def soak(minutes: float = 30.0, sample_s: float = 60.0, setpoint_hz: float = 50.0,
         fuzz_per_s: float = 50.0) -> dict:
    """A ``minutes``-long simulated flight at --speed max (a 20 Ah pack, so the battery does not
    end it) with a GCS peer streaming OFFBOARD setpoints at ``setpoint_hz`` (wall) and a fuzzer
    sending ``fuzz_per_s`` garbage datagrams a second to the GCS port: VmRSS of the plant and
    the FC over the flight, heartbeats (gaps over 1.5 s simulated count as lost), whether both
    processes lived and the vehicle flew to the end."""
    import random
    import shutil
    import socket
    import tempfile
    import threading

    from simlink.runtime import rss_kb

    tmp = tempfile.mkdtemp(prefix="quad-sitl-soak-")
    af = os.path.join(tmp, "big.toml")
    with open(af, "w") as f:
        f.write("[battery]\ncapacity_ah = 20.0\n")
    v = _launch(None, speed="max", hold=True, airframe=af, params={"BAT_CAPACITY": 20000.0})
    samples, hb_t = [], []
    stop = threading.Event()
    sent = {"setpoints": 0, "fuzz": 0}
    try:
        pids = _roles(v)
        v.add_listener(lambda m: hb_t.append(v.sim_time_s) if m.get_type() == "HEARTBEAT" else None)

        def sample():
            samples.append((round(v.sim_time_s, 1), {r: rss_kb(pid) for r, pid in pids.items()}))
        v.run_until(10.0)
        sample()
        v.arm_when_ready(sim_timeout_s=10.0, step_s=0.25)
        v.takeoff(10.0)
        v.wait_altitude(10.0, 0.5, sim_timeout_s=30.0)
        v.send_rates_dps(0, 0, 0)
        v.set_mode("OFFBOARD")
        v.clear_setpoints()  # this soak's own thread streams them, at a wall rate

        def stream():
            ts, tc = v.target_system, v.target_component
            from simlink import mavlink
            k = 0
            while not stop.wait(1.0 / setpoint_hz):
                k += 1
                yaw = 10.0 if (k // 250) % 2 else -10.0  # a slow yaw back and forth
                v._send(mavlink.MAVLink_set_attitude_target_message(0, ts, tc, 128 | 64, [1, 0, 0, 0], 0.0, 0.0,
                                                                      math.radians(yaw), 0.0))
                sent["setpoints"] += 1

        def fuzz():
            rng = random.Random(5)
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            dest = ("127.0.0.1", v.process.ports["fc_gcs"])
            while not stop.wait(1.0 / fuzz_per_s):
                sock.sendto(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 280))), dest)
                sent["fuzz"] += 1
            sock.close()
        threads = [threading.Thread(target=stream, daemon=True), threading.Thread(target=fuzz, daemon=True)]
        for th in threads:
            th.start()
        t0 = time.perf_counter()
        v.run_free()
        end = minutes * 60.0
        next_sample = v.sim_time_s + sample_s
        while v.sim_time_s < end and v.process.alive:
            v.pump(0.2)
            if v.sim_time_s >= next_sample:
                next_sample += sample_s
                sample()
        wall = time.perf_counter() - t0
        stop.set()
        v.hold()
        sample()
        mode, armed, alt, alive = v.mode_name, v.armed, v.altitude, v.process.alive
    finally:
        stop.set()
        v.shutdown()
        shutil.rmtree(tmp, ignore_errors=True)
    gaps = [b - a for a, b in zip(hb_t, hb_t[1:])]
    out = {"sim_s": samples[-1][0] if samples else 0.0, "wall_s": wall, "samples": samples,
           "heartbeats": len(hb_t), "heartbeat_max_gap_s": max(gaps) if gaps else None,
           "heartbeats_lost": sum(1 for g in gaps if g > 1.5), "setpoints_sent": sent["setpoints"],
           "fuzz_sent": sent["fuzz"], "processes_alive": alive, "final_mode": mode, "final_armed": armed,
           "final_altitude_m": alt}
    for r in ("plant", "fc"):
        vals = [smp[1].get(r, 0) for smp in samples]
        if vals:
            out[f"{r}_rss_start_kb"] = vals[0]
            out[f"{r}_rss_warm_kb"] = vals[min(1, len(vals) - 1)]
            out[f"{r}_rss_end_kb"] = vals[-1]
            out[f"{r}_rss_max_kb"] = max(vals)
    return out


def print_soak(d: dict) -> None:
    print(f"quad-sitl bench --soak: {d['sim_s'] / 60:.0f} min simulated in {d['wall_s']:.0f} s wall")
    for r in ("plant", "fc"):
        print(f"  {r:<6} VmRSS start {d.get(r + '_rss_start_kb', 0):7d} kB   after 1 min "
              f"{d.get(r + '_rss_warm_kb', 0):7d} kB   end {d.get(r + '_rss_end_kb', 0):7d} kB   "
              f"max {d.get(r + '_rss_max_kb', 0):7d} kB")
    print(f"  heartbeats {d['heartbeats']} (largest gap {d['heartbeat_max_gap_s']:.2f} s simulated, "
          f"{d['heartbeats_lost']} lost); setpoints sent {d['setpoints_sent']}, garbage datagrams {d['fuzz_sent']}")
    print(f"  at the end: processes {'alive' if d['processes_alive'] else 'DEAD'}, {d['final_mode']}, "
          f"{'armed' if d['final_armed'] else 'disarmed'}, {d['final_altitude_m']:.2f} m")
