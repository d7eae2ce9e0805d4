"""Scenarios end to end: the command line, the MAVLink client, recorder, .rrd/.png/.json.

Every scenario is flown once (seed 1, as the README's table) and each figure the README's
"Scenarios" table states is checked against the run within the margin the table's intro states:
±10 % of the figure; times read off the 50 Hz telemetry no tighter than one sample (0.02 s);
the battery's event times and charge ±1 % (10 % of 250 s would not tell LOW from CRITICAL);
a figure written as a bound ("< 1 mm") is checked as that bound.  The runs are deterministic by
seed (lockstep), so the figures reproduce.  They are flown in process (``--transport inproc``,
the same firmware, plant and client code, no sockets: about half the wall time); one of them,
``step-response``, is flown on the two-process vehicle too, and every metric of its JSON but the
count of messages heard while the clock is held must be the same.
"""
import json
import math
import os
import re
import subprocess
import sys

import numpy as np
import pyarrow as pa
import pytest
import rerun.chunk as rc

from gcs_tools.scenarios import SCENARIOS, step_metrics

NAMES = ("report-6.1", "report-6.2a", "report-6.2b", "report-6.3", "report-6.3-report-gains",
         "step-response", "battery-endurance", "gust")
REL = 0.10  # the README's margin on its figures
SAMPLE_S = 0.02  # telemetry (and so the recording) at 50 Hz
BATTERY_REL = 0.01
# the scenarios that end in an impact the firmware detects (README: "the impact at ... m/s is
# detected"), and that speed (the FC's vertical speed estimate before the shock, m/s)
CRASH_IMPACT_MPS = {"report-6.2a": 13.3, "report-6.2b": 14.1, "report-6.3": 12.3, "report-6.3-report-gains": 18.1}


def test_scenario_list_names_every_scenario():
    out = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "scenario", "list"], capture_output=True,
                         text=True, check=True).stdout
    for name in NAMES:
        assert name in out and name in SCENARIOS


def test_unknown_scenario_is_a_clear_error():
    r = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "scenario", "nope"], capture_output=True, text=True)
    assert r.returncode == 2 and "unknown scenario" in r.stderr


def test_step_metrics_on_a_known_first_order_response():
    t = np.linspace(0, 10, 10001)
    y = 5.0 * (1 - np.exp(-t / 1.0))
    m = step_metrics(t, y, 0.0, 0.0, 5.0, 10.0)
    assert m["rise_time_s"] == pytest.approx(math.log(9), rel=0.01)  # 10-90 % of a lag: tau·ln 9
    assert m["overshoot"] == 0.0
    assert m["settling_time_s"] == pytest.approx(-math.log(0.02), rel=0.01)


# ------------------------------------------------------------------------------------ helpers
def near(measured, figure, rel=REL, floor=0.0):
    """measured within ±max(rel·|figure|, floor) of the README's figure."""
    assert measured is not None, f"no value (README: {figure})"
    tol = max(rel * abs(figure), floor)
    assert abs(measured - figure) <= tol + 1e-9, f"{measured:.6g} vs README {figure:g} ± {tol:.3g}"


def near_t(measured, figure):
    """A time read off the telemetry: ±10 %, no tighter than one 50 Hz sample."""
    near(measured, figure, floor=SAMPLE_S)


def _load_rrd(path):
    """Rows per entity, and the scalar series (t, v) of the entities the checks read."""
    want = {f"/attitude/{a}/true" for a in ("roll", "pitch")} | {"/mixer/saturated", "/altitude/true"}
    rows, parts = {}, {e: ([], []) for e in want}
    for ch in rc.RrdReader(str(path)).stream():
        e = str(ch.entity_path)
        rows[e] = rows.get(e, 0) + ch.num_rows
        if e in want:
            rb = ch.to_record_batch()
            names = rb.schema.names
            ti = next(i for i, n in enumerate(names) if "sim" in n)
            vi = next(i for i, n in enumerate(names) if "Scalars" in n)
            parts[e][0].append(rb.column(ti).cast(pa.int64()).to_numpy() * 1e-9)
            parts[e][1].append(np.array([v[0] for v in rb.column(vi).to_pylist()], dtype=float))
    series = {e: (np.concatenate(t), np.concatenate(v)) for e, (t, v) in parts.items() if t}
    return rows, series


def _tilt_deg(series):
    t, r = series["/attitude/roll/true"]
    t2, p = series["/attitude/pitch/true"]
    assert len(t) == len(t2)
    return t, np.degrees(np.arccos(np.clip(np.cos(np.radians(r)) * np.cos(np.radians(p)), -1.0, 1.0)))


def _event_s(m, text):
    """Time (s) of the first event containing ``text``, and the event line."""
    for line in m["events"]:
        if text in line:
            return float(line.split(" s ", 1)[0]), line
    raise AssertionError(f"no event {text!r} in {m['events']}")


def _rms(m):
    return m["rate_rms_error_dps_unsaturated"]


# ------------------------------------------------------------------------- README figures
def _check_61(m, series):
    a = m["altitude_step"]
    near_t(a["rise_time_s"], 5.3)  # climb 10–90 % in 5.3 s
    near(a["overshoot"], 0.0008)  # overshoot 0.08 %
    near_t(a["settling_time_s"], 7.2)  # settled (±2 %) 7.2 s after the climb starts
    assert abs(a["steady_state_error"]) < 0.001  # error < 1 mm
    for axis in ("roll", "pitch", "yaw"):
        near(_rms(m)[axis], 0.3)  # body rates 0.3 deg/s RMS (sensor noise)
    t0 = m["marks_s"]["climb"]
    for axis, figure in (("roll", 0.25), ("pitch", 0.08)):  # roll within 0.25°, pitch within 0.08°
        t, v = series[f"/attitude/{axis}/true"]
        near(float(np.abs(v[t >= t0]).max()), figure)


def _check_crash(m, series):
    """The impact detected: "Crash detected: impact at V m/s" (V ±10 %) at the ground contact
    (within one sample), disarmed with it, and on the ground from then on."""
    t_crash, line = _event_s(m, "Crash detected: impact at ")
    near(float(line.split("impact at ")[1].split(" m/s")[0]), CRASH_IMPACT_MPS[m["scenario"]])
    if "ground_contact_s" in m:
        assert abs(t_crash - m["ground_contact_s"]) <= SAMPLE_S + 1e-9
    t_dis, _ = _event_s(m, "Disarmed: crash detected")
    assert 0.0 <= t_dis - t_crash <= SAMPLE_S + 1e-9
    t, alt = series["/altitude/true"]
    assert float(alt[t >= t_crash + 0.1].max()) < 0.1  # it used to fly back up to 10 m


def _check_rate_case(rms, tilt90_s=None, contact_s=None, saturated=None):
    def check(m, series):
        t_rates = m["marks_s"]["rates"]
        for axis, figure in zip(("roll", "pitch", "yaw"), rms):
            near(_rms(m)[axis], figure)  # rates tracked to ... deg/s RMS until ground contact
        near_t(m["ground_contact_s"] - t_rates, contact_s)
        if tilt90_s is not None:
            t, tilt = _tilt_deg(series)
            after = (t >= t_rates) & (tilt > 90.0)
            assert after.any(), "never passed 90° of tilt"
            near_t(float(t[np.argmax(after)]) - t_rates, tilt90_s)
        if saturated is not None:
            near(m["saturation_time_fraction"], saturated)
    return check


def _check_63(m, series):
    _check_rate_case((1.2, 0.6, 0.3), tilt90_s=1.2, contact_s=2.5)(m, series)
    # from 2 s after the crash the altitude estimate is within 0.09 m of the ground (it used to
    # wander to −23 m): a bound, checked as 0.09 m + 10 %
    assert m["altitude_estimate_error_after_crash_m"] <= 0.09 * (1 + REL)


def _crash_s(m):
    return _event_s(m, "Crash detected")[0]


def _check_63_report_gains(m, series):
    # rate loop at its limits from arming to the crash (40 % of the 45-s run, all of the 18.2 s armed)
    near(m["saturation_time_fraction"], 0.40)
    t, sat = series["/mixer/saturated"]
    t_armed = m["marks_s"]["armed"]
    near_t(_crash_s(m) - t_armed, 18.2)
    assert (sat[(t >= t_armed + 0.5) & (t < _crash_s(m))] > 0.5).all()
    # the single altitude PID overshoots the 10 m setpoint to 22.8 m: 12.8 m over it, ±10 % of that
    near(m["max_altitude_m"] - 10.0, 22.8 - 10.0)
    near(m["altitude_step"]["overshoot"], 1.28)


def _check_step(m, series):
    for axis, rise, over in (("roll", 0.06, 0.097), ("pitch", 0.08, 0.108), ("yaw", 0.14, 0.07)):
        s = m[f"{axis}_rate_step"]
        near_t(s["rise_time_s"], rise)
        near(s["overshoot"], over)
    a = m["altitude_step_20_25"]
    near_t(a["rise_time_s"], 1.8)
    near(a["overshoot"], 0.003)


def _check_battery(m, series):
    for text, t_s, pct in (("Low battery", 231.9, 14), ("Critical battery", 252.6, 6),
                           ("Emergency battery", 257.8, 4)):
        t, line = _event_s(m, text)
        near(t, t_s, rel=BATTERY_REL)
        assert re.search(rf"\b{pct}%", line), line
    t_land, _ = _event_s(m, "Mode AUTO.LAND (battery critical)")  # CRITICAL → AUTO.LAND
    near(t_land, 252.6, rel=BATTERY_REL)
    t_em, _ = _event_s(m, "Emergency battery")
    t_landed, _ = _event_s(m, "Landing detected")
    assert t_land < t_em < t_landed  # EMERGENCY while landing
    t_dis, _ = _event_s(m, "Disarmed")
    near(t_landed, 260.4, rel=BATTERY_REL)
    near(t_dis, 262.3, rel=BATTERY_REL)
    near(m["charge_used_mah"], 966.0, rel=BATTERY_REL)


def _check_gust(m, series):
    near(m["gust_max_altitude_error_m"], 0.03)  # altitude within 0.03 m of 20 m
    t, roll = series["/attitude/roll/true"]
    t0 = m["marks_s"]["gust"]
    near(float(roll[(t >= t0) & (t <= t0 + 10.0)].min()), -6.7)  # roll to −6.7°


README_FIGURES = {
    "report-6.1": _check_61,
    "report-6.2a": _check_rate_case((0.3, 0.3, 0.3), tilt90_s=6.4, contact_s=8.0),
    "report-6.2b": _check_rate_case((0.3, 0.3, 0.3), contact_s=10.5, saturated=0.0),
    "report-6.3": _check_63,
    "report-6.3-report-gains": _check_63_report_gains,
    "step-response": _check_step,
    "battery-endurance": _check_battery,
    "gust": _check_gust,
}


def _fly(out, name: str, transport: str, env: dict | None = None) -> dict:
    """``quad-sitl scenario NAME --seed 1 --transport T``: its JSON."""
    r = subprocess.run([sys.executable, "-m", "gcs_tools.cli", "scenario", name, "--out", str(out),
                        "--seed", "1", "--transport", transport], capture_output=True, text=True, timeout=600,
                       env=env)
    path = out / f"{name}.json"
    m = json.loads(path.read_text()) if path.exists() else {}
    assert r.returncode == 0, (m.get("fail_reasons"), m.get("metrics_error"), r.stdout[-2000:] + r.stderr)
    return m


@pytest.mark.parametrize("lockstep", ["strict", "pipelined"])
def test_a_readme_scenario_flies_the_same_on_the_two_process_vehicle(tmp_path, lockstep):
    """step-response on two processes in lockstep, strict or pipelined ($QUAD_SITL_LOCKSTEP: the
    plant integrating each frame with the answer to the frame before): its figures, and the same
    JSON as in process in the same mode; pipelined is not the strict flight."""
    env = dict(os.environ, QUAD_SITL_LOCKSTEP=lockstep)
    (tmp_path / "mav").mkdir()
    (tmp_path / "in").mkdir()
    a = _fly(tmp_path / "mav", "step-response", "mavlink", env)
    b = _fly(tmp_path / "in", "step-response", "inproc", env)
    assert a["transport"] == "mavlink" and a["pass"] and a["error"] is None
    _, series = _load_rrd(tmp_path / "mav" / "step-response.rrd")
    README_FIGURES["step-response"](a, series)
    # the heartbeats heard while the clock is held are timed on the wall clock: the count differs
    same = ("wall_s", "transport", "telemetry_received")
    diff = {k: (a[k], b[k]) for k in a if a[k] != b[k] and k not in same}
    assert set(a) == set(b) and not diff
    if lockstep == "pipelined":
        (tmp_path / "strict").mkdir()
        c = _fly(tmp_path / "strict", "step-response", "inproc", dict(env, QUAD_SITL_LOCKSTEP="strict"))
        assert [k for k in b if b[k] != c[k] and k not in same], "the pipelined flight is the strict one"


@pytest.mark.parametrize("name", NAMES)
def test_scenario_runs_end_to_end_and_gives_the_readme_figures(tmp_path, name):
    m = _fly(tmp_path, name, "inproc")
    assert m["pass"] and not m["fail_reasons"] and m["error"] is None
    assert m["crashed"] == (name in CRASH_IMPACT_MPS), m.get("crash_event")
    assert 0.0 <= m["motor_command_min"] <= m["motor_command_max"] <= 1.0
    assert (tmp_path / f"{name}.png").stat().st_size > 10000
    rows, series = _load_rrd(tmp_path / f"{name}.rrd")
    sim_s = m["marks_s"]["end"]
    # the flight array and the truth at 50 Hz each, and the default streams
    assert m["telemetry_lost"] == 0 and m["telemetry_received"] > 100 * sim_s
    for ent in ("/rates/roll/measured", "/altitude/true", "/world/vehicle", "/motors/2/rpm", "/pid/roll/i",
                "/attitude/roll/true"):
        assert rows[ent] == pytest.approx(50 * sim_s, rel=0.1), ent
    for ent, (_, v) in series.items():  # no NaN: the recorder drops non-finite samples (so the row
        assert np.isfinite(v).all(), ent  # counts above would fall short) and what it kept is finite
    README_FIGURES[name](m, series)
    if m["crashed"]:
        _check_crash(m, series)
