"""Fault injection for the plant: a motor losing thrust, a sensor failing, at a given time.

Spec strings (command line ``--fault SPEC``, repeatable; client library via SIM_FAULT):
  motorN=E@T      motor N (1..4) efficiency E (0..1: fraction of thrust and torque) from T s
  gyro_stuck@T    the gyro output freezes at its last value from T s
  baro_frozen@T   the barometer output freezes from T s
  gps_lost@T      no more GPS samples from T s
  clear@T         every fault removed at T s
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from simlink.protocol import FAULT_KINDS as KINDS  # index = SIM_FAULT param1


class FaultError(ValueError):
    """A fault spec that cannot be parsed; the message says which part."""


@dataclass(frozen=True)
class Fault:
    t_s: float
    kind: str
    motor: int = 0  # 1..4 for kind "motor"
    value: float = 1.0

    def apply(self, plant) -> None:
        f = plant.faults
        if self.kind == "motor":
            plant.efficiency[self.motor - 1] = self.value
        elif self.kind == "gyro_stuck":
            f.gyro_stuck = True
        elif self.kind == "baro_frozen":
            f.baro_frozen = True
        elif self.kind == "gps_lost":
            f.gps_lost = True
        elif self.kind == "clear":
            f.gyro_stuck = f.baro_frozen = f.gps_lost = False
            plant.efficiency[:] = [1.0] * 4


def make_fault(t_s: float, kind: str, value: float = 1.0, motor: int = 0) -> Fault:
    """Validated Fault; raises FaultError."""
    if not (math.isfinite(t_s) and t_s >= 0.0):
        raise FaultError(f"fault time {t_s!r}: must be a finite time >= 0 s")
    if kind not in KINDS:
        raise FaultError(f"fault kind {kind!r}: not one of {', '.join(KINDS)}")
    if kind == "motor":
        if motor not in (1, 2, 3, 4):
            raise FaultError(f"motor fault: motor {motor!r} is not 1..4")
        if not (math.isfinite(value) and 0.0 <= value <= 1.0):
            raise FaultError(f"motor fault: efficiency {value!r} outside 0..1")
    return Fault(float(t_s), kind, int(motor), float(value))


def parse_fault(spec: str) -> Fault:
    """'motor2=0.5@30', 'gyro_stuck@20', ... → Fault (see the module docstring)."""
    what, sep, when = spec.strip().partition("@")
    if not sep:
        raise FaultError(f"fault {spec!r}: missing '@TIME' (e.g. motor2=0.5@30)")
    try:
        t = float(when)
    except ValueError:
        raise FaultError(f"fault {spec!r}: time {when!r} is not a number") from None
    if what.startswith("motor"):
        name, eq, val = what.partition("=")
        if not eq:
            raise FaultError(f"fault {spec!r}: motor faults need '=EFFICIENCY' (e.g. motor2=0.5@30)")
        try:
            motor, value = int(name[5:]), float(val)
        except ValueError:
            raise FaultError(f"fault {spec!r}: expected motorN=E with N 1..4 and E 0..1") from None
        return make_fault(t, "motor", value, motor)
    return make_fault(t, what)
