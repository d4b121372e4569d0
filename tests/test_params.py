"""Foundation test 5: bad physical parameters are rejected, naming field and range."""

import math

import jax
import numpy as np
import pytest

from hybrid_lmc_jax.envs.config_io import env_config_from_dict
from hybrid_lmc_jax.robot import AXES, CASES, ParamRanges, PhysicalParams, get_case
from hybrid_lmc_jax.robot import params as P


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
        ({"torso_com_x": 0.5}, "torso_com_x"),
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
    assert get_case("case1").case_tuple() == (4.05, 1.0, 1.0, 0.0)
    assert get_case("2").case_tuple() == (8.05, 1.3, 1.3, 0.12)
    assert get_case("Case 3").case_tuple() == (14.05, 0.9, 1.1, -0.12)
    assert get_case("normal") == CASES["case1"]
    # the torso CoM offset is the plant's own, not the case's
    assert {get_case(c).torso_com_x for c in CASES} == {P.PLANT_TORSO_COM_X["satyrr"]}
    assert P.PLANT_TORSO_COM_X["satyrr"] != 0.0
    assert {get_case(c, "wip").torso_com_x for c in CASES} == {0.0}
    assert get_case("case2", "wip").case_tuple() == get_case("case2").case_tuple()
    with pytest.raises(ValueError, match="unknown plant 'mars'"):
        get_case("case1", "mars")
    with pytest.raises(ValueError, match="unknown case 'case9'"):
        get_case("case9")


def test_params_frozen():
    p = PhysicalParams()
    with pytest.raises(AttributeError):
        p.mass = 3.0


def test_bounds_and_the_one_draw():
    p = get_case("case2")
    lo, hi = P.bounds(p)
    assert tuple(lo) == tuple(hi) == tuple(np.float32(v) for v in p.as_tuple())
    lo, hi = P.bounds(p, ParamRanges())  # the robot's own offset is not randomized by default
    assert lo[AXES.index("torso_com_x")] == hi[AXES.index("torso_com_x")] == np.float32(p.torso_com_x)
    assert (lo[0], hi[0]) == (3.0, 15.0)
    lo, hi = P.bounds(p, ParamRanges(torso_com_x=(-0.02, 0.03)))
    b = P.draw(jax.random.PRNGKey(0), lo, hi, 500)
    assert all(np.asarray(a).shape == (500,) for a in b)
    for k, a in enumerate(b):
        assert np.all(np.asarray(a) >= lo[k] - 1e-7) and np.all(np.asarray(a) <= hi[k] + 1e-7)
    x = np.asarray(b.torso_com_x)
    assert x.min() < -0.015 and x.max() > 0.025  # it is drawn, over its range
    one = P.draw(jax.random.PRNGKey(1), lo, hi)
    assert all(np.ndim(a) == 0 for a in one)
    with pytest.raises(ValueError, match="torso_com_x"):
        ParamRanges(torso_com_x=(0.0, 0.5))


def test_configs_from_before_the_plant_read_as_the_wip_plant():
    old = {"task": "velocity", "sim": {"timestep": 0.002},
           "params": {"mass": 8.05, "gear": 1.3, "friction": 1.3, "com": 0.12}}
    cfg = env_config_from_dict(old)
    assert cfg.plant == "wip" and cfg.physical.torso_com_x == 0.0
    assert cfg.physical.case_tuple() == (8.05, 1.3, 1.3, 0.12)
    new = env_config_from_dict({"task": "velocity", "sim": {"plant": "satyrr"}, "params": None})
    assert new.plant == "satyrr" and new.physical == P.nominal("satyrr")
