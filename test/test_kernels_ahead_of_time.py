"""The kernels compiled ahead of time (flexlink_common.kernels, tools/build_kernels.py).

- Their argument types are numba's: `type_key` is checked against ``numba.typeof`` itself.
- A closed loop in a fresh interpreter runs them without importing numba, and gives the same
  numbers to the last bit as the same loop on numba's JIT in another: both are the same compiler
  on the same source for the same CPU, so any difference would be a wrong export (a type the
  caller does not pass, a stale build).
- A build from other sources, or for another CPU, is not used: numba's JIT again, with a warning
  that says how to rebuild; ``FLEXLINK_KERNELS=aot`` makes that an error, any other value than
  the three is refused.

``make venv`` builds them (``make test`` first), so they are built and current here.
"""
from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flexlink_common import kernels

ROOT = Path(__file__).resolve().parents[1]
#: A fresh interpreter's closed loops: 1-2 CPU s each; the bound only catches a hang.
RUN_TIMEOUT_S = 300.0


def _build_tool():
    spec = importlib.util.spec_from_file_location("build_kernels", ROOT / "tools" / "build_kernels.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_type_keys_are_the_types_numba_gives_the_same_values():
    import numba
    build = _build_tool()
    c = np.zeros((3, 4))
    values = [1.5, True, False, 7, -2 ** 63, np.zeros(3), c, np.asfortranarray(c), c[:, ::2],
              np.zeros(3, dtype=np.int64), np.zeros(3, dtype=np.int32), np.zeros((2, 2, 2)),
              np.zeros(1), np.zeros((1, 3))]
    readonly = np.zeros(3)
    readonly.setflags(write=False)
    values.append(readonly)
    for value in values:
        (key,) = kernels.type_key((value,))
        assert build.numba_type(key) == numba.typeof(value), (key, value)
    # what is never exported gives no key (the call goes to numba's JIT)
    swapped = np.zeros(3, dtype=">f8")
    for value in (np.float64(1.0), 2 ** 63, swapped, np.zeros(3, dtype=complex), None, "x"):
        assert kernels.type_key((1.0, value)) is None, value


def test_every_export_is_a_kernel_of_the_sources_the_build_hashes(capsys):
    """The table lists each export once, its module among those whose change makes the build
    stale, and the build is current (else every node here would have run on numba's JIT), as
    ``tools/build_kernels.py --check`` says."""
    build = _build_tool()
    table = json.loads(kernels.TABLE_FILE.read_text())
    assert sorted(table["sources"]) == build.kernel_sources()
    assert build.main(["--check"]) == 0
    assert capsys.readouterr().out == "build_kernels: ahead of time\n"
    for module, names in build.EXPORTS.items():
        assert module.replace(".", "/") + ".py" in build.kernel_sources()
        for name, signatures in names.items():
            assert [key for _, key in table["kernels"][f"{module}.{name}"]] == \
                [list(s) for s in signatures]


_LOOPS = """
import json, sys
import numpy as np
import flexlink
runs = {}
for name, controller, settings in (("mpc", "mpc", None), ("mpc_osqp", "mpc", {"qp_backend": "osqp"}),
                                   ("lq", "lq", None)):
    r = flexlink.simulate("test1", controller=controller, settings=settings, duration_s=0.8,
                          progress=False)
    runs[name] = {k: np.asarray(getattr(r, k)).tolist() for k in ("torque", "position", "strain", "strain_estimate")}
from flexlink_common.kernels import ahead_of_time_status
print(json.dumps({"numba": "numba" in sys.modules, "status": ahead_of_time_status(), "runs": runs}))
"""


def _loops(mode: str) -> dict:
    env = dict(os.environ, FLEXLINK_KERNELS=mode)
    out = subprocess.run([sys.executable, "-c", _LOOPS], capture_output=True, text=True,
                         env=env, timeout=RUN_TIMEOUT_S, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.splitlines()[-1])


def test_a_closed_loop_runs_its_kernels_ahead_of_time_without_numba_and_as_numba_does():
    """MPC (DAQP through its C API, and OSQP: the other kernels), LQ, the Kalman observer and the
    simulated rig, 800 samples each."""
    ahead, jit = _loops("aot"), _loops("jit")
    assert ahead["numba"] is False and ahead["status"] == "ahead of time"
    assert jit["numba"] is True and jit["status"].startswith("numba's JIT")
    for name, run in jit["runs"].items():
        for signal, values in run.items():
            assert len(values) == 800
            assert ahead["runs"][name][signal] == values, (name, signal)


@pytest.fixture
def fresh_table(monkeypatch):
    """The process's kernel table made anew on first use, and again after the test."""
    kernels._table.cache_clear()
    yield monkeypatch
    monkeypatch.undo()
    kernels._table.cache_clear()


def _with_table(monkeypatch, tmp_path, built: dict, **changes):
    """The build's table ``built`` with ``changes``, in place of the real one."""
    table = dict(built, **changes)
    path = tmp_path / kernels.TABLE_FILE.name
    path.write_text(json.dumps(table))
    monkeypatch.setattr(kernels, "TABLE_FILE", path)


def test_a_build_of_other_sources_or_another_cpu_is_not_used_and_says_how_to_rebuild(
        fresh_table, tmp_path):
    from flexlink_model import _kernels
    args = (np.zeros(3),) * 18
    built = json.loads(kernels.TABLE_FILE.read_text())
    changed = dict(built["sources"], **{"flexlink_model/_kernels.py": "0" * 64})
    _with_table(fresh_table, tmp_path, built, sources=changed)
    with pytest.warns(RuntimeWarning, match=r"_kernels.py has changed since they were built.*"
                                            r"make venv"):
        status = kernels.ahead_of_time_status()
    assert status.startswith("numba's JIT") and _kernels.hold_torque_read.ahead_of_time(args) is None
    fresh_table.setenv(kernels.MODE_VARIABLE, "aot")
    kernels._table.cache_clear()
    with pytest.raises(RuntimeError, match="FLEXLINK_KERNELS=aot.*has changed.*make venv"):
        kernels.ahead_of_time_status()

    fresh_table.delenv(kernels.MODE_VARIABLE)
    _with_table(fresh_table, tmp_path, built, cpu="another")
    kernels._table.cache_clear()
    with pytest.warns(RuntimeWarning, match="built for another CPU"):
        assert kernels.ahead_of_time_status().startswith("numba's JIT")


def test_no_build_is_numbas_jit_without_a_warning_and_a_bad_mode_is_refused(fresh_table,
                                                                          tmp_path, recwarn):
    fresh_table.setattr(kernels, "TABLE_FILE", tmp_path / "none.json")
    assert kernels.ahead_of_time_status() == "numba's JIT (they are not built)"
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]
    fresh_table.setenv(kernels.MODE_VARIABLE, "fast")
    kernels._table.cache_clear()
    with pytest.raises(ValueError, match="FLEXLINK_KERNELS='fast': must be one of auto, jit, aot"):
        kernels.ahead_of_time_status()


def _add_one(x):  # pragma: no cover - compiled
    return x + 1.0


def test_threads_calling_a_kernel_numba_has_not_compiled_yet_all_get_its_result():
    """The first calls of a kernel from several threads at once (the identification's thread
    pool does this) compile it once; each thread gets the result. A kernel compiled here (no
    cache, not exported), so it is not compiled when the threads start."""
    import threading
    added = kernels.kernel(cache=False)(_add_one)
    start, results, errors = threading.Barrier(4), {}, []

    def call(i):
        start.wait()
        try:
            results[i] = added(float(i))
        except Exception as exc:  # noqa: BLE001 - the test reports any
            errors.append(exc)
    threads = [threading.Thread(target=call, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(RUN_TIMEOUT_S)
    assert not errors and results == {i: i + 1.0 for i in range(4)}, errors
