"""The compiled kernels: numba, imported when first needed, and compiled ahead of time.

The models are written once, in Python, as numba ``@njit`` functions (:func:`njit`).
numba itself costs a fresh process about 0.85 s (0.3 s to import, 0.55 s to set up its
compiler on the first call, even of a cached function: measured on the development
machine, ``benchmarks/sumo_alone.py``), as much as SUMO's whole ring session. So:

* :func:`njit` defers numba: a model module imports without it, and numba is imported
  on a kernel's first call (or when a kernel that calls it is compiled);
* ``make install`` compiles the ring's kernels ahead of time (``python -m
  hsc_cosim.aot``, numba's ``pycc``, generic code for the machine's architecture)
  into an extension module under ``_aot/`` that imports without numba.
  :func:`ahead_of_time` returns one of its functions only when the module was built
  from these sources, on this architecture, for the arguments' types; otherwise
  the caller uses the numba kernel (same code, same results: a test holds the two to
  the bit). ``HSC_COSIM_JIT=1`` forces numba.
"""

from __future__ import annotations

import functools
import importlib.util
import json
import os
import platform
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

from hsc_cosim import source_digest

AOT_DIR = Path(__file__).resolve().parents[1] / "_aot"


AOT_MODULE = "ring_kernels"


class Kernel:
    """A model function that numba compiles when it is first called (or compiled into
    another kernel); ``py_func`` is the Python function."""

    def __init__(self, fn: Callable) -> None:
        self.py_func = fn
        self._dispatcher = None
        functools.update_wrapper(self, fn)

    @property
    def dispatcher(self):
        """numba's dispatcher of the function (numba imported now)."""
        if self._dispatcher is None:
            from numba import njit as numba_njit

            _register_type()
            self._dispatcher = numba_njit(cache=True)(self.py_func)
        return self._dispatcher

    def __call__(self, *args, **kwargs):
        return _without_blas_probe(self.dispatcher, *args, **kwargs)


def njit(cache: bool = True) -> Callable[[Callable], Kernel]:
    """``@njit(cache=True)``: the function as a :class:`Kernel` (numba on first use)."""
    return Kernel


@functools.cache
def _register_type() -> None:
    """Tell numba that a :class:`Kernel` met in a compiled function is its dispatcher."""
    from numba.core import types
    from numba.extending import typeof_impl

    @typeof_impl.register(Kernel)
    def _typeof(val: Kernel, c):
        return types.Dispatcher(val.dispatcher)


def _without_blas_probe(fn: Callable, *args, **kwargs):
    """``fn(*args, **kwargs)`` with numba's BLAS probe answered "none" if it has not run yet.

    numba's first compilation (or cache load) in a process imports its array
    functions, which probe for BLAS by importing ``scipy.linalg`` (0.1-0.3 s of a
    session's start here). The chain uses no linear algebra, so the probe is told
    there is none (``sys.modules`` entry ``None``: an ``ImportError``); the entry is
    removed afterwards, so scipy imports normally later (the analysis).
    """
    name = "scipy.linalg.cython_blas"
    if name in sys.modules or "numba.np.arraymath" in sys.modules:
        return fn(*args, **kwargs)
    sys.modules[name] = None  # type: ignore[assignment]
    try:
        return fn(*args, **kwargs)
    finally:
        if sys.modules.get(name, 0) is None:
            del sys.modules[name]


def entry_point(kernel: Kernel, *args: object) -> Callable:
    """The compiled function behind a kernel already called with ``args``.

    Calling it skips the dispatcher's resolution of the argument types, which for the
    chain's named-tuple constants (:class:`hsc_cosim.models.slots.Params`, the powertrain's
    car) costs about 11 us a call, more than a ring step's whole kernel. It accepts
    only arguments of the types of ``args`` (the caller passes the same arrays every
    step); the overload is looked up by their types, so another caller's compilation
    in the same process is never taken.
    """
    d = kernel.dispatcher
    return d.overloads[tuple(d.typeof_pyval(a) for a in args)].entry_point


def type_key(value: object) -> object:
    """What numba's type of ``value`` depends on, in plain Python (no numba): arrays by
    dtype, dimensions and layout, tuples by class and items, scalars by type."""
    if isinstance(value, np.ndarray):
        return ["array", value.dtype.descr, value.ndim, bool(value.flags.c_contiguous)]
    if isinstance(value, tuple):
        return [type(value).__name__, [type_key(v) for v in value]]
    return type(value).__name__


@functools.cache
def _aot_build() -> tuple[object, dict] | None:
    if os.environ.get("HSC_COSIM_JIT") == "1":
        return None
    key_file = AOT_DIR / f"{AOT_MODULE}.json"
    try:
        key = json.loads(key_file.read_text())
    except (OSError, ValueError):
        return None
    if key.get("sources") != source_digest() or key.get("machine") != platform.machine():
        return None
    so = AOT_DIR / key.get("file", "")
    spec = importlib.util.spec_from_file_location(AOT_MODULE, so)
    if spec is None or not so.is_file():
        return None
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)  # type: ignore[union-attr]
    except ImportError:
        return None
    return module, key.get("types", {})


def ahead_of_time(kernel: Kernel, *args) -> Callable | None:
    """The ahead-of-time compiled ``kernel`` for ``args``' types, or None (not built,
    built from other sources or for other types, or ``HSC_COSIM_JIT=1``)."""
    build = _aot_build()
    if build is None:
        return None
    module, types_of = build
    name = kernel.__name__
    if types_of.get(name) != json.loads(json.dumps(type_key(args))):
        return None
    return getattr(module, name, None)
