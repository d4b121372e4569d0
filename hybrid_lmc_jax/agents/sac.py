"""Soft Actor-Critic with automatic temperature (Haarnoja et al. 2018, arXiv:1812.05905).

One SAC agent is one single RL policy pi_m of the ensemble (Section II-B); Algorithm 1,
line "Compute targets and Update Q-function, policy, and target networks based on SAC".
The losses follow brax ``agents/sac/losses.py``: a factory returns three pure functions.

Hyperparameters follow "Training Details": Adam with learning rate 1e-3 for all three
optimizers, discount 0.99, polyak rho = 0.995 (target <- rho target + (1 - rho) online),
automatic temperature. Choices the paper leaves open:

- target entropy: -act_dim (Haarnoja et al. 2018 v2, section 5 and the softlearning
  defaults; brax uses -act_dim / 2). ``SACConfig.target_entropy=None`` means -act_dim.
- initial temperature: alpha = 1.0, i.e. log_alpha = 0 (softlearning and brax defaults).
- critic loss: 0.5 * mean over the batch of the sum over the twin critics of the squared
  TD error (SpinningUp's loss_q1 + loss_q2, halved).
- update order per step: critic (with the current alpha), actor (against the updated
  critic), temperature (on the actor's pre-update samples), then the polyak target update.

Terminations vs truncations: ``Transition.discount`` is 0 at a fall and 1 otherwise, so a
time-limit truncation still bootstraps from Q(s', a').

Which policy a member's losses take their actions from, in the fused methods (Algorithm 1
says "Update ... policy ... based on SAC" and is silent on it), two readings:

- ``own`` (default, ``fused=None``): each member is a SAC agent on its own: the critic
  target's a', the actor loss's a and the temperature's log pi are those of the member's
  own tanh-Gaussian pi_m, although the buffer holds the executed (fused) actions.
- ``fused`` (:class:`FusedPolicy`): a member's actions in all three losses are samples of
  the executed policy phi of eq. (3) (the mixture of eqs. (4)-(5) over the M members with
  this member's output live and the others' fixed, times the LQR prior N(mu_H, sigma_H^2)),
  so its gradient is that of the executed action: a member sees that eq. (3) passes only
  w = sigma_H^2 / (sigma_H^2 + var_Pi) of its mean to the wheels. Needs mu_H of s and s'
  in the batch (``Transition.mu_h``, ``next_mu_h``).

``SACConfig.alpha_max`` optionally bounds the temperature (None: unbounded, as Haarnoja
et al.; the BCF run of Table II had one member's alpha diverge).
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import optax
from jax.flatten_util import ravel_pytree

from hybrid_lmc_jax.agents.ensemble import member_moments
from hybrid_lmc_jax.agents.fusion import mixture_moments, product_with_prior
from hybrid_lmc_jax.agents.networks import (
    Critic,
    GaussianActor,
    compute_dtype,
    sample_tanh_gaussian,
)


class Transition(NamedTuple):
    """A batch of transitions (shared by SAC and DDPG).

    obs (B, obs_dim), action (B, act_dim) in normalized units [-1, 1] (the executed
    policy part), reward (B,), next_obs (B, obs_dim), discount (B,): 0 where s' is a
    termination (fall), 1 otherwise (including time-limit truncation). mu_h, next_mu_h
    (B, act_dim): the LQR prior's mean at s and s' (tau_LQR / PolicySpec.prior_units),
    stored only for the ``fused`` reading of the losses (module docstring); None otherwise.
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    discount: jax.Array
    mu_h: jax.Array | None = None
    next_mu_h: jax.Array | None = None


def check_transition(batch: Transition) -> None:
    """Shape check at the update boundary: a (B, 1) reward would broadcast silently."""
    lead = batch.obs.shape[:-1]
    assert batch.obs.ndim >= 2, f"obs must be (B, obs_dim), got {batch.obs.shape}"
    assert batch.next_obs.shape == batch.obs.shape, (batch.next_obs.shape, batch.obs.shape)
    assert batch.action.shape[:-1] == lead, f"action {batch.action.shape} vs obs {lead}"
    assert batch.reward.shape == lead, f"reward must be {lead}, got {batch.reward.shape}"
    assert batch.discount.shape == lead, f"discount must be {lead}, got {batch.discount.shape}"


@dataclasses.dataclass(frozen=True)
class SACConfig:
    """SAC hyperparameters (frozen, hashable: may be a static jit argument)."""

    hidden: tuple[int, ...] = (256, 256)
    """Hidden widths of the actor and of each critic (paper: 3-layer MLP)."""
    lr: float = 1e-3
    """Adam learning rate of the actor, the critics and the temperature (paper: 1e-3)."""
    gamma: float = 0.99
    """Discount factor (paper: 0.99)."""
    polyak: float = 0.995
    """rho of target <- rho * target + (1 - rho) * online (paper: 0.995)."""
    target_entropy: float | None = None
    """Target entropy of the temperature loss; None means -act_dim (Haarnoja et al.)."""
    init_alpha: float = 1.0
    """Initial temperature alpha (log_alpha = 0, as softlearning and brax)."""
    reward_scale: float = 1.0
    """Multiplies the reward in the critic target."""
    n_critics: int = 2
    """Number of critics whose minimum forms the target (twin critics: 2)."""
    critic_dtype: str = "float32"
    """Compute dtype of the critics' matmuls: "float32" or "bfloat16" (parameters, Adam and
    the losses stay float32; the actor, which is exported, is always float32)."""
    alpha_max: float | None = None
    """Upper bound on the temperature alpha after each step (None: unbounded)."""
    flat_updates: bool = False
    """Adam's step and the Polyak target update on one flat buffer per network (its
    parameters raveled, :func:`flat_gradient_step`, :func:`flat_polyak_update`) instead
    of leaf by leaf: the same arithmetic (equal to float32 rounding), fewer, larger
    elementwise kernels (issue 28: the ensemble's optimizer loops; measured slower on
    one H200, the raveling costs more than it saves, docs/design.md). The actor's and
    critics' Adam states are then flat vectors, so a checkpoint loads only into a
    training of the same setting (config.json records it)."""

    def __post_init__(self):
        compute_dtype(self.critic_dtype)  # ValueError naming the choices
        if self.alpha_max is not None and not self.alpha_max > 0:
            raise ValueError(f"alpha_max must be > 0 or None, got {self.alpha_max}")


class FusedPolicy(NamedTuple):
    """The executed policy phi of eq. (3) that a member's losses act with in the ``fused``
    reading (module docstring): ``actor_params`` of all M members (stacked, taken before
    the step; only this member's live parameters get a gradient), the member's index, and
    sigma_H^2."""

    actor_params: Any
    member: jax.Array
    var_h: float


class SACNetworks(NamedTuple):
    actor: GaussianActor
    critic: Critic


@flax.struct.dataclass
class SACState:
    """The whole training state of one SAC agent; an ensemble stacks it on axis 0."""

    actor_params: dict
    critic_params: dict
    target_critic_params: dict
    log_alpha: jax.Array
    actor_opt_state: optax.OptState
    critic_opt_state: optax.OptState
    alpha_opt_state: optax.OptState
    step: jax.Array


def make_sac_networks(cfg: SACConfig, act_dim: int) -> SACNetworks:
    return SACNetworks(GaussianActor(act_dim, cfg.hidden),
                       Critic(cfg.hidden, cfg.n_critics, compute_dtype(cfg.critic_dtype)))


def target_entropy_of(cfg: SACConfig, act_dim: int) -> float:
    """cfg.target_entropy, or -act_dim when it is None."""
    return -float(act_dim) if cfg.target_entropy is None else float(cfg.target_entropy)


def policy_moments(actor: GaussianActor, fused: FusedPolicy | None = None):
    """``(actor_params, obs, mu_h) -> (mu, log_std)``: the pre-tanh Gaussian a member's
    losses sample from. ``fused=None``: the member's own pi_m (mu_h unused). Otherwise phi
    of eq. (3): eqs. (4)-(5) over the members with member ``fused.member`` replaced by the
    live ``actor_params``, times N(mu_h, sigma_H^2)."""
    if fused is None:
        return lambda actor_params, obs, mu_h: actor.apply(actor_params, obs)

    def moments(actor_params, obs, mu_h):
        mu, log_std = actor.apply(actor_params, obs)
        mu_m, var_m = member_moments(actor, fused.actor_params, obs)
        mu_m = mu_m.at[fused.member].set(mu)
        var_m = var_m.at[fused.member].set(jnp.exp(2.0 * log_std))
        mu_phi, var_phi = product_with_prior(*mixture_moments(mu_m, var_m), mu_h, fused.var_h)
        return mu_phi, 0.5 * jnp.log(var_phi)

    return moments


def make_sac_losses(actor: GaussianActor, critic: Critic, gamma: float, target_entropy: float,
                    reward_scale: float = 1.0, fused: FusedPolicy | None = None):
    """Returns (critic_loss, actor_loss, alpha_loss), pure functions returning (loss, aux).

    pi below is :func:`policy_moments`' Gaussian (the member's own, or eq. (3)'s phi when
    ``fused`` is given), squashed by tanh:

    critic_loss(critic_params, actor_params, target_critic_params, alpha, batch, key):
        y = reward_scale r + gamma d (min_i Q'_i(s', a') - alpha log pi(a'|s')),
        a' ~ pi(.|s'); loss = 0.5 mean_B sum_i (Q_i(s, a) - y)^2; aux = mean Q(s, a).
    actor_loss(actor_params, critic_params, alpha, batch, key):
        mean(alpha log pi(a|s) - min_i Q_i(s, a)), a ~ pi(.|s); aux = mean log pi.
    alpha_loss(log_alpha, mean_logp):
        alpha * stopgrad(-mean_logp - target_entropy)  (Haarnoja v2, eq. (18)), where
        mean_logp is the actor loss's aux: the mean log pi of the same step's samples
        from the pre-update actor (as Stable-Baselines3 reuses them), so the temperature
        costs no pass of its own; aux = mean_logp.
    """
    pi = policy_moments(actor, fused)

    def critic_loss(critic_params, actor_params, target_critic_params, alpha, batch, key):
        next_a, next_logp = sample_tanh_gaussian(
            *pi(actor_params, batch.next_obs, batch.next_mu_h), key)
        next_q = critic.apply(target_critic_params, batch.next_obs, next_a)
        next_v = jnp.min(next_q, axis=-1) - alpha * next_logp
        y = batch.reward * reward_scale + gamma * batch.discount * next_v
        q = critic.apply(critic_params, batch.obs, batch.action)
        err = q - jax.lax.stop_gradient(y)[..., None]
        return 0.5 * jnp.mean(jnp.sum(err * err, axis=-1)), jnp.mean(q)

    def actor_loss(actor_params, critic_params, alpha, batch, key):
        a, logp = sample_tanh_gaussian(*pi(actor_params, batch.obs, batch.mu_h), key)
        min_q = jnp.min(critic.apply(critic_params, batch.obs, a), axis=-1)
        return jnp.mean(alpha * logp - min_q), jnp.mean(logp)

    def alpha_loss(log_alpha, mean_logp):
        gap = jax.lax.stop_gradient(-mean_logp - target_entropy)
        return jnp.exp(log_alpha) * gap, mean_logp

    return critic_loss, actor_loss, alpha_loss


def sac_init(cfg: SACConfig, key: jax.Array, obs_dim: int, act_dim: int) -> SACState:
    """A fresh SAC agent; targets start equal to the online critics."""
    nets = make_sac_networks(cfg, act_dim)
    k_actor, k_critic = jax.random.split(key)
    obs, act = jnp.zeros((obs_dim,), jnp.float32), jnp.zeros((act_dim,), jnp.float32)
    actor_params = nets.actor.init(k_actor, obs)
    critic_params = nets.critic.init(k_critic, obs, act)
    log_alpha = jnp.asarray(jnp.log(cfg.init_alpha), jnp.float32)
    opt = optax.adam(cfg.lr)
    layout = (lambda p: ravel_pytree(p)[0]) if cfg.flat_updates else (lambda p: p)
    return SACState(
        actor_params=actor_params,
        critic_params=critic_params,
        target_critic_params=critic_params,
        log_alpha=log_alpha,
        actor_opt_state=opt.init(layout(actor_params)),
        critic_opt_state=opt.init(layout(critic_params)),
        alpha_opt_state=opt.init(log_alpha),
        step=jnp.zeros((), jnp.int32),
    )


def polyak_update(target, online, polyak: float):
    """target <- polyak * target + (1 - polyak) * online, leaf by leaf."""
    return jax.tree.map(lambda t, o: polyak * t + (1.0 - polyak) * o, target, online)


def flat_polyak_update(target, online, polyak: float):
    """:func:`polyak_update` on the raveled parameters: one elementwise op."""
    flat_target, unravel = ravel_pytree(target)
    return unravel(polyak * flat_target + (1.0 - polyak) * ravel_pytree(online)[0])


def gradient_step(opt, loss_fn, params, opt_state, *args):
    """One optax step on ``loss_fn(params, *args) -> (loss, aux)``.

    Returns (new_params, new_opt_state, loss, aux).
    """
    (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, *args)
    updates, opt_state = opt.update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state, loss, aux


def flat_gradient_step(opt, loss_fn, params, opt_state, *args):
    """:func:`gradient_step` with the optimizer on the gradients raveled into one vector
    (as ``optax.flatten`` does): ``opt_state`` is that of the flat parameters
    (``opt.init(ravel_pytree(params)[0])``); the update is unraveled and added leaf by
    leaf. (Adding it to the raveled parameters and unraveling the sum gave non-finite
    parameters under XLA's CPU backend at ``--xla_backend_optimization_level=0``, the
    tests' setting, inside a nested ``lax.scan``; finite and equal at its default level.)"""
    (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, *args)
    flat, unravel = ravel_pytree(params)
    updates, opt_state = opt.update(ravel_pytree(grads)[0], opt_state, flat)
    return optax.apply_updates(params, unravel(updates)), opt_state, loss, aux


def sac_update(cfg: SACConfig, state: SACState, batch: Transition, key: jax.Array,
               fused: FusedPolicy | None = None) -> tuple[SACState, dict]:
    """One gradient step of critic, actor and temperature, then the target update.

    batch: a Transition with leading axis B. Returns the new state and scalar metrics
    critic_loss, actor_loss, alpha_loss, alpha (after the step), entropy (-mean log pi
    of the pre-update actor's samples) and q_mean (mean Q(s, a) over critics and batch).
    Pure: jit it with ``functools.partial(sac_update, cfg)``; vmap it for an ensemble.
    ``fused``: the losses act with eq. (3)'s executed policy (module docstring; the batch
    must carry mu_h and next_mu_h).
    """
    check_transition(batch)
    if fused is not None:
        assert batch.mu_h is not None and batch.next_mu_h is not None, \
            "the fused reading needs mu_h and next_mu_h in the batch"
    act_dim = batch.action.shape[-1]
    nets = make_sac_networks(cfg, act_dim)
    critic_loss, actor_loss, alpha_loss = make_sac_losses(
        nets.actor, nets.critic, cfg.gamma, target_entropy_of(cfg, act_dim), cfg.reward_scale,
        fused)
    opt = optax.adam(cfg.lr)
    # the third key drew the temperature's own sample before it reused the actor's; kept
    # so that the critic's and the actor's draws are what they were
    k_critic, k_actor, _ = jax.random.split(key, 3)
    alpha = jnp.exp(state.log_alpha)
    step = flat_gradient_step if cfg.flat_updates else gradient_step
    polyak = flat_polyak_update if cfg.flat_updates else polyak_update

    critic_params, critic_opt, c_loss, q_mean = step(
        opt, critic_loss, state.critic_params, state.critic_opt_state,
        state.actor_params, state.target_critic_params, alpha, batch, k_critic)
    actor_params, actor_opt, a_loss, logp = step(
        opt, actor_loss, state.actor_params, state.actor_opt_state,
        critic_params, alpha, batch, k_actor)
    log_alpha, alpha_opt, al_loss, _ = gradient_step(
        opt, alpha_loss, state.log_alpha, state.alpha_opt_state, logp)
    if cfg.alpha_max is not None:
        log_alpha = jnp.minimum(log_alpha, jnp.log(cfg.alpha_max))

    new_state = SACState(
        actor_params=actor_params,
        critic_params=critic_params,
        target_critic_params=polyak(state.target_critic_params, critic_params, cfg.polyak),
        log_alpha=log_alpha,
        actor_opt_state=actor_opt,
        critic_opt_state=critic_opt,
        alpha_opt_state=alpha_opt,
        step=state.step + 1,
    )
    metrics = dict(critic_loss=c_loss, actor_loss=a_loss, alpha_loss=al_loss,
                   alpha=jnp.exp(log_alpha), entropy=-logp, q_mean=q_mean)
    return new_state, metrics


def actor_act_dim(cfg: SACConfig, actor_params) -> int:
    """act_dim of a GaussianActor's parameters (its last layer has 2 * act_dim outputs)."""
    return actor_params["params"][f"Dense_{len(cfg.hidden)}"]["bias"].shape[-1] // 2


def sac_act(cfg: SACConfig, actor_params, obs: jax.Array, key: jax.Array,
            deterministic=False) -> jax.Array:
    """Action of one SAC policy in [-1, 1]: tanh(mu) if deterministic, else a tanh sample.

    obs (..., obs_dim) -> (..., act_dim). ``deterministic`` may be a traced bool.
    """
    actor = GaussianActor(actor_act_dim(cfg, actor_params), cfg.hidden)
    mu, log_std = actor.apply(actor_params, obs)
    a, _ = sample_tanh_gaussian(mu, log_std, key)
    return jnp.where(deterministic, jnp.tanh(mu), a)
