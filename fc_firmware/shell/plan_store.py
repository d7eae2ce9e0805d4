"""The plans of the FC process: the per-instance store ``<state-dir>/plans-<I>.json`` of the
mission, fence and rally points uploaded over MAVLink (written atomically after every change,
like the parameters: see :mod:`fc_firmware.shell.state_files`)."""
from __future__ import annotations

import os
from pathlib import Path

from fc_firmware.navigator.plan import PlanError, PlanSet
from fc_firmware.shell.state_files import remove_stale_temps, set_aside, wipe, write_atomic


class PlanStore:
    """The persisted plans of one instance (JSON, atomic writes)."""

    def __init__(self, state_dir: str | os.PathLike, instance: int) -> None:
        self.dir = Path(state_dir)
        self.path = self.dir / f"plans-{instance}.json"

    def wipe(self) -> bool:
        return wipe(self.path)

    def load(self) -> tuple[PlanSet, str | None]:
        """Returns (plans, problem): a corrupt file is renamed aside (``.corrupt-N``), the plans
        are then empty and problem says so.  Temporary files of interrupted saves are removed."""
        remove_stale_temps(self.path)
        if not self.path.exists():
            return PlanSet(), None
        try:
            return PlanSet.from_json(self.path.read_text(encoding="utf-8")), None
        except (OSError, PlanError, UnicodeDecodeError) as e:
            aside = set_aside(self.path)
            return PlanSet(), f"stored plans {self.path} unreadable ({e}); moved to {aside}; no plans"

    def save(self, plans: PlanSet) -> None:
        if plans.empty():
            self.wipe()  # nothing stored is nothing to read back
            return
        write_atomic(self.path, plans.to_json())
