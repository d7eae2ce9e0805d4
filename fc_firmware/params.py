"""Parameter registry: one table that every firmware block reads and the MAVLink parameter
protocol serves.

Each block declares its parameters beside its code as a tuple of :class:`ParamDef`; the
registry collects them, validates every value on load and on set (rejects, never clamps),
and notifies subscribers when a value changes so that derived coefficients are recomputed
then, never inside the tick.

Each default is written once, in the block's table.  The block's frozen params dataclass
(SI units, rad) declares each field with :class:`ParamFields`: a reader ``reg -> value``
whose result on the table's defaults is the field's default and whose result on a registry is
what :meth:`RegistryParams.from_registry` builds, so ``XParams() ==
XParams.from_registry(ParamRegistry(PARAMS))`` by construction.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field, fields
from typing import Any, Self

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


_READ = "read"  # field metadata key: the field's reader, reg -> value


def flag(value: float) -> bool:
    """An int 0/1 parameter as a bool."""
    return value >= 0.5


class ParamFields:
    """Field declarations for a block's params dataclass, bound to its ParamDef table::

        _P = ParamFields(PARAMS)
        kp: float = _P("ATT_KP")                        # the value as it is
        max_rp: float = _P("RATE_MAX_RP", math.radians)  # converted (deg -> rad)
        roll: PidParams = _P.read(lambda reg: PidParams.from_registry(reg, "RATE_RLL"))

    A field's default is its reader applied to the table's defaults (as floats, as the registry
    stores them), so it is the same value ``from_registry`` gives on a fresh registry.
    """

    __slots__ = ("defaults",)

    def __init__(self, defs: Iterable[ParamDef]) -> None:
        self.defaults: dict[str, float] = {d.name: float(d.default) for d in defs}

    def __call__(self, name: str, conv: Callable[[float], Any] | None = None) -> Any:
        """A field holding parameter ``name`` (``conv`` applied, if given)."""
        if name not in self.defaults:
            raise ParamError(f"parameter {name!r} is not in this table")
        if conv is None:
            return self.read(lambda reg: reg[name])
        return self.read(lambda reg: conv(reg[name]))

    def read(self, read: Callable[[Mapping[str, float]], Any]) -> Any:
        """A field built by ``read(reg)`` from any parameters of the table."""
        return field(default=read(self.defaults), metadata={_READ: read})


class RegistryParams:
    """Base of a block's frozen params dataclass whose every field is declared with
    :class:`ParamFields`."""

    __slots__ = ()

    @classmethod
    def from_registry(cls, reg: ParamRegistry | Mapping[str, float]) -> Self:
        """The params the registry's current values give (each field's reader applied)."""
        return cls(**{f.name: f.metadata[_READ](reg) for f in fields(cls)})


def reset_to_defaults(obj) -> None:
    """Set every field of a dataclass instance (state or status struct) back to its default,
    in place, so the objects allocated once keep their identity."""
    for f in fields(obj):
        setattr(obj, f.name, f.default)
