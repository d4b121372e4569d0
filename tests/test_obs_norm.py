"""Observation normalisation (``TrainConfig.normalize_obs``, agents/obs_norm.py): the
running statistics, the actor folded onto raw observations, and the trainer keeping them."""

import jax
import jax.numpy as jnp
import numpy as np

from hybrid_lmc_jax.agents import SACConfig
from hybrid_lmc_jax.agents.networks import GaussianActor
from hybrid_lmc_jax.agents.obs_norm import (
    STD_MIN,
    fold_into_actor,
    normalize,
    stats_init,
    stats_std,
    stats_update,
)
from hybrid_lmc_jax.agents.policy import act
from hybrid_lmc_jax.envs import EnvConfig
from hybrid_lmc_jax.training.selection import raw_actor, selected_actor
from hybrid_lmc_jax.training.trainer import TrainConfig, make_train, phys_range

CFG = SACConfig(hidden=(8, 8))


def _obs(key, n, scale):
    return jax.random.normal(key, (n, 4)) * jnp.asarray(scale) + 3.0


def test_running_stats_equal_the_statistics_of_all_batches():
    scale = [0.01, 1.0, 100.0, 0.0]  # the last entry is constant
    batches = [_obs(jax.random.PRNGKey(i), n, scale) for i, n in enumerate((7, 1, 40))]
    stats = stats_init(4)
    np.testing.assert_array_equal(stats_std(stats), 1.0)  # nothing seen: identity
    for b in batches:
        stats = stats_update(stats, b)
    allx = np.concatenate([np.asarray(b, np.float64) for b in batches])
    assert float(stats.count) == 48
    np.testing.assert_allclose(stats.mean, allx.mean(0), rtol=1e-5)
    np.testing.assert_allclose(stats_std(stats)[:3], allx.std(0)[:3], rtol=1e-4)
    assert float(stats_std(stats)[3]) == np.float32(STD_MIN)
    z = normalize(stats, jnp.asarray(allx, jnp.float32))
    np.testing.assert_allclose(np.std(np.asarray(z), 0)[:3], 1.0, rtol=1e-3)
    assert normalize(None, batches[0]) is batches[0]


def test_the_folded_actor_on_raw_observations_is_the_actor_on_normalized_ones():
    actor = GaussianActor(1, CFG.hidden)
    obs = _obs(jax.random.PRNGKey(1), 64, [0.04, 0.1, 1.0, 2.0])
    # an ensemble of 3: the fold acts on every member's first layer
    params = jax.vmap(lambda k: actor.init(k, obs[0]))(jax.random.split(jax.random.PRNGKey(2), 3))
    stats = stats_update(stats_init(4), obs)
    folded = fold_into_actor(params, stats)
    want = jax.vmap(lambda p: actor.apply(p, normalize(stats, obs)))(params)
    got = jax.vmap(lambda p: actor.apply(p, obs))(folded)
    for w, g in zip(want, got, strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-4, atol=1e-5)
    # only the first layer changes, and it does
    assert not np.allclose(folded["params"]["Dense_0"]["kernel"],
                           params["params"]["Dense_0"]["kernel"])
    np.testing.assert_array_equal(folded["params"]["Dense_1"]["kernel"],
                                  params["params"]["Dense_1"]["kernel"])
    assert fold_into_actor(params, None) is params


def _config(normalize_obs):
    return TrainConfig(
        method="hybrid_lmc", env=EnvConfig(task="balance", episode_time=1.0), num_envs=2,
        members=2, total_steps=2 * 2 * 2, collect_steps=2, grad_steps=1, batch_size=4,
        buffer_size=64, warmup_steps=2, iters_per_chunk=2, eval_trials=1, sac=CFG,
        normalize_obs=normalize_obs)


def test_a_training_chunk_keeps_the_statistics_of_what_it_collected():
    cfg = _config(True)
    tr = make_train(cfg)
    lo, hi = phys_range(cfg)
    ts0 = jax.jit(tr.init)(jax.random.PRNGKey(0), lo, hi, 0, 1.0, 0)
    ts, metrics = jax.jit(tr.chunk)(ts0)
    n = int(ts.buffer.size)
    seen = np.asarray(ts.buffer.data.obs[:n], np.float64)
    assert float(ts.obs_stats.count) == n == 8
    np.testing.assert_allclose(ts.obs_stats.mean, seen.mean(0), rtol=1e-4, atol=1e-6)
    assert np.all(np.isfinite(np.asarray(metrics["critic_loss"])))
    # what leaves the trainer acts on raw observations as the members act on normalized
    actor = raw_actor(ts)
    o, tau, k = jnp.asarray(seen[:1][0], jnp.float32), jnp.asarray(0.3), jax.random.PRNGKey(3)
    a_raw = act(tr.spec, actor, o, tau, k, deterministic=True)[0]
    a_norm = act(tr.spec, ts.agent.actor_params, normalize(ts.obs_stats, o), tau, k,
                 deterministic=True)[0]
    np.testing.assert_allclose(a_raw, a_norm, rtol=1e-4, atol=1e-5)
    final = selected_actor(ts, "final")["params"]["Dense_0"]["bias"]
    np.testing.assert_array_equal(final, actor["params"]["Dense_0"]["bias"])


def test_without_normalisation_the_state_has_no_statistics():
    # no leaves: checkpoints written before the option existed still load
    cfg = _config(False)
    tr = make_train(cfg)
    lo, hi = phys_range(cfg)
    ts = jax.eval_shape(tr.init, jax.random.PRNGKey(0), lo, hi, 0, 1.0, 0)
    assert ts.obs_stats is None
    assert raw_actor(ts) is ts.agent.actor_params
