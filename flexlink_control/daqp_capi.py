"""DAQP's C API without its Python wrapper: a ctypes mirror of the 0.11.0 structs, the loader
and the lifetime of one workspace.

Why: per MPC step ``daqp.Model.update`` and ``Model.solve`` cost ~8 us of Python (an
``np.ascontiguousarray`` and a memoryview re-binding per argument, a dict and two array copies
per result) around ~1 us of C solve. Here the problem's arrays are allocated once at fixed
addresses, written in place, and the two C calls per step (``daqp_update_ldp``, ``daqp_solve``)
take their addresses: from Python through ctypes (`CWorkspace.update`, `CWorkspace.solve`) or,
with no Python at all, from a compiled kernel (`flexlink_control.mpc_step_kernels`) through
`call_update_ldp` and `call_solve`.

The struct layouts are those of DAQP 0.11.0's ``types.h`` and ``api.h`` (the wheel exports the C
symbols from its extension module); they are version specific, so `load` refuses any other
installed version (`DAQPVersionError`), and the callers fall back to ``daqp.Model``.
"""
from __future__ import annotations

import ctypes
import importlib.metadata
from ctypes import POINTER, c_double, c_int, c_void_p

import numpy as np

from flexlink_common.kernels import deferred

__all__ = ["SUPPORTED_VERSION", "DAQPVersionError", "DAQPProblem", "DAQPSettings",
           "DAQPResult", "DAQPWorkspace", "CLibrary", "CWorkspace", "load", "call_update_ldp",
           "call_solve", "RESULT_EXITFLAG", "RESULT_ITER", "RESULT_WORDS", "UPDATE_RINV",
           "UPDATE_M", "UPDATE_V", "UPDATE_D", "UPDATE_SENSE"]

#: The DAQP release whose struct layout this module mirrors.
SUPPORTED_VERSION = "0.11.0"

# constants.h: default settings the layout check reads back.
_DEFAULT_ITER_LIMIT, _DEFAULT_CYCLE_TOL = 10000, 10
# constants.h: the parts of the LDP that daqp_update_ldp recomputes.
UPDATE_RINV, UPDATE_M, UPDATE_V, UPDATE_D, UPDATE_SENSE = 1, 2, 4, 8, 16


class DAQPVersionError(RuntimeError):
    """The installed DAQP is not the release whose struct layout is mirrored here."""


class DAQPProblem(ctypes.Structure):
    """``DAQPProblem`` (types.h): min 1/2 x'Hx + f'x s.t. blower <= [x[:ms]; A x] <= bupper."""

    _fields_ = [("n", c_int), ("m", c_int), ("ms", c_int),
                ("H", c_void_p), ("f", c_void_p), ("A", c_void_p),
                ("bupper", c_void_p), ("blower", c_void_p), ("sense", c_void_p),
                ("break_points", c_void_p), ("nh", c_int), ("problem_type", c_int)]


class DAQPSettings(ctypes.Structure):
    """``DAQPSettings`` (types.h)."""

    _fields_ = [("primal_tol", c_double), ("dual_tol", c_double), ("zero_tol", c_double),
                ("pivot_tol", c_double), ("progress_tol", c_double),
                ("cycle_tol", c_int), ("iter_limit", c_int), ("fval_bound", c_double),
                ("eps_prox", c_double), ("eta_prox", c_double), ("rho_soft", c_double),
                ("rel_subopt", c_double), ("abs_subopt", c_double), ("sing_tol", c_double),
                ("refactor_tol", c_double), ("time_limit", c_double), ("w_soft", c_double),
                ("eq_reduction", c_int), ("presolve", c_int)]


class DAQPResult(ctypes.Structure):
    """``DAQPResult`` (api.h); ``x`` and ``lam`` point to caller-owned arrays."""

    _fields_ = [("x", c_void_p), ("lam", c_void_p), ("fval", c_double),
                ("soft_slack", c_double), ("exitflag", c_int), ("iter", c_int),
                ("nodes", c_int), ("solve_time", c_double), ("setup_time", c_double)]


#: Indices of the result's exit flag and iteration count in `CWorkspace.result_words`.
RESULT_EXITFLAG = DAQPResult.exitflag.offset // 4
RESULT_ITER = DAQPResult.iter.offset // 4
#: Length of the result struct in int32 words (it is a multiple of 8 bytes).
RESULT_WORDS = ctypes.sizeof(DAQPResult) // 4

_P = c_void_p  # pointers this module never follows


class DAQPWorkspace(ctypes.Structure):
    """``DAQPWorkspace`` (types.h), complete (it is allocated here, so its size must match);
    only ``n``, ``m``, ``ms``, ``sense`` and ``settings`` are read."""

    _fields_ = [("qp", _P), ("n", c_int), ("m", c_int), ("ms", c_int),
                ("M", _P), ("dupper", _P), ("dlower", _P), ("Rinv", _P), ("v", _P),
                ("sense", _P), ("scaling", _P), ("RinvD", _P),
                ("x", _P), ("xold", _P), ("lam", _P), ("lam_star", _P), ("u", _P),
                ("fval", c_double), ("L", _P), ("D", _P), ("xldl", _P), ("zldl", _P),
                ("reuse_ind", c_int), ("WS", _P), ("n_active", c_int), ("iterations", c_int),
                ("sing_ind", c_int), ("prox_mask", _P), ("n_prox", c_int),
                ("soft_slack", c_double), ("settings", POINTER(DAQPSettings)), ("bnb", _P),
                ("outer_iter", c_int), ("hierarchy", _P), ("avi", _P), ("eq", _P),
                ("timer", _P), ("Mu", _P), ("rho_ls", _P), ("rho_us", _P), ("w_ls", _P),
                ("w_us", _P), ("state", c_int)]


class CLibrary:
    """The C functions of DAQP's extension module, with their prototypes.

    Attributes
    ----------
    update_ldp_address, solve_address : int
        Addresses of ``daqp_update_ldp`` and ``daqp_solve`` for `call_update_ldp` and
        `call_solve`.
    """

    def __init__(self, path: str) -> None:
        lib = ctypes.CDLL(path)
        w, pw = POINTER(DAQPWorkspace), POINTER(DAQPProblem)

        def proto(name, restype, *argtypes):
            fn = getattr(lib, name)
            fn.restype, fn.argtypes = restype, list(argtypes)
            return fn

        self.allocate_daqp_settings = proto("allocate_daqp_settings", None, w)
        self.daqp_default_settings = proto("daqp_default_settings", None, POINTER(DAQPSettings))
        self.setup_daqp_main = proto("setup_daqp_main", c_int, pw, w, POINTER(c_double), c_int)
        self.daqp_update_ldp = proto("daqp_update_ldp", c_int, c_int, w, pw)
        self.daqp_solve = proto("daqp_solve", None, POINTER(DAQPResult), w)
        self.free_daqp_workspace = proto("free_daqp_workspace", None, w)
        self.free_daqp_ldp = proto("free_daqp_ldp", None, w)
        self.update_ldp_address = ctypes.cast(self.daqp_update_ldp, c_void_p).value
        self.solve_address = ctypes.cast(self.daqp_solve, c_void_p).value


_LIBRARY: CLibrary | None = None


def load() -> CLibrary:
    """DAQP's C functions (loaded once).

    Raises
    ------
    DAQPVersionError
        If the installed DAQP is not `SUPPORTED_VERSION` (the struct layouts differ between
        releases: a mismatch would corrupt memory rather than fail).
    """
    global _LIBRARY
    if _LIBRARY is None:
        version = importlib.metadata.version("daqp")
        if version != SUPPORTED_VERSION:
            raise DAQPVersionError(f"daqp {version} is installed; the C-API mirror is for "
                                   f"{SUPPORTED_VERSION} only (its struct layout)")
        import daqp

        _LIBRARY = CLibrary(daqp.__file__)
    return _LIBRARY


class CWorkspace:
    """One DAQP workspace set up for a fixed-size QP, its data at fixed addresses.

    The problem is DAQP's: min 1/2 x'Hx + f'x s.t. blower <= [x[:ms]; A x] <= bupper, with
    ``ms = len(bupper) - len(A)`` simple bounds. Write new data into ``f``, ``bupper``,
    ``blower`` (and ``sense``) in place, then `update` with the matching mask and `solve`;
    the solution is in ``x`` and ``lam`` (DAQP's duals: > 0 at an active upper bound).

    Parameters
    ----------
    H : ndarray, shape (n, n)
        Hessian, positive definite.
    f : ndarray, shape (n,)
    A : ndarray, shape (m - ms, n)
        General constraint rows.
    bupper, blower : ndarray, shape (m,)
        Bounds, simple bounds first; "none" is +-1e30.
    sense : ndarray of int, shape (m,)
        DAQP's constraint states (0: inactive inequality).
    iter_limit : int
        Iteration budget per solve.
    time_limit : float
        Time budget per solve [s], 0 for DAQP's default (none).

    Raises
    ------
    ValueError
        On bad shapes, or when DAQP's set-up fails (e.g. a Hessian that is not positive
        definite).
    DAQPVersionError
        See `load`; also when the set-up workspace does not read back as the mirrored layout
        (its sizes, DAQP's default settings).
    """

    def __init__(self, H, f, A, bupper, blower, sense, *, iter_limit: int,
                 time_limit: float = 0.0) -> None:
        self._open = False   # nothing of DAQP's to free yet (close() and __del__ check it)
        self._lib = lib = load()
        self.H = np.array(H, dtype=np.float64, order="C")
        self.A = np.array(A, dtype=np.float64, order="C")
        f, bupper, blower = (np.asarray(v, dtype=np.float64) for v in (f, bupper, blower))
        sense = np.asarray(sense)
        n = self.H.shape[0] if self.H.ndim == 2 else -1
        if self.H.shape != (n, n) or f.shape != (n,):
            raise ValueError(f"daqp: H must be (n, n) and f (n,), got {self.H.shape}, {f.shape}")
        m = bupper.shape[0] if bupper.ndim == 1 else -1
        if self.A.ndim != 2 or self.A.shape[1] != n or not 0 <= m - self.A.shape[0] <= n:
            raise ValueError(f"daqp: A must be (m - ms, {n}) with 0 <= ms <= n, got "
                             f"{self.A.shape} for m = {m}")
        if blower.shape != (m,) or sense.shape != (m,):
            raise ValueError(f"daqp: blower and sense must have shape ({m},), got "
                             f"{blower.shape}, {sense.shape}")
        # The per-solve data in two buffers (compiled code takes them as two arguments):
        # floats = [f (n), bupper (m), blower (m), x (n), lam (m)], ints =
        # [the DAQPResult struct (RESULT_WORDS words), sense (m)].
        self.floats = np.zeros(2 * n + 3 * m)
        self.f, self.bupper, self.blower, self.x, self.lam = np.split(
            self.floats, np.cumsum([n, m, m, n]))
        self.f[:], self.bupper[:], self.blower[:] = f, bupper, blower
        self.ints = np.zeros(RESULT_WORDS + m, dtype=np.int32)
        self.result_words, self.sense = self.ints[:RESULT_WORDS], self.ints[RESULT_WORDS:]
        self.sense[:] = sense
        self.n, self.m, self.ms = n, m, m - self.A.shape[0]
        ptr = lambda a: a.ctypes.data if a.size else None  # noqa: E731 - DAQP takes NULL for empty
        self.problem = DAQPProblem(n, m, self.ms, ptr(self.H), ptr(self.f), ptr(self.A),
                                   ptr(self.bupper), ptr(self.blower), ptr(self.sense), None, 0, 0)
        # The result struct lives at the start of `ints`, so that compiled code reads its exit
        # flag and iteration count (words RESULT_EXITFLAG, RESULT_ITER) without ctypes.
        self.result = DAQPResult.from_buffer(self.ints)
        self.result.x, self.result.lam = self.x.ctypes.data, ptr(self.lam)
        # Zeroed, owned by Python; DAQP allocates (and free_daqp_* frees) what it points to.
        self.work = DAQPWorkspace()
        lib.allocate_daqp_settings(self.work)
        setup_time = c_double(0.0)
        flag = lib.setup_daqp_main(self.problem, self.work, ctypes.byref(setup_time), 0)
        if flag < 0:
            # setup_daqp_main frees the settings on failure and leaves nothing else allocated.
            raise ValueError(f"daqp: set-up failed (exit flag {flag}): the Hessian must be "
                             "positive definite")
        self._open = True
        s = self.settings
        # A cheap check of the layout on top of the version guard: DAQP wrote the sizes where
        # the mirror reads them, and the settings read as DAQP's defaults.
        if ((self.work.n, self.work.m, self.work.ms) != (n, m, self.ms)
                or (s.iter_limit, s.cycle_tol) != (_DEFAULT_ITER_LIMIT, _DEFAULT_CYCLE_TOL)):
            self.close()
            raise DAQPVersionError("daqp: the workspace does not read as the 0.11.0 layout "
                                   f"(n, m, ms = {self.work.n}, {self.work.m}, {self.work.ms}; "
                                   f"expected {n}, {m}, {self.ms})")
        s.iter_limit = int(iter_limit)
        if time_limit > 0:
            s.time_limit = float(time_limit)
        self.work_address = ctypes.addressof(self.work)
        self.problem_address = ctypes.addressof(self.problem)
        self.result_address = ctypes.addressof(self.result)

    @property
    def settings(self) -> DAQPSettings:
        """The workspace's live settings (writes take effect on the next solve)."""
        if not self._open:
            raise RuntimeError("daqp: the workspace is closed")
        return self.work.settings.contents

    def update(self, mask: int) -> int:
        """``daqp_update_ldp(mask)``: take the changed parts of the problem; returns its flag."""
        if not self._open:
            raise RuntimeError("daqp: the workspace is closed")
        return self._lib.daqp_update_ldp(mask, self.work, self.problem)

    def solve(self) -> tuple[int, int]:
        """``daqp_solve`` into ``x`` and ``lam``; returns (exit flag, iterations)."""
        if not self._open:
            raise RuntimeError("daqp: the workspace is closed")
        self._lib.daqp_solve(self.result, self.work)
        return self.result.exitflag, self.result.iter

    def close(self) -> None:
        """Free DAQP's allocations (idempotent), as ``daqp.Model`` does on deallocation."""
        if self._open:
            self._open = False
            self._lib.free_daqp_workspace(self.work)
            self._lib.free_daqp_ldp(self.work)

    def __del__(self) -> None:
        self.close()


# Calls through a function address given as an integer argument. Numba can call a ctypes
# function object directly, but then the kernel embeds the address as a "dynamic global" and
# cannot be cached (every process would compile it again); an address passed as an argument
# keeps the kernel cacheable. On x86-64 and aarch64 a pointer is passed like a 64-bit integer.
# Both are numba intrinsics, made (importing numba) only when numba compiles a kernel that calls
# them: a process running the kernels ahead of time never imports numba (flexlink_common.kernels).
def _as_int(context, builder, value, fromty, bits):
    from numba import types as nbtypes
    return context.cast(builder, value, fromty, getattr(nbtypes, f"int{bits}"))


@deferred
def call_update_ldp():
    """``daqp_update_ldp(mask, work, qp)`` from compiled code; returns its int flag."""
    from llvmlite import ir
    from numba import types as nbtypes
    from numba.extending import intrinsic

    @intrinsic
    def call_update_ldp(typingctx, fn_address, mask, work_address, problem_address):
        sig = nbtypes.int32(fn_address, mask, work_address, problem_address)

        def codegen(context, builder, signature, args):
            i32, vp = ir.IntType(32), ir.IntType(8).as_pointer()
            fn_t = ir.FunctionType(i32, [i32, vp, vp])
            a = signature.args
            fn = builder.inttoptr(_as_int(context, builder, args[0], a[0], 64), fn_t.as_pointer())
            work = builder.inttoptr(_as_int(context, builder, args[2], a[2], 64), vp)
            qp = builder.inttoptr(_as_int(context, builder, args[3], a[3], 64), vp)
            return builder.call(fn, [_as_int(context, builder, args[1], a[1], 32), work, qp])

        return sig, codegen
    return call_update_ldp


@deferred
def call_solve():
    """``daqp_solve(res, work)`` from compiled code."""
    from llvmlite import ir
    from numba import types as nbtypes
    from numba.extending import intrinsic

    @intrinsic
    def call_solve(typingctx, fn_address, result_address, work_address):
        sig = nbtypes.none(fn_address, result_address, work_address)

        def codegen(context, builder, signature, args):
            vp = ir.IntType(8).as_pointer()
            fn_t = ir.FunctionType(ir.VoidType(), [vp, vp])
            a = signature.args
            fn = builder.inttoptr(_as_int(context, builder, args[0], a[0], 64), fn_t.as_pointer())
            res = builder.inttoptr(_as_int(context, builder, args[1], a[1], 64), vp)
            work = builder.inttoptr(_as_int(context, builder, args[2], a[2], 64), vp)
            builder.call(fn, [res, work])
            return context.get_dummy_value()

        return sig, codegen
    return call_solve
