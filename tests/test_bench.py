"""`quad-sitl bench --json` on a tiny run: every measurement is there, finite, of the right sign,
and consistent with the others (speed itself is not judged: these machines differ 2-4x)."""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

KEYS = ("plant_step_us", "firmware_tick_us", "codec_per_frame_us", "encode_frame_us", "decode_frame_us",
        "encode_actuators_us", "decode_actuators_us", "inproc_rtf_500hz", "inproc_rtf_1000hz", "lockstep_rtf",
        "lockstep_rtf_recorder", "recorder_cost_pct", "pipelined_rtf", "pipelined_rtf_recorder",
        "recorder_write_s", "gcs_cpu_ms_per_sim_s", "gcs_cpu_ms_per_sim_s_recorder", "startup_s", "shutdown_s",
        "startup_forked_s", "startup_forked_cpu_s", "startup_new_s", "startup_new_cpu_s",
        "realtime_plant_err_p50_ms", "realtime_plant_err_p99_ms",
        "realtime_plant_err_max_ms", "realtime_plant_deadline_misses", "realtime_fc_err_p99_ms",
        "realtime_fc_deadline_misses", "realtime_fc_out_err_p99_ms", "same_core_round_trip_us", "ceiling_rtf", "lockstep_ceiling_frac",
        "pipelined_ceiling_frac", "inproc_ceiling_ratio")


def test_bench_json_has_every_measurement(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT), MAVLINK20="1")
    r = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "bench", "--json", "--seconds", "1"],
                       capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    d = json.loads(r.stdout.strip().splitlines()[-1])
    missing = [k for k in KEYS if not isinstance(d.get(k), (int, float))]
    assert not missing, (missing, d)
    assert all(math.isfinite(d[k]) for k in KEYS), d
    positive = [k for k in KEYS if not k.endswith(("_cost_pct", "_misses", "_p50_ms")) and not d[k] > 0]
    assert not positive, (positive, d)
    assert all(d[k] >= 0 for k in KEYS if k.endswith(("_misses", "_p50_ms"))), d
    # the ceiling is 2 ms over the same-CPU round trip, and each fraction is its factor over it
    assert d["ceiling_rtf"] == pytest.approx(2000.0 / d["same_core_round_trip_us"])
    # the ceiling as the flights: the best of its measurements, one before each repeat and one at the end
    assert len(d["same_core_round_trip_us_all"]) == d["lockstep_repeats"] + 1
    assert d["same_core_round_trip_us"] == pytest.approx(min(d["same_core_round_trip_us_all"]), abs=0.01)
    assert len(d["inproc_rtf_500hz_all"]) == d["lockstep_repeats"]
    assert d["inproc_rtf_500hz"] == pytest.approx(max(d["inproc_rtf_500hz_all"]), abs=0.05)
    for frac, rtf in (("lockstep_ceiling_frac", "lockstep_rtf"), ("pipelined_ceiling_frac", "pipelined_rtf"),
                      ("inproc_ceiling_ratio", "inproc_rtf_500hz")):
        assert d[frac] == pytest.approx(d[rtf] / d["ceiling_rtf"])
    # the parts add up: the codec per frame is its four halves; percentiles are ordered
    halves = ("encode_frame_us", "decode_frame_us", "encode_actuators_us", "decode_actuators_us")
    assert d["codec_per_frame_us"] == pytest.approx(sum(d[k] for k in halves), rel=1e-9)
    assert 100 < d["frame_bytes"] < 300  # HIL_SENSOR + truth (+ GPS, battery, RPM when due)
    for side in ("plant", "fc"):
        assert d[f"realtime_{side}_n"] > 0
    assert d["realtime_plant_err_p50_ms"] <= d["realtime_plant_err_p99_ms"] <= d["realtime_plant_err_max_ms"]
    assert d["realtime_fc_err_p99_ms"] <= d["realtime_fc_err_max_ms"]
    assert d["realtime_fc_out_err_p99_ms"] <= d["realtime_fc_out_err_max_ms"]
    # a forked vehicle's plant and FC did not import their code: a tenth of the new ones' CPU here
    # (0.27 against 2.67 s); CPU, not wall time, and by far more than the noise of a busy machine
    assert d["startup_forked_cpu_s"] < 0.5 * d["startup_new_cpu_s"], d
    # where the strict frame's time went: every part measured, and they add up to the plant's
    # running wall time per frame with something left for the way between the two sides
    sp = d["lockstep_frame_split_us"]
    parts = ("plant_rx_to_send", "plant_send", "fc_rx_to_tick", "fc_tick", "fc_send")
    assert all(sp[k] > 0 for k in parts + ("fc_after_send", "transit")), sp
    assert sp["frame"] == pytest.approx(2000.0 / d["lockstep_plant_rtf_running"], rel=1e-3)
    assert sp["transit"] == pytest.approx(sp["frame"] - sum(sp[k] for k in parts), abs=0.05)
    # the costs are what the rates say: the median of each round's pair
    import statistics
    for cost, without, with_ in (("recorder_cost_pct", "lockstep_rtf_all", "lockstep_rtf_recorder_all"),
                                 ("pipelined_recorder_cost_pct", "pipelined_rtf_all", "pipelined_rtf_recorder_all")):
        pairs = list(zip(d[without], d[with_]))  # (the factors as the JSON rounds them: to 0.01)
        assert len(pairs) == d["lockstep_repeats"] == len(d[cost + "_all"])
        for got, (a, b) in zip(d[cost + "_all"], pairs):
            assert got == pytest.approx(100 * (1 - b / a), abs=0.006 + 100 * 0.005 * (1 / a + b / a ** 2)), d
        assert d[cost] == statistics.median(d[cost + "_all"])
    assert d["recorder_cpu_ms_per_sim_s"] == pytest.approx(d["gcs_cpu_ms_per_sim_s_recorder"]
                                                           - d["gcs_cpu_ms_per_sim_s"])
    # no speed is compared here: the suite's second worker shares the CPUs while the bench runs,
    # so one figure against another of the same run says how busy the machine was; the ratios
    # are the bench's to report (README, Performance)


def test_period_stats_percentiles():
    from simlink.runtime import PeriodStats

    p = PeriodStats()
    t = 1.0
    for k in range(1000):
        t += 0.002 + (0.0001 if k % 50 == 1 else 0.0)  # 2 % of periods 0.1 ms long
        p.mark(t, 0.002)
    t += 0.004  # one missed deadline
    p.mark(t, 0.002)
    s = p.summary()
    assert s["n"] == 1000 and s["deadline_misses"] == 1
    assert s["err_p50_ms"] <= 0.01 and 0.09 <= s["err_p99_ms"] <= 0.12
    assert abs(s["err_max_ms"] - 2.0) < 1e-6


def _in_child(code: str, **env) -> str:
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                       env=dict(os.environ, PYTHONPATH=str(ROOT), **env))
    assert r.returncode == 0, r.stderr[-2000:]
    return r.stdout.strip()


def test_placement_leaves_strict_pairs_to_the_scheduler_and_pins_pipelined_ones_apart():
    code = ("import os; from simlink.runtime import apply_placement as a; "
            "print(a(4560, False, role='plant'), a(4560, False, role='fc'), a(4560, False, pipelined=True, role='plant'), "
            "a(4560, False, pipelined=True, role='fc'), a(4560, True), sorted(os.sched_getaffinity(0)))")
    plant, fc, plant_pipe, fc_pipe, rt, final = _in_child(code, QUAD_SITL_CPU="auto").split(" ", 5)
    assert plant == fc == rt == "None"
    if len(os.sched_getaffinity(0)) < 2:  # one CPU: nothing to place
        assert plant_pipe == fc_pipe == "None"
    else:
        assert plant_pipe != fc_pipe and "None" not in (plant_pipe, fc_pipe)
        assert final == f"[{fc_pipe}]"  # the last call that pinned
    assert _in_child("from simlink.runtime import apply_placement as a; print(a(4560, False, pipelined=True))",
                     QUAD_SITL_CPU="off") == "None"
    assert _in_child("from simlink.runtime import apply_placement as a; print(a(4560, False))",
                     QUAD_SITL_CPU="0") == "0"


def test_spin_backs_off_where_it_does_not_pay_and_tries_again():
    from simlink.runtime import Spin

    sp = Spin(200e-6)
    for _ in range(10 * Spin.PROBE):  # the answer comes while polling: polling goes on
        sp.done(True)
    assert sp.s == 200e-6 and sp.backoffs == 0
    for k in range(Spin.PROBE):  # a quarter and more of the waits ran out
        sp.done(k % 3 != 0)
    assert sp.s == 0.0 and sp.backoffs == 1

    def pause() -> int:  # waits until polling is tried again
        n = 0
        while sp.s == 0.0:
            sp.done(False)
            n += 1
        return n
    assert pause() == Spin.OFF_MIN  # a first failing probe: a short pause (a transient)
    lengths = []
    for _ in range(8):  # probes failing in a row: each pause twice the one before, up to OFF
        for _ in range(Spin.PROBE):
            sp.done(False)
        lengths.append(pause())
    assert lengths == [min(Spin.OFF_MIN << k, Spin.OFF) for k in range(1, 9)] and lengths[-1] == Spin.OFF
    assert sp.backoffs == 9
    for k in range(Spin.PROBE):  # a few misses are no reason to stop
        sp.done(k % 8 != 0)
    assert sp.s == 200e-6 and sp.backoffs == 9
    for _ in range(Spin.PROBE):  # a failing probe after a passing one: half the last pause
        sp.done(False)
    assert pause() == Spin.OFF // 2


def test_spin_poll_reads_until_the_datagram_comes_or_its_time_runs_out():
    from simlink.runtime import Spin

    reads = []

    def read_after(n):
        def read():
            reads.append(1)
            return b"frame" if len(reads) > n else None
        return read

    sp = Spin(0.05)
    assert sp.poll(read_after(3)) == b"frame" and len(reads) == 4 and (sp.waits, sp.hits) == (1, 1)
    reads.clear()
    assert sp.poll(read_after(10 ** 9), limit_s=0.002) is None and len(reads) > 1  # polled, then gave up
    assert (sp.waits, sp.hits) == (2, 1)
    reads.clear()
    sp.s = 0.0  # backed off: one look, no polling
    assert sp.poll(read_after(10 ** 9)) is None and len(reads) == 1 and sp.waits == 3
    reads.clear()
    off = Spin(0.0)  # real time: one look, nothing counted
    assert off.poll(read_after(0)) == b"frame" and len(reads) == 1 and off.waits == 0


def test_the_plants_idle_waits_neither_poll_nor_count():
    """Held (or with no FC yet) the plant waits with nothing in flight: a long hold must not make
    it stop polling for the frames after it."""
    import socket

    from plant.shell.link import SimLinkIO
    from simlink.runtime import Spin

    class _Link(SimLinkIO):
        def __init__(self, sock) -> None:
            self._delayed, self.spin = [], Spin(200e-6)
            self._bind_sim(sock)

        def _datagram(self, data, addr):
            return data

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.setblocking(False)
        ln = _Link(sock)
        for _ in range(2 * Spin.PROBE):
            assert ln._recv(0.001, idle=True) is None
        assert ln.spin.s == 200e-6 and ln.spin.backoffs == 0
        for _ in range(Spin.PROBE):  # waits for an answer that does not come: they count
            assert ln._recv(0.0005) is None
        assert ln.spin.s == 0.0 and ln.spin.backoffs == 1


def test_realtime_priority_is_fifo_when_allowed_and_can_be_turned_off():
    code = ("import os; from simlink.runtime import realtime_priority as r; s = r(); "
            "print(s, '|', os.sched_getscheduler(0) == os.SCHED_FIFO)")
    what, fifo = _in_child(code).split(" | ")
    if fifo == "True":
        assert what == "SCHED_FIFO priority 10"
    else:
        assert what.startswith("normal scheduling (SCHED_FIFO refused")
    what, fifo = _in_child(code, QUAD_SITL_RT_PRIO="0").split(" | ")
    assert what == "normal scheduling" and fifo == "False"
    assert "not an integer" in _in_child(code, QUAD_SITL_RT_PRIO="high").split(" | ")[0]


def test_the_fc_side_loads_its_compiled_core_but_no_plant_and_its_own_memory_stays_small():
    """The FC process (``python -m gcs_tools.cli fc``) imports no plant or ground-side module;
    it loads numba for the firmware's compiled core (fc_firmware.compiled).  Its own memory
    (RssAnon) is ~76 MB; its RSS adds the mapped pages of the shared libraries, mostly LLVM's
    (95 MB in the dev venv, 144 MB in a venv just installed, as in CI): 171 to 220 MB."""
    code = ("import sys; import fc_firmware.shell.main; from fc_firmware.firmware import Firmware; Firmware(); "
            "st = dict(l.split(':', 1) for l in open('/proc/self/status')); "
            "print(sorted({m.split('.')[0] for m in sys.modules if m.split('.')[0] in ('plant', 'gcs_tools', 'numba')}),"
            " int(st['RssAnon'].split()[0]), int(st['VmRSS'].split()[0]))")
    _in_child(code)  # the first start may compile the core (numba's cache then holds it)
    mods, anon, rss = _in_child(code).rsplit(" ", 2)
    assert mods == "['numba']"
    assert 30_000 < int(anon) < 120_000  # kB: the process's own memory, from the warm cache
    assert int(anon) < int(rss) < 256_000  # kB


def test_same_core_round_trip_is_measured_and_the_echo_process_ends():
    from gcs_tools.ceiling import ceiling, same_core_round_trip_us

    before = set(os.sched_getaffinity(0))
    rt = same_core_round_trip_us(n=2000)
    assert 0.5 < rt < 10_000  # µs: a real round trip through the kernel, on any machine
    assert ceiling(rt) == pytest.approx(2000.0 / rt)
    assert set(os.sched_getaffinity(0)) == before  # this process's placement is given back


def test_bench_fleet_json(tmp_path):
    """`bench --fleet`: one row per count, every vehicle airborne, vehicle-seconds = N x world rate."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), MAVLINK20="1")
    r = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "bench", "--json", "--fleet", "1,2", "--seconds", "4"],
                       capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    rows = json.loads(r.stdout.strip().splitlines()[-1])["fleet"]
    assert [x["vehicles"] for x in rows] == [1, 2]
    for x in rows:
        assert x["airborne"] == x["vehicles"] and x["fc_lost"] == 0, x
        assert x["rtf"] > 0 and x["vehicle_s_per_s"] == pytest.approx(x["vehicles"] * x["rtf"]), x


def test_bench_sweep_json(tmp_path):
    """`bench --sweep`: the same run on the pool with 1 and 2 jobs; the ratios are what the
    figures say, and the rows are the same."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), MAVLINK20="1")
    r = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "bench", "--json", "--sweep", "hover-short",
                        "--sweep-seeds", "1", "--sweep-engines", "local"],
                       capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    d = json.loads(r.stdout.strip().splitlines()[-1])
    for label in ("jobs1", "jobs2"):
        x = d[label]
        assert x["runs"] == x["passed"] == 1 and x["sim_s"] > 10.0, d
        assert x["sim_s_per_wall_s"] == pytest.approx(x["sim_s"] / x["wall_s"])
        assert 0 < x["run_wall_min_s"] <= x["run_wall_mean_s"] <= x["run_wall_max_s"] < x["wall_s"]
    assert d["jobs_scaling"] == pytest.approx(d["jobs2"]["sim_s_per_wall_s"] / d["jobs1"]["sim_s_per_wall_s"])
    assert d["rows_identical"] is True and "ray2" not in d and "ray_overhead_pct" not in d
    bad = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "bench", "--sweep", "--sweep-engines", "slurm"],
                         capture_output=True, text=True, env=env, cwd=tmp_path, timeout=60)
    assert bad.returncode == 2 and "--sweep-engines 'slurm'" in bad.stderr
