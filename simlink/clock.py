"""The plant side of SIM_CLOCK (``simlink.protocol.SIM_CLOCK``): what one request does to the
simulated clock.  One set of rules for the plant shell, the world of many vehicles and the
in-process link, which differ only in how they answer.

:class:`ClockRules` is a mixin over three attributes of its host: ``held`` (the clock stands),
``hold_requested`` (hold at the end of the frame in progress) and ``run_until_us`` (hold when
simulated time reaches it, µs; None: run freely)."""
from __future__ import annotations

import math

from simlink.protocol import CLOCK_HOLD, CLOCK_RUN, CLOCK_RUN_UNTIL

# what the host does after :meth:`ClockRules.apply_clock`
ACK_NOW = "ack"          # already held: ACCEPTED (progress 100) now
HOLD_PENDING = "pending"  # a hold at the end of the frame in progress: ACCEPTED then
HELD_NOW = "held"        # run-until at or before the last finished frame: held now, ACCEPTED now
RUN = "run"              # the clock runs (to run_until_us, or freely): resume; no ACCEPTED ack
                         # (the FC's IN_PROGRESS is the only answer)
DENY = "deny"            # not a request this clock takes: DENIED


class ClockRules:
    held: bool
    hold_requested: bool
    run_until_us: int | None

    def apply_clock(self, mode: float, run_until_s: float, last_done_us: int) -> str:
        """One SIM_CLOCK request (param1 mode, param2 run-until time in simulated s) against the
        last finished frame at ``last_done_us``: the new state, and what to do (the constants
        above).  The host sets ``held = False`` itself when it resumes on RUN."""
        if mode == CLOCK_HOLD:
            if self.held:
                return ACK_NOW
            self.hold_requested = True
            self.run_until_us = None
            return HOLD_PENDING
        if mode == CLOCK_RUN_UNTIL and math.isfinite(run_until_s):
            until = int(round(run_until_s * 1e6))
            if until <= last_done_us:
                self.held = True
                self.run_until_us = None
                return HELD_NOW
            self.run_until_us = until
            self.hold_requested = False
            return RUN
        if mode == CLOCK_RUN:
            self.run_until_us = None
            self.hold_requested = False
            return RUN
        return DENY
