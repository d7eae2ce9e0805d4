"""Calling the compiled cores (numba) of both processes without numba's per-call dispatch
(through the dispatcher object's own methods: simlink itself does not import numba).

A jitted function called from Python first works out the numba type of every argument to pick
its compiled version: about 0.1 µs an argument, and about 6 µs for a structured array of many
fields (the firmware's records).  :func:`entry` picks the version once, for the types of example
arguments, and returns its entry point: a plain call.  Interpreted (NUMBA_DISABLE_JIT=1), the
function itself.
"""
from __future__ import annotations

import sys
from contextlib import contextmanager
from typing import Any, Callable

_BLAS_MODULE = "scipy.linalg"


def entry(fn, *example: Any) -> Callable:
    """The compiled entry point of the jitted ``fn`` for the types of the ``example`` arguments,
    compiled or loaded from numba's cache now (``fn`` is not run).  The caller must then pass
    exactly those types: arrays of the same dtype, dimensions and layout, Python floats where
    the example has floats, ints for ints, bools for bools, tuples of floats of the same length:
    unlike the dispatcher, the entry point does not check them."""
    if not hasattr(fn, "overloads"):  # NUMBA_DISABLE_JIT=1: a plain function
        return fn
    sig = tuple(fn.typeof_pyval(a) for a in example)
    with _without_blas():
        fn.compile(sig)
    return fn.overloads[sig].entry_point


@contextmanager
def _without_blas():
    """Numba's first compile or cache load in a process imports ``numba.np.arraymath``, which
    imports scipy.linalg only to learn whether ``np.dot`` and ``np.linalg`` may be typed (BLAS):
    0.25–0.4 s of each vehicle process's start.  No kernel of this project calls BLAS, so while
    the kernels load scipy.linalg is made unimportable (numba then records "no BLAS" for this
    process: a kernel that used ``np.dot`` on arrays would fail to compile, loudly); afterwards
    ``import scipy.linalg`` works again.  Nothing is done where scipy.linalg is already loaded."""
    if _BLAS_MODULE in sys.modules:
        yield
        return
    sys.modules[_BLAS_MODULE] = None  # type: ignore[assignment]  (import → ModuleNotFoundError)
    try:
        yield
    finally:
        if sys.modules.get(_BLAS_MODULE, 0) is None:
            del sys.modules[_BLAS_MODULE]
