"""Helpers (no tests): compare a lock-step loop through topics with the offline experiment.

Both lock-step closed-loop tests (MPC and LQ) run the same code with the same inputs through
topics and in one process; these helpers take the signals out of the recorded run and assert
that they, the controller's step outcomes and the metrics of them are the offline ones exactly
(only the time base differs: stamps are rounded to the nanosecond, the offline loop adds up dt
in floating point, ~1e-13 s).
"""
from __future__ import annotations

import math

from pathlib import Path

import numpy as np
import pytest


def lockstep_signals(run: dict) -> dict:
    """t, position, effort, strain (per distinct sample), torque, estimated strain (per distinct
    estimate) of a :func:`support.ros_process.run_lockstep_loop` record. A re-published lock-step sample
    (and the estimator's re-sent answer) repeats its stamp: the first of each is kept; the i-th
    strain / estimated_strain message goes with the i-th joint_states / estimated_state message
    (published together, and each topic keeps its order)."""
    samples = np.array(run["joint_states"])
    _, first = np.unique(samples[:, 0], return_index=True)
    _, first_estimate = np.unique(np.asarray(run["estimate_stamps"]), return_index=True)
    return dict(t=samples[first, 0], position=samples[first, 1], effort=samples[first, 2],
                strain=np.asarray(run["strain"])[first], torque=np.asarray(run["torque"]),
                estimated=np.asarray(run["estimated_strain"])[first_estimate])


def assert_signals_equal_offline(sig: dict, offline, t_step: float, q0_deg: float,
                                 q1_deg: float, controller_diag: dict) -> tuple[np.ndarray, dict]:
    """The same numbers as the offline run, sample for sample; returns (q_ref, the controller's
    step outcomes ``status.*`` from its diagnostics)."""
    t, torque = sig["t"], sig["torque"]
    np.testing.assert_allclose(t, offline.t, atol=1e-9)
    q_ref = np.where(t + 1e-9 >= t_step, math.radians(q1_deg), math.radians(q0_deg))
    np.testing.assert_array_equal(q_ref, offline.q_ref)
    # The effort of sample k+1 is the command answering sample k (no computation delay): the
    # plant applied exactly what the controller sent, after no conversion.
    np.testing.assert_array_equal(sig["effort"][1:], torque[:-1])
    # Same code, same inputs, same order: the same doubles (Float64 carries them unchanged).
    dz = np.abs(torque - offline.torque)
    assert dz.max() == 0.0, f"max torque difference {dz.max():.3g} N m at t = {t[dz.argmax()]:.3f} s"
    np.testing.assert_array_equal(sig["position"], offline.position)
    np.testing.assert_array_equal(sig["strain"], offline.strain)
    np.testing.assert_array_equal(sig["estimated"], offline.strain_estimate)
    # The node counts its step outcomes on diagnostics ("status.solved", ...): they must be
    # those of the offline run, step for step the same controller.
    online_status = {k.split(".", 1)[1]: int(v) for k, v in controller_diag.items()
                     if k.startswith("status.")}
    assert online_status == offline.status_counts, (online_status, offline.status_counts)
    return q_ref, online_status


def assert_metrics_equal(online_m: dict, offline_m: dict) -> None:
    """Metrics of the same signals: the same keys, floats to 1e-9 (the time base), others exact;
    the per-step dicts of ``steps`` alike."""
    assert online_m.keys() == offline_m.keys()
    for key, value in online_m.items():
        if key == "steps":
            assert len(value) == len(offline_m[key]), key
            for online_step, offline_step in zip(value, offline_m[key]):
                assert_metrics_equal(online_step, offline_step)
        elif isinstance(value, float):
            assert value == pytest.approx(offline_m[key], rel=1e-9, abs=1e-9), key
        else:
            assert value == offline_m[key], key


def write_step_scenario(path, duration_s: float, q0_deg: float, step_time_s: float,
                        q1_deg: float, controller_settings: str = "") -> Path:
    """A scenario file like Test 1 on a shortened time base (``q0_deg`` from 0, ``q1_deg`` from
    ``step_time_s``; ``controller_settings`` a YAML mapping, e.g. ``"{mpc: mpc_test1}"``), for
    a lock-step run and its offline run of the same scenario; returns ``path``."""
    path = Path(path)
    settings = f"controller_settings: {controller_settings}\n" if controller_settings else ""
    path.write_text(f"duration_s: {duration_s}\n{settings}steps:\n"
                    f"  - {{t: 0.0, q_ref_deg: {q0_deg}}}\n"
                    f"  - {{t: {step_time_s}, q_ref_deg: {q1_deg}}}\n")
    return path
