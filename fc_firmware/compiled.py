"""The firmware's compiled core: numba's ``njit`` with its on-disk cache, and the structs the
compiled blocks work on as one-element numpy record arrays.

One source: a block is written once, in the subset numba compiles, on records whose fields are
named as the dataclass that declares them (field names, types and defaults come from it), so
``s.qw`` reads the same compiled and interpreted.  ``NUMBA_DISABLE_JIT=1`` runs the same source
in the interpreter, for debugging (numpy records are slow there, but the numbers are the same).
Compiled code calls only compiled functions: a plain helper shared with Python callers is
compiled where it is used with :func:`jit` (``_dcm = jit(dcm)``), not copied.  Python calls a
block through its :func:`entry` point (``simlink.jit``), made at import with example arguments:
importing a block compiles it (10–20 s for the firmware's, once; then about 0.5 s from numba's
cache in __pycache__).

Numba's cache checks only the source file of the function called from Python: after editing a
block in another file (a helper it calls), touch the file of the entry point, or delete the
``*.nbi``/``*.nbc`` files in ``fc_firmware/**/__pycache__``.
"""
from __future__ import annotations

import functools
import operator
import types
from dataclasses import fields
from typing import Any, Callable

import numpy as np
from numba import config, njit

from simlink.jit import entry  # noqa: F401 (the firmware's blocks take it from here)

INTERPRETED = bool(config.DISABLE_JIT)   # NUMBA_DISABLE_JIT=1: the same source, interpreted
_DTYPES = {"float": np.float64, "bool": np.bool_, "int": np.int64}


def jit(fn: Callable | None = None, uses: dict | None = None, **kw: Any):
    """``numba.njit(cache=True, **kw)``, as a decorator (``@jit``, ``@jit(inline="always")``) or
    applied to an existing function (``jit(dcm)``).  ``uses`` maps the names of plain functions
    that ``fn`` calls to their compiled twins (``jit(latlon_rad_to_ned, uses={"wrap_pi": ...})``):
    the compiled ``fn`` calls those, the plain one is left as it is."""
    if fn is None:
        return lambda f: jit(f, uses, **kw)
    if uses:
        fn = types.FunctionType(fn.__code__, {**fn.__globals__, **uses}, fn.__name__, fn.__defaults__,
                                fn.__closure__)
    return njit(cache=True, **kw)(fn)


@functools.cache
def record_dtype(cls: type) -> np.dtype:
    """The numpy dtype of a dataclass whose fields are float, bool or int (annotation names);
    one dtype object per class (``arr.dtype is record_dtype(cls)`` tells an array's kind)."""
    out = []
    for f in fields(cls):
        t = f.type if isinstance(f.type, str) else f.type.__name__
        if t not in _DTYPES:
            raise TypeError(f"{cls.__name__}.{f.name}: type {t} has no record field type")
        out.append((f.name, _DTYPES[t]))
    return np.dtype(out)


def new_record(cls: type, values: object | None = None, n: int = 1) -> np.ndarray:
    """A one-element (or ``n``-element) structured array of ``cls``'s fields, at their defaults
    (or copied from the dataclass instance ``values``): what compiled code takes (``s = S[0]``;
    ``s.qw``); ``arr[i:i + 1]`` is a one-element view of element i.  A plain
    ndarray, not a recarray: numba's dispatcher takes those in about 1 µs, a recarray in ~10.
    Interpreted (NUMBA_DISABLE_JIT=1) it is a recarray, whose records have the same attributes."""
    arr = np.zeros(n, dtype=record_dtype(cls))
    if INTERPRETED:
        arr = arr.view(np.recarray)
    if values is None:
        reset_record(arr, cls)
    else:
        copy_into(arr, values)
    return arr


def struct(arr: np.ndarray):
    """Python's view of the record of a one-element structured array: an object whose attributes
    are its fields (``struct(S).qw = 1.0`` writes into ``S``; reads give Python floats, bools
    and ints), about 0.1 µs a read (through a memoryview of the field's bytes) and 0.3 µs a
    write: for code outside the compiled tick."""
    return _accessor(arr.dtype)(arr)


_ACCESSORS: dict = {}
_FORMATS = {"f": "d", "b": "?", "i": "q"}  # numpy dtype kind → memoryview format (float64, bool, int64)


def _accessor(dtype: np.dtype) -> type:
    cls = _ACCESSORS.get(dtype)
    if cls is not None:
        return cls
    names = dtype.names
    spans = [(dtype.fields[n][1], dtype.fields[n][0].itemsize, _FORMATS[dtype.fields[n][0].kind]) for n in names]

    def __init__(self, arr: np.ndarray) -> None:
        raw = memoryview(np.ndarray.view(arr[:1], np.uint8))
        object.__setattr__(self, "_v", tuple(arr[n] for n in names))
        object.__setattr__(self, "_m", tuple(raw[o:o + size].cast(fmt) for o, size, fmt in spans))
        object.__setattr__(self, "dtype", arr.dtype)

    def __repr__(self) -> str:
        return "struct(" + ", ".join(f"{n}={m[0]!r}" for n, m in zip(names, self._m)) + ")"

    ns = {"__slots__": ("_v", "_m", "dtype"), "__init__": __init__, "__repr__": __repr__}
    for i, n in enumerate(names):
        ns[n] = property(lambda self, i=i: self._m[i][0],
                         lambda self, value, i=i: self._v[i].__setitem__(0, value))
    cls = type("Struct", (), ns)
    _ACCESSORS[dtype] = cls
    return cls


def StatusView(rec, **parts):  # noqa: N802 (made like a class, as it was one)
    """A block's status as Python reads it: named parts (a PID's status per axis, say) as
    read-only attributes, and every other attribute read from, and written to, the block's output
    record as on ``rec`` (a :func:`struct` view): ``StatusView(rec, roll=pid_roll.status)``,
    ``view.roll.p``, ``view.sat_count``.  Its class is the record's accessor with the parts added
    (one class per record type and part names): a part is read by a C-level getter and a field
    by the record's own property, without a Python ``__getattr__`` (0.9 µs a read before)."""
    base = type(rec)
    names = tuple(parts)
    for n in names:
        if hasattr(base, n):
            raise ValueError(f"{n}: a field of the record, not a part")
    cls = _VIEWS.get((base, names))
    if cls is None:
        ns = {"__slots__": tuple("_part_" + n for n in names)}
        for n in names:
            ns[n] = property(operator.attrgetter("_part_" + n), doc=f"the status of part {n}")
        cls = _VIEWS[(base, names)] = type("StatusView", (base,), ns)
    view = object.__new__(cls)
    for slot in base.__slots__:  # the record's accessor: the same record
        object.__setattr__(view, slot, getattr(rec, slot))
    for n, part in parts.items():
        object.__setattr__(view, "_part_" + n, part)
    return view


_VIEWS: dict = {}


def reset_record(arr: np.ndarray, cls: type) -> None:
    """Every field of every element back to its dataclass default, in place."""
    for f in fields(cls):
        arr[f.name] = f.default


def copy_into(arr: np.ndarray, values: object) -> None:
    """Every field of the dataclass instance ``values`` into the record, in place."""
    for f in fields(values):
        arr[f.name] = getattr(values, f.name)

