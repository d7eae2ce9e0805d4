"""``quad-sitl sweep``: argument parsing and the run product (pure), refusals before anything runs,
and real sweeps of the shortest scenario (hover-short), in process (the default transport) on the
local pool and on Ray: the table, the summary, resume, a failing run as a row, the same rows from
both engines and any job count; and one run on the two-process vehicle (``--transport mavlink``)
against the same run in process."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pyarrow.parquet as pq
import pytest

from gcs_tools import sweep_engines
from gcs_tools.cli import build_parser, main
from gcs_tools.sweep import Plan, RunSpec, SweepError, flatten, load_rows, parse_param, parse_seeds, write_table

SCENARIO = "hover-short"
PARAM, VALUES = "MPC_TKO_SPEED", (2.0, 3.0)  # the climb speed: the runs differ in their climb time
# wall_s, and the count of telemetry messages heard: the heartbeat while the clock is held is timed on
# the wall clock, so the same flight can hear a message more or fewer on a busier machine
NOT_COMPARED = {"wall_s", "telemetry_received"}
SEEDS = (1, 2, 3, 4)


def sweep(*args, timeout=240, env=None):
    return subprocess.run([sys.executable, "-m", "gcs_tools.cli", "sweep", SCENARIO, *args], capture_output=True,
                          text=True, timeout=timeout, env=env)


def rows(d):
    return pq.read_table(d / "results.parquet").to_pylist()


# ------------------------------------------------------------------------------------ pure
def test_seeds_ranges_and_lists():
    assert parse_seeds("1-4") == [1, 2, 3, 4]
    assert parse_seeds("7") == [7]
    assert parse_seeds("1,3,5-6,3") == [1, 3, 5, 6]
    for bad in ("4-1", "x", "1-", "-2", ""):
        with pytest.raises(SweepError):
            parse_seeds(bad)


def test_param_values_are_checked_against_the_firmware():
    assert parse_param("MPC_TKO_SPEED=2,3.5,2") == ("MPC_TKO_SPEED", [2.0, 3.5])
    assert parse_param("ALT_MODE=1") == ("ALT_MODE", [1.0])
    for bad in ("NOPE_X=1", "MPC_TKO_SPEED=fast", "MPC_TKO_SPEED=99", "ALT_MODE=0.5", "MPC_TKO_SPEED", "=1"):
        with pytest.raises(SweepError):
            parse_param(bad)


def test_command_line_parses():
    a = build_parser().parse_args(["sweep", SCENARIO, "--seeds", "1-2", "--param", "A=1,2", "--param", "B=3",
                                   "--wind", "0,5,0", "--wind", "none", "--turbulence", "1", "--fault", "gps_lost@5",
                                   "--jobs", "3", "--engine", "ray", "--ray-address", "h:6379", "--record",
                                   "--out", "d"])
    assert (a.scenario, a.seeds, a.param, a.wind, a.turbulence, a.fault, a.jobs, a.engine, a.ray_address,
            a.record, a.out) == (SCENARIO, "1-2", ["A=1,2", "B=3"], ["0,5,0", "none"], 1.0, ["gps_lost@5"], 3,
                                 "ray", "h:6379", True, "d")
    d = build_parser().parse_args(["sweep", SCENARIO, "--out", "d"])
    assert (d.seeds, d.param, d.wind, d.fault, d.jobs, d.engine, d.transport, d.record) == \
        ("1", None, None, None, None, "local", "inproc", False)


def test_the_runs_are_the_product_with_stable_ids():
    plan = Plan(SCENARIO, [1, 2], [("A", [1.0, 2.0, 3.0]), ("B", [0.5])], [None, "0,5,0"], [None, "gps_lost@5"],
                turbulence=1.0)
    runs = plan.runs()
    assert len(runs) == 2 * 3 * 1 * 2 * 2
    combos = {(r.seed, r.params, r.wind, r.fault) for r in runs}
    assert len(combos) == len(runs)
    assert (2, (("A", 3.0), ("B", 0.5)), "0,5,0", "gps_lost@5") in combos
    ids = [r.run_id for r in runs]
    assert len(set(ids)) == len(ids)
    assert [r.run_id for r in plan.runs()] == ids  # stable: the same values, the same id
    r = RunSpec(SCENARIO, 2, (("A", 3.0),), "0,5,0", 1.0, "gps_lost@5")
    assert r.run_id.startswith("s2_A=3_w0_5_0_fgps_lost_5-")
    assert RunSpec(SCENARIO, 2, (("A", 3.0),), "0,5,0", 0.5, "gps_lost@5").run_id != r.run_id
    assert sweep_engines.plant_args(r.as_dict()) == ["--wind", "0,5,0", "--turbulence", "1.0",
                                                     "--fault", "gps_lost@5"]
    assert sweep_engines.plant_args(RunSpec(SCENARIO, 1).as_dict()) == []
    assert RunSpec(SCENARIO, 1).as_dict()["transport"] == "inproc"
    assert RunSpec(SCENARIO, 1, transport="mavlink").run_id != RunSpec(SCENARIO, 1).run_id


def test_flatten_keeps_numbers_and_booleans_under_dotted_names():
    assert flatten({"a": 1, "b": {"c": 2.5, "d": {"e": True}}, "s": "x", "l": [1], "n": None}) == \
        {"a": 1, "b.c": 2.5, "b.d.e": True}


@pytest.mark.parametrize("args,message", [
    (["--param", "NOPE_X=1"], "NOPE_X is not a firmware parameter"),
    (["--param", "MPC_TKO_SPEED=fast"], "is not a number"),
    (["--param", "MPC_TKO_SPEED=2,99"], "outside"),
    (["--param", "MPC_TKO_SPEED=2", "--param", "MPC_TKO_SPEED=3"], "more than once"),
    (["--seeds", "5-2"], "--seeds '5-2'"),
    (["--seeds", "one"], "--seeds 'one'"),
    (["--fault", "motor9=0.5@3"], "motor 9"),
    (["--wind", "1,2"], "--wind '1,2'"),
    (["--jobs", "0"], "--jobs 0"),
])
def test_bad_arguments_are_refused_before_anything_runs(tmp_path, capsys, args, message):
    out = tmp_path / "sweep"
    assert main(["sweep", SCENARIO, *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "quad-sitl sweep:" in err and message in err
    assert not out.exists()


def test_unknown_scenario_is_refused(tmp_path, capsys):
    assert main(["sweep", "nope", "--out", str(tmp_path / "s")]) == 2
    assert "unknown scenario 'nope'" in capsys.readouterr().err


def test_a_run_that_raises_is_a_failed_row(tmp_path):
    """The run's own exception (here: a scenario the worker cannot find) is its row's error."""
    plan = Plan("no-such-scenario", [3])
    spec = plan.runs()[0]
    rec = sweep_engines.execute(spec.as_dict(), tmp_path / "runs" / spec.run_id)
    assert rec["pass"] is False and rec["error"].startswith("KeyError")
    [row] = load_rows(plan, tmp_path / "runs")
    assert row["pass"] is False and "KeyError" in row["error"] and "KeyError" in row["fail_reasons"]
    write_table([row], tmp_path / "results.parquet")
    [back] = rows(tmp_path)
    assert back["pass"] is False and back["seed"] == 3 and "KeyError" in back["error"]


# ------------------------------------------------------------------------------------ real sweeps
@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    d = tmp_path_factory.mktemp("sweep") / "out"
    args = ["--seeds", "1-4", "--param", f"{PARAM}={VALUES[0]:g},{VALUES[1]:g}", "--jobs", "2", "--out", str(d)]
    r = sweep(*args)
    assert r.returncode == 0, r.stderr
    return d, args, r


def test_local_sweep_writes_one_row_per_run(local_sweep):
    d, _, r = local_sweep
    t = pq.read_table(d / "results.parquet")
    rs = t.to_pylist()
    assert len(rs) == 8
    assert sorted((x["seed"], x[PARAM]) for x in rs) == [(s, v) for s in SEEDS for v in VALUES]
    names = t.column_names
    for c in ("run_id", "seed", PARAM, "wind", "fault", "transport", "pass", "fail_reasons", "error", "wall_s",
              "final_altitude_m", "marks_s.hover", "telemetry_received", "crashed"):
        assert c in names, c
    assert names[-4:] == ["pass", "fail_reasons", "error", "wall_s"]
    assert str(t.schema.field("crashed").type) == "bool" and str(t.schema.field("pass").type) == "bool"
    assert all(x["pass"] and x["fail_reasons"] == "" and x["error"] is None for x in rs)
    assert all(x["wind"] == "none" and x["fault"] == "none" and x["wall_s"] > 0 for x in rs)
    assert all(x["transport"] == "inproc" for x in rs)
    by = {(x["seed"], x[PARAM]): x for x in rs}
    assert by[(1, 2.0)]["marks_s.hover"] > by[(1, 3.0)]["marks_s.hover"]  # the swept value reached the FC
    assert (d / "summary.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for x in rs:
        run = d / "runs" / x["run_id"]
        assert (run / f"{SCENARIO}.json").exists() and not list(run.glob("*.rrd"))  # no --record
        assert json.loads((run / f"{SCENARIO}.json").read_text())["params"][PARAM] == x[PARAM]
    assert "8/8 done" in r.stderr and "ETA" in r.stderr and "(inproc)" in r.stderr


def test_a_restarted_sweep_skips_the_runs_done(local_sweep):
    d, args, _ = local_sweep
    before = {p: p.stat().st_mtime_ns for p in (d / "runs").rglob("*") if p.is_file()}
    (d / "results.parquet").unlink()
    r = sweep(*args)
    assert r.returncode == 0, r.stderr
    assert "8 already done, 0 to fly" in r.stderr
    assert {p: p.stat().st_mtime_ns for p in (d / "runs").rglob("*") if p.is_file()} == before
    assert len(rows(d)) == 8  # the table rebuilt from the runs on disk


def test_a_run_whose_checks_fail_is_a_row(tmp_path):
    """Motor 1 dead in the hover: the scenario's checks fail; the sweep still writes its row."""
    r = sweep("--seeds", "1", "--fault", "motor1=0@12", "--jobs", "1", "--out", str(tmp_path))
    assert r.returncode == 1, r.stderr
    [x] = rows(tmp_path)
    assert x["pass"] is False and x["fault"] == "motor1=0@12" and "hovers at 3 m" in x["fail_reasons"]
    assert x["crashed"] is True and x["error"] is None
    assert "1 failed" in r.stderr


def test_ray_gives_the_same_rows_as_local(local_sweep, tmp_path):
    """Four seeds on Ray with one job: the rows of the local pool's two jobs, value for value."""
    d, _, _ = local_sweep
    r = sweep("--seeds", "1-4", "--param", f"{PARAM}={VALUES[0]:g}", "--engine", "ray", "--jobs", "1",
              "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    xs = rows(tmp_path)
    assert sorted(x["seed"] for x in xs) == list(SEEDS)
    local = {y["run_id"]: y for y in rows(d)}
    for x in xs:
        y = local[x["run_id"]]
        assert set(x) == set(y)
        diff = {k: (y[k], x[k]) for k in x if k not in NOT_COMPARED and y[k] != x[k]}
        assert not diff, x["run_id"]
        assert x[PARAM] == VALUES[0] and x["marks_s.hover"] == y["marks_s.hover"]
    assert len({x["final_altitude_m"] for x in xs}) == len(SEEDS)  # the seeds fly different flights


@pytest.mark.parametrize("servers", ["the suite's", "the sweep's own"])
def test_mavlink_transport_flies_the_same_metrics_as_in_process(local_sweep, tmp_path, servers):
    """hover-short seed 2 on the two-process vehicle: every metric of the in-process row (the two
    differ in which messages are heard while the clock is held, not in the flight); its plant and
    FC forked from the suite's fork servers, or, without them, from the sweep's own."""
    from gcs_tools.forkserver import ENV
    d, _, _ = local_sweep
    env = None if servers == "the suite's" else {k: v for k, v in os.environ.items() if k != ENV}
    r = sweep("--seeds", "2", "--param", f"{PARAM}={VALUES[0]:g}", "--transport", "mavlink", "--jobs", "1",
              "--out", str(tmp_path), env=env)
    assert r.returncode == 0, r.stderr
    assert ("fork servers of the sweep's own" in r.stderr) == (env is not None), r.stderr
    [x] = rows(tmp_path)
    assert x["transport"] == "mavlink" and "(mavlink)" in r.stderr
    [y] = [y for y in rows(d) if (y["seed"], y[PARAM]) == (2, VALUES[0])]
    assert set(x) == set(y)
    diff = {k: (y[k], x[k]) for k in x if k not in NOT_COMPARED | {"run_id", "transport"} and y[k] != x[k]}
    assert not diff
