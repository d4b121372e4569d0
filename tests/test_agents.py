"""Networks, SAC, DDPG and the ensemble: small nets, each jitted function compiled once."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats

from hybrid_lmc_jax.agents import (
    Critic,
    DDPGConfig,
    GaussianActor,
    SACConfig,
    Transition,
    ddpg_act,
    ddpg_init,
    ddpg_update,
    ensemble_init,
    ensemble_update,
    masked_update,
    member_moments,
    sac_act,
    sac_init,
    sac_update,
    sample_tanh_gaussian,
    select_one_mask,
    take_member,
    tanh_gaussian_log_prob,
)

OBS, ACT, B, M = 4, 1, 64, 3
# gamma 0.5 and polyak 0.9 make the Q fixed point (2 for r = 1) reachable in 300 steps;
# a tiny temperature keeps the entropy bonus out of that fixed point
SAC_CFG = SACConfig(hidden=(32, 32), gamma=0.5, polyak=0.9, init_alpha=1e-6)
DDPG_CFG = DDPGConfig(hidden=(32, 32))


@functools.partial(jax.jit, static_argnames=("reward_fn", "obs_scale"))
def make_batch(key, discount, reward_fn="const", obs_scale=1.0):
    k1, k2, k3 = jax.random.split(key, 3)
    a = jax.random.uniform(k2, (B, ACT), minval=-1.0, maxval=1.0)
    if reward_fn == "const":
        r = jnp.ones(B)
    else:  # "peak": r = -(a - 0.5)^2, best action 0.5
        r = -jnp.sum(jnp.square(a - 0.5), axis=-1)
    return Transition(obs_scale * jax.random.normal(k1, (B, OBS)), a, r,
                      obs_scale * jax.random.normal(k3, (B, OBS)), jnp.full((B,), discount))


@pytest.fixture(scope="module")
def sac():
    init = functools.partial(sac_init, SAC_CFG, obs_dim=OBS, act_dim=ACT)
    states = jax.jit(ensemble_init, static_argnums=(0, 2))(init, jax.random.key(0), M)
    update = functools.partial(sac_update, SAC_CFG)
    return dict(states=states, update=jax.jit(update),
                ens_and_masked=jax.jit(functools.partial(_ens_and_masked, update)))


def _ens_and_masked(update, states, batches, keys, mask):
    # both ensemble steps in one jit: XLA shares the common work, one compile instead of two
    return ensemble_update(update)(states, batches, keys), masked_update(update)(
        states, batches, keys, mask)


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree.leaves(tree)]


def test_actor_param_names_for_numpy_deployment(sac):
    p = take_member(sac["states"], 0).actor_params["params"]
    assert sorted(p) == ["Dense_0", "Dense_1", "Dense_2"]
    assert p["Dense_0"]["kernel"].shape == (OBS, 32)
    assert p["Dense_2"]["kernel"].shape == (32, 2 * ACT)
    # numpy forward pass equals the module
    obs = np.random.default_rng(0).normal(size=(5, OBS)).astype(np.float32)
    w = {k: (np.asarray(v["kernel"]), np.asarray(v["bias"])) for k, v in p.items()}
    x = obs
    for i in range(2):
        x = np.maximum(x @ w[f"Dense_{i}"][0] + w[f"Dense_{i}"][1], 0.0)
    out = x @ w["Dense_2"][0] + w["Dense_2"][1]
    mu, log_std = GaussianActor(ACT, (32, 32)).apply({"params": p}, obs)
    np.testing.assert_allclose(mu, out[:, :ACT], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(log_std, np.clip(out[:, ACT:], -5, 2), rtol=1e-5, atol=1e-5)


def test_fresh_members_differ(sac):
    obs = jax.random.normal(jax.random.key(1), (8, OBS))
    mu, var = jax.jit(member_moments, static_argnums=0)(GaussianActor(ACT, (32, 32)),
                                                         sac["states"].actor_params, obs)
    assert mu.shape == (M, 8, ACT) and var.shape == (M, 8, ACT)
    assert np.all(np.asarray(var) > 0)
    for i in range(M):
        for j in range(i):
            assert np.max(np.abs(mu[i] - mu[j])) > 1e-3
    # the twin critics of one member differ too
    s0 = take_member(sac["states"], 0)
    q = Critic((32, 32), 2).apply(s0.critic_params, obs, jnp.zeros((8, ACT)))
    assert q.shape == (8, 2) and np.max(np.abs(q[:, 0] - q[:, 1])) > 1e-3


def _member_batches(key):
    keys = jax.random.split(key, M)
    return jax.tree.map(lambda *x: jnp.stack(x), *[make_batch(k, 1.0) for k in keys])


def test_vmapped_update_equals_separate_updates(sac):
    batches = _member_batches(jax.random.key(2))
    keys = jax.random.split(jax.random.key(3), M)
    (states, metrics), _ = sac["ens_and_masked"](sac["states"], batches, keys,
                                                 jnp.ones(M, bool))
    for m in range(M):
        single, single_metrics = sac["update"](take_member(sac["states"], m),
                                              take_member(batches, m), keys[m])
        for got, want in zip(_leaves(take_member(states, m)), _leaves(single), strict=True):
            np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
        for k, v in single_metrics.items():
            np.testing.assert_allclose(metrics[k][m], v, rtol=1e-5, atol=1e-6)
    # and the members did change (the comparison is not between two no-ops)
    before, after = _leaves(sac["states"].actor_params), _leaves(states.actor_params)
    assert any(np.max(np.abs(a - b)) > 1e-5 for a, b in zip(after, before, strict=True))


def test_masked_update_leaves_unselected_members_unchanged(sac):
    batches = _member_batches(jax.random.key(4))
    keys = jax.random.split(jax.random.key(5), M)
    mask = jnp.array([False, True, False])
    (full, _), (states, _) = sac["ens_and_masked"](sac["states"], batches, keys, mask)
    for m in (0, 2):
        for got, old in zip(_leaves(take_member(states, m)),
                            _leaves(take_member(sac["states"], m)), strict=True):
            np.testing.assert_array_equal(got, old)
    for got, want in zip(_leaves(take_member(states, 1)), _leaves(take_member(full, 1)),
                         strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)
    changed = [np.max(np.abs(a - b)) for a, b in zip(
        _leaves(take_member(states, 1).actor_params),
        _leaves(take_member(sac["states"], 1).actor_params), strict=True)]
    assert max(changed) > 1e-5
    assert int(take_member(states, 1).step) == 1 and int(take_member(states, 0).step) == 0


def test_select_one_mask_is_one_hot_and_uniform():
    masks = np.asarray(jax.vmap(select_one_mask, in_axes=(0, None))(
        jax.random.split(jax.random.key(6), 3000), M))
    assert masks.shape == (3000, M) and np.all(masks.sum(axis=1) == 1)
    np.testing.assert_allclose(masks.mean(axis=0), 1 / M, atol=0.04)


def _run(update, state, key, n, discount):
    metrics = []
    for k in jax.random.split(key, n):
        kb, ku = jax.random.split(k)
        state, m = update(state, make_batch(kb, discount), ku)
        metrics.append(m)
    return state, jax.tree.map(lambda *x: np.stack(x), *metrics)


@pytest.mark.parametrize("discount,q_star", [(0.0, 1.0), (1.0, 2.0)])
def test_sac_q_fits_constant_reward(sac, discount, q_star):
    # r = 1 everywhere: Q* = r / (1 - gamma * discount) (entropy term ~ 0 since alpha ~ 1e-6)
    state = take_member(sac["states"], 0)
    _, m = _run(sac["update"], state, jax.random.key(7), 300, discount)
    assert abs(m["q_mean"][0] - q_star) > 0.6 * q_star  # starts far from the fixed point
    assert abs(m["q_mean"][-20:].mean() - q_star) < 0.12 * q_star
    assert m["critic_loss"][-20:].mean() < 0.1 * m["critic_loss"][:5].mean()
    assert np.all(np.isfinite(m["actor_loss"]))


def test_update_rejects_misshaped_batch(sac):
    b = make_batch(jax.random.key(18), 1.0)
    with pytest.raises(AssertionError):  # (B, 1) reward would broadcast against (B, 2) Q
        sac["update"](take_member(sac["states"], 0), b._replace(reward=b.reward[:, None]),
                      jax.random.key(0))


def test_sac_target_critic_is_polyak_average(sac):
    s0 = take_member(sac["states"], 0)
    s1, _ = sac["update"](s0, make_batch(jax.random.key(8), 1.0), jax.random.key(9))
    rho = SAC_CFG.polyak
    for tgt, old, new in zip(_leaves(s1.target_critic_params), _leaves(s0.target_critic_params),
                             _leaves(s1.critic_params), strict=True):
        np.testing.assert_allclose(tgt, rho * old + (1 - rho) * new, rtol=1e-6, atol=1e-7)
    assert any(np.max(np.abs(a - b)) > 1e-6 for a, b in
               zip(_leaves(s1.critic_params), _leaves(s0.critic_params), strict=True))


def _with_log_std(state, value):
    # actor whose log_std output is the constant `value` (kernel columns zeroed)
    p = state.actor_params["params"]["Dense_2"]
    kernel = p["kernel"].at[:, ACT:].set(0.0)
    bias = p["bias"].at[ACT:].set(value)
    params = {"params": {**state.actor_params["params"],
                         "Dense_2": {"kernel": kernel, "bias": bias}}}
    return state.replace(actor_params=params)


@pytest.mark.parametrize("log_std,alpha_goes", [(0.0, "down"), (-5.0, "up")])
def test_alpha_moves_toward_target_entropy(sac, log_std, alpha_goes):
    # target entropy -act_dim = -1. log_std 0: entropy of tanh(N(mu, 1)) ~ +0.5 > -1, so alpha
    # must fall; log_std -5: entropy ~ 1.42 - 5 = -3.6 < -1, so alpha must rise
    state = _with_log_std(take_member(sac["states"], 0), log_std)
    alpha0 = float(jnp.exp(state.log_alpha))
    new, m = sac["update"](state, make_batch(jax.random.key(10), 1.0), jax.random.key(11))
    entropy_above_target = float(m["entropy"]) > -ACT
    assert entropy_above_target == (alpha_goes == "down")
    assert (float(m["alpha"]) < alpha0) == (alpha_goes == "down")
    assert float(m["alpha"]) != alpha0


def test_sac_act(sac):
    params = take_member(sac["states"], 0).actor_params
    obs = jax.random.normal(jax.random.key(12), (200, OBS))
    act = jax.jit(sac_act, static_argnums=0)
    det = act(SAC_CFG, params, obs, jax.random.key(0), True)
    mu, _ = GaussianActor(ACT, (32, 32)).apply(params, obs)
    np.testing.assert_allclose(det, np.tanh(mu), rtol=1e-6, atol=1e-6)
    sto = np.asarray(act(SAC_CFG, params, obs, jax.random.key(0), False))
    assert sto.shape == (200, ACT) and np.all(np.abs(sto) < 1)
    assert np.std(sto - np.asarray(det)) > 0.1


def _ref_log_prob(a, mu, std):
    # change of variables in float64: p(a) = N(atanh a; mu, std) / (1 - a^2)
    a = np.asarray(a, np.float64)
    return np.sum(scipy.stats.norm.logpdf(np.arctanh(a), mu, std) - np.log1p(-a * a), axis=-1)


def test_tanh_gaussian_log_prob_matches_change_of_variables():
    mu = np.array([0.3, -0.8], np.float32)
    log_std = np.array([-0.5, 0.2], np.float32)
    a, logp = jax.jit(jax.vmap(sample_tanh_gaussian, in_axes=(None, None, 0)))(
        jnp.asarray(mu), jnp.asarray(log_std), jax.random.split(jax.random.key(13), 50_000))
    a, logp = np.asarray(a), np.asarray(logp)
    ok = np.all(np.abs(a) < 0.999, axis=-1)  # float32 atanh is too coarse at the very edge
    assert ok.mean() > 0.95
    np.testing.assert_allclose(logp[ok], _ref_log_prob(a[ok], mu, np.exp(log_std)),
                               rtol=2e-3, atol=2e-3)
    # the samples follow that density: histogram of dimension 0 vs the reference pdf
    hist, edges = np.histogram(a[:, 0], bins=20, range=(-1, 1), density=True)
    centers = 0.5 * (edges[1:] + edges[:-1])
    pdf = np.exp(_ref_log_prob(centers[:, None], mu[:1], np.exp(log_std[:1])))
    np.testing.assert_allclose(hist, pdf, rtol=0.1, atol=0.03)


def test_tanh_gaussian_density_integrates_to_one_and_is_stable():
    a = np.linspace(-1 + 1e-7, 1 - 1e-7, 400_001)
    u = jnp.asarray(np.arctanh(a)[:, None], jnp.float32)
    logp = tanh_gaussian_log_prob(u, jnp.array([0.4]), jnp.array([-0.3]))
    np.testing.assert_allclose(np.trapezoid(np.exp(np.asarray(logp, np.float64)), a), 1.0,
                               atol=2e-3)
    # far in the tails the naive log(1 - tanh(u)^2) is -inf; the stable form stays exact:
    # log(1 - tanh(u)^2) = log 4 - 2|u| - 2 log(1 + exp(-2|u|))
    u = np.array([[-20.0], [-9.0], [0.0], [9.0], [20.0]], np.float32)
    got = np.asarray(tanh_gaussian_log_prob(jnp.asarray(u), jnp.zeros(1), jnp.zeros(1)))
    log_norm = scipy.stats.norm.logpdf(u[:, 0].astype(np.float64))
    ref = log_norm - (np.log(4) - 2 * np.abs(u[:, 0]) - 2 * np.log1p(np.exp(-2 * np.abs(u[:, 0]))))
    np.testing.assert_allclose(got, ref, rtol=1e-5)


@pytest.fixture(scope="module")
def ddpg():
    init = jax.jit(functools.partial(ddpg_init, DDPG_CFG, obs_dim=OBS, act_dim=ACT))
    return dict(state=init(jax.random.key(0)),
                update=jax.jit(functools.partial(ddpg_update, DDPG_CFG)),
                act=jax.jit(ddpg_act, static_argnums=0))


def test_ddpg_actor_climbs_q(ddpg):
    # r = -(a - 0.5)^2, no bootstrap: the critic learns that curve and the actor's action
    # must move to its peak a = 0.5 (true Q rises from its initial value)
    state, update = ddpg["state"], ddpg["update"]
    obs = 0.1 * jax.random.normal(jax.random.key(14), (256, OBS))
    a0 = np.asarray(ddpg["act"](DDPG_CFG, state.actor_params, obs, jax.random.key(0), True))
    for k in jax.random.split(jax.random.key(15), 600):
        state, m = update(state, make_batch(k, 0.0, "peak", 0.1), k)
    a1 = np.asarray(ddpg["act"](DDPG_CFG, state.actor_params, obs, jax.random.key(0), True))
    assert abs(a1.mean() - 0.5) < 0.15
    assert np.mean((a1 - 0.5) ** 2) < 0.5 * np.mean((a0 - 0.5) ** 2)
    assert float(m["critic_loss"]) < 0.02
    assert int(state.step) == 600


def test_ddpg_targets_are_polyak_averages(ddpg):
    s0 = ddpg["state"]
    s1, _ = ddpg["update"](s0, make_batch(jax.random.key(16), 1.0), jax.random.key(0))
    rho = DDPG_CFG.polyak
    for tgt_name, name in (("target_actor_params", "actor_params"),
                           ("target_critic_params", "critic_params")):
        for tgt, old, new in zip(_leaves(getattr(s1, tgt_name)), _leaves(getattr(s0, tgt_name)),
                                 _leaves(getattr(s1, name)), strict=True):
            np.testing.assert_allclose(tgt, rho * old + (1 - rho) * new, rtol=1e-6, atol=1e-7)


def test_ddpg_act_noise(ddpg):
    params = ddpg["state"].actor_params
    obs = jax.random.normal(jax.random.key(17), (4000, OBS))
    det = np.asarray(ddpg["act"](DDPG_CFG, params, obs, jax.random.key(0), True))
    noisy = np.asarray(ddpg["act"](DDPG_CFG, params, obs, jax.random.key(1), False))
    assert np.all(np.abs(det) <= 1) and np.all(np.abs(noisy) <= 1)
    inside = np.abs(noisy) < 1
    np.testing.assert_allclose(np.std((noisy - det)[inside]), DDPG_CFG.noise_std, rtol=0.1)


def test_bfloat16_critic_is_close_to_float32_and_keeps_float32_params():
    obs = jax.random.normal(jax.random.key(30), (B, OBS))
    act = jax.random.uniform(jax.random.key(31), (B, ACT), minval=-1.0, maxval=1.0)
    f32 = Critic((32, 32), 2)
    params = f32.init(jax.random.key(32), obs, act)
    q32 = f32.apply(params, obs, act)
    q16 = Critic((32, 32), 2, jnp.bfloat16).apply(params, obs, act)  # the same parameters
    assert q16.dtype == jnp.float32 and q16.shape == q32.shape == (B, 2)
    np.testing.assert_allclose(q16, q32, rtol=0.05, atol=0.02)
    assert float(jnp.max(jnp.abs(q16 - q32))) > 0  # bfloat16 did round something
    st = sac_init(SACConfig(hidden=(32, 32), critic_dtype="bfloat16"), jax.random.key(33),
                  obs_dim=OBS, act_dim=ACT)
    assert {x.dtype for x in jax.tree.leaves(st.critic_params)} == {jnp.dtype("float32")}


def test_sac_config_rejects_unknown_critic_dtype():
    with pytest.raises(ValueError, match="unknown compute dtype 'float16'.*bfloat16"):
        SACConfig(critic_dtype="float16")


def test_learner_table_rows_are_complete():
    """Every learner of the table (agents/learners.py) has what its docstring asks: its
    config as a field named as it in TrainConfig and PolicySpec (default: its config's
    default) and in config.json's reader, ``hidden`` widths, an actor kind deploy.py
    computes; every method's learner is in the table, a fused method's is Gaussian."""
    import dataclasses
    import inspect

    from hybrid_lmc_jax import deploy
    from hybrid_lmc_jax.agents.learners import LEARNERS, STUB, get_learner, learner_of
    from hybrid_lmc_jax.agents.policy import PolicySpec
    from hybrid_lmc_jax.methods import METHODS
    from hybrid_lmc_jax.training import configio
    from hybrid_lmc_jax.training.trainer import TrainConfig

    for owner in (TrainConfig, PolicySpec):
        fields = {f.name: f for f in dataclasses.fields(owner)}
        for name, learner in LEARNERS.items():
            assert learner.name == name
            assert fields[name].type in (learner.config, learner.config.__name__)
            assert fields[name].default == learner.config()
    for name, learner in LEARNERS.items():
        assert configio._NESTED[name] is learner.config
        assert isinstance(learner.config().hidden, tuple)
        assert learner.actor_kind in deploy._KINDS and learner.actor_kind != "none"
    assert tuple(METHODS) == ("lqr", "ddpg", "sac", "ddpg_lqr", "sac_lqr", "bcf",
                              "hybrid_lmc")  # the order of the CLI's and results' tables
    for m in METHODS.values():
        assert learner_of(m) is LEARNERS[m.learner or STUB]
        assert m.learner is None or (m.name, m.members, m.fusion, m.lqr_in_loop) in \
            LEARNERS[m.learner].methods
        if m.fusion == "fused":  # eqs. (3)-(5) fuse Gaussians; actor_loss_at="fused"
            assert learner_of(m).actor_kind == "gaussian"
            assert "fused" in inspect.signature(learner_of(m).update).parameters
    with pytest.raises(ValueError, match="unknown learner 'td3'; choose one of sac, ddpg"):
        get_learner("td3")


def test_a_new_learner_is_its_module_and_its_row():
    """The learner table's docstring: a row added to LEARNERS (a copy of DDPG's, named
    ``toy``, with a config of its own) gives TrainConfig and PolicySpec their field,
    config.json and the policy file its config, the builder its keyword and the method
    table its methods, the CLI's help its names, the trainer its agent and deploy.py its
    actor (tests/toy_learner_check.py, in a fresh interpreter: the table is read at import)."""
    import os
    import subprocess
    import sys

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = subprocess.run([sys.executable, os.path.join(root, "tests", "toy_learner_check.py")],
                         cwd=root, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-3000:]


@pytest.mark.parametrize("method", ["sac", "ddpg"])
def test_policy_acts_through_the_learner_table(method):
    """A direct method's action is its learner's own ``act`` on member 0."""
    from hybrid_lmc_jax.agents.policy import PolicySpec, act
    from hybrid_lmc_jax.methods import METHODS

    spec = PolicySpec(METHODS[method], SAC_CFG, DDPG_CFG, act_dim=ACT)
    init, own = ((sac_init, sac_act) if method == "sac" else (ddpg_init, ddpg_act))
    cfg = SAC_CFG if method == "sac" else DDPG_CFG
    params = ensemble_init(lambda k: init(cfg, k, OBS, ACT), jax.random.PRNGKey(0), 1)
    obs, key = jnp.linspace(-1.0, 1.0, OBS), jax.random.PRNGKey(3)
    for det in (True, False):
        a, var = act(spec, params.actor_params, obs, jnp.zeros(()), key, det)
        np.testing.assert_array_equal(a, own(cfg, take_member(params.actor_params, 0), obs,
                                             key, det))
        np.testing.assert_array_equal(var, np.zeros(ACT))
