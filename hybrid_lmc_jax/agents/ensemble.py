"""Ensembles of M agents as one pytree with a leading member axis (Section II-B, Algorithm 1).

Any agent state (``SACState``, ``DDPGState``) stacked on axis 0 is an ensemble of M >= 1
members: ``jax.vmap`` creates, updates and queries all members at once, so there is never
a Python loop over members under ``jit``.

Algorithm 1 has the line "Select a single agent randomly among M policies" at the start
of every epoch. Two readings are supported:

1. every member updates at every update step, each on its own minibatch from the shared
   replay buffer and with its own key (``ensemble_update``); the random selection then
   only concerns the epoch's bookkeeping (e.g. which member is logged). This is the
   deep-ensembles reading (Lakshminarayanan et al. 2017) and the default of the project.
2. only the member selected for the epoch updates (``masked_update`` with
   ``select_one_mask``): all members run through the same vmapped update, and the
   unselected ones keep their old state bit for bit.

In both readings all members act at every step: the executed action is the fusion of
all M Gaussians (``fusion.hybrid_sample``, eqs. (3)-(5)).
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp

from hybrid_lmc_jax.agents.networks import GaussianActor, gaussian_moments


def ensemble_init(init_fn: Callable, key: jax.Array, M: int):
    """M independently initialized members: ``jax.vmap(init_fn)(split(key, M))``.

    init_fn: key -> state (e.g. ``functools.partial(sac_init, cfg, obs_dim=15, act_dim=1)``).
    Returns the state pytree with a leading axis M on every leaf.
    """
    return jax.vmap(init_fn)(jax.random.split(key, M))


def ensemble_update(update_fn: Callable) -> Callable:
    """(states, batches, keys) -> (states, metrics): every member takes one update step.

    update_fn: (state, batch, key) -> (state, metrics), e.g.
    ``functools.partial(sac_update, cfg)``. states, batches and keys all carry a leading
    axis M: member m updates on its own minibatch batches[m] with its own key keys[m].
    Metrics come back with a leading axis M.
    """
    return jax.vmap(update_fn, in_axes=(0, 0, 0))


def masked_update(update_fn: Callable) -> Callable:
    """(states, batches, keys, mask) -> (states, metrics): update only where mask is True.

    mask: bool (M,). All members run through one vmapped ``update_fn`` (same cost as
    ``ensemble_update``), then each leaf is ``jnp.where(mask[m], new, old)``, so the
    members where mask is False keep their state bit for bit. Metrics are those of the
    step every member would have taken; filter them with the mask if needed.
    Algorithm 1's "Select a single agent randomly among M policies", reading 2.
    """
    return functools.partial(_masked_step, jax.vmap(update_fn, in_axes=(0, 0, 0)))


def _masked_step(vmapped_update, states, batches, keys, mask):
    new_states, metrics = vmapped_update(states, batches, keys)
    return where_members(mask, new_states, states), metrics


def where_members(mask: jax.Array, new, old):
    """Leaf by leaf: member m from ``new`` where mask[m], else from ``old``. mask (M,)."""
    assert mask.ndim == 1, f"mask must be (M,), got shape {mask.shape}"

    def pick(n, o):
        m = jnp.reshape(mask, mask.shape + (1,) * (n.ndim - 1))
        return jnp.where(m, n, o)

    return jax.tree.map(pick, new, old)


def select_one_mask(key: jax.Array, M: int) -> jax.Array:
    """One-hot bool (M,) with a uniformly random True: the member selected for the epoch."""
    return jnp.arange(M) == jax.random.randint(key, (), 0, M)


def member_moments(actor: GaussianActor, stacked_actor_params,
                   obs: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Pre-tanh (mu_pi_m, sigma^2_pi_m) of every member, the inputs of eqs. (4)-(5).

    stacked_actor_params: actor params with leading axis M; obs (..., obs_dim), shared by
    all members. Returns mu, var, each (M, ..., act_dim).
    """
    return jax.vmap(gaussian_moments, in_axes=(None, 0, None))(actor, stacked_actor_params, obs)


def take_member(tree, m: int):
    """Member m of a stacked pytree (leading axis removed)."""
    return jax.tree.map(lambda x: x[m], tree)


def stack_members(trees):
    """Inverse of take_member over all members: a list of M pytrees -> one stacked pytree."""
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)
