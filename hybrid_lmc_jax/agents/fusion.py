"""Fusion of the ensemble with the LQR prior: eqs. (3)-(5) of the paper (Section II-B).

    eq. (4)  mu_Pi    = M^-1 sum_m mu_m
    eq. (5)  var_Pi   = M^-1 sum_m (var_m + mu_m^2) - mu_Pi^2
    eq. (3)  mu_phi   = (mu_Pi var_H + mu_H var_Pi) / (var_Pi + var_H)
             var_phi  = var_H var_Pi / (var_H + var_Pi)

Eqs. (4)-(5) moment-match the uniform mixture Pi of the M member Gaussians pi_m;
eq. (3) is the product of Pi with the LQR's Gaussian H = N(mu_H, sigma_H^2), sigma_H^2 = 0.4.
Everything is per action dimension (diagonal Gaussians) and in the policies' pre-tanh,
normalized action units: the caller passes mu_H (the LQR action) in the same units.

Methods (docs/design.md): Hybrid LMC executes tau_LQR + tanh(sample of phi) (eq. (2),
Algorithm 1: a = H(a|s) + tanh(phi(a|s))); BCF executes tanh(sample of phi) alone. Both
use ``hybrid_sample``; the additive tau_LQR of eq. (2) is the controller's job.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

SIGMA_H2 = 0.4
"""sigma_H^2, the variance the paper assumes for the LQR's action (Section II-B)."""
VAR_EPS = 1e-12
"""Floor on the mixture variance (only reached when every member has zero variance)."""


def _check_members(mu_m: jax.Array, var_m: jax.Array) -> None:
    assert mu_m.ndim >= 2, f"member moments must be (M, ..., act_dim), got {mu_m.shape}"
    assert mu_m.shape == var_m.shape, f"mu_m {mu_m.shape} != var_m {var_m.shape}"


def mixture_moments(mu_m: jax.Array, var_m: jax.Array,
                    weights: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
    """Mean and variance of the uniform Gaussian mixture Pi, eqs. (4)-(5).

    mu_m, var_m: (M, ..., act_dim), member axis first. Returns mu_Pi, var_Pi (..., act_dim).
    Eq. (5) is computed in its equivalent form (law of total variance)
        var_Pi = mean_m(var_m) + mean_m((mu_m - mu_Pi)^2),
    which avoids float cancellation and shows var_Pi >= mean_m(var_m) >= min_m(var_m);
    the VAR_EPS floor only guards the degenerate all-zero case. With M = 1 it returns
    the member's own (mu, var). ``weights`` (M,), nonnegative, not all zero: the mixture
    of the members in those proportions instead of the paper's uniform one (a one-hot
    weight gives that member's own moments; analysis only, the methods use uniform).
    """
    mu_pi, var_members, disagreement = mixture_parts(mu_m, var_m, weights)
    return mu_pi, jnp.maximum(var_members + disagreement, VAR_EPS)


def mixture_parts(mu_m: jax.Array, var_m: jax.Array, weights: jax.Array | None = None
                  ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(mu_Pi, mean_m var_m, mean_m mu_m^2 - mu_Pi^2): eq. (4)'s mean and the two terms of
    eq. (5)'s variance, the members' mean variance and their disagreement (computed as
    mean_m (mu_m - mu_Pi)^2, the same number without float cancellation); var_Pi is their
    sum (:func:`mixture_moments` floors it at VAR_EPS). Arguments as mixture_moments'."""
    _check_members(mu_m, var_m)
    if weights is None:
        mean = functools.partial(jnp.mean, axis=0)
    else:
        w = jnp.reshape(weights / jnp.sum(weights), (-1,) + (1,) * (mu_m.ndim - 1))
        mean = lambda x: jnp.sum(w * x, axis=0)  # noqa: E731
    mu_pi = mean(mu_m)
    return mu_pi, mean(var_m), mean(jnp.square(mu_m - mu_pi))


def ensemble_weight(var_pi: jax.Array, var_h=SIGMA_H2) -> jax.Array:
    """w = sigma_H^2 / (sigma_H^2 + var_Pi): eq. (3)'s weight of the ensemble's mean,
    mu_phi = w mu_Pi + (1 - w) mu_H (:func:`product_with_prior`)."""
    return var_h / (var_h + var_pi)


def product_with_prior(mu_pi: jax.Array, var_pi: jax.Array, mu_h: jax.Array,
                       var_h=SIGMA_H2) -> tuple[jax.Array, jax.Array]:
    """Composite Gaussian phi = Pi x H (normalized), eq. (3).

    mu_phi = (mu_Pi var_H + mu_H var_Pi) / (var_Pi + var_H),
    var_phi = var_H var_Pi / (var_H + var_Pi), i.e. 1/var_phi = 1/var_Pi + 1/var_H.
    All arguments broadcast against each other (typically (..., act_dim), var_h scalar).
    """
    total = var_pi + var_h
    mu_phi = (mu_pi * var_h + mu_h * var_pi) / total
    var_phi = var_h * var_pi / total
    return mu_phi, var_phi


def hybrid_sample(key: jax.Array, mu_m: jax.Array, var_m: jax.Array, mu_h: jax.Array,
                  var_h=SIGMA_H2, deterministic=False) -> tuple[jax.Array, dict]:
    """tanh of a sample of phi (Algorithm 1's tanh(phi(a|s))), eqs. (3)-(5).

    mu_m, var_m: (M, ..., act_dim) member moments (``ensemble.member_moments``);
    mu_h: the LQR action, broadcastable to (..., act_dim); var_h: sigma_H^2 (0.4).
    u ~ N(mu_phi, var_phi), or u = mu_phi when ``deterministic`` (may be traced).
    Returns (tanh(u) in (-1, 1) of shape (..., act_dim), info) with info holding
    mu_pi, var_pi, mu_phi, var_phi and the pre-tanh u.
    """
    mu_pi, var_pi = mixture_moments(mu_m, var_m)
    mu_phi, var_phi = product_with_prior(mu_pi, var_pi, mu_h, var_h)
    noise = jax.random.normal(key, mu_phi.shape, mu_phi.dtype)
    u = jnp.where(deterministic, mu_phi, mu_phi + jnp.sqrt(var_phi) * noise)
    info = dict(mu_pi=mu_pi, var_pi=var_pi, mu_phi=mu_phi, var_phi=var_phi, u=u)
    return jnp.tanh(u), info


def ensemble_mean_action(mu_m: jax.Array) -> jax.Array:
    """tanh(mu_Pi), the ensemble alone without the LQR prior (BCF's evaluation option).

    mu_m: (M, ..., act_dim) -> (..., act_dim).
    """
    assert mu_m.ndim >= 2, f"member means must be (M, ..., act_dim), got {mu_m.shape}"
    return jnp.tanh(jnp.mean(mu_m, axis=0))
