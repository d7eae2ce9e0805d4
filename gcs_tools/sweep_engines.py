"""Where a sweep's runs fly: one run (:func:`execute`), and the engines that run many of them:
``local`` (a process pool) and ``ray`` (one Ray task per run, on a local Ray or a cluster).

A run is a plain dict (see ``gcs_tools.sweep.RunSpec.as_dict``): scenario, seed, swept params,
wind, turbulence, fault, record, transport (inproc or mavlink).  Its files go to ``runs/<run id>/``: the scenario's NAME.json
(and .png, and .rrd with ``record``) and ``run.json``, the sweep's record of the run (its values,
wall time and, when the run raised, the error).
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Iterable

RUN_RECORD = "run.json"
_stopping = False  # a worker that saw Ctrl-C starts no new run


def plant_args(spec: dict) -> list[str]:
    """The run's wind, turbulence and fault as ``quad-sitl up`` options."""
    out: list[str] = []
    if spec.get("wind"):
        out += ["--wind", spec["wind"]]
    if spec.get("turbulence") is not None:
        out += ["--turbulence", repr(float(spec["turbulence"]))]
    if spec.get("fault"):
        out += ["--fault", spec["fault"]]
    return out


def execute(spec: dict, run_dir: str | Path) -> dict:
    """Fly one run into ``run_dir``; return its record (also written there as run.json).

    A run that raises is a record with its error, not an exception; Ctrl-C still stops it.
    """
    if _stopping:
        raise KeyboardInterrupt
    from gcs_tools.scenarios import SCENARIOS, run

    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    rec = dict(spec, error=None, wall_s=None, **{"pass": False})
    t0 = time.perf_counter()
    try:
        sc = SCENARIOS[spec["scenario"]]
        sc = dataclasses.replace(sc, params={**sc.params, **spec["params"]},
                                 extra_args=tuple(sc.extra_args) + tuple(plant_args(spec)))
        m = run(sc, run_dir, speed=spec.get("speed", "max"), seed=spec["seed"], record=spec.get("record", False),
                transport=spec.get("transport", "inproc"))
        rec["pass"] = bool(m.get("pass"))
    except Exception as e:  # the sweep goes on: this run is a failed row with its error
        rec["error"] = f"{type(e).__name__}: {e}"
    rec["wall_s"] = time.perf_counter() - t0
    (run_dir / RUN_RECORD).write_text(json.dumps(rec, indent=2))
    return rec


def _worker_init() -> None:
    def on_sigint(signum, frame):
        global _stopping
        _stopping = True
        raise KeyboardInterrupt
    signal.signal(signal.SIGINT, on_sigint)


@contextlib.contextmanager
def _fork_servers(vehicles: bool):
    """With ``vehicles`` (runs on the two-process vehicle): fork servers for the sweep's vehicles
    (``gcs_tools.forkserver``: each run's plant and FC forked, not ~1 s of imports each), named
    in this process's environment, which the pool's workers inherit; none where one serves
    already, or if they do not start (then each vehicle is new processes, as without them)."""
    from gcs_tools import forkserver
    servers = None
    if vehicles:
        servers = forkserver.start_unless_serving(os.environ.get(forkserver.ENV),
                                                  lambda text: print(f"sweep: {text}", file=sys.stderr))
    if servers is None:
        yield
        return
    print(f"sweep: each run's plant and FC forked from fork servers of the sweep's own ({servers.directory})",
          file=sys.stderr)
    before = os.environ.get(forkserver.ENV)
    os.environ[forkserver.ENV] = servers.directory
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(forkserver.ENV, None)
        else:
            os.environ[forkserver.ENV] = before
        servers.stop()


def run_local(specs: list[dict], runs_dir: Path, jobs: int, on_done: Callable[[dict], None]) -> None:
    """Run ``specs`` in a pool of ``jobs`` processes; ``on_done(record)`` as each finishes.  Runs
    on the two-process vehicle fork their plants and FCs from fork servers (:func:`_fork_servers`)."""
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    with _fork_servers(any(s.get("transport") == "mavlink" for s in specs)):
        ex = ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn"), initializer=_worker_init)
        try:
            pending = {ex.submit(execute, s, str(runs_dir / s["run_id"])): s for s in specs}
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for f in done:
                    s = pending.pop(f)
                    try:
                        rec = f.result()
                    except KeyboardInterrupt:
                        raise
                    except Exception as e:  # the worker itself died: still a row
                        rec = _error_record(s, e, runs_dir)
                    on_done(rec)
        except KeyboardInterrupt:
            ex.shutdown(wait=True, cancel_futures=True)
            raise
        ex.shutdown(wait=True)


def _error_record(spec: dict, e: BaseException, runs_dir: Path) -> dict:
    rec = dict(spec, error=f"{type(e).__name__}: {e}", wall_s=None, **{"pass": False})
    d = runs_dir / spec["run_id"]
    d.mkdir(parents=True, exist_ok=True)
    (d / RUN_RECORD).write_text(json.dumps(rec, indent=2))
    return rec


def _ray_run(spec: dict) -> tuple[dict, dict]:
    """One run as a Ray task: flown in a local scratch directory, its files returned as bytes
    (the driver writes them, so a cluster needs no shared file system)."""
    tmp = Path(tempfile.mkdtemp(prefix="quad-sitl-sweep-"))
    try:
        rec = execute(spec, tmp)
        files = {p.name: p.read_bytes() for p in tmp.iterdir() if p.is_file()}
        return rec, files
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def run_ray(specs: list[dict], runs_dir: Path, jobs: int | None, address: str | None,
            on_done: Callable[[dict], None]) -> None:
    """One Ray task per run: a new local Ray of ``jobs`` CPUs, or the cluster at ``address``."""
    import ray

    if address:
        ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
    else:
        ray.init(address="local", num_cpus=jobs, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
    try:
        task = ray.remote(num_cpus=1, max_retries=0)(_ray_run)
        refs = {task.remote(s): s for s in specs}
        try:
            while refs:
                done, _ = ray.wait(list(refs), num_returns=1)
                for ref in done:
                    s = refs.pop(ref)
                    try:
                        rec, files = ray.get(ref)
                        d = runs_dir / s["run_id"]
                        d.mkdir(parents=True, exist_ok=True)
                        for name, data in files.items():
                            (d / name).write_bytes(data)
                    except Exception as e:  # the task (or its worker) failed: still a row
                        rec = _error_record(s, e, runs_dir)
                    on_done(rec)
        except KeyboardInterrupt:
            _cancel(ray, refs)
            raise
    finally:
        ray.shutdown()


def _cancel(ray, refs: Iterable) -> None:
    """Stop the runs in flight: a Ctrl-C in each task, so each shuts its vehicle down."""
    refs = list(refs)
    for r in refs:
        try:
            ray.cancel(r, force=False)
        except Exception:
            pass
    if refs:
        ray.wait(refs, num_returns=len(refs), timeout=15.0)
