"""The process runtime of both shells: CPU placement, real-time priority, heap freeze, resident
memory, loop-period statistics, the statistics file, the busy-poll settings and stop signals.

Environment: QUAD_SITL_CPU (placement: auto, off, last, or a CPU number), QUAD_SITL_RT_PRIO
(SCHED_FIFO priority in real time, default 10, 0 = off), QUAD_SITL_SPIN_US (busy-poll before
blocking, µs), QUAD_SITL_STATS_DIR (write <role>-<pid>.json there on exit).
"""
from __future__ import annotations

import gc
import json
import os
import signal

CPU_ENV = "QUAD_SITL_CPU"
RT_PRIO_ENV = "QUAD_SITL_RT_PRIO"
SPIN_ENV = "QUAD_SITL_SPIN_US"
STATS_DIR_ENV = "QUAD_SITL_STATS_DIR"

# strict lockstep: busy-poll this long for the other side's datagram before blocking (default 0:
# both processes share one CPU, so spinning would only delay the other)
SPIN_S = float(os.environ.get(SPIN_ENV, "0")) * 1e-6
# pipelined lockstep: each side busy-polls this long before blocking (they run in parallel on two
# CPUs, and a blocking cross-CPU wake-up costs ~50 µs)
PIPE_SPIN_S = float(os.environ.get(SPIN_ENV, "300")) * 1e-6
# a shell waiting with nothing to do (clock held, no peer yet) wakes this often to see whether it
# was told to stop (SIGTERM sets a flag; a select() in progress is resumed, not broken): it stops
# within this time
IDLE_POLL_S = 0.05


class PeriodStats:
    """Wall-clock period statistics of a loop in O(1) memory: |period - nominal| in a 10-µs
    histogram (0..50 ms, then an overflow bin), the maximum, and deadline misses (a period
    longer than 1.5 x nominal: that frame came late by more than half a period)."""

    BIN_S = 1e-5
    NBINS = 5000

    def __init__(self) -> None:
        self.hist = [0] * (self.NBINS + 1)
        self.n = 0
        self.max_err = 0.0
        self.misses = 0
        self.last = 0.0

    def mark(self, now: float, nominal: float) -> None:
        """A period ended at wall time ``now`` (s); ``nominal`` is the intended period (s)."""
        last = self.last
        self.last = now
        if last == 0.0:
            return
        period = now - last
        err = period - nominal
        if err < 0.0:
            err = -err
        k = int(err / self.BIN_S)
        self.hist[k if k < self.NBINS else self.NBINS] += 1
        self.n += 1
        if err > self.max_err:
            self.max_err = err
        if period > 1.5 * nominal:
            self.misses += 1

    def reset_anchor(self) -> None:
        """The loop paused on purpose (held clock, re-anchor): the next period is not counted."""
        self.last = 0.0

    def percentile_ms(self, q: float) -> float:
        if not self.n:
            return 0.0
        want = q * self.n
        acc = 0
        for k, c in enumerate(self.hist):
            acc += c
            if acc >= want:
                return min((k + 1) * self.BIN_S, self.max_err) * 1e3
        return self.max_err * 1e3

    def summary(self) -> dict:
        return {"n": self.n, "err_p50_ms": self.percentile_ms(0.5), "err_p99_ms": self.percentile_ms(0.99),
                "err_max_ms": self.max_err * 1e3, "deadline_misses": self.misses}


def realtime_priority(env: dict | None = None) -> str:
    """Real time: run this process under SCHED_FIFO at priority $QUAD_SITL_RT_PRIO (default 10;
    0 = leave the normal scheduler), so that ordinary processes do not delay a frame.  The
    loops sleep between frames, so they take little CPU; without the privilege (not root, no
    CAP_SYS_NICE) the process stays on the normal scheduler.  Returns what happened."""
    raw = (os.environ if env is None else env).get(RT_PRIO_ENV, "10").strip() or "10"
    try:
        prio = int(raw)
    except ValueError:
        return f"${RT_PRIO_ENV}={raw!r} is not an integer: normal scheduling"
    if prio <= 0 or not hasattr(os, "sched_setscheduler"):
        return "normal scheduling"
    try:
        prio = max(os.sched_get_priority_min(os.SCHED_FIFO), min(prio, os.sched_get_priority_max(os.SCHED_FIFO)))
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        return f"SCHED_FIFO priority {prio}"
    except OSError as e:
        return f"normal scheduling (SCHED_FIFO refused: {e.strerror})"


def freeze_heap() -> None:
    """Move every object made so far (modules, pymavlink's tables, a compiler) out of the cyclic
    collector's reach (``gc.freeze``): the loop's later collections then scan only what the loop
    made, and a full collection no longer stalls a frame for milliseconds."""
    gc.collect()
    gc.freeze()


_ALLOWED_CPUS: list | None = None


def apply_placement(sim_port: int, realtime: bool, env: dict | None = None, pipelined: bool = False,
                    role: str = "plant") -> int | None:
    """Process placement, $QUAD_SITL_CPU: ``auto`` (default) pins the plant and the FC of one
    vehicle to the same CPU in strict lockstep (they never run at the same time, and a same-CPU
    hand-over avoids the cross-core wake-up that dominates an exchange: ~1.4x faster measured),
    the CPU chosen by the simulator port so that parallel vehicles spread; in pipelined lockstep
    (both sides compute at once) the FC (``role="fc"``) goes to the next CPU; real time is left
    to the scheduler.  A CPU number or ``last`` pins there in all modes; ``off`` never pins.
    Returns the CPU pinned to (None: not pinned)."""
    v = (os.environ if env is None else env).get(CPU_ENV, "auto").strip().lower() or "auto"
    if v in ("off", "none") or not hasattr(os, "sched_setaffinity"):
        return None
    try:
        global _ALLOWED_CPUS
        if _ALLOWED_CPUS is None:  # as the process started: the set before any pinning of ours
            _ALLOWED_CPUS = sorted(os.sched_getaffinity(0))
        allowed = _ALLOWED_CPUS
        if len(allowed) < 2:
            return None
        if v == "auto":
            if realtime:
                return None
            cpu = allowed[(sim_port + (1 if pipelined and role == "fc" else 0)) % len(allowed)]
        elif v == "last":
            cpu = allowed[-1]
        else:
            cpu = int(v)
        if cpu not in allowed:
            return None
        os.sched_setaffinity(0, {cpu})
        return cpu
    except (ValueError, OSError):
        return None


def rss_kb(pid: int | str = "self") -> int:
    """VmRSS of a process (kB; 0 if unknown)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def write_stats(role: str, data: dict) -> None:
    """Write the run's statistics to $QUAD_SITL_STATS_DIR/<role>-<pid>.json (if set), atomically."""
    d = os.environ.get(STATS_DIR_ENV)
    if not d:
        return
    data = dict(data, role=role, pid=os.getpid(), rss_kb=rss_kb())
    try:
        tmp = os.path.join(d, f".{role}-{os.getpid()}.tmp")
        with open(tmp, "w") as f:
            json.dump(data, f)
        os.replace(tmp, os.path.join(d, f"{role}-{os.getpid()}.json"))
    except OSError:
        pass


def run_process_loop(shell, role: str, realtime: bool) -> int:
    """Run a process shell's loop (``shell.run()``, its exit code): SIGTERM and SIGINT set
    ``shell.stop`` (the loop ends at its next turn and says why), real time asks for
    SCHED_FIFO (said in ``shell.log``), and the start-up heap is frozen first."""
    def _handler(signum, frame):
        shell.stop = True

    signal.signal(signal.SIGTERM, _handler)
    signal.signal(signal.SIGINT, _handler)
    if realtime:
        shell.log(f"{role}: real time, {realtime_priority()}")
    freeze_heap()
    return shell.run()
