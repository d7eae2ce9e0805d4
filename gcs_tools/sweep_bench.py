"""``quad-sitl bench --sweep``: how a sweep scales on this machine.

The same runs (``--sweep-seeds`` seeds of one scenario, the scenario's own script and checks)
are swept three times, each into a fresh directory: on the local pool with 1 job, on the pool
with 2 jobs, and on a local Ray with 2 CPUs.  Reported:

- the aggregate simulated seconds per wall second of each (the scenario's simulated end,
  ``marks_s.end``, summed over the runs, over the sweep's wall time; the Ray one includes Ray's
  start);
- ``jobs_scaling``: 2 jobs over 1 job;
- ``ray_overhead_pct``: a run's mean wall time (inside its worker, as the sweep's ``wall_s``
  column) on Ray against the 2-job pool's, in percent;
- ``rows_identical``: every run's metrics are the same on the three (wall time aside).
"""
from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

ENGINES = (("jobs1", "local", 1), ("jobs2", "local", 2), ("ray2", "ray", 2))


def _sweep(scenario: str, seeds: str, engine: str, jobs: int, transport: str, out: Path) -> float:
    """One sweep (as ``quad-sitl sweep``) into out; its wall time in s."""
    from gcs_tools import sweep

    p = argparse.ArgumentParser()
    sweep.add_subcommand(p.add_subparsers())
    args = p.parse_args(["sweep", scenario, "--seeds", seeds, "--jobs", str(jobs), "--engine", engine,
                         "--transport", transport, "--out", str(out)])
    t0 = time.perf_counter()
    code = sweep.main(args)
    wall = time.perf_counter() - t0
    if code not in (0, 1):  # 1: some runs failed their checks, which are rows like the others
        raise RuntimeError(f"quad-sitl sweep {scenario} on {engine} with {jobs} jobs: exit {code} "
                           f"(results in {out})")
    return wall


def _rows(out: Path) -> list[dict]:
    import pyarrow.parquet as pq

    return sorted(pq.read_table(out / "results.parquet").to_pylist(), key=lambda r: r["run_id"])


def _same(a: list[dict], b: list[dict]) -> bool:
    def strip(r: dict) -> dict:
        return {k: v for k, v in r.items() if k != "wall_s"}

    def eq(x, y) -> bool:
        return x == y or (isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y))

    return len(a) == len(b) and all(
        strip(x).keys() == strip(y).keys() and all(eq(x[k], y[k]) for k in strip(x)) for x, y in zip(a, b))


def run(scenario: str = "battery-endurance", seeds: str = "1-4", transport: str = "inproc",
        engines: tuple = ("local", "ray")) -> dict:
    """The three sweeps (those of ``engines``); see the module's docstring for the keys."""
    out: dict = {"scenario": scenario, "seeds": seeds, "transport": transport}
    rows = {}
    with tempfile.TemporaryDirectory(prefix="quad-sitl-bench-sweep-") as d:
        for label, engine, jobs in ENGINES:
            if engine not in engines:
                continue
            where = Path(d) / label
            wall = _sweep(scenario, seeds, engine, jobs, transport, where)
            rs = rows[label] = _rows(where)
            sim = sum(r.get("marks_s.end") or 0.0 for r in rs)
            walls = [r["wall_s"] for r in rs if r.get("wall_s") is not None] or [math.nan]  # None: the worker died
            out[label] = {"runs": len(rs), "passed": sum(bool(r["pass"]) for r in rs), "wall_s": wall,
                          "sim_s": sim, "sim_s_per_wall_s": sim / wall,
                          "run_wall_mean_s": sum(walls) / len(walls), "run_wall_min_s": min(walls),
                          "run_wall_max_s": max(walls)}
    if "jobs1" in out and "jobs2" in out:
        out["jobs_scaling"] = out["jobs2"]["sim_s_per_wall_s"] / out["jobs1"]["sim_s_per_wall_s"]
    if "jobs2" in out and "ray2" in out:
        out["ray_overhead_pct"] = 100.0 * (out["ray2"]["run_wall_mean_s"] / out["jobs2"]["run_wall_mean_s"] - 1.0)
    first = next(iter(rows.values()))
    out["rows_identical"] = all(_same(first, r) for r in rows.values())
    return out


def print_table(d: dict) -> None:
    print(f"quad-sitl bench --sweep: seeds {d['seeds']} of {d['scenario']} ({d['transport']}), each sweep afresh")
    print(f"  {'engine':>14} {'runs':>5} {'pass':>5} {'wall s':>7} {'sim s / wall s':>15} {'run wall s mean (min-max)':>27}")
    for label, engine, jobs in ENGINES:
        r = d.get(label)
        if r:
            print(f"  {engine + f', {jobs} job' + ('s' if jobs > 1 else ''):>14} {r['runs']:>5d} {r['passed']:>5d} {r['wall_s']:>7.2f} "
                  f"{r['sim_s_per_wall_s']:>15.1f} {r['run_wall_mean_s']:>13.2f} "
                  f"({r['run_wall_min_s']:.2f}-{r['run_wall_max_s']:.2f})")
    if "jobs_scaling" in d:
        print(f"  1 -> 2 jobs: {d['jobs_scaling']:.2f}x the simulated seconds per wall second")
    if "ray_overhead_pct" in d:
        print(f"  Ray against the pool, per run: {d['ray_overhead_pct']:+.1f} %")
    print(f"  rows identical on every engine (wall time aside): {'yes' if d['rows_identical'] else 'NO'}")
    sys.stdout.flush()
