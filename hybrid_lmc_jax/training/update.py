"""The update phase of an iteration (Algorithm 1's update): G gradient steps of every
(or one randomly selected) ensemble member on its own minibatches, one ``lax.scan``, and
the step's metrics as the iteration logs them."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from hybrid_lmc_jax.agents import masked_update, select_one_mask
from hybrid_lmc_jax.agents.ensemble import where_members
from hybrid_lmc_jax.agents.learners import config_of, learner_of
from hybrid_lmc_jax.agents.obs_norm import normalize
from hybrid_lmc_jax.agents.sac import FusedPolicy
from hybrid_lmc_jax.methods import get_method
from hybrid_lmc_jax.training.buffer import buffer_sample_many
from hybrid_lmc_jax.training.train_config import TrainConfig


def _update_fn(cfg: TrainConfig):
    learner = learner_of(get_method(cfg.method))
    if cfg.actor_loss_at == "fused":
        return functools.partial(_fused_step, cfg, learner)
    return masked_update(functools.partial(learner.update, config_of(cfg, learner)))


def _fused_step(cfg: TrainConfig, learner, agent, batches, keys, mask):
    """masked_update's step for the ``fused`` reading: member m's losses act with eq. (3)'s
    phi over all members' actors as they were before the step (its own live); the
    learner's update takes it as ``fused`` (agents/learners.py)."""
    def one(state, batch, key, m):
        fused = FusedPolicy(agent.actor_params, m, cfg.sigma_h2)
        return learner.update(config_of(cfg, learner), state, batch, key, fused)

    members = jnp.arange(mask.shape[0])
    new, metrics = jax.vmap(one)(agent, batches, keys, members)
    return where_members(mask, new, agent), metrics


def update_phase(cfg: TrainConfig, sz, agent, buffer, key, obs_stats=None):
    """G gradient steps of every (or one randomly selected) member: a lax.scan;
    ``obs_stats``: the minibatches' observations normalised (agents/obs_norm.py).
    Returns the agent and each metric's mean over the G steps of :func:`over_members`'
    step values."""
    k_batch, k_upd, k_sel = jax.random.split(key, 3)
    batches = buffer_sample_many(buffer, k_batch, cfg.grad_steps, sz.members, cfg.batch_size)
    batches = batches._replace(obs=normalize(obs_stats, batches.obs),
                               next_obs=normalize(obs_stats, batches.next_obs))
    if sz.batch_sharding is not None:
        batches = jax.lax.with_sharding_constraint(batches, sz.batch_sharding)
    keys = jax.random.split(k_upd, cfg.grad_steps * sz.members).reshape(
        cfg.grad_steps, sz.members, -1)
    if cfg.agent_selection == "random_one":
        mask = select_one_mask(k_sel, sz.members)
    else:
        mask = jnp.ones((sz.members,), bool)
    step = _update_fn(cfg)
    names: list[str] = []  # the metrics' order in a step's row, set when body is traced

    def body(ag, xs):
        ag, metrics = step(ag, xs[0], xs[1], mask)
        row = over_members(metrics)
        names[:] = sorted(row)
        return ag, metric_row(row, names)

    agent, rows = jax.lax.scan(body, agent, (batches, keys))
    means = jnp.mean(rows, axis=0)
    return agent, {name: means[i] for i, name in enumerate(names)}


def metric_row(metrics: dict, names: list[str]) -> jax.Array:
    """A step's scalar metrics as one float32 vector in ``names``' order: the scan then
    stacks one array instead of one a metric (on a GPU, one dynamic-update-slice kernel a
    gradient step instead of one a metric: docs/design.md, "The update's kernels")."""
    for name in names:
        if jnp.shape(metrics[name]) != ():
            raise ValueError(f"update metric {name!r} is not a scalar: shape "
                             f"{jnp.shape(metrics[name])}")
    return jnp.stack([jnp.asarray(metrics[n], jnp.float32) for n in names])


def over_members(metrics: dict) -> dict:
    """One step's per-member metrics (M,) -> their means, plus ``alpha_max``, the hottest
    member's temperature (SAC): a mean alone hides one member whose alpha runs away."""
    out = {k: jnp.mean(v) for k, v in metrics.items()}
    if "alpha" in metrics:
        out["alpha_max"] = jnp.max(metrics["alpha"])
    return out


def zero_update_metrics(cfg, sz, agent, buffer, key, obs_stats=None):
    """Zeros shaped like :func:`update_phase`'s metrics (an iteration before warm-up ends)."""
    _, metrics = jax.eval_shape(functools.partial(update_phase, cfg, sz), agent, buffer, key,
                                obs_stats)
    return jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), metrics)
