"""The process runtime of both shells: CPU placement, real-time priority, heap freeze, resident
memory, loop-period statistics, the statistics file, the busy-poll settings, stop signals and
the log line.

Environment: QUAD_SITL_CPU (placement: auto, off, last, or a CPU number), QUAD_SITL_RT_PRIO
(SCHED_FIFO priority in real time, default 10, 0 = off), QUAD_SITL_SPIN_US (busy-poll before
blocking, µs), QUAD_SITL_STATS_DIR (write <role>-<pid>.json there on exit).
"""
from __future__ import annotations

import gc
import json
import math
import os
import signal
import sys
import time
from typing import Any, Callable

CPU_ENV = "QUAD_SITL_CPU"
RT_PRIO_ENV = "QUAD_SITL_RT_PRIO"
SPIN_ENV = "QUAD_SITL_SPIN_US"
STATS_DIR_ENV = "QUAD_SITL_STATS_DIR"

# lockstep: each side busy-polls up to this long for the other side's datagram before it blocks
# (a blocking wake-up costs ~35 µs, and a process put to sleep runs its next frame cache-cold):
# strict lockstep runs the two processes unpinned, so that they spin on two CPUs when two are
# free; pipelined on two CPUs.  Spin backs off where it does not pay (Spin).
SPIN_S = float(os.environ.get(SPIN_ENV, "200")) * 1e-6
PIPE_SPIN_S = float(os.environ.get(SPIN_ENV, "300")) * 1e-6
# a shell waiting with nothing to do (clock held, no peer yet) wakes this often to see whether it
# was told to stop (SIGTERM sets a flag; a select() in progress is resumed, not broken): it stops
# within this time
IDLE_POLL_S = 0.05


class FrameSplit:
    """Where a lockstep frame's wall time goes on one side: the sums of named parts (s) over
    ``n`` frames, as mean µs per frame (``summary``).  Kept only when statistics are written
    (``$QUAD_SITL_STATS_DIR``, which ``quad-sitl bench`` sets): ``FrameSplit.wanted()``."""

    __slots__ = ("names", "sums", "n")

    def __init__(self, *names: str) -> None:
        self.names = names
        self.sums = [0.0] * len(names)
        self.n = 0

    @staticmethod
    def wanted() -> bool:
        return bool(os.environ.get(STATS_DIR_ENV))

    def frame(self, *stamps: float) -> None:
        """One frame more, its first parts timed by the wall-clock ``stamps`` (s) between them:
        ``frame(t0, t1, t2)`` adds t1 - t0 to the first part and t2 - t1 to the second."""
        sums = self.sums
        for k in range(len(stamps) - 1):
            sums[k] += stamps[k + 1] - stamps[k]
        self.n += 1

    def summary(self) -> dict:
        """{part: mean µs per frame} and ``n``."""
        n = self.n or 1
        return dict({k: round(1e6 * v / n, 3) for k, v in zip(self.names, self.sums)}, n=self.n)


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


class Spin:
    """Adaptive busy-polling before a blocking wait: ``s`` is how long to poll now (s; 0: block
    at once); :meth:`poll` polls a read for that long, or ``done(hit)`` after a wait polled
    elsewhere says whether the datagram came while polling (or was there already).  When more
    than MAX_MISSES of PROBE waits ran out (the other side was not running: the CPUs are shared
    with other work), polling only takes CPU time from whatever the other side waits for, so it
    stops for a while and is tried again: for OFF_MIN waits after a probe that failed alone, twice
    as long after each failing probe in a row, up to OFF (a transient, such as a flight's first
    frames, costs OFF_MIN blocking waits; CPUs shared for good poll PROBE waits in OFF + PROBE);
    each probe that passes halves the pause again.  ``waits`` and ``hits`` count the
    polled waits and those polling ended (statistics)."""

    PROBE = 32
    MAX_MISSES = 8
    OFF_MIN = 64
    OFF = 2048
    __slots__ = ("window_s", "s", "_waits", "_misses", "_off", "_off_len", "backoffs", "waits", "hits")

    def __init__(self, window_s: float) -> None:
        self.window_s = window_s
        self.s = window_s
        self._waits = 0
        self._misses = 0
        self._off = 0
        self._off_len = self.OFF_MIN  # waits the next pause lasts
        self.backoffs = 0  # times polling was stopped (statistics)
        self.waits = 0
        self.hits = 0

    def poll(self, read: Callable[[], Any], limit_s: float = math.inf) -> Any:
        """``read()`` (the datagram, or None: nothing waiting) until it gives one or this wait's
        polling time, at most ``limit_s``, has run out; the wait counted.  None: block now."""
        data = read()
        if self.window_s <= 0.0:
            return data
        if data is None and self.s > 0.0:
            end = time.perf_counter() + min(self.s, limit_s)
            while data is None and time.perf_counter() < end:
                data = read()
        self.done(data is not None)
        return data

    def done(self, hit: bool) -> None:
        self.waits += 1
        self.hits += hit
        if self._off:
            self._off -= 1
            if not self._off:
                self.s = self.window_s
            return
        self._waits += 1
        if not hit:
            self._misses += 1
        if self._waits >= self.PROBE:
            if self._misses > self.MAX_MISSES:
                self._off = self._off_len
                self._off_len = min(2 * self._off_len, self.OFF)
                self.s = 0.0
                self.backoffs += 1
            else:
                self._off_len = max(self._off_len // 2, self.OFF_MIN)
            self._waits = self._misses = 0


_ALLOWED_CPUS: list | None = None


def apply_placement(sim_port: int, realtime: bool, env: dict | None = None, pipelined: bool = False,
                    role: str = "plant") -> int | None:
    """Process placement, $QUAD_SITL_CPU: ``auto`` (default) leaves strict lockstep to the
    scheduler (the two sides, busy-polling for each other, run on two CPUs where two are free,
    and share one where not: 1.75x faster than both pinned to one CPU on an idle 2-core VM; and
    two vehicles at once are spread by the scheduler, where pinning by port could put both pairs
    on one CPU), and pins pipelined lockstep (both sides compute
    at once) to two CPUs: the plant to the one chosen by the simulator port, so that parallel
    vehicles spread, the FC (``role="fc"``) to the next; real time is left to the scheduler.  A
    CPU number or ``last`` pins there in all modes; ``off`` never pins.  Returns the CPU pinned to
    (None: not pinned)."""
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
            if realtime or not pipelined:
                return None
            cpu = allowed[(sim_port + (1 if role == "fc" else 0)) % len(allowed)]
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


def log_line(s: str) -> None:
    """One line to stderr in one write: the processes of a vehicle share their stderr (``up``'s
    log), and ``print`` writes the text and its newline apart, so lines could interleave."""
    try:
        sys.stderr.write(s + "\n")
        sys.stderr.flush()
    except (OSError, ValueError):  # stderr closed (the parent gone): the line is lost, not the process
        pass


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
