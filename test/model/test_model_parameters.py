"""Link parameters: Table I defaults, YAML round trip, and the errors bad input must give.

Every error must name the field and the allowed range (issue 2), so the tests assert on the
message, not only on the exception type.
"""
import math
import re

import pytest

from flexlink_model import LinkParameters, ParameterError, load_parameters, save_parameters
from flexlink_model.parameters import REQUIRED_IN_FILE
from flexlink_model.parameters import MOUNTINGS

from pathlib import Path

CONFIG = Path(__file__).resolve().parents[2] / "config" / "link_table1.yaml"


def test_defaults_are_table_one():
    p = LinkParameters()
    # Paper Table I, exactly as printed.
    assert (p.length, p.young_modulus, p.flexural_stiffness) == (1.5, 230e9, 191.67)
    assert (p.width, p.thickness, p.mass_per_length) == (1e-2, 1e-2, 0.788)
    assert (p.sensor_position, p.rayleigh_alpha, p.rayleigh_beta) == (0.75, 0.45, 4.2e-5)
    assert p.n_elements == 4
    # EJ / E must be the section's a b^3 / 12 (within the 5 % the validation allows): Table I's
    # E, EJ and section agree to 0.006 %.
    assert math.isclose(p.flexural_stiffness / p.young_modulus, p.width * p.thickness**3 / 12,
                        rel_tol=1e-3)
    assert math.isclose(p.link_inertia, 0.788 * 1.5**3 / 3)


def test_shipped_config_is_the_defaults():
    """config/link_table1.yaml is what save_parameters writes for the defaults."""
    assert load_parameters(CONFIG) == LinkParameters()


def test_yaml_round_trip(tmp_path):
    p = LinkParameters(n_elements=7, hub_inertia=0.01, mounting="above", gravity=0.0)
    save_parameters(p, tmp_path / "p.yaml")
    assert load_parameters(tmp_path / "p.yaml") == p


TABLE_ONE = "".join(f"{k}: {getattr(LinkParameters(), k)!r}\n" for k in REQUIRED_IN_FILE)


def test_table_one_fields_are_required_the_others_default(tmp_path):
    """A file must describe the link (Table I fields); mesh, hub, mounting, actuator and
    amplifier fields take their documented defaults; a top-level `link:` key is optional."""
    (tmp_path / "p.yaml").write_text(TABLE_ONE + "n_elements: 8\n")
    assert load_parameters(tmp_path / "p.yaml") == LinkParameters(n_elements=8)
    indented = "".join("  " + line + "\n" for line in TABLE_ONE.splitlines())
    (tmp_path / "q.yaml").write_text("link:\n" + indented + "  hub_inertia: 0.0\n")
    assert load_parameters(tmp_path / "q.yaml") == LinkParameters(hub_inertia=0.0)


def test_missing_required_key_is_named(tmp_path):
    text = "".join(line + "\n" for line in TABLE_ONE.splitlines() if not line.startswith("thickness"))
    (tmp_path / "p.yaml").write_text(text)
    with pytest.raises(ParameterError, match=r"missing required parameter\(s\) \['thickness'\]"):
        load_parameters(tmp_path / "p.yaml")


def test_yaml_floats_in_exponent_notation(tmp_path):
    """PyYAML's YAML 1.1 resolver reads `1e-2` or `2.3e11` as strings; the loader must read
    them as the numbers a person means."""
    rest = "".join(line + "\n" for line in TABLE_ONE.splitlines()
                   if line.split(":")[0] not in ("young_modulus", "width", "rayleigh_beta"))
    (tmp_path / "p.yaml").write_text(rest + "young_modulus: 2.3e11\nwidth: 1e-2\nrayleigh_beta: 4.2e-5\n")
    p = load_parameters(tmp_path / "p.yaml")
    assert (p.young_modulus, p.width, p.rayleigh_beta) == (2.3e11, 1e-2, 4.2e-5)
    assert isinstance(p.n_elements, int)


@pytest.mark.parametrize("changes, field, allowed", [
    ({"length": -1.0}, "length", "0.0 < value <= 20.0"),
    ({"length": 0.0}, "length", "0.0 < value <= 20.0"),
    ({"flexural_stiffness": 0.0}, "flexural_stiffness", "0.0 < value"),
    ({"flexural_stiffness": -5.0}, "flexural_stiffness", "0.0 < value"),
    ({"young_modulus": -1.0}, "young_modulus", "0.0 < value"),
    ({"mass_per_length": 0.0}, "mass_per_length", "0.0 < value"),
    ({"mass_per_length": -0.7}, "mass_per_length", "0.0 < value"),
    ({"n_elements": 0}, "n_elements", "1 <= value <= 64"),
    ({"n_elements": 65}, "n_elements", "1 <= value <= 64"),
    ({"hub_inertia": -1e-3}, "hub_inertia", "0.0 <= value"),
    ({"rayleigh_alpha": -0.1}, "rayleigh_alpha", "0.0 <= value"),
    ({"torque_limit": 0.0}, "torque_limit", "0.0 < value"),
    ({"mounting": "sideways"}, "mounting", "one of 'below', 'above', 'horizontal'"),
])
def test_out_of_range_names_field_and_range(changes, field, allowed):
    with pytest.raises(ParameterError) as err:
        LinkParameters(**changes)
    msg = str(err.value)
    assert msg.startswith(field + " = "), msg
    assert allowed in msg, msg


@pytest.mark.parametrize("changes, field, what", [
    ({"length": "1.5"}, "length", "must be a number in m"),
    ({"length": True}, "length", "must be a number"),
    ({"n_elements": 4.0}, "n_elements", "must be an integer"),
    ({"n_elements": True}, "n_elements", "must be an integer"),
    ({"gravity": float("nan")}, "gravity", "must be finite"),
    ({"hub_inertia": float("inf")}, "hub_inertia", "must be finite"),
])
def test_wrong_type_names_field(changes, field, what):
    with pytest.raises(ParameterError) as err:
        LinkParameters(**changes)
    assert str(err.value).startswith(field + " = ") and what in str(err.value), str(err.value)


def test_cross_field_checks():
    with pytest.raises(ParameterError, match=r"sensor_position = 2.0 m lies beyond the link.*"
                                             r"sensor_position <= length \(1.5 m\)"):
        LinkParameters(sensor_position=2.0)
    # EJ = 100 with E = 230 GPa would need a different section: the strain would be wrong.
    with pytest.raises(ParameterError, match=r"flexural_stiffness / young_modulus.*allowed mismatch 5 %"):
        LinkParameters(flexural_stiffness=100.0)


def test_replace_is_validated():
    with pytest.raises(ParameterError, match="n_elements"):
        LinkParameters().replace(n_elements=0)


@pytest.mark.parametrize("text, pattern", [
    ("lenght: 1.5\n", r"unknown parameter\(s\) \['lenght'\]; allowed: \[.*'length'"),
    ("link:\n  length: -2\n", r"length = -2 m is out of range: allowed 0.0 < value <= 20.0"),
    ("length: [1, 2\n", r"not valid YAML"),
    ("- 1.5\n- 4\n", r"expected a mapping of parameter names to values, got list"),
    ("n_elements: four\n", r"n_elements = 'four' must be an integer \(1 <= value <= 64\)"),
    ("mounting: left\n", r"mounting = 'left' is not allowed: one of 'below', 'above', 'horizontal'"),
    ("mass_per_length: 0\n", r"mass_per_length = 0 kg/m is out of range: allowed 0.0 < value"),
])
def test_bad_files(tmp_path, text, pattern):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ParameterError, match=pattern) as err:
        load_parameters(path)
    if "YAML" not in pattern:
        # Errors about the content name the file they came from (or the field, for
        # field-level errors raised by the dataclass).
        assert str(path) in str(err.value) or re.match(r"^\w+ = ", str(err.value))


def test_missing_file_is_a_parameter_error(tmp_path):
    with pytest.raises(ParameterError, match="cannot read parameter file"):
        load_parameters(tmp_path / "nope.yaml")


def test_describe_covers_every_field():
    rows = LinkParameters.describe()
    assert [r["name"] for r in rows] == list(LinkParameters().to_dict())
    by_name = {r["name"]: r for r in rows}
    assert by_name["length"]["range"] == "0.0 < value <= 20.0"
    assert by_name["mounting"]["range"] == "one of " + ", ".join(repr(m) for m in MOUNTINGS)
    assert all(r["doc"] for r in rows)
