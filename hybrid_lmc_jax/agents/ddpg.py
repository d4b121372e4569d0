"""Deep Deterministic Policy Gradient (Lillicrap et al. 2015, arXiv:1509.02971).

The deterministic baselines of the paper (Section III-A): DDPG alone and DDPG+LQR
(residual RL, Johannink et al. 2019). Same hyperparameters as SAC where the paper gives
them ("Training Details": Adam 1e-3, discount 0.99, polyak 0.995), one critic, a target
actor and a target critic. Exploration adds Gaussian noise of std ``noise_std`` = 0.1 to
the normalized action and clips to [-1, 1] (SpinningUp's DDPG; Lillicrap used an
Ornstein-Uhlenbeck process).

Per step: critic on y = reward_scale r + gamma d Q'(s', mu'(s')), then the actor on
-mean Q(s, mu(s)) against the updated critic, then both polyak target updates.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import optax

from hybrid_lmc_jax.agents.networks import Critic, DeterministicActor
from hybrid_lmc_jax.agents.sac import Transition, check_transition, gradient_step, polyak_update


@dataclasses.dataclass(frozen=True)
class DDPGConfig:
    """DDPG hyperparameters (frozen, hashable: may be a static jit argument)."""

    hidden: tuple[int, ...] = (256, 256)
    """Hidden widths of the actor and of the critic (paper: 3-layer MLP)."""
    lr: float = 1e-3
    """Adam learning rate of actor and critic (paper: 1e-3)."""
    gamma: float = 0.99
    """Discount factor (paper: 0.99)."""
    polyak: float = 0.995
    """rho of target <- rho * target + (1 - rho) * online (paper: 0.995)."""
    noise_std: float = 0.1
    """Std of the Gaussian exploration noise in normalized action units."""
    reward_scale: float = 1.0
    """Multiplies the reward in the critic target."""


class DDPGNetworks(NamedTuple):
    actor: DeterministicActor
    critic: Critic


@flax.struct.dataclass
class DDPGState:
    """The whole training state of one DDPG agent."""

    actor_params: dict
    critic_params: dict
    target_actor_params: dict
    target_critic_params: dict
    actor_opt_state: optax.OptState
    critic_opt_state: optax.OptState
    step: jax.Array


def make_ddpg_networks(cfg: DDPGConfig, act_dim: int) -> DDPGNetworks:
    return DDPGNetworks(DeterministicActor(act_dim, cfg.hidden), Critic(cfg.hidden, 1))


def make_ddpg_losses(actor: DeterministicActor, critic: Critic, gamma: float,
                     reward_scale: float = 1.0):
    """Returns (critic_loss, actor_loss), pure functions returning (loss, aux).

    critic_loss(critic_params, target_actor_params, target_critic_params, batch):
        0.5 mean_B (Q(s, a) - y)^2 with y = reward_scale r + gamma d Q'(s', mu'(s'));
        aux = mean Q(s, a).
    actor_loss(actor_params, critic_params, batch): -mean Q(s, mu(s)); aux = that mean Q.
    """

    def critic_loss(critic_params, target_actor_params, target_critic_params, batch):
        next_a = actor.apply(target_actor_params, batch.next_obs)
        next_q = critic.apply(target_critic_params, batch.next_obs, next_a)[..., 0]
        y = jax.lax.stop_gradient(batch.reward * reward_scale
                                  + gamma * batch.discount * next_q)
        q = critic.apply(critic_params, batch.obs, batch.action)[..., 0]
        return 0.5 * jnp.mean(jnp.square(q - y)), jnp.mean(q)

    def actor_loss(actor_params, critic_params, batch):
        q = critic.apply(critic_params, batch.obs, actor.apply(actor_params, batch.obs))
        return -jnp.mean(q), jnp.mean(q)

    return critic_loss, actor_loss


def ddpg_init(cfg: DDPGConfig, key: jax.Array, obs_dim: int, act_dim: int) -> DDPGState:
    """A fresh DDPG agent; targets start equal to the online networks."""
    nets = make_ddpg_networks(cfg, act_dim)
    k_actor, k_critic = jax.random.split(key)
    obs, act = jnp.zeros((obs_dim,), jnp.float32), jnp.zeros((act_dim,), jnp.float32)
    actor_params = nets.actor.init(k_actor, obs)
    critic_params = nets.critic.init(k_critic, obs, act)
    opt = optax.adam(cfg.lr)
    return DDPGState(
        actor_params=actor_params,
        critic_params=critic_params,
        target_actor_params=actor_params,
        target_critic_params=critic_params,
        actor_opt_state=opt.init(actor_params),
        critic_opt_state=opt.init(critic_params),
        step=jnp.zeros((), jnp.int32),
    )


def ddpg_update(cfg: DDPGConfig, state: DDPGState, batch: Transition,
                key: jax.Array) -> tuple[DDPGState, dict]:
    """One gradient step of critic and actor, then the target updates.

    ``key`` is unused (DDPG's update is deterministic); it keeps the signature of
    ``sac_update`` so the ensemble and training code treat both alike. Metrics:
    critic_loss, actor_loss, q_mean (mean Q(s, a) of the batch), q_pi (mean Q(s, mu(s))).
    """
    del key
    check_transition(batch)
    nets = make_ddpg_networks(cfg, batch.action.shape[-1])
    critic_loss, actor_loss = make_ddpg_losses(nets.actor, nets.critic, cfg.gamma,
                                               cfg.reward_scale)
    opt = optax.adam(cfg.lr)
    critic_params, critic_opt, c_loss, q_mean = gradient_step(
        opt, critic_loss, state.critic_params, state.critic_opt_state,
        state.target_actor_params, state.target_critic_params, batch)
    actor_params, actor_opt, a_loss, q_pi = gradient_step(
        opt, actor_loss, state.actor_params, state.actor_opt_state, critic_params, batch)
    new_state = DDPGState(
        actor_params=actor_params,
        critic_params=critic_params,
        target_actor_params=polyak_update(state.target_actor_params, actor_params, cfg.polyak),
        target_critic_params=polyak_update(state.target_critic_params, critic_params,
                                           cfg.polyak),
        actor_opt_state=actor_opt,
        critic_opt_state=critic_opt,
        step=state.step + 1,
    )
    return new_state, dict(critic_loss=c_loss, actor_loss=a_loss, q_mean=q_mean, q_pi=q_pi)


def ddpg_act(cfg: DDPGConfig, params, obs: jax.Array, key: jax.Array,
             deterministic=False) -> jax.Array:
    """mu(s), or clip(mu(s) + noise_std * N(0, I), -1, 1) when exploring.

    params: the actor parameters (``state.actor_params``); obs (..., obs_dim) ->
    (..., act_dim). ``deterministic`` may be a traced bool.
    """
    act_dim = params["params"][f"Dense_{len(cfg.hidden)}"]["bias"].shape[-1]
    a = DeterministicActor(act_dim, cfg.hidden).apply(params, obs)
    noisy = jnp.clip(a + cfg.noise_std * jax.random.normal(key, a.shape, a.dtype), -1.0, 1.0)
    return jnp.where(deterministic, a, noisy)
