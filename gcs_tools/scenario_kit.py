"""What a scenario is: its script, parameters and checks (:class:`Scenario`), and what its
script records besides telemetry (:class:`Context`).  The scenarios themselves are in
``gcs_tools.scenarios`` (the report's experiments) and ``gcs_tools.nav_scenarios`` (navigation)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable


@dataclass
class Scenario:
    name: str
    description: str
    fly: Callable  # fly(vehicle, ctx) -> None
    params: dict = field(default_factory=dict)
    airframe_toml: str | None = None
    extra_args: tuple = ()
    expect: Callable | None = None  # expect(metrics) -> [(ok, text)]
    extra_metrics: Callable | None = None  # extra_metrics(log, ctx) -> dict, merged into the metrics


@dataclass
class Context:
    """What a scenario script records besides telemetry: its phases and checks."""

    marks: dict = field(default_factory=dict)  # name -> sim time (s)
    checks: list = field(default_factory=list)  # (ok, text)
    info: dict = field(default_factory=dict)
    recorder: object = None  # the scenario's MavlinkRecorder (set_plan draws a plan)

    progress: Callable[[str], None] | None = None

    def mark(self, v, name: str) -> None:
        self.marks[name] = v.clock_time_s

    def say(self, v, text: str) -> None:
        if self.progress is not None:
            self.progress(f"[{v.clock_time_s:6.1f} s] {text}")

    def check(self, ok: bool, text: str) -> None:
        self.checks.append((bool(ok), text))
