"""Sweeps of offline closed loops: the local process pool and a real Dask cluster
(distributed.LocalCluster, two worker processes) must give identical results, bit for bit;
the uncertainty file and the sampling are validated and seeded."""
import math

import numpy as np
import pytest

from flexlink_model import LinkParameters
from flexlink_control.scenarios import Scenario
from flexlink_sim.sweeps import (RunSpec, load_uncertainty, run_spec, run_sweep, sample_parameters,
                                 summarize)

# Short: a 2 deg step at 0.05 s, 0.4 s long. Enough to exercise observer, controller and rig;
# the sweeps are about engines, not about control quality.
SHORT = Scenario("short", ((0.0, 0.0), (0.05, math.radians(2.0))), 0.4, ("mpc", "lq"))
UNCERTAINTY = {"flexural_stiffness": [-0.05, 0.05], "rayleigh_alpha": 0.2, "hub_inertia": [-0.1, 0.3]}


def _specs():
    links = sample_parameters(LinkParameters(), load_uncertainty(UNCERTAINTY), 3, seed=7)
    specs = [RunSpec(SHORT, "lq", link=p.to_dict(), seed=i, tag={"sample": i})
             for i, p in enumerate(links)]
    specs.append(RunSpec(SHORT, "mpc", link=links[0].to_dict(), seed=11, tag={"sample": 0}))
    return specs


def test_local_pool_and_dask_cluster_give_identical_results():
    distributed = pytest.importorskip("distributed")
    specs = _specs()
    local = run_sweep(specs, workers=2, progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        dask = run_sweep(specs, scheduler=client, progress=False)
    assert local.engine == "local" and dask.engine == "dask"
    assert [o.comparable() for o in local.outcomes] == [o.comparable() for o in dask.outcomes]
    assert all(o.error is None for o in local.outcomes)
    # The runs differ from each other (the sampled links and seeds are not all the same), so
    # the equality above is not that of identical runs.
    assert len({o.digest for o in local.outcomes}) == len(specs)
    # ... and a run in this process gives the same as in a worker.
    assert run_spec(specs[1], 1).comparable() == local.outcomes[1].comparable()
    assert local.runs_per_second > 0


def test_sampling_is_seeded_and_stays_in_the_intervals():
    unc = load_uncertainty(UNCERTAINTY)
    nominal = LinkParameters()
    a = sample_parameters(nominal, unc, 50, seed=3)
    assert a == sample_parameters(nominal, unc, 50, seed=3)
    assert a != sample_parameters(nominal, unc, 50, seed=4)
    ej = np.array([p.flexural_stiffness for p in a]) / nominal.flexural_stiffness
    assert ej.min() >= 0.95 and ej.max() <= 1.05 and np.ptp(ej) > 0.05  # fills the interval
    # E follows EJ: the section's second moment is unchanged.
    assert all(math.isclose(p.flexural_stiffness / p.young_modulus,
                            nominal.flexural_stiffness / nominal.young_modulus) for p in a)
    h = np.array([p.hub_inertia for p in a]) / nominal.hub_inertia
    assert h.min() >= 0.9 and h.max() <= 1.3


@pytest.mark.parametrize("data, match", [
    ({"young_modulus": 0.1}, "'young_modulus' is not an uncertain link parameter"),
    ({"mounting": 0.1}, "'mounting' is not an uncertain link parameter"),
    ({"rayleigh_alpha": [0.2, -0.2]}, r"interval \[0.2, -0.2\] is not allowed"),
    ({"rayleigh_alpha": [-1.5, 0.2]}, r"interval \[-1.5, 0.2\] is not allowed"),
    ({"rayleigh_alpha": "10%"}, r"expected \[low, high\]"),
    ({}, "expected a non-empty mapping"),
])
def test_uncertainty_is_validated(data, match):
    with pytest.raises(ValueError, match=match):
        load_uncertainty(data)


def test_sweep_refuses_settings_that_cannot_take_effect():
    with pytest.raises(ValueError, match="workers applies to the local pool only"):
        run_sweep(_specs(), scheduler="tcp://127.0.0.1:1", workers=2)
    with pytest.raises(ValueError, match="no runs given"):
        run_sweep([])


def test_a_diverging_run_is_an_outcome_not_a_crash():
    """A link far too soft to hold itself diverges; the sweep reports it and summarises the rest."""
    soft = LinkParameters(flexural_stiffness=191.67e-6, young_modulus=230e3).to_dict()
    out = run_spec(RunSpec(SHORT, "lq", link=soft), 0)
    assert out.error is not None and "SimulationDiverged" in out.error
    summary = summarize([out])
    assert summary["failed_runs"] == 1 and summary["rise_time_s"]["median"] is None


def test_experiment_cli_monte_carlo(tmp_path, capsys):
    import json

    from flexlink_sim.experiment_cli import main
    scen = tmp_path / "s.yaml"
    scen.write_text("duration_s: 0.3\ncontrollers: [lq]\nsteps:\n  - {t: 0.0, q_ref_deg: 0.0}\n"
                    "  - {t: 0.05, q_ref_deg: 2.0}\n")
    unc = tmp_path / "u.yaml"
    unc.write_text("uncertainty:\n  flexural_stiffness: [-0.05, 0.05]\n")
    out = tmp_path / "mc.json"
    assert main(["--scenario", str(scen), "--monte-carlo", "2", "--uncertainty", str(unc),
                 "--workers", "1", "--no-progress", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["lq"]["runs"] == 2 and report["lq"]["failed_runs"] == 0
    assert "runs/s" in capsys.readouterr().err
    # A sweep option without the sweep cannot take effect: refused.
    assert main(["--scenario", str(scen), "--workers", "2"]) == 2
    assert "go together" in capsys.readouterr().err


def test_an_interrupted_local_sweep_leaves_no_pool_thread_behind():
    """Ctrl-C in a local sweep (a KeyboardInterrupt, raised here from ``on_outcome`` after the
    first run) is re-raised, and by then the pool's manager thread has ended. One left running
    closed its wake-up pipe while the interpreter's exit hook wrote to it, so a user's Ctrl-C
    ended in "OSError: [Errno 9] Bad file descriptor" (seen beside three CPU-bound processes)."""
    import threading
    from concurrent.futures.process import _ExecutorManagerThread

    link = LinkParameters().to_dict()
    specs = [RunSpec(SHORT, "lq", link=link, seed=i) for i in range(6)]

    def interrupt(_outcome):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(specs, workers=1, progress=False, on_outcome=interrupt)
    assert not [t for t in threading.enumerate()
                if isinstance(t, _ExecutorManagerThread) and t.is_alive()]
