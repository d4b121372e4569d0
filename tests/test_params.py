"""Foundation test 5: bad physical parameters are rejected, naming field and range."""

import math

import pytest

from hybrid_lmc_jax.robot import CASES, PhysicalParams, get_case


@pytest.mark.parametrize(
    "kwargs,field",
    [
        ({"mass": 0.0}, "mass"),
        ({"mass": -3.0}, "mass"),
        ({"mass": 405.0}, "mass"),
        ({"gear": 0.0}, "gear"),
        ({"gear": -1.0}, "gear"),
        ({"friction": 0.0}, "friction"),
        ({"friction": -0.5}, "friction"),
        ({"com": 2.0}, "com"),
        ({"mass": math.nan}, "mass"),
        ({"friction": math.inf}, "friction"),
        ({"gear": "fast"}, "gear"),
    ],
)
def test_bad_params_raise_naming_field_and_range(kwargs, field):
    with pytest.raises(ValueError) as e:
        PhysicalParams(**kwargs)
    msg = str(e.value)
    assert msg.startswith(field)
    if not isinstance(next(iter(kwargs.values())), str):
        assert "allowed range" in msg


def test_cases_of_table2():
    assert get_case("case1").as_tuple() == (4.05, 1.0, 1.0, 0.0)
    assert get_case("2").as_tuple() == (8.05, 1.3, 1.3, 0.12)
    assert get_case("Case 3").as_tuple() == (14.05, 0.9, 1.1, -0.12)
    assert get_case("normal") == CASES["case1"]
    with pytest.raises(ValueError, match="unknown case 'case9'"):
        get_case("case9")


def test_params_frozen():
    p = PhysicalParams()
    with pytest.raises(AttributeError):
        p.mass = 3.0
