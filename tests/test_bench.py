"""`quad-sitl bench --json` on a tiny run: every measurement is there (values are not judged)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

KEYS = ("plant_step_us", "firmware_tick_us", "codec_per_frame_us", "encode_frame_us", "decode_frame_us",
        "encode_actuators_us", "decode_actuators_us", "inproc_rtf_500hz", "inproc_rtf_1000hz", "lockstep_rtf",
        "lockstep_rtf_recorder", "recorder_cost_pct", "pipelined_rtf", "pipelined_rtf_recorder",
        "recorder_write_s", "realtime_plant_err_p50_ms", "realtime_plant_err_p99_ms",
        "realtime_plant_err_max_ms", "realtime_plant_deadline_misses", "realtime_fc_err_p99_ms",
        "realtime_fc_deadline_misses")


def test_bench_json_has_every_measurement(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT), MAVLINK20="1")
    r = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "bench", "--json", "--seconds", "1"],
                       capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    d = json.loads(r.stdout.strip().splitlines()[-1])
    missing = [k for k in KEYS if not isinstance(d.get(k), (int, float))]
    assert not missing, (missing, d)
    assert d["realtime_plant_n"] > 0 and d["lockstep_rtf"] > 0


def test_period_stats_percentiles():
    from plant.shell import PeriodStats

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
