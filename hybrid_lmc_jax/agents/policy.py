"""Acting: the executed (normalized) policy action of each of the seven methods.

Every method acts through :func:`act` with the stacked actor parameters (leading member
axis M), one observation, and the LQR torque of the current state ``tau_lqr`` (N m, from
``state.info["tau_lqr"]``). What it returns is the env's action a in [-1, 1]; the env
executes ``action_scale * a`` and adds tau_LQR for methods with ``lqr_in_loop``:

* ``direct`` (sac, ddpg, sac_lqr, ddpg_lqr): the single member's action (SAC: tanh
  sample / tanh(mu); DDPG: mu + exploration noise / mu).
* ``fused`` (bcf, hybrid_lmc): eqs. (4)-(5) over the M members, eq. (3) with the LQR's
  N(mu_H, sigma_H^2), mu_H = tau_LQR / u in the policies' (pre-tanh) units (u = the
  wheel torque limit for Hybrid LMC by default, action_scale for BCF and with
  TrainConfig.prior_units="action"; PolicySpec.prior_scale, None: action_scale),
  then tanh of a sample of phi (Algorithm 1; deterministic: tanh(mu_phi)). Hybrid LMC
  runs with the LQR in the loop (a = H + tanh(phi)), BCF without. ``ensemble_only``
  evaluates BCF as its authors deploy it: tanh(mu_Pi), no LQR prior.
* ``none`` (lqr): a = 0.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

from hybrid_lmc_jax.agents.ensemble import member_moments, take_member
from hybrid_lmc_jax.agents.fusion import (
    SIGMA_H2,
    VAR_EPS,
    ensemble_mean_action,
    ensemble_weight,
    hybrid_sample,
    mixture_parts,
)
from hybrid_lmc_jax.agents.learners import config_of, get_learner, learner_fields

if TYPE_CHECKING:  # methods.py reads the learner table of this package
    from hybrid_lmc_jax.methods import Method


@dataclasses.dataclass(frozen=True)
@learner_fields(after="method")
class PolicySpec:
    """Everything static about how a method acts (hashable: a jit static argument); after
    ``method``, each learner's hyperparameters in a field named as it (``sac``, ``ddpg``:
    :func:`~hybrid_lmc_jax.agents.learners.learner_fields`)."""

    method: Method
    action_scale: float = 1.0
    sigma_h2: float = SIGMA_H2
    ensemble_only: bool = False
    act_dim: int = 1
    prior_scale: float | None = None  # N m of tau_LQR per unit of mu_H (None: action_scale)

    @property
    def prior_units(self) -> float:
        """u of eq. (3)'s prior mean mu_H = tau_LQR / u (N m)."""
        return self.action_scale if self.prior_scale is None else self.prior_scale


def _gaussian_actor(spec: PolicySpec):
    """The members' actor of a fused method: its learner's, a Gaussian one (eqs. (4)-(5))."""
    learner = get_learner(spec.method.learner)
    return learner.networks(config_of(spec, learner), spec.act_dim).actor


def act(spec: PolicySpec, actor_params, obs: jax.Array, tau_lqr: jax.Array, key: jax.Array,
        deterministic=False) -> tuple[jax.Array, jax.Array]:
    """(action (act_dim,), sigma_Pi^2 (act_dim,) or zeros) for one observation."""
    m, zeros = spec.method, jnp.zeros((spec.act_dim,), jnp.float32)
    if m.fusion == "none":
        return zeros, zeros
    if m.fusion == "direct":
        learner = get_learner(m.learner)
        return learner.act(config_of(spec, learner), take_member(actor_params, 0), obs, key,
                           deterministic), zeros
    mu_m, var_m = member_moments(_gaussian_actor(spec), actor_params, obs)
    if spec.ensemble_only:
        return ensemble_mean_action(mu_m), zeros
    mu_h = prior_mean(spec, tau_lqr)
    a, info = hybrid_sample(key, mu_m, var_m, mu_h, spec.sigma_h2, deterministic)
    return a, info["var_pi"]


def prior_mean(spec: PolicySpec, tau_lqr: jax.Array) -> jax.Array:
    """mu_H = tau_LQR / u, eq. (3)'s prior mean in the policies' (pre-tanh) units, u =
    ``spec.prior_units`` (its prior_scale, which the trainer sets from
    TrainConfig.prior_units; None: action_scale):
    tau_lqr (...,) -> (..., act_dim)."""
    mu = jnp.expand_dims(tau_lqr / spec.prior_units, -1)
    return jnp.broadcast_to(mu, jnp.shape(tau_lqr) + (spec.act_dim,))


def policy_apply(spec: PolicySpec):
    """``(params, obs, tau_lqr, key) -> action``, deterministic: the evaluation policy."""

    def apply(params, obs, tau_lqr, key):
        return act(spec, params, obs, tau_lqr, key, deterministic=True)[0]

    return apply


FUSION_SIGNALS = ("w", "var_pi", "var_members", "var_disagreement", "mu_pi_share",
                  "mu_h_share")
"""What :func:`fusion_signals` reports per tick: eq. (3)'s w, eq. (5)'s var_Pi and its
two terms, and eq. (3)'s mean mu_phi = w mu_Pi + (1 - w) mu_H split into its two parts
(pre-tanh policy units): the ensemble's proposal w mu_Pi and the LQR prior's echo
(1 - w) mu_H. The executed residual is tanh(mu_phi): its mean alone does not say whether
the members or the prior moved it."""


def fusion_signals(spec: PolicySpec):
    """``(params, obs, tau_lqr) -> {name: scalar}`` for one observation: eq. (3)'s ensemble
    weight w = sigma_H^2 / (sigma_H^2 + var_Pi), var_Pi (eq. (5)) and its two terms, the
    members' mean variance and their disagreement (:func:`fusion.mixture_parts`), and
    mu_phi's two parts w mu_Pi and (1 - w) mu_H (:data:`FUSION_SIGNALS`), averaged over
    action dimensions. Methods that do not execute eq. (3) (no fusion, or BCF's
    ``ensemble_only``) have none of them: the dict is empty."""
    if spec.method.fusion != "fused" or spec.ensemble_only:
        return lambda params, obs, tau_lqr: {}
    actor = _gaussian_actor(spec)

    def signals(params, obs, tau_lqr):
        mu_pi, var_members, disagreement = mixture_parts(*member_moments(actor, params, obs))
        var_pi = jnp.maximum(var_members + disagreement, VAR_EPS)  # as mixture_moments
        w = ensemble_weight(var_pi, spec.sigma_h2)
        parts = (w, var_pi, var_members, disagreement, w * mu_pi,
                 (1.0 - w) * prior_mean(spec, tau_lqr))
        return {k: jnp.mean(v) for k, v in zip(FUSION_SIGNALS, parts, strict=True)}

    return signals
