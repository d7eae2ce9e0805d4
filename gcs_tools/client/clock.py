"""The simulated clock in the client's hands: SIM_CLOCK (COMMAND_LONG 31010) holds the
simulation, runs it to a simulated time and holds it again, or lets it run free; waits for a
condition in simulated seconds.  Wall-clock time-outs are only hang guards.

The vehicles of one world (``launch(count=N)``) share one clock: each Vehicle's ``_fleet`` is
the list of them all, and a clock call on any one holds or runs the whole world, pumps the
others' telemetry while it waits, and leaves every one with the same clock state."""
from __future__ import annotations

import time
from typing import TYPE_CHECKING, Callable

from fc_firmware.modes import Mode
from simlink import mavlink
from simlink.protocol import CLOCK_HOLD, CLOCK_RUN, CLOCK_RUN_UNTIL, SIM_CLOCK

from gcs_tools.client.errors import CommandDenied, LinkTimeout, VehicleError

if TYPE_CHECKING:
    from gcs_tools.client.vehicle import Vehicle


class ClockMixin:
    """Vehicle methods that drive and wait on simulated time (all budgets in simulated s)."""

    def _clock(self, action: int, t_s: float = 0.0, wall_timeout: float | None = None):
        """SIM_CLOCK command: wait for the IN_PROGRESS ack and, for hold / run-until, the final
        ACCEPTED ack; returns the last ack."""
        wall_timeout = self.wall_timeout if wall_timeout is None else wall_timeout
        ack = self.command_long(SIM_CLOCK, action, t_s, what="SIM_CLOCK")
        if action == CLOCK_RUN:
            self.clock_held = False
            self._clock_target_s = None
            self._share_clock()
            return ack

        def final(a) -> bool:
            if a.result != mavlink.MAV_RESULT_ACCEPTED:
                return False
            rp2 = getattr(a, "result_param2", 0) or 0
            # a late final ack of an earlier (re-sent) run-until is not ours
            return not (action == CLOCK_RUN_UNTIL and rp2 < (t_s - 0.01) * 1000.0)

        deadline = time.monotonic() + wall_timeout
        while not final(ack):
            left = deadline - time.monotonic()
            if self.process is not None and not self.process.alive:
                raise VehicleError(f"SIM_CLOCK: quad-sitl up exited (code {self.process.proc.returncode}) "
                                   f"({self.state()}){self._log_note()}")
            if left <= 0:
                raise LinkTimeout(f"SIM_CLOCK: the simulation did not reach the hold "
                                  f"{'at %.3f s ' % t_s if action == CLOCK_RUN_UNTIL else ''}within "
                                  f"{wall_timeout:g} s wall ({self.state()}){self._log_note()}")
            if self._setpoints and self._keepalive_clock() - self._last_sp_send > 0.3:
                self.resend_setpoints()
            got = self.pump(min(left, 0.25), until=lambda m: m.get_type() == "COMMAND_ACK"
                            and m.command == SIM_CLOCK)
            self._pump_siblings()
            if got is None:
                continue
            if got.result not in (mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_IN_PROGRESS):
                raise CommandDenied(SIM_CLOCK, got.result, self._collect_texts(len(self.statustexts)),
                                    "SIM_CLOCK")
            ack = got
        self.pump(0.0)  # whatever telemetry is already queued
        rp2 = getattr(ack, "result_param2", 0) or 0
        self._clock_ack_s = rp2 / 1000.0 if rp2 > 0 else self.time_boot_ms / 1000.0
        self.clock_held = True
        if action == CLOCK_RUN_UNTIL:
            self._clock_target_s = float(t_s) if abs(self._clock_ack_s - t_s) < 0.05 else self._clock_ack_s
        else:
            self._clock_target_s = self._clock_ack_s
        self._share_clock()
        return ack

    # ------------------------------------------------------------------ one world, many vehicles
    def _siblings(self) -> list["Vehicle"]:
        """The other vehicles of this one's world (``launch(count=N)``), none for one vehicle."""
        return [s for s in (getattr(self, "_fleet", None) or ()) if s is not self and not s._closed]

    def _pump_siblings(self) -> None:
        for s in self._siblings():
            s.pump(0.0)

    def _share_clock(self) -> None:
        """The world's clock is one: give every sibling this vehicle's clock state, and take what
        their links brought meanwhile."""
        for s in self._siblings():
            s.clock_held = self.clock_held
            s._clock_target_s = self._clock_target_s
            if self._clock_ack_s is not None:
                s._clock_ack_s = self._clock_ack_s
            s.pump(0.0)

    def _fleet_setpoints(self) -> bool:
        return bool(self._setpoints) or any(s._setpoints for s in self._siblings())

    def _resend_fleet_setpoints(self) -> None:
        if self._setpoints:
            self.resend_setpoints()
        for s in self._siblings():
            if s._setpoints:
                s.resend_setpoints()

    @property
    def clock_time_s(self) -> float:
        """Where the held clock stands (the last run_until target); telemetry time otherwise."""
        if self.clock_held and self._clock_target_s is not None:
            return self._clock_target_s
        return self.sim_time_s

    def hold(self):
        """Hold the simulation now."""
        return self._clock(CLOCK_HOLD)

    def run_free(self):
        """Let the simulation run freely (at the speed it was started with)."""
        return self._clock(CLOCK_RUN)

    def run_until(self, t_sim_s: float, chunk_s: float = 0.5, predicate: Callable[["Vehicle"], bool] | None = None,
                  wall_timeout: float | None = None) -> bool:
        """Run the simulation to simulated time ``t_sim_s`` and hold it there.

        While an offboard setpoint is active it runs in chunks of at most ``chunk_s`` and sends
        the setpoint again before each chunk.  With ``predicate``, stops at the end of the
        first chunk in which it held on some message and returns True (else False).
        """
        hit = [False]
        if predicate is not None:
            if predicate(self):
                return True

            def watch(_m) -> None:
                if not hit[0] and predicate(self):
                    hit[0] = True
            self.add_listener(watch)
        try:
            while True:
                base = self.clock_time_s
                if base >= t_sim_s - 1e-9:
                    break
                nxt = t_sim_s
                setpoints = self._fleet_setpoints()
                if setpoints or predicate is not None:
                    nxt = min(t_sim_s, base + chunk_s)
                    if t_sim_s - nxt < 1e-6:
                        nxt = t_sim_s
                if setpoints:
                    self._resend_fleet_setpoints()
                self._clock(CLOCK_RUN_UNTIL, nxt, wall_timeout)
                if self.clock_time_s < nxt - 1e-6:
                    # the simulation held early (should not happen): stop rather than spin
                    break
                if hit[0]:
                    return True
        finally:
            if predicate is not None:
                self.remove_listener(watch)
        return hit[0]

    def run_for(self, seconds: float, chunk_s: float = 0.5) -> None:
        """Run ``seconds`` of simulated time from where the clock stands, then hold."""
        self.run_until(self.clock_time_s + seconds, chunk_s)

    def _advance(self, seconds: float) -> None:
        """Let ``seconds`` of simulated time pass: run the held clock, or watch a free one."""
        if self.clock_held:
            self.run_for(seconds)
        else:
            t_end = self.sim_time_s + seconds
            deadline = time.monotonic() + self.wall_timeout
            while self.sim_time_s < t_end:
                if time.monotonic() > deadline:
                    raise LinkTimeout(f"simulated time stuck at {self.sim_time_s:.3f} s ({self.state()})")
                self.pump(0.1)
                self._pump_siblings()

    def wait_until(self, predicate: Callable[["Vehicle"], bool], sim_timeout_s: float,
                   wall_timeout_s: float = 60.0, step_s: float = 0.1, what: str | None = None) -> "Vehicle":
        """Wait until ``predicate(vehicle)`` holds, evaluated after every incoming message.

        A held clock is advanced in chunks of ``step_s`` (returns at the end of the chunk in
        which the predicate first held); a free clock is watched.  Raises TimeoutError with the
        last state when ``sim_timeout_s`` of simulated time pass, LinkTimeout after
        ``wall_timeout_s`` of wall time (a hang guard).
        """
        desc = what or getattr(predicate, "__name__", "condition")
        self.pump(0.0)
        if predicate(self):
            return self
        wall_deadline = time.monotonic() + wall_timeout_s
        if self.clock_held:
            t_end = self.clock_time_s + sim_timeout_s
            while self.clock_time_s < t_end - 1e-9:
                left = wall_deadline - time.monotonic()
                if left <= 0:
                    raise LinkTimeout(f"wait_until({desc}): {wall_timeout_s:g} s wall passed "
                                      f"({self.state()}){self._log_note()}")
                if self.run_until(min(t_end, self.clock_time_s + step_s), chunk_s=step_s, predicate=predicate,
                                  wall_timeout=left):
                    return self
            if predicate(self):
                return self
        else:
            t_end = self.sim_time_s + sim_timeout_s
            hit = [False]

            def watch(_m) -> None:
                if not hit[0] and predicate(self):
                    hit[0] = True
            self.add_listener(watch)
            try:
                while not hit[0]:
                    if self.sim_time_s > t_end:
                        break
                    if time.monotonic() > wall_deadline:
                        raise LinkTimeout(f"wait_until({desc}): {wall_timeout_s:g} s wall passed "
                                          f"({self.state()}){self._log_note()}")
                    if self._setpoints and self._keepalive_clock() - self._last_sp_send > 0.3:
                        self.resend_setpoints()
                    self.pump(0.1)
                    self._pump_siblings()
            finally:
                self.remove_listener(watch)
            if hit[0]:
                return self
        raise TimeoutError(f"wait_until({desc}): not true after {sim_timeout_s:g} s simulated; last state: "
                           f"{self.state()}")

    def wait_disarmed(self, sim_timeout_s: float = 60.0) -> "Vehicle":
        return self.wait_until(lambda v: not v.armed, sim_timeout_s, what="disarmed")

    def wait_altitude(self, alt_m: float, tol_m: float = 0.3, sim_timeout_s: float = 30.0) -> "Vehicle":
        return self.wait_until(lambda v: abs(v.altitude - alt_m) <= tol_m, sim_timeout_s,
                               what=f"altitude {alt_m:g}±{tol_m:g} m")

    def wait_mode(self, mode: Mode | str, sim_timeout_s: float = 10.0) -> "Vehicle":
        m = self._resolve_mode(mode)
        return self.wait_until(lambda v: v.mode == m, sim_timeout_s, what=f"mode {mode}")
