"""Scenarios end to end: two processes, the MAVLink client, recorder, .rrd/.png/.json."""
import json
import math
import subprocess
import sys

import pytest
import rerun.chunk as rc

from gcs_tools.scenarios import SCENARIOS, step_metrics


def test_scenario_list_names_every_scenario():
    out = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "scenario", "list"], capture_output=True,
                         text=True, check=True).stdout
    for name in ("report-6.1", "report-6.2a", "report-6.2b", "report-6.3", "report-6.3-report-gains",
                 "step-response", "battery-endurance", "gust"):
        assert name in out and name in SCENARIOS


def test_unknown_scenario_is_a_clear_error():
    r = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "scenario", "nope"], capture_output=True, text=True)
    assert r.returncode == 2 and "unknown scenario" in r.stderr


def test_step_metrics_on_a_known_first_order_response():
    import numpy as np
    t = np.linspace(0, 10, 10001)
    y = 5.0 * (1 - np.exp(-t / 1.0))
    m = step_metrics(t, y, 0.0, 0.0, 5.0, 10.0)
    assert m["rise_time_s"] == pytest.approx(math.log(9), rel=0.01)  # 10-90 % of a lag: tau·ln 9
    assert m["overshoot"] == 0.0
    assert m["settling_time_s"] == pytest.approx(-math.log(0.02), rel=0.01)


@pytest.mark.parametrize("name", ["report-6.2b", "step-response"])
def test_scenario_runs_end_to_end(tmp_path, name):
    r = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "scenario", name, "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    m = json.loads((tmp_path / f"{name}.json").read_text())
    assert m["pass"] and not m["fail_reasons"] and m["error"] is None
    assert 0.0 <= m["motor_command_min"] <= m["motor_command_max"] <= 1.0
    assert m["telemetry_lost"] == 0 and m["telemetry_received"] > 10000
    assert (tmp_path / f"{name}.png").stat().st_size > 10000
    rows = {}
    for ch in rc.RrdReader(str(tmp_path / f"{name}.rrd")).stream():
        rows[str(ch.entity_path)] = rows.get(str(ch.entity_path), 0) + ch.num_rows
    sim_s = m["marks_s"]["end"]
    for ent in ("/rates/roll/measured", "/altitude/true", "/world/vehicle", "/motors/2/rpm", "/pid/roll/i"):
        assert rows[ent] == pytest.approx(50 * sim_s, rel=0.1), ent
    if name == "report-6.2b":
        rms = m["rate_rms_error_dps_unsaturated"]
        assert max(rms.values()) <= 5.0
        assert m["ground_contact_s"] > m["marks_s"]["rates"] + 5.0  # rolled over and came down, honestly
    else:
        assert m["roll_rate_step"]["rise_time_s"] <= 0.1 and m["altitude_step_20_25"]["overshoot"] <= 0.05
