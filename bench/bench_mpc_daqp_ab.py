"""A/B in one process, interleaved: the MPC step with DAQP on its C API (one compiled call per
step) against DAQP through its Python wrapper ``daqp.Model``, next to the unconstrained closed
form (the floor), on bench_mpc's trajectory (Test 1 preset, 2000 states of a 25 deg move).

    .venv/bin/python bench/bench_mpc_daqp_ab.py [ROUNDS]

Each round runs a fresh controller per variant, C API, daqp.Model, closed form, one after the
other, so that a change of machine load hits all three alike; percentiles pool the steps that
called the solver (for the closed form: every step). Not a test: numbers, no pass/fail.
"""
import math
import sys
import time

import numpy as np

from bench_mpc import _trajectory
from flexlink_control import daqp_capi
from flexlink_control.mpc import IncrementalMPC
from flexlink_control.mpc_settings import MPCSettings
from flexlink_model import FlexibleLinkModel, LinkParameters
from flexlink_common.config_files import config_path

model = FlexibleLinkModel(LinkParameters())
rounds = int(sys.argv[1]) if len(sys.argv) > 1 else 6
settings = MPCSettings.from_yaml(config_path("mpc_test1"))
d, xs, z0 = _trajectory(model, 2000)
ref = lambda q: model.outputs(model.equilibrium(q).x)
real_load = daqp_capi.load


def refuse():
    raise daqp_capi.DAQPVersionError("A/B")


res = {"c_api": [], "model": [], "closed_form": []}
for _ in range(rounds):
    for path in ("c_api", "model", "closed_form"):
        daqp_capi.load = refuse if path == "model" else real_load
        mpc = IncrementalMPC(d, settings, reference=ref)
        mpc.reset(z0)
        fn = mpc.step_unconstrained if path == "closed_form" else mpc.step
        for x in xs:
            t0 = time.perf_counter_ns()
            r = fn(x, math.radians(-10))
            dt = time.perf_counter_ns() - t0
            if path == "closed_form" or r.diagnostics["qp_status"] != "unconstrained_optimum":
                res[path].append(dt / 1e3)
for k, v in res.items():
    print(f"{k:12s} n {len(v):6d} p50 {np.percentile(v, 50):6.2f} p90 "
          f"{np.percentile(v, 90):6.2f} p99 {np.percentile(v, 99):6.2f} us")
floor = np.percentile(res["closed_form"], 99)
print("ratio of the p99s to the closed form's: C API",
      round(np.percentile(res["c_api"], 99) / floor, 2), ", daqp.Model",
      round(np.percentile(res["model"], 99) / floor, 2))
