"""Fusion rules of the paper: eqs. (3)-(5) against numpy closed forms, and hybrid_sample."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hybrid_lmc_jax.agents import (
    SIGMA_H2,
    ensemble_mean_action,
    hybrid_sample,
    mixture_moments,
    product_with_prior,
)
from hybrid_lmc_jax.agents.fusion import ensemble_weight, mixture_parts

SHAPES = [(1,), (2,), (5, 1), (4, 3)]  # trailing (..., act_dim) shapes


def _members(rng, M, shape):
    mu = rng.normal(0.0, 1.5, size=(M, *shape))
    var = np.exp(rng.uniform(-4.0, 1.0, size=(M, *shape)))
    return mu.astype(np.float32), var.astype(np.float32)


def _np_mixture(mu, var):
    # eqs. (4)-(5) exactly as printed, in float64
    mu, var = mu.astype(np.float64), var.astype(np.float64)
    mu_pi = mu.mean(axis=0)
    return mu_pi, (var + mu**2).mean(axis=0) - mu_pi**2


def _np_product(mu_pi, var_pi, mu_h, var_h):
    # eq. (3) as printed
    mu_phi = (mu_pi * var_h + mu_h * var_pi) / (var_pi + var_h)
    return mu_phi, var_h * var_pi / (var_h + var_pi)


@pytest.mark.parametrize("M", [1, 3, 10])
@pytest.mark.parametrize("shape", SHAPES)
def test_mixture_matches_eqs_4_5(M, shape):
    rng = np.random.default_rng(100 * M + len(shape) + shape[-1])
    mu, var = _members(rng, M, shape)
    mu_pi, var_pi = mixture_moments(jnp.asarray(mu), jnp.asarray(var))
    mu_ref, var_ref = _np_mixture(mu, var)
    assert mu_pi.shape == shape and var_pi.shape == shape
    np.testing.assert_allclose(mu_pi, mu_ref, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(var_pi, var_ref, rtol=1e-5, atol=1e-6)


def test_mixture_variance_at_least_mean_member_variance():
    # 20,000 random mixtures of 2..10 members each: var_Pi >= mean_m var_m, with equality
    # only when all means coincide; compare to the literal eq. (5) computed in float64
    rng = np.random.default_rng(7)
    for M in (2, 5, 10):
        mu, var = _members(rng, M, (20_000, 1))
        _, var_pi = mixture_moments(jnp.asarray(mu), jnp.asarray(var))
        mean_var = var.astype(np.float64).mean(axis=0)
        assert np.all(np.asarray(var_pi, np.float64) >= mean_var * (1 - 1e-6))
        spread = np.asarray(var_pi, np.float64) - mean_var
        np.testing.assert_allclose(spread, mu.astype(np.float64).var(axis=0), rtol=1e-3,
                                   atol=1e-5)


def test_mixture_of_one_member_is_that_member():
    rng = np.random.default_rng(3)
    mu, var = _members(rng, 1, (6, 2))
    mu_pi, var_pi = mixture_moments(jnp.asarray(mu), jnp.asarray(var))
    np.testing.assert_allclose(mu_pi, mu[0], rtol=1e-6)
    np.testing.assert_allclose(var_pi, var[0], rtol=1e-6)


def test_weighted_mixture_one_hot_is_the_member_and_integer_weights_repeat_members():
    rng = np.random.default_rng(11)
    mu, var = _members(rng, 4, (6, 1))
    mu_j, var_j = jnp.asarray(mu), jnp.asarray(var)
    mu_2, var_2 = mixture_moments(mu_j, var_j, jnp.asarray([0.0, 0.0, 1.0, 0.0]))
    np.testing.assert_allclose(mu_2, mu[2], rtol=1e-6)
    np.testing.assert_allclose(var_2, var[2], rtol=1e-6)
    # weights (2, 1, 0, 1): the uniform mixture of members 0, 0, 1, 3
    mu_w, var_w = mixture_moments(mu_j, var_j, jnp.asarray([2.0, 1.0, 0.0, 1.0]))
    idx = [0, 0, 1, 3]
    mu_ref, var_ref = _np_mixture(mu[idx], var[idx])
    np.testing.assert_allclose(mu_w, mu_ref, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(var_w, var_ref, rtol=1e-5, atol=1e-6)


def test_identical_members_keep_their_variance_and_spread_adds_variance():
    # two members N(-1, 0.25), N(+1, 0.25): mu_Pi = 0, var_Pi = 0.25 + 1 = 1.25
    mu = jnp.array([[-1.0], [1.0]])
    var = jnp.full((2, 1), 0.25)
    mu_pi, var_pi = mixture_moments(mu, var)
    np.testing.assert_allclose(mu_pi, [0.0], atol=1e-7)
    np.testing.assert_allclose(var_pi, [1.25], rtol=1e-6)
    mu_pi, var_pi = mixture_moments(jnp.ones((4, 1)), var[:1].repeat(4, axis=0))
    np.testing.assert_allclose(var_pi, [0.25], rtol=1e-6)


@pytest.mark.parametrize("shape", SHAPES)
def test_product_matches_eq_3(shape):
    rng = np.random.default_rng(sum(shape))
    mu_pi, mu_h = rng.normal(size=shape), rng.normal(size=shape)
    var_pi = np.exp(rng.uniform(-4, 2, size=shape))
    var_h = np.exp(rng.uniform(-2, 1, size=shape))
    mu_phi, var_phi = product_with_prior(*(jnp.asarray(x, jnp.float32)
                                           for x in (mu_pi, var_pi, mu_h, var_h)))
    mu_ref, var_ref = _np_product(mu_pi, var_pi, mu_h, var_h)
    np.testing.assert_allclose(mu_phi, mu_ref, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(var_phi, var_ref, rtol=1e-5)
    # precisions add, and the mean is the precision-weighted mean
    np.testing.assert_allclose(1 / np.asarray(var_phi), 1 / var_pi + 1 / var_h, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(mu_phi) / np.asarray(var_phi),
                               mu_pi / var_pi + mu_h / var_h, rtol=1e-4, atol=1e-4)
    assert np.all(np.asarray(var_phi) < np.minimum(var_pi, var_h))


def test_product_hand_worked_and_limits():
    # mu_Pi = 1, var_Pi = var_H = 0.4, mu_H = 0:
    # mu_phi = (1 * 0.4 + 0 * 0.4) / 0.8 = 0.5, var_phi = 0.4 * 0.4 / 0.8 = 0.2
    mu_phi, var_phi = product_with_prior(jnp.array(1.0), jnp.array(0.4), jnp.array(0.0))
    np.testing.assert_allclose([mu_phi, var_phi], [0.5, 0.2], rtol=1e-6)
    # an uncertain ensemble follows the LQR, a confident one follows itself
    mu_phi, _ = product_with_prior(jnp.array(1.0), jnp.array(1e6), jnp.array(-0.3))
    np.testing.assert_allclose(mu_phi, -0.3, atol=1e-5)
    mu_phi, _ = product_with_prior(jnp.array(1.0), jnp.array(1e-6), jnp.array(-0.3))
    np.testing.assert_allclose(mu_phi, 1.0, atol=1e-5)
    assert SIGMA_H2 == 0.4


def _fixture_inputs(M=3, A=2):
    rng = np.random.default_rng(11)
    mu, var = _members(rng, M, (A,))
    mu_h = rng.normal(size=(A,)).astype(np.float32)
    return mu, var, mu_h


def test_deterministic_hybrid_sample_is_tanh_mu_phi():
    mu, var, mu_h = _fixture_inputs()
    a, info = hybrid_sample(jax.random.key(0), jnp.asarray(mu), jnp.asarray(var),
                            jnp.asarray(mu_h), deterministic=True)
    mu_ref, var_ref = _np_product(*_np_mixture(mu, var), mu_h, SIGMA_H2)
    np.testing.assert_allclose(a, np.tanh(mu_ref), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(info["mu_phi"], mu_ref, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(info["var_phi"], var_ref, rtol=1e-5)
    assert a.shape == mu_h.shape


def test_sampled_hybrid_actions_follow_phi():
    mu, var, mu_h = _fixture_inputs()
    mu[:, 0] += 2.5  # push dimension 0 toward saturation
    n = 100_000
    sample = jax.jit(jax.vmap(hybrid_sample, in_axes=(0, None, None, None)))
    a, info = sample(jax.random.split(jax.random.key(1), n), jnp.asarray(mu),
                     jnp.asarray(var), jnp.asarray(mu_h))
    a, u = np.asarray(a, np.float64), np.asarray(info["u"], np.float64)
    assert np.all(np.abs(a) < 1.0)
    np.testing.assert_allclose(a, np.tanh(u), atol=1e-6)
    mu_ref, var_ref = _np_product(*_np_mixture(mu, var), mu_h, SIGMA_H2)
    # 5 standard errors of the mean and of the variance (Gaussian: se(var) = var sqrt(2/n))
    assert np.all(np.abs(u.mean(0) - mu_ref) < 5 * np.sqrt(var_ref / n))
    assert np.all(np.abs(u.var(0) - var_ref) < 5 * var_ref * np.sqrt(2 / n))
    # the sample is not the deterministic one
    assert np.std(a[:, 1]) > 0.05


def test_ensemble_mean_action_and_rank_checks():
    mu, var, _ = _fixture_inputs(M=4, A=3)
    np.testing.assert_allclose(ensemble_mean_action(jnp.asarray(mu)), np.tanh(mu.mean(0)),
                               rtol=1e-6)
    with pytest.raises(AssertionError):
        mixture_moments(jnp.zeros(3), jnp.ones(3))  # member axis missing
    with pytest.raises(AssertionError):
        mixture_moments(jnp.zeros((3, 2)), jnp.ones((3, 1)))
    with pytest.raises(AssertionError):
        ensemble_mean_action(jnp.zeros(3))


def test_variance_split_sums_to_var_pi_and_is_eq_5s_two_terms():
    # the two terms of eq. (5): mean_m var_m and mean_m mu_m^2 - mu_Pi^2 (as printed)
    rng = np.random.default_rng(3)
    for M in (1, 2, 10):
        mu, var = _members(rng, M, (50, 1))
        mu_pi, var_members, disagreement = mixture_parts(jnp.asarray(mu), jnp.asarray(var))
        m64 = mu.astype(np.float64)
        np.testing.assert_allclose(var_members, var.astype(np.float64).mean(0), rtol=1e-6)
        np.testing.assert_allclose(disagreement, (m64**2).mean(0) - m64.mean(0) ** 2,
                                   rtol=1e-4, atol=1e-5)
        _, var_pi = mixture_moments(jnp.asarray(mu), jnp.asarray(var))
        np.testing.assert_allclose(np.asarray(var_members) + np.asarray(disagreement),
                                   var_pi, rtol=1e-6)
        assert np.all(np.asarray(disagreement) >= 0) and (M > 1 or not np.any(disagreement))


def test_eq_3_weight_of_a_two_member_toy_by_hand():
    # mu = (0.2, -0.4), var = (0.1, 0.3): mean variance 0.2, mu_Pi = -0.1,
    # disagreement (0.04 + 0.16) / 2 - 0.01 = 0.09, var_Pi = 0.29,
    # w = 0.4 / (0.4 + 0.29) = 0.579710
    mu, var = jnp.asarray([[0.2], [-0.4]]), jnp.asarray([[0.1], [0.3]])
    mu_pi, var_members, disagreement = mixture_parts(mu, var)
    assert float(var_members[0]) == pytest.approx(0.2, abs=1e-7)
    assert float(disagreement[0]) == pytest.approx(0.09, abs=1e-7)
    w = ensemble_weight(var_members + disagreement)
    assert float(w[0]) == pytest.approx(0.4 / 0.69, rel=1e-6)
    # eq. (3)'s mean is w mu_Pi + (1 - w) mu_H
    mu_phi, _ = product_with_prior(mu_pi, var_members + disagreement, jnp.asarray([0.5]))
    assert float(mu_phi[0]) == pytest.approx(0.4 / 0.69 * -0.1 + 0.29 / 0.69 * 0.5, rel=1e-6)


def test_fusion_signals_of_a_fused_policy_and_none_without_fusion():
    from hybrid_lmc_jax.agents import SACConfig, ensemble_init, sac_init
    from hybrid_lmc_jax.agents.ensemble import member_moments
    from hybrid_lmc_jax.agents.networks import GaussianActor
    from hybrid_lmc_jax.agents.policy import PolicySpec, fusion_signals
    from hybrid_lmc_jax.methods import get_method

    sac = SACConfig(hidden=(8,))
    agent = ensemble_init(lambda k: sac_init(sac, k, obs_dim=4, act_dim=1),
                          jax.random.key(0), 2)
    obs = jnp.asarray([0.3, -0.2, 0.1, 0.5])
    got = fusion_signals(PolicySpec(get_method("hybrid_lmc"), sac, sigma_h2=0.4))(
        agent.actor_params, obs, jnp.float32(0.7))
    mu, var = (np.asarray(x, np.float64)[:, 0] for x in member_moments(
        GaussianActor(1, sac.hidden), agent.actor_params, obs))
    var_pi = var.mean() + (mu**2).mean() - mu.mean() ** 2  # eq. (5) by hand, 2 members
    assert float(got["var_pi"]) == pytest.approx(var_pi, rel=1e-5)
    assert float(got["w"]) == pytest.approx(0.4 / (0.4 + var_pi), rel=1e-5)
    assert float(got["var_members"] + got["var_disagreement"]) == pytest.approx(var_pi,
                                                                                rel=1e-5)
    w = 0.4 / (0.4 + var_pi)  # eq. (3)'s mean in its two parts, mu_H = 0.7 / scale 1
    assert float(got["mu_pi_share"]) == pytest.approx(w * mu.mean(), rel=1e-5)
    assert float(got["mu_h_share"]) == pytest.approx((1 - w) * 0.7, rel=1e-5)
    for name in ("sac", "sac_lqr", "ddpg", "ddpg_lqr", "lqr"):
        spec = PolicySpec(get_method(name), sac)
        assert fusion_signals(spec)(agent.actor_params, obs, jnp.float32(0.7)) == {}
    only = PolicySpec(get_method("bcf"), sac, ensemble_only=True)  # eq. (3) not executed
    assert fusion_signals(only)(agent.actor_params, obs, jnp.float32(0.7)) == {}
