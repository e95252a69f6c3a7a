"""Compile the kernels the nodes call ahead of time, into flexlink_common/_kernels_aot (numba pycc).

    .venv/bin/python tools/build_kernels.py            # build
    .venv/bin/python tools/build_kernels.py --check    # is the build current? (exit 0 or 1)

``make venv`` runs it (after the numba warm-up) whenever a kernel module changes. It writes the
extension module, then its table ``flexlink_common/_kernels_aot.json`` (kernel -> exported
symbol and argument types; the SHA-256 of each kernel module's source; the CPU), the table last,
so that an interrupted build leaves none. A process then runs these functions without importing
numba (flexlink_common.kernels; docs/performance.md, "Kernels compiled ahead of time").

The exports are the calls the nodes make, with the argument types they make them with (each a
controller's or integrator's own arrays: C-contiguous float64, and floats, ints, bools). Any
other call, and every call of a kernel not listed, goes through numba's JIT as before.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flexlink_common import kernels  # noqa: E402

#: module -> {kernel: [argument signatures]}, each signature a tuple of type keys
#: (flexlink_common.kernels.type_key's strings).
_A1, _A2, _A3, _R1 = "f8:1C", "f8:2C", "f8:3C", "f8:1Cr"
_HOLD = (_A1, _A1, _A1, "f8", "f8", "i8", "i8", _A2, _A2, _A3, _A2, _A1, "i8", _A1, _A1, _A1,
         _A2)
EXPORTS = {
    "flexlink_model._kernels": {
        # the simulated rig's period: with its strain row, and without (the row a read-only
        # empty array)
        "hold_torque_read": [_HOLD + (_A1,), _HOLD + (_R1,)],
    },
    "flexlink_control.kalman": {
        "_predict_correct": [(_A1, _A2, _A1, _A1, _A1, "f8", "f8", "b1", _A1, _A1, _A1, _A1)],
    },
    "flexlink_control.mpc_step_kernels": {
        "daqp_step": [(_A1, "b1", "b1", "f8", "b1", _A1, _A1, "i8:1C", _A1, _A1, "i4:1C",
                       "i4:1C")],
        "augmented_state": [(_A1, _A1, "b1", _A1, _A2, _A1, _A1)],
        "fill_and_check": [(_A1, _A2, _A1, _A2, "f8", "f8", "f8", _A1, _A1, _A2, _A2, _A1, _A1,
                            _A1, _A1)],
        "certify_and_count": [(_A2, _A1, _A2, _A1, _A1, _A1, _A1, "f8")],
    },
}
#: What marks a module that defines kernels (or what a kernel calls: daqp_capi's intrinsics).
_KERNEL_IMPORT = "from flexlink_common.kernels import"


def kernel_sources() -> list[str]:
    """The modules the kernels are compiled from, relative to the root (a change to any makes
    the build stale): this decorator's module and every module that imports it, the rule the
    Makefile rebuilds by, so a kernel module added later is hashed without being listed."""
    found = sorted(str(p.relative_to(ROOT)) for p in ROOT.glob("flexlink_*/*.py")
                   if any(line.startswith(_KERNEL_IMPORT) for line in p.read_text().splitlines()))
    return ["flexlink_common/kernels.py", *found]


def numba_type(key: str):
    """The numba type of a type key (the inverse of flexlink_common.kernels.type_key)."""
    import numpy as np
    from numba import types
    from numba.np import numpy_support
    scalars = {"f8": types.float64, "b1": types.boolean, "i8": types.int64}
    if key in scalars:
        return scalars[key]
    dtype, shape = key.split(":")
    ndim, layout, readonly = int(shape[0]), shape[1], shape[2:] == "r"
    return types.Array(numpy_support.from_dtype(np.dtype(dtype)), ndim, layout,
                       readonly=readonly)


def build(out_dir: Path) -> dict:
    """Compile `EXPORTS` into ``out_dir`` and return the table (not written)."""
    import importlib

    warnings.filterwarnings("ignore", message=".*pycc.*")      # pending deprecation notice
    from numba.pycc import CC
    module_name = kernels.EXTENSION_MODULE.rsplit(".", 1)[1]
    cc = CC(module_name, source_module=kernels)
    cc.output_dir = str(out_dir)
    # numba's JIT compiles for this CPU; so does this build (the table records which one).
    cc.target_cpu = "host"
    table = {}
    for module, names in EXPORTS.items():
        mod = importlib.import_module(module)
        for name, signatures in names.items():
            k = getattr(mod, name)
            if not isinstance(k, kernels.Kernel):
                raise TypeError(f"{module}.{name} is not a flexlink_common.kernels.Kernel")
            exports = table.setdefault(k.name, [])
            dispatcher = k.dispatcher
            for i, keys in enumerate(signatures):
                args = tuple(numba_type(key) for key in keys)
                # numba's JIT types it first: the return type, and its cache warmed
                dispatcher.compile(args)
                returns = dispatcher.overloads[args].signature.return_type
                symbol = f"{module.replace('.', '_')}__{name}__{i}"
                # the function the dispatcher compiles (kernel.compilable's)
                cc.export(symbol, returns(*args))(dispatcher.py_func)
                exports.append([symbol, list(keys)])
    cc.compile()
    return {"format": 1, "extension": cc.output_file, "kernels": table,
            "sources": {s: kernels.source_digest(ROOT / s) for s in kernel_sources()},
            "cpu": kernels.cpu_signature()}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--check", action="store_true",
                        help="only say whether the kernels run ahead of time here (exit 0) or on "
                             "numba's JIT, and why (exit 1)")
    args = parser.parse_args(argv)
    if args.check:
        status = kernels.ahead_of_time_status()
        print(f"build_kernels: {status}")
        return 0 if status == "ahead of time" else 1
    t0 = time.perf_counter()
    out_dir = kernels.TABLE_FILE.parent
    # the old table first: while the new module is written no process takes the old one
    kernels.TABLE_FILE.unlink(missing_ok=True)
    table = build(out_dir)
    fd, tmp = tempfile.mkstemp(dir=out_dir, prefix=".kernels-", suffix=".json")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(table, f, indent=1)
        os.chmod(tmp, 0o644)      # mkstemp makes it 0600; every user of the venv reads it
        os.replace(tmp, kernels.TABLE_FILE)
    finally:
        Path(tmp).unlink(missing_ok=True)
    n = sum(len(v) for v in table["kernels"].values())
    print(f"build_kernels: {n} functions of {len(table['kernels'])} kernels into "
          f"{out_dir / table['extension']} in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
