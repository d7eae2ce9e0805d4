"""``quad-sitl sweep SCENARIO``: one scenario over the product of seeds × swept parameter values ×
winds × faults, on a process pool (``--engine local``) or Ray (``--engine ray``); each run in
process (``--transport inproc``, the default: ``gcs_tools.inproc_link``) or on the two-process
vehicle (``--transport mavlink``).

Writes DIR/runs/<run id>/ (the scenario's JSON and figure, .rrd with ``--record``, run.json),
DIR/results.parquet (one row per run) and DIR/summary.png.  A run id is a stable function of the
run's values, so a sweep restarted on the same DIR skips the runs already flown.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from gcs_tools.sweep_engines import RUN_RECORD, run_local, run_ray

FIXED = ("run_id", "scenario", "seed")
TAIL = ("pass", "fail_reasons", "error", "wall_s")
NOT_METRICS = {"seed", "wall_s", "pass", "fail_reasons", "error", "scenario", "description", "params"}
MAX_HISTOGRAMS = 12


class SweepError(ValueError):
    """A sweep argument that cannot be used; the message says which and why."""


# ---------------------------------------------------------------------- arguments
def parse_seeds(text: str) -> list[int]:
    """'1-4' → [1, 2, 3, 4]; '7' → [7]; '1,3,5-6' → [1, 3, 5, 6]."""
    out: list[int] = []
    for part in text.split(","):
        a, dash, b = part.strip().partition("-")
        try:
            lo = int(a)
            hi = int(b) if dash else lo
        except ValueError:
            raise SweepError(f"--seeds {text!r}: expected A-B, N or a comma list of them (integers >= 0)") from None
        if lo < 0 or hi < lo:
            raise SweepError(f"--seeds {text!r}: {part.strip()!r} is not a range A-B with 0 <= A <= B")
        out += [s for s in range(lo, hi + 1) if s not in out]
    return out


def parse_param(text: str, registry=None) -> tuple[str, list[float]]:
    """'NAME=v1,v2' → (NAME, [v1, v2]), each value checked against the firmware's parameter."""
    from fc_firmware.firmware import make_registry
    from fc_firmware.params import ParamError

    name, eq, vals = text.partition("=")
    name = name.strip()
    if not eq or not name or not vals.strip():
        raise SweepError(f"--param {text!r}: expected NAME=v1,v2,...")
    reg = registry if registry is not None else make_registry()
    if name not in reg:
        close = [n for n in reg.names() if n.startswith(name.split("_")[0] + "_")][:6]
        hint = f" (e.g. {', '.join(close)})" if close else ""
        raise SweepError(f"--param {text!r}: {name} is not a firmware parameter{hint}")
    d = reg.definition(name)
    out: list[float] = []
    for v in vals.split(","):
        try:
            x = d.check(v.strip())
        except ParamError as e:
            raise SweepError(f"--param {text!r}: {e}") from None
        if x not in out:
            out.append(x)
    return name, out


def parse_wind(text: str, turbulence: float | None) -> str | None:
    """'VN,VE,VD' as ``quad-sitl up --wind`` takes it ('none': no wind) → the spec, or None."""
    if text.strip().lower() == "none":
        return None
    from plant.shell.main import parse_wind as plant_wind
    try:
        plant_wind(text, turbulence or 0.0, None, 0)
    except ValueError as e:
        raise SweepError(str(e)) from None
    return ",".join(f"{float(x):g}" for x in text.split(","))


def parse_fault_spec(text: str) -> str | None:
    """A ``--fault`` spec as the plant takes it (plant.faults.parse_fault; 'none': no fault)."""
    if text.strip().lower() == "none":
        return None
    from plant.faults import FaultError, parse_fault
    try:
        parse_fault(text)
    except FaultError as e:
        raise SweepError(f"--fault: {e}") from None
    return text.strip()


@dataclass(frozen=True)
class RunSpec:
    scenario: str
    seed: int
    params: tuple = ()  # ((NAME, value), ...) in --param order
    wind: str | None = None
    turbulence: float | None = None
    fault: str | None = None
    record: bool = False
    transport: str = "inproc"

    @property
    def run_id(self) -> str:
        """Readable parts and a short hash of everything that changes the flight (the transport
        too: the two fly the same code but are not bit for bit the same)."""
        key = [self.scenario, self.seed, sorted(self.params), self.wind, self.turbulence, self.fault]
        if self.transport != "inproc":
            key.append(self.transport)
        key = json.dumps(key)
        h = hashlib.sha1(key.encode()).hexdigest()[:8]
        parts = [f"s{self.seed}"] + [f"{n}={v:g}" for n, v in self.params]
        if self.wind:
            parts.append("w" + self.wind)
        if self.fault:
            parts.append("f" + self.fault)
        readable = re.sub(r"[^A-Za-z0-9.=+-]", "_", "_".join(parts))[:80]
        return f"{readable}-{h}"

    def as_dict(self) -> dict:
        return {"run_id": self.run_id, "scenario": self.scenario, "seed": self.seed, "params": dict(self.params),
                "wind": self.wind, "turbulence": self.turbulence, "fault": self.fault, "record": self.record,
                "speed": "max", "transport": self.transport}


@dataclass
class Plan:
    scenario: str
    seeds: list = field(default_factory=lambda: [1])
    params: list = field(default_factory=list)  # [(NAME, [values])]
    winds: list = field(default_factory=lambda: [None])
    faults: list = field(default_factory=lambda: [None])
    turbulence: float | None = None
    record: bool = False
    transport: str = "inproc"

    def runs(self) -> list[RunSpec]:
        """seeds × each parameter's values × winds × faults, in that nesting order."""
        names = [n for n, _ in self.params]
        out = []
        for seed, *vals, wind, fault in itertools.product(self.seeds, *(v for _, v in self.params),
                                                           self.winds, self.faults):
            out.append(RunSpec(self.scenario, seed, tuple(zip(names, vals)), wind, self.turbulence, fault,
                               self.record, self.transport))
        return out


def make_plan(args) -> Plan:
    """The sweep from parsed arguments; raises :class:`SweepError` before anything runs."""
    from gcs_tools.scenarios import SCENARIOS
    from fc_firmware.firmware import make_registry

    if args.scenario not in SCENARIOS:
        raise SweepError(f"unknown scenario {args.scenario!r}; try 'quad-sitl scenario list'")
    if args.turbulence is not None and not (math.isfinite(args.turbulence) and args.turbulence >= 0.0):
        raise SweepError(f"--turbulence {args.turbulence!r}: must be >= 0")
    reg = make_registry()
    params = [parse_param(p, reg) for p in args.param or ()]
    names = [n for n, _ in params]
    dup = {n for n in names if names.count(n) > 1}
    if dup:
        raise SweepError(f"--param {', '.join(sorted(dup))} given more than once")
    winds = list(dict.fromkeys(parse_wind(w, args.turbulence) for w in args.wind or ["none"]))
    faults = list(dict.fromkeys(parse_fault_spec(f) for f in args.fault or ["none"]))
    return Plan(args.scenario, parse_seeds(args.seeds), params, winds, faults, args.turbulence, args.record,
                getattr(args, "transport", "inproc"))


# ---------------------------------------------------------------------- results
def flatten(m: dict, prefix: str = "") -> dict:
    """Numbers and booleans of a nested dict under dotted names; strings and lists skipped."""
    out = {}
    for k, v in m.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        elif isinstance(v, (bool, int, float)):
            out[key] = v
    return out


def load_rows(plan: Plan, runs_dir: Path) -> list[dict]:
    """One row per run of the plan found on disk (run.json and the scenario's JSON)."""
    rows = []
    for spec in plan.runs():
        d = runs_dir / spec.run_id
        rec_path, m_path = d / RUN_RECORD, d / f"{plan.scenario}.json"
        if not rec_path.exists() and not m_path.exists():
            continue
        rec = json.loads(rec_path.read_text()) if rec_path.exists() else {}
        m = json.loads(m_path.read_text()) if m_path.exists() else {}
        row = {"run_id": spec.run_id, "scenario": plan.scenario, "seed": spec.seed, **dict(spec.params),
               "wind": spec.wind or "none", "turbulence": spec.turbulence, "fault": spec.fault or "none",
               "transport": spec.transport}
        taken = set(row) | set(TAIL)
        row.update({k: v for k, v in flatten({k: v for k, v in m.items() if k not in NOT_METRICS}).items()
                    if k not in taken})
        error = rec.get("error") or m.get("error")
        reasons = list(m.get("fail_reasons") or [])
        if rec.get("error") and rec["error"] not in reasons:
            reasons.append(rec["error"])
        row.update({"pass": bool(m.get("pass")) and not rec.get("error"), "fail_reasons": "; ".join(reasons),
                    "error": error, "wall_s": rec.get("wall_s")})
        rows.append(row)
    return rows


def write_table(rows: list[dict], path: Path) -> None:
    """results.parquet: the fixed columns, swept values, metrics (first-seen order), pass..wall_s."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = list(dict.fromkeys(k for r in rows for k in r if k not in TAIL)) + list(TAIL)
    arrays = {}
    for c in cols:
        vals = [r.get(c) for r in rows]
        present = [v for v in vals if v is not None]
        if c in ("pass",) or (present and all(isinstance(v, bool) for v in present)):
            typ = pa.bool_()
        elif c == "seed" or (present and all(isinstance(v, int) and not isinstance(v, bool) for v in present)):
            typ = pa.int64()
        elif present and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
            typ, vals = pa.float64(), [None if v is None else float(v) for v in vals]
        elif c in ("wall_s", "turbulence"):
            typ = pa.float64()
        else:
            typ, vals = pa.string(), [None if v is None else str(v) for v in vals]
        arrays[c] = pa.array(vals, type=typ)
    tmp = path.with_suffix(".parquet.tmp")
    pq.write_table(pa.table(arrays), tmp)
    os.replace(tmp, path)


def write_summary(rows: list[dict], plan: Plan, path: Path) -> None:
    """summary.png: histograms of the metrics that vary, pass rate against each swept value."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    skip = {"seed", "wall_s", "turbulence", *(n for n, _ in plan.params)}
    metrics = []
    for c in dict.fromkeys(k for r in rows for k in r):
        vals = [r.get(c) for r in rows]
        if c in skip or any(isinstance(v, (bool, str)) for v in vals if v is not None):
            continue
        xs = np.array([v for v in vals if isinstance(v, (int, float)) and math.isfinite(v)], dtype=float)
        if len(np.unique(xs)) > 1:
            metrics.append((c, xs))
    metrics = metrics[:MAX_HISTOGRAMS]
    dims = [(n, n) for n, vs in plan.params] + [(k, k) for k, vs in (("wind", plan.winds), ("fault", plan.faults))
                                                  if len(vs) > 1]
    n = max(1, len(metrics) + len(dims))
    ncol = min(4, n)
    nrow = math.ceil(n / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4 * ncol, 3 * nrow), squeeze=False)
    flat = list(axes.flat)
    for ax, (c, xs) in zip(flat, metrics):
        ax.hist(xs, bins=min(20, max(5, len(xs) // 2)))
        ax.set_title(c, fontsize=8)
    for ax, (c, _) in zip(flat[len(metrics):], dims):
        keys = list(dict.fromkeys(r.get(c) for r in rows))
        rate = [np.mean([bool(r["pass"]) for r in rows if r.get(c) == k]) for k in keys]
        ax.bar([f"{k:g}" if isinstance(k, float) else str(k) for k in keys], rate)
        ax.set_ylim(0, 1.05)
        ax.set_title(f"pass rate vs {c}", fontsize=8)
        ax.tick_params(axis="x", labelsize=7, labelrotation=30)
    if not metrics and not dims:
        flat[0].text(0.5, 0.5, "no metric varies across the runs", ha="center", va="center")
    for ax in flat[max(1, len(metrics) + len(dims)):]:
        ax.axis("off")
    passed = sum(bool(r["pass"]) for r in rows)
    fig.suptitle(f"sweep {plan.scenario}: {len(rows)} runs, {passed} passed")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


# ---------------------------------------------------------------------- running
class Progress:
    """'sweep: 3/8 done (2 skipped), 1 failed, ETA 0:42' on stderr."""

    def __init__(self, total: int, skipped: int, failed: int) -> None:
        self.total, self.skipped, self.done, self.failed = total, skipped, skipped, failed
        self.t0 = time.monotonic()
        self.tty = sys.stderr.isatty()

    def update(self, rec: dict | None = None) -> None:
        if rec is not None:
            self.done += 1
            self.failed += not rec.get("pass")
        ran = self.done - self.skipped
        left = self.total - self.done
        eta = "--" if not ran else _hms((time.monotonic() - self.t0) / ran * left)
        line = f"sweep: {self.done}/{self.total} done ({self.skipped} skipped), {self.failed} failed, ETA {eta}"
        print(("\r" + line) if self.tty else line, end="" if self.tty else "\n", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.tty:
            print(file=sys.stderr)


def _hms(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


def is_done(spec: RunSpec, runs_dir: Path) -> bool:
    """The run's scenario JSON is there, and its .rrd when recording (a run that raised before
    writing them is flown again)."""
    d = runs_dir / spec.run_id
    return (d / f"{spec.scenario}.json").exists() and (not spec.record or (d / f"{spec.scenario}.rrd").exists())


def main(args) -> int:
    def fail(msg: str) -> int:
        print(f"quad-sitl sweep: {msg}", file=sys.stderr)
        return 2

    if args.ray_address and args.engine != "ray":
        return fail("--ray-address needs --engine ray")
    if args.jobs is not None and args.jobs < 1:
        return fail(f"--jobs {args.jobs}: must be >= 1")
    try:
        plan = make_plan(args)
    except SweepError as e:
        return fail(str(e))
    if args.engine == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            return fail("--engine ray needs Ray: pip install 'quad-sitl[ray]'")
    out = Path(args.out)
    runs_dir = out / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    specs = plan.runs()
    todo = [s for s in specs if not is_done(s, runs_dir)]
    done_rows = load_rows(plan, runs_dir)
    todo_ids = {s.run_id for s in todo}
    failed = sum(not r["pass"] for r in done_rows if r["run_id"] not in todo_ids)
    print(f"sweep {plan.scenario}: {len(specs)} runs, {len(specs) - len(todo)} already done, "
          f"{len(todo)} to fly on {args.engine} ({plan.transport})", file=sys.stderr)
    prog = Progress(len(specs), len(specs) - len(todo), failed)
    prog.update()
    jobs = args.jobs or os.cpu_count() or 1
    interrupted = False
    try:
        if todo:
            todo_dicts = [s.as_dict() for s in todo]
            if args.engine == "ray":
                run_ray(todo_dicts, runs_dir, args.jobs or os.cpu_count(), args.ray_address, prog.update)
            else:
                run_local(todo_dicts, runs_dir, min(jobs, len(todo)), prog.update)
    except KeyboardInterrupt:
        interrupted = True
    prog.close()
    rows = load_rows(plan, runs_dir)
    if rows:
        write_table(rows, out / "results.parquet")
        write_summary(rows, plan, out / "summary.png")
    passed = sum(r["pass"] for r in rows)
    print(f"sweep {plan.scenario}: {len(rows)}/{len(specs)} runs in {out / 'results.parquet'}, {passed} passed, "
          f"{len(rows) - passed} failed", file=sys.stderr)
    if interrupted:
        print("sweep: interrupted; run the same command again to fly the rest", file=sys.stderr)
        return 130
    return 0 if passed == len(specs) else 1


def add_subcommand(sub) -> None:
    p = sub.add_parser("sweep", help="fly a scenario over seeds × parameters × wind × faults; one Parquet table")
    p.add_argument("scenario", help="scenario name (see 'quad-sitl scenario list')")
    p.add_argument("--seeds", default="1", metavar="A-B", help="seeds: A-B, N or a comma list (default 1)")
    p.add_argument("--param", action="append", metavar="NAME=v1,v2,...",
                   help="a firmware parameter and the values to sweep (repeatable)")
    p.add_argument("--wind", action="append", metavar="VN,VE,VD",
                   help="a constant wind to sweep, m/s NED, or 'none' (repeatable; default none)")
    p.add_argument("--turbulence", type=float, default=None, metavar="S",
                   help="turbulence 1-sigma m/s on every run (as 'quad-sitl up --turbulence')")
    p.add_argument("--fault", action="append", metavar="SPEC",
                   help="a fault to sweep, as 'quad-sitl up --fault' (e.g. motor2=0.5@30), or 'none' (repeatable)")
    p.add_argument("--jobs", type=int, default=None, metavar="N",
                   help="runs at once (default: the CPU count); with a local Ray, its CPUs")
    p.add_argument("--engine", choices=("local", "ray"), default="local",
                   help="local: a process pool (default); ray: one Ray task per run")
    p.add_argument("--ray-address", default=None, metavar="ADDR", help="join this Ray cluster (HOST:6379)")
    p.add_argument("--transport", choices=("inproc", "mavlink"), default="inproc",
                   help="inproc: firmware and plant stepped in the worker's process (default); "
                        "mavlink: the two-process vehicle")
    p.add_argument("--record", action="store_true", help="also write each run's .rrd recording")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.set_defaults(func=main)
