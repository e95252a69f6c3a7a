"""MPCSettings: Table II presets load, bad values raise errors that name the field."""
import pytest

from flexlink_control.mpc_settings import MPCSettings
from flexlink_common.config_files import config_path


def test_table_ii_presets_load_with_the_paper_values():
    t1 = MPCSettings.from_yaml(config_path("mpc_test1"))
    t2 = MPCSettings.from_yaml(config_path("mpc_test2"))
    # y = [u_mid, q]: paper's Q(2,2) (vibration) first, Q(1,1) (angle) second.
    assert (t1.prediction_horizon, t1.control_horizon, t1.q_weights, t1.r_weight) == (400, 10, (3000.0, 300.0), 1.0)
    assert (t2.prediction_horizon, t2.control_horizon, t2.q_weights, t2.r_weight) == (500, 10, (4000.0, 200.0), 1.0)


def test_round_trip_through_dict():
    s = MPCSettings(prediction_horizon=50, control_horizon=5)
    assert MPCSettings.from_dict(s.to_dict()) == s


@pytest.mark.parametrize("changes, field", [
    ({"control_horizon": 401}, "control_horizon"),          # Hc > Hp
    ({"control_horizon": 0}, "control_horizon"),            # Hc < 1
    ({"q_weights": [-1.0, 300.0]}, "q_weights"),
    ({"output_constraints": "yes"}, "output_constraints"),  # a string is not a boolean
    ({"r_weight": -1.0}, "r_weight"),
    ({"torque_min": 5.0, "torque_max": 1.0}, "torque_min"),
    ({"output_min": [0.1, 0.0], "output_max": [0.0, 0.1]}, "output_min"),
    ({"q_weights": [1.0]}, "q_weights"),
    ({"prediction_horizon": 10.5}, "prediction_horizon"),
    ({"slack_weight_linear": -1.0}, "slack_weight_linear"),
    ({"torque_rate_min": 0.1}, "torque_rate_min"),
])
def test_invalid_values_name_the_field(changes, field):
    with pytest.raises(ValueError, match=field):
        MPCSettings.from_dict(changes)


def test_unknown_key_is_rejected_with_the_allowed_list(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("prediction_horizon: 100\nHp: 400\n")
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['Hp'\].*allowed") as info:
        MPCSettings.from_yaml(path)
    assert str(path) in str(info.value)


def test_qp_backend_is_validated_with_the_choices_listed():
    with pytest.raises(ValueError, match=r"qp_backend: expected one of \['daqp', 'osqp'\], got 'cplex'"):
        MPCSettings.from_dict({"qp_backend": "cplex"})
    assert MPCSettings.from_dict({"qp_backend": "osqp"}).qp_backend == "osqp"


def test_osqp_tolerances_are_refused_with_daqp():
    """DAQP has no eps: a changed tolerance could not take effect, so it is refused."""
    with pytest.raises(ValueError, match="solver_eps_abs/solver_eps_rel: tolerances of OSQP only"):
        MPCSettings(qp_backend="daqp", solver_eps_abs=1e-8)
    assert MPCSettings(qp_backend="osqp", solver_eps_abs=1e-8).solver_eps_abs == 1e-8


@pytest.mark.parametrize("tol", [0.0, -1e-6, 0.1])
def test_certificate_tolerance_range(tol):
    with pytest.raises(ValueError, match="qp_certificate_tol"):
        MPCSettings(qp_certificate_tol=tol)


def _nudged(settings_cls, base: dict, name: str, bound, inward: float):
    """Settings with ``name`` at ``bound``; if the settings refuse that (an open bound, such
    as r_weight > 0), a hair inside it."""
    try:
        return settings_cls(**{**base, name: bound})
    except ValueError:
        nudge = type(bound)(inward * max(1e-9 * abs(bound), 1e-12)) if isinstance(bound, float) \
            else int(inward)
        return settings_cls(**{**base, name: bound + nudge})


@pytest.mark.parametrize("which", ["mpc", "lq"])
def test_published_parameter_ranges_never_refuse_what_the_settings_accept(which):
    """The ranges in the parameter descriptors (PARAMETER_RANGES) agree with the settings'
    own validation: each finite bound (or a hair inside an open one) is accepted, and a
    value beyond it refused, so a descriptor neither refuses a valid value nor says less
    than the settings enforce."""
    from flexlink_control.lq import LQSettings
    from flexlink_control.mpc_settings import MPCSettings
    cls, base = ((MPCSettings, dict(prediction_horizon=5000, control_horizon=1,
                                    output_constraint_stride=1, qp_backend="osqp"))
                 if which == "mpc" else (LQSettings, {}))
    for name, (low, high) in cls.PARAMETER_RANGES.items():
        for bound, inward in ((low, 1), (high, -1)):
            if bound is None:
                continue
            _nudged(cls, base, name, bound, inward)       # raises if refused
            beyond = bound - inward * (1 if isinstance(bound, int) else max(abs(bound), 1.0))
            with pytest.raises(ValueError):
                cls(**{**base, name: beyond})
