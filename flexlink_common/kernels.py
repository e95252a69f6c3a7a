"""The numba kernels, compiled ahead of time where they can be, by numba's JIT where not.

Why: a process that calls one cached numba kernel first pays numba's import and the registry
refresh numba runs before it loads even a cached kernel, most of a loop node's start-up
(docs/performance.md, "Start-up"; docs/testing.md, "Where the CPU goes"). ``make venv`` compiles
the kernels the nodes call, for the argument types they call them with, into one extension
module (``tools/build_kernels.py``, numba's ``pycc``); a process that finds it calls those and
never imports numba.

- `kernel` replaces ``numba.njit``: the function is compiled by numba only when a call (or
  `flexlink_common.compiled_calls.compiled_for`) finds no ahead-of-time function for its
  arguments' types.
- `deferred` holds a value made on first use, for what a kernel needs only when numba compiles
  it (a numba intrinsic).

The ahead-of-time functions are used only while they are those of the sources: the build
records a hash of each kernel module's source and of the CPU it was compiled for, and a module
changed since (a pull, an edit) or another CPU makes every call go through numba's JIT again,
with a warning that says how to rebuild. ``FLEXLINK_KERNELS`` chooses: ``auto`` (the default:
ahead of time when built and current), ``jit`` (numba always), ``aot`` (ahead of time or an
error: for a check that the build is current).

Both paths are the same compiler on the same source for the same CPU; the suite checks that
they give the same results to the last bit (test/test_kernels_ahead_of_time.py).
"""
from __future__ import annotations

import functools
import hashlib
import importlib
import json
import os
import threading
import types
import warnings
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

__all__ = ["Kernel", "Deferred", "kernel", "deferred", "type_key", "ahead_of_time_status",
           "MODE_VARIABLE", "MODES", "TABLE_FILE", "EXTENSION_MODULE", "source_digest",
           "cpu_signature"]

#: The environment variable that chooses the kernels' path, and its values.
MODE_VARIABLE = "FLEXLINK_KERNELS"
MODES = ("auto", "jit", "aot")
#: The build's table (next to this module) and its extension module.
TABLE_FILE = Path(__file__).with_name("_kernels_aot.json")
EXTENSION_MODULE = "flexlink_common._kernels_aot"
#: The folder the table's source paths are relative to (the packages' parent).
_SOURCE_ROOT = Path(__file__).resolve().parents[1]
_INT64_MIN, _INT64_MAX = -2 ** 63, 2 ** 63 - 1
#: Held while numba compiles a kernel (a thread pool's threads may call one at once). Re-entrant:
#: a kernel's compilation compiles the kernels it calls.
_COMPILING = threading.RLock()


def type_key(args: Sequence[Any]) -> tuple[str, ...] | None:
    """The numba types of ``args`` as strings, or None when one is of a type the ahead-of-time
    functions are never built for.

    The same types as ``numba.typeof`` (the suite checks it against numba): a float is
    ``"f8"``, a bool ``"b1"``, an int ``"i8"``; an array ``"<dtype>:<ndim><layout>"`` with
    numba's layout (``C`` when C-contiguous, else ``F`` when Fortran-contiguous, else ``A``) and
    ``r`` appended when it is read-only. A numpy scalar, a misaligned or byte-swapped array, an
    int beyond int64 and anything else give None.
    """
    key = []
    for a in args:
        t = type(a)
        if t is float:
            key.append("f8")
        elif t is bool:
            key.append("b1")
        elif t is int:
            if not _INT64_MIN <= a <= _INT64_MAX:
                return None
            key.append("i8")
        elif t is np.ndarray:
            flags, dtype = a.flags, a.dtype
            if not flags.aligned or not dtype.isnative or dtype.kind not in "biuf":
                return None
            layout = "C" if flags.c_contiguous else "F" if flags.f_contiguous else "A"
            key.append(f"{dtype.str[1:]}:{a.ndim}{layout}{'' if flags.writeable else 'r'}")
        else:
            return None
    return tuple(key)


def source_digest(path: Path) -> str:
    """SHA-256 of a file's bytes (the build's record of a kernel module's source)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def cpu_signature() -> str:
    """What the compiled code depends on of the CPU: its model and feature flags (Linux's
    /proc/cpuinfo), hashed; the machine's architecture elsewhere."""
    import platform
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        text = ""
    lines = [line.split(":", 1)[1].strip() for line in text.splitlines()
             if line.split(":", 1)[0].strip() in ("model name", "flags", "Features")][:2]
    return hashlib.sha256("\n".join([platform.machine(), *lines]).encode()).hexdigest()[:16]


@functools.lru_cache(maxsize=None)
def _table() -> tuple[dict[str, dict[tuple, Callable]], str]:
    """``(kernel name -> {type key: function}, status)`` of this process, made once.

    The status says which path the kernels take and why ("ahead of time", or why not).
    """
    mode = os.environ.get(MODE_VARIABLE, "auto")
    if mode not in MODES:
        raise ValueError(f"{MODE_VARIABLE}={mode!r}: must be one of {', '.join(MODES)}")
    if mode == "jit":
        return {}, f"numba's JIT ({MODE_VARIABLE}=jit)"
    table, reason = _current_table()
    if reason is None:
        try:
            extension = importlib.import_module(EXTENSION_MODULE)
        except ImportError as exc:
            reason = f"its extension module does not load ({exc})"
    if reason is not None:
        if mode == "aot":
            raise RuntimeError(f"{MODE_VARIABLE}=aot: the ahead-of-time kernels cannot be used: "
                               f"{reason}; `make venv` builds them")
        if table is not None:       # built, but not for these sources, this CPU or this Python
            warnings.warn(f"flexlink: the ahead-of-time kernels are not used, {reason}: numba "
                          "compiles them at each process's start-up; `make venv` rebuilds "
                          "them", RuntimeWarning, stacklevel=3)
        return {}, f"numba's JIT ({reason})"
    functions = {name: {tuple(key): getattr(extension, symbol) for symbol, key in exports}
                 for name, exports in table["kernels"].items()}
    return functions, "ahead of time"


def _current_table() -> tuple[dict | None, str | None]:
    """The build's table (None if there is none) and why it cannot be used (None if it can:
    made from these sources, for this CPU)."""
    try:
        table = json.loads(TABLE_FILE.read_text())
    except FileNotFoundError:
        return None, "they are not built"
    except (OSError, ValueError) as exc:
        return {}, f"its table {TABLE_FILE.name} is unreadable ({exc})"
    for relative, digest in table.get("sources", {}).items():
        try:
            now = source_digest(_SOURCE_ROOT / relative)
        except OSError:
            now = None
        if now != digest:
            return table, f"{relative} has changed since they were built"
    if table.get("cpu") != cpu_signature():
        return table, "they were built for another CPU"
    return table, None


def ahead_of_time_status() -> str:
    """Which path this process's kernels take: "ahead of time", or numba's JIT and why."""
    return _table()[1]


class Kernel:
    """A numba-compiled function (`kernel`'s result): called, it runs the ahead-of-time
    function built for its arguments' types if there is one and numba has not compiled it in
    this process, else numba's dispatcher (compiled, or loaded from numba's cache, on first
    use).

    Attributes
    ----------
    py_func : function
        The Python source function.
    options : dict
        ``numba.njit``'s options.
    name : str
        ``module.qualname``, the build table's key.
    """

    def __init__(self, py_func: Callable, options: dict):
        self.py_func = py_func
        self.options = dict(options)
        self.name = f"{py_func.__module__}.{py_func.__qualname__}"
        self._dispatcher = None
        self._materializing = False
        functools.update_wrapper(self, py_func)

    def __repr__(self) -> str:
        return f"<Kernel {self.name}>"

    @property
    def dispatcher(self):
        """numba's dispatcher of the function (importing numba, on first use)."""
        if self._dispatcher is None:
            with _COMPILING:
                if self._dispatcher is None:
                    if self._materializing:
                        raise RuntimeError(f"{self.name}: a kernel cannot call itself")
                    self._materializing = True
                    try:
                        import numba
                        self._dispatcher = numba.njit(**self.options)(self.compilable())
                    finally:
                        self._materializing = False
        return self._dispatcher

    def compilable(self) -> Callable:
        """The function as numba compiles it: a copy of ``py_func`` whose globals have each
        kernel it calls as that kernel's dispatcher and each `Deferred` as its value (numba
        types a callee by what the global holds)."""
        f = self.py_func
        g = dict(f.__globals__)
        for name in f.__code__.co_names:
            value = g.get(name)
            if isinstance(value, Kernel):
                g[name] = value.dispatcher
            elif isinstance(value, Deferred):
                g[name] = value.value
        copy = types.FunctionType(f.__code__, g, f.__name__, f.__defaults__, f.__closure__)
        copy.__qualname__, copy.__module__, copy.__doc__ = f.__qualname__, f.__module__, f.__doc__
        copy.__kwdefaults__ = f.__kwdefaults__
        return copy

    def ahead_of_time(self, args: Sequence[Any]) -> Callable | None:
        """The ahead-of-time function for the types of ``args``, or None (none built for
        them, none built, or not current). Like numba's compiled function, it converts its
        arguments without checking their types: call it only with arguments of these types."""
        functions = _table()[0].get(self.name)
        if not functions:
            return None
        key = type_key(args)
        return None if key is None else functions.get(key)

    def get_overload(self, signature: tuple):
        """numba's compiled function for ``signature`` (numba types; KeyError if none)."""
        return self.dispatcher.get_overload(signature)

    def __call__(self, *args):
        if self._dispatcher is None:
            entry = self.ahead_of_time(args)
            if entry is not None:
                return entry(*args)
        return self.dispatcher(*args)


def kernel(**options) -> Callable[[Callable], Kernel]:
    """``@kernel(cache=True, fastmath=False)``: ``numba.njit`` with these options, compiled
    ahead of time where built (`Kernel`)."""
    def decorate(py_func: Callable) -> Kernel:
        return Kernel(py_func, options)
    return decorate


class Deferred:
    """A value made by ``factory()`` on first use (`value`), e.g. a numba intrinsic, which
    needs numba at its definition, for a kernel that needs it only when numba compiles it."""

    _UNSET = object()

    def __init__(self, factory: Callable[[], Any]):
        self._factory = factory
        self._value = self._UNSET

    @property
    def value(self) -> Any:
        if self._value is self._UNSET:
            self._value = self._factory()
        return self._value


def deferred(factory: Callable[[], Any]) -> Deferred:
    """``Deferred(factory)``: usable as a decorator on the factory."""
    return Deferred(factory)
