"""The learner's candidate options of issue 25 (item 2): the actor loss taken at eq. (3)'s
executed action (``actor_loss_at="fused"``) and the temperature's bound (``alpha_max``);
issue 28's flat optimizer and Polyak buffers (``flat_updates``)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hybrid_lmc_jax.agents import SACConfig, ensemble_init, masked_update, sac_init, sac_update
from hybrid_lmc_jax.agents.ensemble import member_moments, take_member
from hybrid_lmc_jax.agents.fusion import hybrid_sample
from hybrid_lmc_jax.agents.networks import GaussianActor
from hybrid_lmc_jax.agents.sac import FusedPolicy, Transition, policy_moments
from hybrid_lmc_jax.envs import EnvConfig
from hybrid_lmc_jax.training.checkpoint import load_checkpoint, save_checkpoint
from hybrid_lmc_jax.training.trainer import (
    TrainConfig,
    make_train,
    phys_range,
    resolved_prior_units,
)

CFG = SACConfig(hidden=(8, 8))
M, B, OBS = 3, 5, 15


def _ensemble(seed=0):
    import functools
    return ensemble_init(functools.partial(sac_init, CFG, obs_dim=OBS, act_dim=1),
                         jax.random.PRNGKey(seed), M)


def _batch(key, mu_h=True):
    k = jax.random.split(key, 4)
    h = jax.random.normal(k[3], (B, 1)) if mu_h else None
    return Transition(jax.random.normal(k[0], (B, OBS)), jnp.tanh(jax.random.normal(k[1], (B, 1))),
                      jax.random.normal(k[2], (B,)), jax.random.normal(k[0], (B, OBS)),
                      jnp.ones((B,)), h, h)


def test_fused_moments_are_the_executed_phi_of_eq_3():
    ens, actor = _ensemble(), GaussianActor(1, CFG.hidden)
    batch = _batch(jax.random.PRNGKey(1))
    for m in range(M):
        pi = policy_moments(actor, FusedPolicy(ens.actor_params, jnp.asarray(m), 0.4))
        mu, log_std = pi(take_member(ens.actor_params, m), batch.obs, batch.mu_h)
        mu_m, var_m = member_moments(actor, ens.actor_params, batch.obs)
        _, info = hybrid_sample(jax.random.PRNGKey(2), mu_m, var_m, batch.mu_h, 0.4)
        np.testing.assert_allclose(mu, info["mu_phi"], rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(np.exp(2 * log_std), info["var_phi"], rtol=1e-5)
    own = policy_moments(actor)(take_member(ens.actor_params, 0), batch.obs, None)
    np.testing.assert_allclose(own[0], actor.apply(take_member(ens.actor_params, 0),
                                                   batch.obs)[0])


def test_fused_gradient_reaches_a_member_through_the_weight_of_eq_3():
    # d mu_phi / d mu_m = w / M with w = sigma_H^2 / (sigma_H^2 + var_Pi): shifting member
    # m's output bias by eps moves phi's mean by (w / M) eps (to first order)
    ens, actor = _ensemble(3), GaussianActor(1, CFG.hidden)
    obs, mu_h = jnp.zeros((1, OBS)), jnp.zeros((1, 1))
    fused = FusedPolicy(ens.actor_params, jnp.asarray(1), 0.4)
    p = take_member(ens.actor_params, 1)
    last = f"Dense_{len(CFG.hidden)}"

    def mean_phi(b0):
        q = jax.tree.map(lambda x: x, p)
        q["params"][last]["bias"] = q["params"][last]["bias"].at[0].set(b0)
        return policy_moments(actor, fused)(q, obs, mu_h)[0][0, 0]

    b0 = p["params"][last]["bias"][0]
    mu_m, var_m = member_moments(actor, ens.actor_params, obs)
    var_pi = jnp.mean(var_m) + jnp.mean((mu_m - jnp.mean(mu_m, 0)) ** 2)
    w = 0.4 / (0.4 + var_pi)
    grad = jax.grad(mean_phi)(b0)
    # the live mean also moves the disagreement term of var_Pi; at d mu = 0 of that term's
    # own effect the first-order factor is w / M plus (mu_H - mu_Pi) d w: check the sum
    d_var = 2.0 * (mu_m[1, 0, 0] - jnp.mean(mu_m[:, 0, 0])) / M
    mu_pi = jnp.mean(mu_m[:, 0, 0])
    dw = -0.4 / (0.4 + var_pi) ** 2 * d_var
    expect = w / M + (mu_pi - 0.0) * dw
    np.testing.assert_allclose(grad, expect, rtol=1e-4)
    assert 0 < float(w) < 1


def test_fused_update_differs_from_own_and_needs_the_prior():
    ens = _ensemble()
    batch, key = _batch(jax.random.PRNGKey(4)), jax.random.PRNGKey(5)
    s0 = take_member(ens, 0)
    own, _ = sac_update(CFG, s0, batch, key)
    fused, met = sac_update(CFG, s0, batch, key, FusedPolicy(ens.actor_params, jnp.asarray(0),
                                                             0.4))
    a = jax.tree_util.tree_leaves(own.actor_params)
    b = jax.tree_util.tree_leaves(fused.actor_params)
    assert any(not np.allclose(x, y) for x, y in zip(a, b, strict=True))
    assert all(np.isfinite(float(v)) for v in met.values())
    with pytest.raises(AssertionError, match="mu_h"):
        sac_update(CFG, s0, _batch(key, mu_h=False), key,
                   FusedPolicy(ens.actor_params, jnp.asarray(0), 0.4))


def test_alpha_max_bounds_the_temperature():
    s0 = take_member(_ensemble(), 0)
    batch = _batch(jax.random.PRNGKey(6), mu_h=False)
    hot = dataclasses.replace(CFG, init_alpha=5.0, alpha_max=2.0)
    s1, met = sac_update(hot, dataclasses.replace(s0, log_alpha=jnp.log(5.0)), batch,
                         jax.random.PRNGKey(7))
    assert float(met["alpha"]) == pytest.approx(2.0)
    free, met2 = sac_update(dataclasses.replace(hot, alpha_max=None),
                            dataclasses.replace(s0, log_alpha=jnp.log(5.0)), batch,
                            jax.random.PRNGKey(7))
    assert float(met2["alpha"]) > 4.0
    with pytest.raises(ValueError, match="alpha_max"):
        SACConfig(alpha_max=0.0)


def test_actor_loss_at_is_checked():
    with pytest.raises(ValueError, match="actor_loss_at"):
        TrainConfig(actor_loss_at="executed")
    with pytest.raises(ValueError, match="no fusion"):
        TrainConfig(method="sac_lqr", actor_loss_at="fused")


def test_prior_units_are_checked_and_reach_the_spec():
    from hybrid_lmc_jax.training.trainer import env_for, spec_for

    with pytest.raises(ValueError, match="prior_units must be"):
        TrainConfig(prior_units="newton")
    with pytest.raises(ValueError, match="method bcf executes no LQR beside its prior"):
        TrainConfig(method="bcf", prior_units="torque_limit")
    cfg = TrainConfig(prior_units="action")
    assert spec_for(cfg, env_for(cfg)).prior_units == cfg.env.action_scale
    default = TrainConfig()  # Hybrid LMC's default: the wheel torque limit
    assert spec_for(default, env_for(default)).prior_units == default.env.sim.wheel_torque_limit
    for method in ("sac_lqr", "bcf", "sac"):  # no prior beside an LQR: action units
        c = TrainConfig(method=method)
        assert resolved_prior_units(c) == "action"
        assert spec_for(c, env_for(c)).prior_scale is None


def test_config_files_say_which_prior_units_their_training_used():
    from hybrid_lmc_jax.training.configio import to_dict, train_config_from_dict

    assert to_dict(TrainConfig())["prior_units"] == "torque_limit"
    assert to_dict(TrainConfig(method="bcf"))["prior_units"] == "action"
    back = train_config_from_dict(to_dict(TrainConfig()))
    assert back == TrainConfig() and resolved_prior_units(back) == "torque_limit"
    assert TrainConfig(prior_units="torque_limit") == TrainConfig()  # the default, said
    a = train_config_from_dict(to_dict(TrainConfig(prior_units="action")))
    assert a == TrainConfig(prior_units="action") != TrainConfig()
    old = to_dict(TrainConfig())
    del old["prior_units"]  # a config.json from before the field: action units
    assert train_config_from_dict(old).prior_units == "action"


def test_a_fused_training_chunk_stores_the_prior_of_s_and_s_next():
    cfg = TrainConfig(
        method="hybrid_lmc", env=EnvConfig(task="balance", episode_time=1.0), num_envs=2,
        members=2, total_steps=2 * 2 * 2, collect_steps=2, grad_steps=1, batch_size=4,
        buffer_size=64, warmup_steps=2, iters_per_chunk=2, eval_trials=1, sac=CFG,
        actor_loss_at="fused")
    tr = make_train(cfg)
    lo, hi = phys_range(cfg)
    ts0 = jax.jit(tr.init)(jax.random.PRNGKey(0), lo, hi, 0, 1.0, 0)
    ts, metrics = jax.jit(tr.chunk)(ts0)
    data, n = ts.buffer.data, int(ts.buffer.size)
    assert n == 8 and data.mu_h.shape[1:] == (1,)
    # the prior of s' of an env's tick is the prior of s of its next tick (no reset here)
    mu_h, nxt = np.asarray(data.mu_h[:n, 0]), np.asarray(data.next_mu_h[:n, 0])
    np.testing.assert_allclose(nxt[:2], mu_h[2:4], rtol=1e-6)
    assert np.any(np.abs(mu_h) > 0)
    assert np.all(np.isfinite(np.asarray(metrics["actor_loss"])))


def _three_updates(cfg):
    """An ensemble of ``cfg`` after three masked (every member) update steps."""
    import functools

    states = ensemble_init(functools.partial(sac_init, cfg, obs_dim=OBS, act_dim=1),
                           jax.random.PRNGKey(0), M)
    step = jax.jit(masked_update(functools.partial(sac_update, cfg)))
    for i in range(3):
        keys = jax.random.split(jax.random.PRNGKey(10 + i), M)
        batches = jax.vmap(lambda k: _batch(k, mu_h=False))(keys)
        states, _ = step(states, batches, keys, jnp.ones((M,), bool))
    return states


def test_flat_updates_give_the_parameters_of_leaf_by_leaf_updates(tmp_path):
    leaf, flat = _three_updates(CFG), _three_updates(dataclasses.replace(CFG, flat_updates=True))
    for name in ("actor_params", "critic_params", "target_critic_params", "log_alpha"):
        got, want = getattr(flat, name), getattr(leaf, name)
        for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
            np.testing.assert_allclose(g, w, rtol=1e-5, atol=1e-6)
    moved = jax.tree.map(lambda a, b: float(jnp.max(jnp.abs(a - b))), flat.critic_params,
                         _ensemble().critic_params)  # the same init key: the three steps
    assert min(jax.tree.leaves(moved)) > 1e-4  # moved every leaf
    # the Adam state is one (M, n_params) buffer per network
    n = sum(x.size for x in jax.tree.leaves(take_member(flat.critic_params, 0)))
    assert flat.critic_opt_state[0].mu.shape == (M, n)
    # a checkpoint loads into its own layout, and names the optimizer key in the other's
    save_checkpoint(tmp_path / "leaf.npz", leaf)
    with pytest.raises(ValueError, match="opt_state"):
        load_checkpoint(tmp_path / "leaf.npz", flat)
    save_checkpoint(tmp_path / "flat.npz", flat)
    back, _ = load_checkpoint(tmp_path / "flat.npz", flat)
    assert np.array_equal(back.critic_opt_state[0].nu, flat.critic_opt_state[0].nu)


@pytest.mark.slow
def test_a_flat_updates_training_resumes_and_exports(tmp_path):
    from hybrid_lmc_jax.cli import main
    from hybrid_lmc_jax.training import loop

    cfg = TrainConfig(  # test_trainer.py's TINY
        method="hybrid_lmc", env=EnvConfig(task="balance", episode_time=1.0), num_envs=4,
        members=3, total_steps=4 * 2 * 3 * 4, collect_steps=2, grad_steps=2, batch_size=16,
        buffer_size=2_000, warmup_steps=8, iters_per_chunk=3, eval_trials=2,
        checkpoint_every=2, sac=SACConfig(hidden=(16, 16), flat_updates=True))
    runs, out = loop.make_runs(cfg), str(tmp_path / "run")
    loop.train_loop(cfg, runs, out, progress=False, max_chunks=2, log=lambda s: None)
    res = loop.train_loop(cfg, runs, out, resume=True, progress=False, log=lambda s: None)
    assert int(np.asarray(res.state.iteration)[0]) == 12
    assert res.state.agent.critic_opt_state[0].mu.ndim == 3  # (runs, M, n): flat, resumed
    assert main(["export", out, "--out", str(tmp_path / "p.npz"), "--select", "final"]) == 0
    with np.load(tmp_path / "p.npz", allow_pickle=False) as z:
        kernel = z["actor/Dense_0/kernel"]
    want = res.state.agent.actor_params["params"]["Dense_0"]["kernel"][0]
    np.testing.assert_array_equal(kernel, np.asarray(want))


def test_the_lqr_beside_a_hybrid_training_takes_its_own_method_choices():
    """The LQR's curve beside a training (training/logs.lqr_baseline) and bench section
    3's LQR run from the training's config: a Hybrid LMC config read back from its file
    (torque_limit written in it; here also fused losses and M = 3), none of it the LQR's."""
    from hybrid_lmc_jax.training.configio import to_dict, train_config_from_dict
    from hybrid_lmc_jax.training.train_config import for_method

    written = TrainConfig(members=3, actor_loss_at="fused")
    cfg = train_config_from_dict(to_dict(written))
    assert cfg == written and resolved_prior_units(cfg) == "torque_limit"
    with pytest.raises(ValueError):
        dataclasses.replace(cfg, method="lqr", members=None)
    lqr = for_method(cfg, "lqr")
    assert (lqr.method, lqr.members, resolved_prior_units(lqr), lqr.actor_loss_at) == (
        "lqr", None, "action", "own")
    assert (lqr.env, lqr.num_envs, lqr.eval_trials) == (cfg.env, cfg.num_envs, cfg.eval_trials)
