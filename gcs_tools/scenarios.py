"""Scenarios: the report's experiments and more, flown through the MAVLink client on a
two-process vehicle in lockstep (``--transport mavlink``, the default here) or on the same
firmware and plant stepped in this process (``--transport inproc``, ``gcs_tools.inproc_link``);
the client holds the clock, so each run is deterministic.

``quad-sitl scenario list`` · ``quad-sitl scenario NAME [--out DIR] [--speed N|max] [--seed N]
[--transport mavlink|inproc] [--rerun-web [PORT]]`` writes DIR/NAME.rrd (Rerun), DIR/NAME.png
(figures like the report's) and DIR/NAME.json (metrics and pass/fail reasons); ``--rerun-web``
also serves the flight live to a browser while it flies (:mod:`gcs_tools.live_view`).
"""
from __future__ import annotations

import json
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np

from gcs_tools.recorder import MavlinkRecorder
from gcs_tools.recording import FlightLog
from gcs_tools.scenario_kit import Context, Scenario

# the report's section 6.3 gains, entered as they were (Simulink parallel form P, I, D, N)
REPORT_63_GAINS = {
    "ALT_MODE": 1, "ALT1_P": 1.0, "ALT1_I": 1.0, "ALT1_D": 2.5, "ALT1_N": 5.0,
    "RATE_RLL_P": 10.0, "RATE_RLL_I": 5.0, "RATE_RLL_D": 0.1, "RATE_RLL_N": 20.0,
    "RATE_PIT_P": 10.0, "RATE_PIT_I": 5.0, "RATE_PIT_D": 0.1, "RATE_PIT_N": 20.0,
    "RATE_YAW_P": 5.0, "RATE_YAW_I": 0.5, "RATE_YAW_D": 0.1, "RATE_YAW_N": 20.0,
}


# ---------------------------------------------------------------------- scripts
def _offboard_climb(v, ctx, alt: float) -> None:
    """The report's set-up: zero rates and an altitude input, flown from the ground."""
    v.arm_when_ready(sim_timeout_s=20.0)
    ctx.mark(v, "armed")
    v.send_position_target(z=-alt)
    v.send_rates_dps(0, 0, 0)
    v.set_mode("OFFBOARD")
    ctx.mark(v, "climb")


def _rate_case(roll, pitch, yaw, alt, settle=15.0, hold=20.0):
    def fly(v, ctx):
        v.run_until(10.0)  # power on: estimator and gyro-bias alignment on the ground
        _offboard_climb(v, ctx, alt)
        v.run_for(settle)
        ctx.mark(v, "rates")
        ctx.info["rates_dps"] = [roll, pitch, yaw]
        v.send_rates_dps(roll, pitch, yaw)
        v.run_for(hold)
        ctx.mark(v, "end")
    return fly


def _fly_61(v, ctx):
    v.run_until(10.0)
    _offboard_climb(v, ctx, 20.0)
    v.run_for(40.0)
    ctx.mark(v, "end")
    ctx.info["rates_dps"] = [0, 0, 0]
    ctx.marks["rates"] = ctx.marks["climb"]


def _fly_step(v, ctx):
    v.run_until(10.0)
    _offboard_climb(v, ctx, 20.0)
    v.run_for(15.0)
    for axis, rates in (("roll", (90, 0, 0)), ("pitch", (0, 90, 0)), ("yaw", (0, 0, 90))):
        ctx.mark(v, f"step_{axis}")
        v.send_rates_dps(*rates)
        v.run_for(0.5)
        v.send_rates_dps(*(-r for r in rates))
        v.run_for(0.5)
        v.send_rates_dps(0, 0, 0)
        v.run_for(3.0)
    v.send_attitude_deg(0, 0, 0)
    v.run_for(3.0)
    ctx.mark(v, "step_alt")
    v.send_position_target(z=-25.0)
    v.run_for(15.0)
    ctx.mark(v, "end")


def _fly_battery(v, ctx):
    v.run_until(10.0)
    v.arm_when_ready(sim_timeout_s=20.0)
    v.takeoff(5.0)
    v.wait_altitude(5.0, 0.3, sim_timeout_s=30.0)
    ctx.mark(v, "hover")
    v.wait_until(lambda v: not v.armed, sim_timeout_s=1200.0, wall_timeout_s=600.0, step_s=2.0,
                 what="battery failsafe landing")
    ctx.mark(v, "end")


def _fly_gust(v, ctx):
    v.run_until(10.0)
    v.arm_when_ready(sim_timeout_s=20.0)
    v.takeoff(20.0)
    v.wait_altitude(20.0, 0.3, sim_timeout_s=30.0)
    v.run_until(40.0)
    ctx.mark(v, "gust")
    v.run_until(60.0)
    ctx.mark(v, "end")


def _fly_hover(v, ctx):
    v.run_until(10.0)
    v.arm_when_ready(sim_timeout_s=20.0)
    v.takeoff(3.0)
    v.wait_altitude(3.0, 0.3, sim_timeout_s=20.0)
    ctx.mark(v, "hover")
    v.run_for(3.0)
    ctx.mark(v, "end")


def _get(m: dict, *keys, default=None):
    for k in keys:
        if not isinstance(m, dict) or m.get(k) is None:
            return default
        m = m[k]
    return m


def _common_checks(m: dict) -> list:
    return [(0.0 <= m.get("motor_command_min", 0.0) and m.get("motor_command_max", 0.0) <= 1.0,
             "motor commands within 0..1"),
            (m.get("telemetry_lost", 0) == 0, "no telemetry lost")]


def _expect_hold(m):
    return _common_checks(m) + [
        (_get(m, "altitude_step", "overshoot", default=1.0) <= 0.05, "altitude overshoot <= 5 %"),
        (abs(m.get("final_altitude_m", 0.0) - 20.0) <= 0.4, "holds 20 m within 2 %"),
        (max(_get(m, "rate_rms_error_dps_unsaturated", default={}).values() or [99]) <= 2.0,
         "body rates <= 2 deg/s RMS")]


def _expect_rates(m):
    rms = [v for v in _get(m, "rate_rms_error_dps_unsaturated", default={}).values() if v is not None]
    return _common_checks(m) + [(bool(rms) and max(rms) <= 5.0,
                                 "rates tracked within 5 deg/s RMS while airborne and unsaturated")]


def _expect_finite(m):
    return _common_checks(m)


def _expect_step(m):
    out = _common_checks(m)
    for axis in ("roll", "pitch"):
        out.append((_get(m, f"{axis}_rate_step", "rise_time_s", default=9.0) <= 0.1, f"{axis} rate rise <= 0.1 s"))
        out.append((_get(m, f"{axis}_rate_step", "overshoot", default=9.0) <= 0.15, f"{axis} rate overshoot <= 15 %"))
    out.append((_get(m, "altitude_step_20_25", "overshoot", default=9.0) <= 0.05, "altitude step overshoot <= 5 %"))
    return out


def _expect_battery(m):
    ev = " | ".join(m.get("events", []))
    return _common_checks(m) + [("Low battery" in ev, "LOW warned"), ("Critical battery" in ev, "CRITICAL landed it"),
                                ("Disarmed" in ev, "disarmed after landing"),
                                (m.get("final_altitude_m", 9.0) < 0.2, "on the ground at the end")]


def _expect_hover(m):
    return _common_checks(m) + [(abs(m.get("final_altitude_m", 0.0) - 3.0) <= 0.5, "hovers at 3 m within 0.5 m"),
                                (not m.get("crashed", True), "no crash")]


def _expect_gust(m):
    return _common_checks(m) + [(abs(m.get("final_altitude_m", 0.0) - 20.0) <= 0.5, "back at 20 m after the gust"),
                                (m.get("gust_max_altitude_error_m", 9.0) <= 1.0, "altitude within 1 m in the gust")]


SCENARIOS: dict[str, Scenario] = {s.name: s for s in [
    Scenario("report-6.1", "zero body rates, altitude input 20 m (report 6.1)", _fly_61, expect=_expect_hold),
    Scenario("report-6.2a", "roll 10, pitch 10, yaw 0 deg/s at 20 m (report 6.2 case 1)", _rate_case(10, 10, 0, 20.0),
             expect=_expect_rates),
    Scenario("report-6.2b", "roll 2, pitch 10 deg/s at 20 m: the Simulink crash (report 6.2 case 2)",
             _rate_case(2, 10, 0, 20.0), expect=_expect_rates),
    Scenario("report-6.3", "roll 70, pitch 30 deg/s at 10 m, default gains (report 6.3)", _rate_case(70, 30, 0, 10.0),
             expect=_expect_rates),
    Scenario("report-6.3-report-gains", "report 6.3 with the report's own gains entered as they were",
             _rate_case(70, 30, 0, 10.0), params=REPORT_63_GAINS, expect=_expect_finite),
    Scenario("step-response", "90 deg/s rate steps on each axis, then a 20 → 25 m altitude step", _fly_step,
             expect=_expect_step),
    Scenario("battery-endurance", "hover at 5 m on a 1.0 Ah pack until the battery failsafe lands it (COM_LOW_BAT_ACT 2)",
             _fly_battery, params={"BAT_CAPACITY": 1000.0, "COM_LOW_BAT_ACT": 2},
             airframe_toml="[battery]\ncapacity_ah = 1.0\n", expect=_expect_battery),
    Scenario("gust", "hold 20 m in AUTO.LOITER through an 8 m/s 1 − cos gust from the west at 40 s",
             _fly_gust, extra_args=("--gust", "40,3,0,8,0"), expect=_expect_gust),
    Scenario("hover-short", "take off to 3 m and hover 3 s (the shortest flight: sweeps and tests)", _fly_hover,
             expect=_expect_hover),
]}


# ---------------------------------------------------------------------- metrics
def _series(log: FlightLog, path: str) -> tuple[np.ndarray, np.ndarray]:
    if path not in log.scalars:
        return np.zeros(0), np.zeros(0)
    ts, vs = log.scalars[path]
    return np.asarray(ts), np.asarray(vs)


def step_metrics(t: np.ndarray, y: np.ndarray, t0: float, y0: float, y1: float, t_end: float,
                 band: float = 0.02) -> dict:
    """Rise time (10–90 %), overshoot (fraction of the step), settling time (within ±band of the
    step) and steady-state error of y stepping from y0 to y1 at t0, over [t0, t_end]."""
    sel = (t >= t0) & (t <= t_end)
    t, y = t[sel], y[sel]
    out = {"rise_time_s": None, "overshoot": None, "settling_time_s": None, "steady_state_error": None}
    if len(t) < 3 or y1 == y0:
        return out
    frac = (y - y0) / (y1 - y0)
    i10 = np.argmax(frac >= 0.1) if (frac >= 0.1).any() else None
    i90 = np.argmax(frac >= 0.9) if (frac >= 0.9).any() else None
    if i10 is not None and i90 is not None:
        out["rise_time_s"] = float(t[i90] - t[i10])
    out["overshoot"] = float(max(0.0, frac.max() - 1.0))
    outside = np.abs(frac - 1.0) > band
    if outside.any():
        last = np.nonzero(outside)[0][-1]
        out["settling_time_s"] = float(t[last] - t0) if last + 1 < len(t) else None
    else:
        out["settling_time_s"] = 0.0
    tail = t >= t_end - min(5.0, (t_end - t0) / 4)
    out["steady_state_error"] = float(np.mean(y[tail]) - y1)
    return out


def metrics(log: FlightLog, ctx: Context, rec: MavlinkRecorder) -> dict:
    m: dict = {"marks_s": ctx.marks, **ctx.info}
    t_alt, alt = _series(log, "/altitude/true")
    if len(alt):
        m["max_altitude_m"] = float(alt.max())
        m["final_altitude_m"] = float(alt[-1])
    if "climb" in ctx.marks and len(alt):
        t0 = ctx.marks["climb"]
        later = [t for t in ctx.marks.values() if t > t0 + 1.0]
        end = min(later) if later else float(t_alt[-1])
        t_sp, sp = _series(log, "/altitude/setpoint")
        sel = (t_sp >= t0) & (t_sp <= end)
        if sel.any():
            m["altitude_step"] = step_metrics(t_alt, alt, t0, 0.0, float(sp[sel][-1]), end)
    rates = ctx.info.get("rates_dps")
    t_sat, sat = _series(log, "/mixer/saturated")
    if rates is not None and "rates" in ctx.marks:
        t0, t1 = ctx.marks["rates"] + 0.5, ctx.marks["end"]
        if len(alt):  # tracking counts until the vehicle first reaches the ground
            down = (t_alt >= t0) & (alt < 0.3)
            if down.any():
                t1 = min(t1, float(t_alt[np.argmax(down)]))
                m["ground_contact_s"] = t1
        rms = {}
        for k, axis in enumerate(("roll", "pitch", "yaw")):
            t, y = _series(log, f"/rates/{axis}/measured")
            sel = (t >= t0) & (t <= t1)
            if len(t_sat) and sel.any():
                s_at = np.interp(t[sel], t_sat, sat) > 0.5
                err = (y[sel] - rates[k])[~s_at]
            else:
                err = y[sel] - rates[k]
            rms[axis] = float(np.sqrt(np.mean(err ** 2))) if len(err) else None
        m["rate_rms_error_dps_unsaturated"] = rms
    for axis in ("roll", "pitch", "yaw"):
        key = f"step_{axis}"
        if key in ctx.marks:
            t, y = _series(log, f"/rates/{axis}/measured")
            m[f"{axis}_rate_step"] = step_metrics(t, y, ctx.marks[key], 0.0, 90.0, ctx.marks[key] + 0.5, band=0.05)
    if "gust" in ctx.marks and len(alt):
        sel = (t_alt >= ctx.marks["gust"]) & (t_alt <= ctx.marks["gust"] + 10.0)
        if sel.any():
            m["gust_max_altitude_error_m"] = float(np.abs(alt[sel] - 20.0).max())
    if "step_alt" in ctx.marks:
        m["altitude_step_20_25"] = step_metrics(t_alt, alt, ctx.marks["step_alt"], 20.0, 25.0, ctx.marks["end"])
    if len(sat):
        m["saturation_time_fraction"] = float(np.mean(sat > 0.5))
    cmds = [v for i in range(1, 5) for v in log.scalars.get(f"/motors/{i}/command", ([], []))[1]]
    if cmds:
        m["motor_command_min"] = float(min(cmds))
        m["motor_command_max"] = float(max(cmds))
    t_i, cur = _series(log, "/battery/current")
    if len(cur) > 1:
        m["charge_used_mah"] = float(np.trapezoid(cur, t_i) / 3.6)
    t_v, volt = _series(log, "/battery/voltage")
    if len(volt) > 1 and len(cur) > 1:
        m["energy_used_wh"] = float(np.trapezoid(np.interp(t_i, t_v, volt) * cur, t_i) / 3600.0)
    # the firmware's crash detection (fc_firmware.crash_detector: STATUSTEXT "Crash detected: ..."),
    # the only crash a ground station can see: the plant's own crash flag stays in the plant
    crash = [f"{t:.2f} s {text}" for t, text, _ in log.events if text.startswith("Crash detected")]
    m["crashed"] = bool(crash)
    m["crash_event"] = crash[0] if crash else None
    t_est, est = _series(log, "/altitude/estimate")
    if crash and len(alt) and len(est):  # the estimate on the ground, from 2 s after the crash
        sel = t_alt >= float(crash[0].split(" s ", 1)[0]) + 2.0
        if sel.any():
            err = np.interp(t_alt[sel], t_est, est) - alt[sel]
            m["altitude_estimate_error_after_crash_m"] = float(np.abs(err).max())
    m["telemetry_received"] = rec.received
    m["telemetry_lost"] = rec.lost
    m["events"] = [f"{t:.2f} s {text}" for t, text, _ in log.events]
    return m


# ---------------------------------------------------------------------- running
from gcs_tools.nav_scenarios import NAV_SCENARIOS  # noqa: E402  (they use this module's metrics)

SCENARIOS.update({s.name: s for s in NAV_SCENARIOS})


TRANSPORTS = ("mavlink", "inproc")


def run_scenario(name: str, out_dir: str | Path, speed: str = "max", seed: int = 1,
                 progress: Callable[[str], None] | None = None, transport: str = "mavlink",
                 web=None) -> dict:
    """Fly scenario ``name``; write NAME.rrd, NAME.png, NAME.json into out_dir; return the metrics."""
    return run(SCENARIOS[name], out_dir, speed, seed, progress, transport=transport, web=web)


def run(sc: Scenario, out_dir: str | Path, speed: str = "max", seed: int = 1,
        progress: Callable[[str], None] | None = None, record: bool = True, transport: str = "mavlink",
        web=None) -> dict:
    """Fly a :class:`Scenario` on a fresh vehicle with the recorder attached (``record=False``:
    no NAME.rrd): the two-process one (``transport="mavlink"``), or the same code in this
    process (``"inproc"``: always at the maximum speed; only the world's ``extra_args``);
    ``web``: a :class:`gcs_tools.live_view.WebViewer` that is sent the flight as it flies."""
    from gcs_tools.plots import flight_figure

    if transport not in TRANSPORTS:
        raise ValueError(f"transport {transport!r}: expected one of {', '.join(TRANSPORTS)}")
    if transport == "inproc" and str(speed).strip().lower() != "max":
        raise ValueError(f"--speed {speed}: the in-process transport has no pace; it runs at max")

    name = sc.name
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f"quad-sitl-{name}-"))
    kw = {}
    if sc.airframe_toml:
        af = tmp / "airframe.toml"
        af.write_text(sc.airframe_toml)
        kw["airframe"] = str(af)
    say = progress or (lambda s: None)
    log = FlightLog()
    rec = MavlinkRecorder(log)
    ctx = Context(progress=progress, recorder=rec)
    t_wall = time.perf_counter()
    say(f"{name}: starting the vehicle (seed {seed}, {transport}, speed {speed})")
    if transport == "inproc":
        from gcs_tools.inproc_link import launch_inproc
        v = launch_inproc(seed=seed, hold=True, params=sc.params or None, extra_args=list(sc.extra_args), **kw)
    else:
        from gcs_tools.client import launch
        v = launch(seed=seed, speed=speed, hold=True, params=sc.params or None, state_dir=str(tmp),
                   extra_args=list(sc.extra_args), **kw)
    error = None
    live = None
    try:
        v.add_listener(rec)
        if web is not None:
            from gcs_tools.live_view import LiveTap
            from gcs_tools.record_cmd import open_stream
            live = LiveTap(log, open_stream(None, False, None, application_id=f"quad-sitl-{name}", web=web))
            v.add_listener(live)
        rec.request_streams(v)
        say(f"{name}: {sc.description}")
        sc.fly(v, ctx)
    except Exception as e:  # the flight's own failure is a result, not a crash of the tool
        error = f"{type(e).__name__}: {e}"
    finally:
        v.shutdown()
        if live is not None:
            _close_live(live, say)
    wall = time.perf_counter() - t_wall
    m = metrics(log, ctx, rec)
    if sc.extra_metrics is not None:
        try:
            m.update(sc.extra_metrics(log, ctx))
        except Exception as e:  # a flight too short to measure: say so in the JSON
            m["metrics_error"] = f"{type(e).__name__}: {e}"
    m.update({"scenario": name, "description": sc.description, "seed": seed, "params": sc.params,
              "transport": transport, "wall_s": wall, "error": error})
    if sc.expect is not None:
        ctx.checks.extend(sc.expect(m))
    reasons = [text for ok, text in ctx.checks if not ok]
    if error:
        reasons.append(error)
    m["checks"] = [{"ok": ok, "check": text} for ok, text in ctx.checks]
    m["pass"] = not reasons
    m["fail_reasons"] = reasons
    if record:
        log.write(str(out / f"{name}.rrd"))
    flight_figure(log, str(out / f"{name}.png"), f"{name}: {sc.description}")
    if "plan_ned" in ctx.info:  # a navigation scenario: the top-down track beside the panels
        from gcs_tools.plots import track_figure
        track_figure(log, ctx.info["plan_ned"], ctx.info.get("fence_ned", []), str(out / f"{name}-track.png"),
                     f"{name}: track (true) and plan")
    (out / f"{name}.json").write_text(json.dumps(m, indent=2, default=float))
    if m["pass"]:  # a failed run keeps them: the vehicle's up.log (two processes), the airframe file
        shutil.rmtree(tmp, ignore_errors=True)
    say(f"{name}: wrote {out / name}.{'rrd/.' if record else ''}png/.json ({wall:.1f} s wall)"
        + ("" if m["pass"] else f"; the run's files are in {tmp}"))
    return m


def _close_live(live, say) -> None:
    """The last rows to the live view; a viewer that went away costs the flight nothing."""
    try:
        live.close()
    except Exception as e:
        say(f"live view: {type(e).__name__}: {e}")
    live.rec.disconnect()


def start_web(args, prefix: str):
    """The live web viewer of ``--rerun-web`` (None without it, or when it cannot start: then
    the error is printed and the flight still recorded)."""
    from gcs_tools.record_cmd import start_web as _start
    return _start(args.rerun_web, args.web_bind, args.rerun_memory_limit, True, prefix)


def add_web_options(p) -> None:
    from gcs_tools.record_cmd import add_web_options as _add
    _add(p)
    p.add_argument("--web-bind", default="127.0.0.1", metavar="ADDR",
                   help="address the --rerun-web viewer binds (default 127.0.0.1; elsewhere anyone who reaches it "
                        "can watch)")


def main(args) -> int:
    if args.name == "list":
        for s in SCENARIOS.values():
            print(f"  {s.name:<26} {s.description}")
        return 0
    if args.name not in SCENARIOS:
        print(f"quad-sitl scenario: unknown scenario {args.name!r}; try 'quad-sitl scenario list'", file=sys.stderr)
        return 2
    web = start_web(args, "quad-sitl scenario")
    try:
        m = run_scenario(args.name, args.out, args.speed, args.seed, progress=lambda s: print(s, flush=True),
                         transport=args.transport, web=web)
    except ValueError as e:  # e.g. a speed with the in-process transport, an option it cannot take
        print(f"quad-sitl scenario: {e}", file=sys.stderr)
        return 2
    finally:
        if web is not None:
            web.close()
    for k in ("max_altitude_m", "final_altitude_m", "saturation_time_fraction", "motor_command_min",
              "motor_command_max", "charge_used_mah"):
        if k in m:
            print(f"  {k:<28} {m[k]:.3f}")
    if m["fail_reasons"]:
        print("  FAIL: " + "; ".join(m["fail_reasons"]))
    return 0 if m["pass"] else 1


def add_subcommand(sub) -> None:
    p = sub.add_parser("scenario", help="fly one of the report's experiments (or 'list')")
    p.add_argument("name", help="scenario name, or 'list'")
    p.add_argument("--out", default="scenarios", help="output directory (default ./scenarios)")
    p.add_argument("--speed", default="max", help="lockstep pace: N (× real time) or max")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--transport", choices=TRANSPORTS, default="mavlink",
                   help="mavlink: the two-process vehicle (default); inproc: the same code in this process, at max speed")
    add_web_options(p)
    p.set_defaults(func=main)
