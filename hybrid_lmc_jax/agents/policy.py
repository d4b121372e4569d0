"""Acting: the executed (normalized) policy action of each of the seven methods.

Every method acts through :func:`act` with the stacked actor parameters (leading member
axis M), one observation, and the LQR torque of the current state ``tau_lqr`` (N m, from
``state.info["tau_lqr"]``). What it returns is the env's action a in [-1, 1]; the env
executes ``action_scale * a`` and adds tau_LQR for methods with ``lqr_in_loop``:

* ``direct`` (sac, ddpg, sac_lqr, ddpg_lqr): the single member's action (SAC: tanh
  sample / tanh(mu); DDPG: mu + exploration noise / mu).
* ``fused`` (bcf, hybrid_lmc): eqs. (4)-(5) over the M members, eq. (3) with the LQR's
  N(mu_H, sigma_H^2), mu_H = tau_LQR / action_scale in the policies' (pre-tanh) units,
  then tanh of a sample of phi (Algorithm 1; deterministic: tanh(mu_phi)). Hybrid LMC
  runs with the LQR in the loop (a = H + tanh(phi)), BCF without. ``ensemble_only``
  evaluates BCF as its authors deploy it: tanh(mu_Pi), no LQR prior.
* ``none`` (lqr): a = 0.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from hybrid_lmc_jax.agents.ddpg import DDPGConfig, ddpg_act
from hybrid_lmc_jax.agents.ensemble import member_moments, take_member
from hybrid_lmc_jax.agents.fusion import SIGMA_H2, ensemble_mean_action, hybrid_sample
from hybrid_lmc_jax.agents.networks import GaussianActor
from hybrid_lmc_jax.agents.sac import SACConfig, sac_act
from hybrid_lmc_jax.methods import Method


@dataclasses.dataclass(frozen=True)
class PolicySpec:
    """Everything static about how a method acts (hashable: a jit static argument)."""

    method: Method
    sac: SACConfig = SACConfig()
    ddpg: DDPGConfig = DDPGConfig()
    action_scale: float = 1.0
    sigma_h2: float = SIGMA_H2
    ensemble_only: bool = False
    act_dim: int = 1


def act(spec: PolicySpec, actor_params, obs: jax.Array, tau_lqr: jax.Array, key: jax.Array,
        deterministic=False) -> tuple[jax.Array, jax.Array]:
    """(action (act_dim,), sigma_Pi^2 (act_dim,) or zeros) for one observation."""
    m, zeros = spec.method, jnp.zeros((spec.act_dim,), jnp.float32)
    if m.fusion == "none":
        return zeros, zeros
    if m.fusion == "direct":
        p = take_member(actor_params, 0)
        if m.learner == "ddpg":
            return ddpg_act(spec.ddpg, p, obs, key, deterministic), zeros
        return sac_act(spec.sac, p, obs, key, deterministic), zeros
    actor = GaussianActor(spec.act_dim, spec.sac.hidden)
    mu_m, var_m = member_moments(actor, actor_params, obs)
    if spec.ensemble_only:
        return ensemble_mean_action(mu_m), zeros
    mu_h = jnp.broadcast_to(tau_lqr / spec.action_scale, (spec.act_dim,))
    a, info = hybrid_sample(key, mu_m, var_m, mu_h, spec.sigma_h2, deterministic)
    return a, info["var_pi"]


def policy_apply(spec: PolicySpec):
    """``(params, obs, tau_lqr, key) -> action``, deterministic: the evaluation policy."""

    def apply(params, obs, tau_lqr, key):
        return act(spec, params, obs, tau_lqr, key, deterministic=True)[0]

    return apply
