"""experiments/execution_rules.py: its rule policy is the method's deterministic action for
the method's own rule and one member's action for a one-hot rule; its --quick mode writes
its results; a policy without an ensemble is refused in one line."""

import dataclasses
import json
import os
import sys

import jax
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "experiments"))

import execution_rules as ER  # noqa: E402

from hybrid_lmc_jax.agents import SACConfig, ensemble_init, sac_init  # noqa: E402
from hybrid_lmc_jax.agents.policy import PolicySpec  # noqa: E402
from hybrid_lmc_jax.envs import EnvConfig  # noqa: E402
from hybrid_lmc_jax.evaluation.evaluate import exported_apply  # noqa: E402
from hybrid_lmc_jax.export import export_policy  # noqa: E402
from hybrid_lmc_jax.methods import METHODS  # noqa: E402


def _obs_and_tau(n=16, obs_dim=15):
    rng = np.random.default_rng(0)
    return (rng.normal(size=(n, obs_dim)).astype(np.float32),
            rng.normal(scale=3.0, size=(n,)).astype(np.float32))


def test_rule_policy_is_the_fused_action_and_a_one_hot_rule_is_that_member():
    spec, params, _ = ER.load("pretrained")
    obs, tau = _obs_and_tau(obs_dim=np.asarray(params["obs_mean"]).shape[0])
    key = jax.random.PRNGKey(0)
    rule = jax.vmap(ER.rule_policy(spec), in_axes=(None, 0, 0, None))
    members = jax.tree_util.tree_leaves(params["actor"])[0].shape[0]
    own = rule({**params, "weights": np.ones((members,), np.float32),
                "var_h": np.float32(spec.sigma_h2)}, obs, tau, key)
    fused = jax.vmap(exported_apply(spec), in_axes=(None, 0, 0, None))(params, obs, tau, key)
    np.testing.assert_allclose(own, fused, rtol=1e-5, atol=1e-6)
    m = 3
    alone = rule({**params, "weights": np.eye(members, dtype=np.float32)[m],
                  "var_h": np.float32(ER.NO_PRIOR)}, obs, tau, key)
    one = {**params, "actor": jax.tree_util.tree_map(lambda x: x[m:m + 1], params["actor"])}
    mean_of_one = exported_apply(dataclasses.replace(spec, ensemble_only=True))
    ref = jax.vmap(mean_of_one, in_axes=(None, 0, 0, None))(one, obs, tau, key)
    np.testing.assert_allclose(alone, ref, rtol=1e-5, atol=1e-6)
    assert not np.allclose(alone, own, atol=1e-3)  # the prior and the other members matter


def test_quick_writes_results(tmp_path):
    assert ER.main(["--quick", "--out-dir", str(tmp_path)]) == 0
    doc = json.load(open(tmp_path / "execution_rules.json"))
    names = doc["rules"]
    assert names[0] == "lqr" and names[1].endswith("(the method)")
    assert sum(n.startswith("member") for n in names) == 10 and len(names) == 15
    for n in names:
        assert set(doc["cells"][n]) == set(ER.EVAL_TASKS)
        assert doc["cells"][n]["velocity"]["case1"]["position"] > 0
    md = open(tmp_path / "execution_rules.md").read()
    assert "| member 9 alone |" in md and "nothing trained" in md and "## Discussion" in md
    assert open(tmp_path / "execution_rules.png", "rb").read(8) == b"\x89PNG\r\n\x1a\n"


def test_a_policy_without_an_ensemble_or_a_missing_file_exits_2(capsys, tmp_path):
    sac = SACConfig(hidden=(16, 16))
    actor = ensemble_init(lambda k: sac_init(sac, k, 15, 1), jax.random.PRNGKey(2), 1).actor_params
    single = export_policy(tmp_path / "s.npz", PolicySpec(METHODS["sac_lqr"], sac), actor,
                           EnvConfig())
    for path, what in ((str(tmp_path / "nope.npz"), "nope.npz"),
                       (single, "method sac_lqr has no ensemble to fuse")):
        assert ER.main(["--quick", "--policy", path, "--out-dir", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("execution_rules: ") and what in err[0]
    assert not os.path.exists(tmp_path / "out")
