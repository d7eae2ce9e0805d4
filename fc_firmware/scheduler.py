"""A firmware-style task table: tasks with rates in simulated time, run from one ``tick``.

Like ArduPilot's AP_Scheduler or a Betaflight task table: each task has a rate (Hz); on every
call of :meth:`Scheduler.run` (one main-loop tick at time t, in µs of simulated time) a task runs
when it is due and is handed its own dt (s) since its previous run.  A task that was due more
than once since its last run ran late: counted in ``overruns``.

Timing statistics per task (runs, mean and max execution time) need a clock; the core reads
none, so the caller may pass ``timer`` (e.g. ``time.perf_counter``) to enable them.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable


@dataclass(slots=True)
class TaskStats:
    runs: int = 0
    overruns: int = 0
    total_s: float = 0.0
    max_s: float = 0.0

    @property
    def mean_us(self) -> float:
        return self.total_s / self.runs * 1e6 if self.runs else 0.0


class Task:
    """One entry of the table: ``fn(dt_s)`` at ``rate_hz`` (0 = every tick)."""

    __slots__ = ("name", "fn", "rate_hz", "period_us", "next_us", "last_us", "stats")

    def __init__(self, name: str, fn: Callable[[float], None], rate_hz: float = 0.0) -> None:
        self.name = name
        self.fn = fn
        self.stats = TaskStats()
        self.next_us = 0
        self.last_us = -1
        self.set_rate(rate_hz)

    def set_rate(self, rate_hz: float) -> None:
        self.rate_hz = rate_hz
        self.period_us = int(round(1e6 / rate_hz)) if rate_hz > 0 else 0


class Scheduler:
    """Runs its tasks in table order on every tick; see the module docstring."""

    def __init__(self, timer: Callable[[], float] | None = None) -> None:
        self.tasks: list[Task] = []
        self.timer = timer
        self.ticks = 0
        self.loop_dt = 0.0

    def add(self, name: str, fn: Callable[[float], None], rate_hz: float = 0.0) -> Task:
        t = Task(name, fn, rate_hz)
        self.tasks.append(t)
        return t

    def task(self, name: str) -> Task:
        for t in self.tasks:
            if t.name == name:
                return t
        raise KeyError(name)

    def reset(self) -> None:
        for t in self.tasks:
            t.next_us = 0
            t.last_us = -1

    def run(self, now_us: int, loop_dt: float, tasks: tuple | None = None, done: tuple = ()) -> None:
        """One main-loop tick at simulated time now_us; loop_dt (s) is the tick's own dt.
        ``done``: tasks whose work the caller did (the FC shell's compiled frame): when due they
        are counted as run (their times, runs and overruns) but not called; ``tasks`` (in table
        order): only these are looked at (the caller knows that none of the others is due)."""
        self.ticks += 1
        self.loop_dt = loop_dt
        timer = self.timer
        for t in self.tasks if tasks is None else tasks:
            period = t.period_us
            dt = loop_dt
            if period:
                nxt = t.next_us
                if now_us < nxt:
                    continue
                last = t.last_us
                if last >= 0:
                    dt = (now_us - last) * 1e-6
                    if now_us - nxt >= period:
                        t.stats.overruns += 1
                # keep the phase; if far behind, restart from now
                nxt += period
                t.next_us = nxt if nxt > now_us else now_us + period
            t.last_us = now_us
            st = t.stats
            if done and t in done:
                st.runs += 1
            elif timer is None:
                t.fn(dt)
                st.runs += 1
            else:
                t0 = timer()
                t.fn(dt)
                el = timer() - t0
                st.runs += 1
                st.total_s += el
                if el > st.max_s:
                    st.max_s = el

    def stats(self) -> dict[str, dict]:
        return {t.name: {"rate_hz": t.rate_hz, "runs": t.stats.runs, "overruns": t.stats.overruns,
                         "mean_us": t.stats.mean_us, "max_us": t.stats.max_s * 1e6} for t in self.tasks}
