"""Property-based tests (hypothesis) of the configuration API: link parameters, controller and
observer settings, scenario files, and their YAML/JSON loaders.

The property in every test: *any* input either builds a valid object or raises ``ValueError``
(``ParameterError`` is one) whose message names what is wrong. Nothing else may escape:
no ``TypeError`` from sorting mixed keys, no ``OverflowError`` from a 400-digit YAML integer, no
``yaml.YAMLError`` (each of those was found by these tests and fixed in the loaders, see
``docs/reliability.md``). A successfully built object must satisfy its documented ranges.
"""
from __future__ import annotations

import dataclasses
import json
import math

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flexlink_control.kalman_settings import KalmanSettings
from flexlink_control.lq import LQSettings
from flexlink_control.mpc_settings import MPCSettings
from flexlink_model import LinkParameters, ParameterError, load_parameters
from flexlink_control.scenarios import HUB_RANGE_DEG, Scenario, load_scenario

PROPERTY = settings(max_examples=120, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])

# Values a hand-edited YAML file can hold, including the nasty ones.
scalars = st.one_of(
    st.none(), st.booleans(), st.integers(min_value=-10**400, max_value=10**400),
    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8),
    st.sampled_from([0, 1, -1, 1e-300, 1e300, 10**400, "1.0", "nan", ".inf"]))
values = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=5), inner, max_size=3)),
    max_leaves=6)
keys = st.one_of(st.text(max_size=12), st.integers(-5, 5), st.booleans(), st.none())


def _fields(cls):
    return [f.name for f in dataclasses.fields(cls)]


def mappings(cls):
    """Mappings with some real field names (random values) and some junk keys."""
    known = st.dictionaries(st.sampled_from(_fields(cls)), values, max_size=4)
    junk = st.dictionaries(keys, values, max_size=2)
    return st.one_of(known, st.builds(lambda a, b: {**a, **b}, known, junk))


def _assert_names_a_key(message: str, data) -> None:
    """A clear error says which key (or that the input is not a mapping) is wrong."""
    names = ([str(k) for k in data] + [repr(k) for k in data]) if isinstance(data, dict) else []
    assert (any(n in message for n in names) or "mapping" in message
            or "at least one" in message), message


# ----------------------------------------------------------------------------- LinkParameters
def _check_link_ranges(p: LinkParameters) -> None:
    for f in dataclasses.fields(p):
        value, md = getattr(p, f.name), f.metadata
        if md["choices"] is not None:
            assert value in md["choices"]
            continue
        assert math.isfinite(value)
        if md["low"] is not None:
            assert value > md["low"] if md["low_open"] else value >= md["low"]
        if md["high"] is not None:
            assert value <= md["high"]


@PROPERTY
@given(mappings(LinkParameters))
def test_link_parameters_from_any_mapping(data):
    try:
        p = LinkParameters.from_dict(data)
    except ParameterError as exc:
        _assert_names_a_key(str(exc), data)
        return
    _check_link_ranges(p)


@PROPERTY
@given(st.sampled_from(_fields(LinkParameters)), values)
def test_link_parameters_replace_one_field(name, value):
    try:
        p = LinkParameters().replace(**{name: value})
    except ParameterError as exc:
        # the geometry cross-check (EJ / E vs the section) and the sensor position name two fields
        assert name in str(exc) or "flexural_stiffness / young_modulus" in str(exc) \
            or "sensor_position" in str(exc), str(exc)
        return
    _check_link_ranges(p)


yaml_text = st.one_of(
    st.text(max_size=60),
    st.builds(lambda d: yaml.safe_dump(d, default_flow_style=True), st.dictionaries(
        st.sampled_from(_fields(LinkParameters) + ["link", "junk"]), values, max_size=4)),
    st.sampled_from(["{1: 2, a: 3}", "? [1, 2]\n: 3\n", "length: 1" + "0" * 400, "- 1\n- 2",
                     "link: {a: 1}\nb: 2", "!!python/object:os.system x", "\t", "[", "{a: ",
                     "length: .nan", "n_elements: 4.0", "mounting: 3", "link:\n  length: -1"]))


@PROPERTY
@given(yaml_text)
def test_load_parameters_any_text(tmp_path, text):
    path = tmp_path / "link.yaml"
    path.write_text(text)
    try:
        p = load_parameters(path)
    except ParameterError as exc:
        assert str(exc), "an error must say something"
        return
    _check_link_ranges(p)


# ----------------------------------------------------------------------------- controller settings
SETTINGS_CLASSES = [MPCSettings, KalmanSettings, LQSettings]


@pytest.mark.parametrize("cls", SETTINGS_CLASSES, ids=lambda c: c.__name__)
@PROPERTY
@given(data=st.data())
def test_settings_from_any_mapping(cls, data):
    mapping = data.draw(mappings(cls))
    try:
        s = cls.from_dict(mapping)
    except ValueError as exc:
        _assert_names_a_key(str(exc), mapping)
        return
    # A built settings object is internally consistent: it round-trips through its own dict.
    assert cls.from_dict(s.to_dict()) == s
    for f in dataclasses.fields(s):
        v = getattr(s, f.name)
        if isinstance(v, float):
            assert math.isfinite(v), f.name


@pytest.mark.parametrize("cls", SETTINGS_CLASSES, ids=lambda c: c.__name__)
@PROPERTY
@given(text=yaml_text)
def test_settings_from_any_yaml(tmp_path, cls, text):
    path = tmp_path / "settings.yaml"
    path.write_text(text)
    try:
        cls.from_yaml(path)
    except ValueError as exc:
        assert str(path) in str(exc), f"the message must name the file: {exc}"


@PROPERTY
@given(st.integers(1, 600), st.integers(1, 600), st.floats(-1e6, 1e6))
def test_mpc_settings_horizons_checked(hp, hc, r):
    try:
        s = MPCSettings(prediction_horizon=hp, control_horizon=hc, r_weight=r)
    except ValueError as exc:
        # the default output_constraint_stride (20) must also fit in the horizon
        assert ("control_horizon" in str(exc) and hc > hp) or ("r_weight" in str(exc) and r <= 0) \
            or ("output_constraint_stride" in str(exc) and hp < 20), str(exc)
        return
    assert 1 <= s.control_horizon <= s.prediction_horizon and s.r_weight > 0
    assert s.output_constraint_stride <= s.prediction_horizon


# ----------------------------------------------------------------------------- scenarios
steps = st.lists(st.fixed_dictionaries({"t": values, "q_ref_deg": values}), max_size=4)
good_steps = st.lists(st.tuples(st.floats(0.0, 50.0), st.floats(-40.0, 40.0)), min_size=1,
                      max_size=5)
scenario_docs = st.one_of(
    steps, st.dictionaries(st.sampled_from(["steps", "duration_s", "controllers", "mpc_preset",
                                            "junk"]), values, max_size=4),
    st.builds(lambda s, d, c: {"steps": s, "duration_s": d, "controllers": c}, steps, values,
              values),
    st.builds(lambda s: [{"t": t, "q_ref_deg": q} for t, q in s], good_steps))


@PROPERTY
@given(scenario_docs, st.sampled_from([".yaml", ".json"]))
def test_load_scenario_any_document(tmp_path, doc, suffix):
    path = tmp_path / f"scenario{suffix}"
    try:
        text = json.dumps(doc) if suffix == ".json" else yaml.safe_dump(doc)
    except (ValueError, OverflowError):     # json cannot write nan/10**400: try the YAML route
        path = tmp_path / "scenario.yaml"
        text = yaml.safe_dump(doc)
    path.write_text(text)
    try:
        sc = load_scenario(path)
    except ValueError as exc:
        assert str(path) in str(exc), f"the message must name the file: {exc}"
        return
    times = [t for t, _ in sc.steps]
    assert times[0] == 0.0 and all(b > a for a, b in zip(times, times[1:]))
    assert all(abs(math.degrees(q)) <= HUB_RANGE_DEG for _, q in sc.steps)
    assert times[-1] < sc.duration_s <= 600


@PROPERTY
@given(st.text(max_size=80))
def test_load_scenario_any_text(tmp_path, text):
    path = tmp_path / "scenario.yaml"
    path.write_text(text)
    try:
        load_scenario(path)
    except ValueError as exc:
        assert str(exc)


@PROPERTY
@given(good_steps, st.floats(allow_nan=True, allow_infinity=True))
def test_scenario_reference_is_piecewise_constant(pairs, duration):
    pairs = [(0.0, pairs[0][1])] + sorted(set(pairs[1:]))
    try:
        sc = Scenario("x", tuple((t, math.radians(q)) for t, q in pairs), duration)
    except ValueError as exc:
        assert "scenario 'x'" in str(exc)
        return
    for t, q in sc.steps:
        assert sc.reference(t) == q            # each set-point holds from its own time on
