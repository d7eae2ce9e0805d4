"""Parameter registry: one table that every firmware block reads and the MAVLink parameter
protocol serves.

Each block declares its parameters beside its code as a tuple of :class:`ParamDef`; the
registry collects them, validates every value on load and on set (rejects, never clamps),
and notifies subscribers when a value changes so that derived coefficients are recomputed
then, never inside the tick.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Callable, Iterable

PARAM_NAME_MAX = 16


class ParamError(ValueError):
    """A parameter name or value was refused; the message says which and why."""


@dataclass(frozen=True, slots=True)
class ParamDef:
    """One parameter: name (<= 16 chars), default, inclusive range, unit, one-line description.

    ``kind`` is "float" or "int" (ints travel as MAV_PARAM_TYPE_INT32).
    """

    name: str
    default: float
    min: float
    max: float
    unit: str
    description: str
    kind: str = "float"

    def __post_init__(self) -> None:
        if not self.name or len(self.name) > PARAM_NAME_MAX or not self.name.isascii():
            raise ParamError(f"parameter name {self.name!r}: must be 1..16 ASCII characters")
        if self.kind not in ("float", "int"):
            raise ParamError(f"parameter {self.name}: kind must be 'float' or 'int'")
        if not (self.min <= self.default <= self.max):
            raise ParamError(f"parameter {self.name}: default {self.default} outside [{self.min}, {self.max}]")

    def check(self, value: float) -> float:
        """Return ``value`` converted to this parameter's kind, or raise :class:`ParamError`."""
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ParamError(f"{self.name}: {value!r} is not a number") from None
        if not math.isfinite(v):
            raise ParamError(f"{self.name}: {value!r} is not finite")
        if self.kind == "int":
            if v != round(v):
                raise ParamError(f"{self.name}: {value!r} is not an integer")
            v = float(round(v))
        if v < self.min or v > self.max:
            raise ParamError(f"{self.name}: {value!r} outside [{self.min:g}, {self.max:g}] {self.unit}".rstrip())
        return v


class ParamRegistry:
    """Ordered parameter table with validation and change notification.

    Index order (for PARAM_VALUE param_index) is the order of registration, stable for a given
    firmware build.  Subscribers registered with :meth:`subscribe` are called with the registry
    after any change to one of the names they listen to.
    """

    def __init__(self, defs: Iterable[ParamDef] = ()) -> None:
        self._defs: dict[str, ParamDef] = {}
        self._values: dict[str, float] = {}
        self._order: list[str] = []
        self._subs: list[tuple[frozenset[str] | None, Callable[["ParamRegistry"], None]]] = []
        self.rejected = 0
        self.add(defs)

    # --- declaration -------------------------------------------------------------------------
    def add(self, defs: Iterable[ParamDef]) -> None:
        """Register definitions; a name registered twice must have an identical definition."""
        for d in defs:
            old = self._defs.get(d.name)
            if old is not None:
                if old != d:
                    raise ParamError(f"parameter {d.name} declared twice with different definitions")
                continue
            self._defs[d.name] = d
            self._values[d.name] = float(d.default)
            self._order.append(d.name)

    # --- access ------------------------------------------------------------------------------
    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def __contains__(self, name: str) -> bool:
        return name in self._values

    def __len__(self) -> int:
        return len(self._order)

    def get(self, name: str) -> float:
        try:
            return self._values[name]
        except KeyError:
            raise ParamError(f"unknown parameter {name!r}") from None

    def definition(self, name: str) -> ParamDef:
        try:
            return self._defs[name]
        except KeyError:
            raise ParamError(f"unknown parameter {name!r}") from None

    def names(self) -> list[str]:
        return list(self._order)

    def index(self, name: str) -> int:
        return self._order.index(name)

    def by_index(self, i: int) -> str:
        if not 0 <= i < len(self._order):
            raise ParamError(f"parameter index {i} outside 0..{len(self._order) - 1}")
        return self._order[i]

    def values(self) -> dict[str, float]:
        return {n: self._values[n] for n in self._order}

    def changed(self) -> dict[str, float]:
        """Values that differ from their defaults (what gets persisted)."""
        return {n: v for n, v in self.values().items() if v != self._defs[n].default}

    # --- change ------------------------------------------------------------------------------
    def set(self, name: str, value: float, notify: bool = True) -> float:
        """Validate and set one value; returns the stored value. Raises ParamError (counted)."""
        d = self._defs.get(name)
        if d is None:
            self.rejected += 1
            raise ParamError(f"unknown parameter {name!r}")
        try:
            v = d.check(value)
        except ParamError:
            self.rejected += 1
            raise
        if v != self._values[name]:
            self._values[name] = v
            if notify:
                self._notify({name})
        return v

    def update(self, values: dict[str, float]) -> None:
        """Set several values atomically: all are validated first; on any error none is set."""
        checked = {}
        for name, value in values.items():
            d = self._defs.get(name)
            if d is None:
                self.rejected += 1
                raise ParamError(f"unknown parameter {name!r}")
            try:
                checked[name] = d.check(value)
            except ParamError:
                self.rejected += 1
                raise
        changed = {n for n, v in checked.items() if v != self._values[n]}
        self._values.update(checked)
        if changed:
            self._notify(changed)

    def reset(self) -> None:
        """All values back to defaults."""
        changed = {n for n in self._order if self._values[n] != self._defs[n].default}
        for n in changed:
            self._values[n] = float(self._defs[n].default)
        if changed:
            self._notify(changed)

    def subscribe(self, callback: Callable[["ParamRegistry"], None], names: Iterable[str] | None = None) -> None:
        """Call ``callback(registry)`` now and after every change to one of ``names`` (None: any)."""
        keys = None if names is None else frozenset(names)
        self._subs.append((keys, callback))
        callback(self)

    def unsubscribe_all(self) -> None:
        """Forget every subscriber (the firmware reboots and subscribes its new blocks)."""
        self._subs.clear()

    def _notify(self, changed: set[str]) -> None:
        for keys, cb in self._subs:
            if keys is None or not keys.isdisjoint(changed):
                cb(self)


def reset_to_defaults(obj) -> None:
    """Set every field of a dataclass instance (state or status struct) back to its default,
    in place, so the objects allocated once keep their identity."""
    for f in fields(obj):
        setattr(obj, f.name, f.default)
