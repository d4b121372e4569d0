"""Run by tests/test_agents.py in a fresh interpreter: a learner row added to the table
(agents/learners.py) is all a new learner needs besides its own module. The row ``toy``
is DDPG's under a new name, with a config type of its own and two methods; it is added
once agents/ is imported (learners.py is part of it), so the two modules of agents/ that
read the table at import, policy.py and the package's __init__, are read again. Every
other module is imported after the row is in. Prints "ok"; an assertion fails otherwise."""

import dataclasses
import importlib
import json
import os
import tempfile

import jax
import numpy as np

import hybrid_lmc_jax.agents.learners as L
from hybrid_lmc_jax.agents.ddpg import DDPGConfig


@dataclasses.dataclass(frozen=True)
class ToyConfig(DDPGConfig):
    hidden: tuple[int, ...] = (8,)
    noise_std: float = 0.3


L.LEARNERS["toy"] = dataclasses.replace(
    L.LEARNERS["ddpg"], name="toy", config=ToyConfig,
    methods=(("toy", 1, "direct", False), ("toy_lqr", 1, "direct", True)))
import hybrid_lmc_jax.agents.policy  # noqa: E402

importlib.reload(hybrid_lmc_jax.agents.policy)
importlib.reload(hybrid_lmc_jax.agents)

from hybrid_lmc_jax import cli, deploy  # noqa: E402
from hybrid_lmc_jax.agents.policy import PolicySpec  # noqa: E402
from hybrid_lmc_jax.bench.overrides import parse_train_overrides  # noqa: E402
from hybrid_lmc_jax.export import export_policy, load_policy  # noqa: E402
from hybrid_lmc_jax.methods import METHOD_NAMES, METHODS, Method  # noqa: E402
from hybrid_lmc_jax.training import configio, presets, trainer  # noqa: E402
from hybrid_lmc_jax.training.train_config import TrainConfig  # noqa: E402


def check_methods():
    assert METHOD_NAMES == ("lqr", "ddpg", "sac", "toy", "ddpg_lqr", "sac_lqr", "toy_lqr",
                            "bcf", "hybrid_lmc"), METHOD_NAMES
    assert METHODS["toy_lqr"] == Method("toy_lqr", "toy", 1, "direct", True)
    helptext = cli.TrainArgs.__dataclass_fields__["method"].metadata["help"]  # from the table
    assert helptext == ("lqr, ddpg, sac, toy, ddpg_lqr, sac_lqr, toy_lqr, bcf or "
                        "hybrid_lmc"), helptext


def check_configs():
    """TrainConfig's and PolicySpec's field, config.json, the builder, bench's parser."""
    for owner in (TrainConfig, PolicySpec):
        names = [f.name for f in dataclasses.fields(owner)]
        assert names[names.index("sac"):][:3] == ["sac", "ddpg", "toy"], names
        assert owner.__dataclass_fields__["toy"].default == ToyConfig()
    cfg = presets.build_config("fast", "toy", toy={"hidden": [4, 4]}, seed=2)
    assert cfg.toy == ToyConfig(hidden=(4, 4)) and hash(cfg) == hash(dataclasses.replace(cfg))
    doc = json.loads(json.dumps(configio.to_dict(cfg)))
    assert doc["toy"]["hidden"] == [4, 4] and doc["toy"]["noise_std"] == 0.3
    assert configio.train_config_from_dict(doc) == cfg
    assert type(configio.train_config_from_dict(doc).toy) is ToyConfig
    assert dataclasses.replace(cfg, toy=ToyConfig(lr=0.5)).toy.lr == 0.5
    try:
        parse_train_overrides("toy=1")  # nested, like sac and ddpg: not a scalar key
        raise AssertionError("bench --train took toy=1")
    except ValueError as e:
        assert "unknown key 'toy'" in str(e), e
    return cfg


def check_training_and_export(cfg):
    """The trainer's spec and agent, the policy file and deploy.py's reading of it."""
    tr = trainer.make_train(cfg)
    assert tr.spec.toy == cfg.toy and tr.spec.method == METHODS["toy"]
    lo, hi = trainer.phys_range(cfg)
    state = jax.eval_shape(tr.init, jax.random.PRNGKey(0), lo, hi, 0, 1.0, 0)
    assert type(state.agent).__name__ == "DDPGState"
    assert state.agent.actor_params["params"]["Dense_0"]["kernel"].shape == (1, 15, 4)
    agent = L.LEARNERS["toy"].init(cfg.toy, jax.random.PRNGKey(1), 15, 1)
    params = jax.tree.map(lambda x: x[None], agent.actor_params)
    with tempfile.TemporaryDirectory() as d:
        path = export_policy(os.path.join(d, "toy.npz"), tr.spec, params, cfg.env,
                             configio.to_dict(cfg))
        raw = dict(np.load(path))
        assert json.loads(str(raw["toy_config"]))["noise_std"] == 0.3
        assert str(raw["learner"]) == "toy" and str(raw["actor_kind"]) == "deterministic"
        assert load_policy(path).spec == tr.spec
        n, diff = deploy.selftest(deploy.Controller.load(path))
        assert n > 0 and diff < 1e-5, diff


check_methods()
check_training_and_export(check_configs())
print("ok")
