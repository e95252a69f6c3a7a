"""DAQP's C API without the wrapper (flexlink_control.daqp_capi): the struct mirror, the version
guard, and the MPC step on it against the same step on ``daqp.Model``.

The references are DAQP's own Cython wrapper (``daqp.Model``, compiled against the 0.11.0
headers, so its view of the structs is right by construction): where the mirror reads the same
fields it must read the same values, and the same C solver on the same data must give the same
numbers bit for bit (any layout error, a misplaced pointer or setting, shows up as a different
solution, a crash or a different iteration count). Agreement with the independent cvxpy
formulation is in test_qp_backends.py, which runs the back-end on its C API.
"""
from __future__ import annotations

import logging
import math

import daqp
import numpy as np
import pytest

from flexlink_control import daqp_capi
from flexlink_control.mpc import IncrementalMPC
from flexlink_control.mpc_settings import MPCSettings
from flexlink_control.plant_matrices import plant_matrices
from flexlink_control.qp_backends import DAQPBackend
from flexlink_model import FlexibleLinkModel, LinkParameters

_SETTINGS = [name for name, _ in daqp_capi.DAQPSettings._fields_]


@pytest.fixture(scope="module")
def dlin():
    return FlexibleLinkModel(LinkParameters()).linearize(0.0).discretize(1e-3)


def _read(settings: daqp_capi.DAQPSettings) -> dict:
    return {name: getattr(settings, name) for name in _SETTINGS}


def _refuse():
    """daqp_capi.load as if another DAQP release were installed."""
    raise daqp_capi.DAQPVersionError("test: wrapper only")


def test_the_mirror_reads_daqps_default_settings():
    """allocate_daqp_settings into a mirrored workspace, and daqp_default_settings into a mirrored
    settings struct, both read back as daqp.Model's defaults (every field, by name)."""
    lib = daqp_capi.load()
    expected = daqp.Model().settings
    assert set(expected) == set(_SETTINGS)
    work = daqp_capi.DAQPWorkspace()
    lib.allocate_daqp_settings(work)
    try:
        assert _read(work.settings.contents) == expected
    finally:
        lib.free_daqp_workspace(work)   # frees the settings, as in daqp.Model's deallocation
    s = daqp_capi.DAQPSettings()
    lib.daqp_default_settings(s)
    assert _read(s) == expected
    # Defaults that differ from zero: a shifted field would read another one's value.
    assert expected["iter_limit"] == 10000 and expected["cycle_tol"] == 10
    assert expected["primal_tol"] == 1e-6 and expected["sing_tol"] == 3.7e-11


def _small_qp(rng):
    n, ms, m_gen = 6, 6, 9
    M = rng.standard_normal((n, n))
    H = M @ M.T + n * np.eye(n)
    A = rng.standard_normal((m_gen, n))
    bu = np.concatenate([np.full(ms, 0.5), np.full(m_gen, 1.0)])
    return H, A, bu, -bu.copy(), ms


def test_set_up_sizes_settings_and_solutions_equal_daqp_model():
    """After set-up the workspace's n, m, ms are the problem's; the settings equal daqp.Model's
    after the same set-up and settings; 40 warm-started solves (gradients that activate bounds,
    a working-set reset every 8th) give daqp.Model's x, duals, exit flags and iterations bit
    for bit."""
    rng = np.random.default_rng(3)
    H, A, bu, bl, ms = _small_qp(rng)
    n, m = H.shape[0], bu.size
    sense = np.zeros(m, dtype=np.intc)
    w = daqp_capi.CWorkspace(H, np.zeros(n), A, bu, bl, sense, iter_limit=77, time_limit=0.25)
    assert (w.work.n, w.work.m, w.work.ms) == (n, m, ms)
    model = daqp.Model()
    model.setup(H, np.zeros(n), A, bu.copy(), bl.copy(), sense.copy())
    model.settings = {"iter_limit": 77, "time_limit": 0.25}
    assert _read(w.settings) == model.settings
    flags = set()
    for k in range(40):
        f = rng.standard_normal(n) * 20.0
        w.f[:] = f
        assert w.update(daqp_capi.UPDATE_V) == model.update(f=f) == 0
        flag, iterations = w.solve()
        x, _, flag_ref, info = model.solve()
        assert (flag, iterations) == (flag_ref, info["iterations"]), k
        assert np.array_equal(w.x, x) and np.array_equal(w.lam, info["lam"]), k
        flags.add(flag)
        if k % 8 == 7:
            y = w.lam.copy()
            DAQPBackend.warm_sense(-y, w.sense)      # a different working set than the last
            w.update(daqp_capi.UPDATE_SENSE)
            model.update(sense=w.sense.copy())
    assert flags == {1}
    w.close()
    w.close()                                    # idempotent
    with pytest.raises(RuntimeError, match="closed"):
        w.solve()


def test_a_hessian_that_is_not_positive_definite_is_refused():
    H = -np.eye(2)
    with pytest.raises(ValueError, match="positive definite"):
        daqp_capi.CWorkspace(H, np.zeros(2), np.zeros((0, 2)), np.ones(2), -np.ones(2),
                             np.zeros(2, dtype=np.intc), iter_limit=10)


def test_another_daqp_version_is_refused_and_the_backend_falls_back(monkeypatch, caplog):
    monkeypatch.setattr(daqp_capi, "_LIBRARY", None)
    monkeypatch.setattr(daqp_capi.importlib.metadata, "version", lambda name: "0.10.2")
    with pytest.raises(daqp_capi.DAQPVersionError, match="0.10.2"):
        daqp_capi.load()
    with caplog.at_level(logging.WARNING):
        be = DAQPBackend(np.eye(2), np.eye(2), -np.ones(2), np.ones(2), n_simple=2)
    assert not be.direct and be.workspace is None
    assert "daqp.Model" in caplog.text and "0.10.2" in caplog.text
    res = be.solve(np.array([3.0, -0.5]), -np.ones(2), np.ones(2))
    assert res.solved and np.array_equal(res.x, [-1.0, 0.5])   # min 1/2|v|^2 + q'v, clipped


def _run(dlin, settings, steps):
    """MPC on the linear model (deviation dynamics, full state known), a 12 deg move from rest;
    every step's torque, status, iterations and diagnostics."""
    mpc = IncrementalMPC(dlin, settings)
    p = plant_matrices(dlin)
    mpc.reset(p.z_e)
    x, out = p.x_e.copy(), []
    for k in range(steps):
        r = mpc.step(np.nan * x if k == 150 else x, math.radians(12))   # one invalid input
        out.append((r.torque, r.status, r.iterations, r.diagnostics))
        x = p.x_e + p.A @ (x - p.x_e) + p.B * (r.torque - p.z_e)
    return mpc, out


@pytest.mark.parametrize("budget", [30, 2])
def test_the_mpc_step_on_the_c_api_equals_the_step_on_daqp_model(dlin, monkeypatch, budget):
    """Lock-step: the fused step (one compiled kernel calling DAQP's C functions) and the step
    through daqp.Model give the same torques, statuses, iterations and diagnostics, bit for bit,
    over a transient that saturates the rate and torque bounds, a NaN estimate and (with a
    2-iteration budget) failed solves and the failure policy."""
    s = MPCSettings(solver_max_iter=budget, fallback_after_failures=3)
    direct, got = _run(dlin, s, 400)
    assert direct._fused is not None
    with monkeypatch.context() as mp:
        mp.setattr(daqp_capi, "load", _refuse)
        wrapped, want = _run(dlin, s, 400)
    assert wrapped._fused is None and not wrapped._solver.direct
    assert got == want
    statuses = [d["qp_status"] for *_, d in got]
    assert statuses.count("solved") > 20 and "invalid_input" in statuses
    if budget == 2:
        assert "max_iter_reached" in statuses
        assert {"previous_plan", "fallback"} & {st for _, st, _, _ in got}
    assert direct.qp_failures == wrapped.qp_failures
    assert direct.uncertified_solutions == wrapped.uncertified_solutions == 0


def test_a_workspace_that_does_not_read_as_the_layout_is_refused(monkeypatch, caplog):
    """The read-back check after set-up (sizes, default settings): with an expected default
    that DAQP does not write, the workspace is refused and the back-end falls back."""
    monkeypatch.setattr(daqp_capi, "_DEFAULT_ITER_LIMIT", 9999)
    with pytest.raises(daqp_capi.DAQPVersionError, match="layout"):
        daqp_capi.CWorkspace(np.eye(2), np.zeros(2), np.zeros((0, 2)), np.ones(2), -np.ones(2),
                             np.zeros(2, dtype=np.intc), iter_limit=10)
    with caplog.at_level(logging.WARNING):
        be = DAQPBackend(np.eye(2), np.eye(2), -np.ones(2), np.ones(2), n_simple=2)
    assert not be.direct and "layout" in caplog.text
