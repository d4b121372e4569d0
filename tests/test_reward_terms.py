"""experiments/reward_terms.py: eq. (6) split into its three terms (no rollout compiled)."""

import os
import sys

import numpy as np

from hybrid_lmc_jax.envs.reward import reward_eq6

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "experiments"))

import reward_terms  # noqa: E402


def _traj(rng, trials=3, ticks=50):
    x_des = np.cumsum(rng.uniform(0.0, 0.01, (trials, ticks)), axis=1)
    x = x_des + rng.normal(0.0, 0.3, (trials, ticks))
    theta = rng.normal(0.0, 0.2, (trials, ticks))
    reward = np.zeros((trials, ticks), np.float32)
    reward[:, 1:] = np.asarray(reward_eq6(x_des[:, 1:], x[:, 1:], theta[:, 1:],
                                          x[:, :-1], theta[:, :-1]))
    return {"x": x, "x_des": x_des, "theta": theta, "reward": reward}


def test_terms_sum_to_the_env_reward_and_match_hand_counts():
    rng = np.random.default_rng(0)
    traj = _traj(rng)
    alive = np.ones(traj["x"].shape, bool)
    alive[2, 30:] = False  # a trial that fell at tick 30
    out = reward_terms.terms_of(traj, alive)
    assert out["max_abs_diff_to_env_reward"] < 1e-5
    ex, eth = traj["x_des"] - traj["x"], -traj["theta"]
    m = alive[:, 1:]
    improving = (np.abs(ex[:, 1:]) < np.abs(traj["x_des"][:, 1:] - traj["x"][:, :-1])) & (
        np.abs(eth[:, 1:]) < np.abs(eth[:, :-1]))
    in_band = (np.abs(ex[:, 1:]) < 1.0) & (np.abs(eth[:, 1:]) < 0.35)
    assert np.isclose(out["improving"], improving[m].mean())
    assert np.isclose(out["in_band"], in_band[m].mean())
    assert 0.0 < out["improving"] < 1.0 and out["in_band"] < 1.0
    assert np.isclose(out["return_per_trial"], (traj["reward"] * alive).sum() / 3)


def test_a_corrupted_reward_is_reported():
    traj = _traj(np.random.default_rng(1))
    traj["reward"][0, 5] += 0.5
    out = reward_terms.terms_of(traj, np.ones(traj["x"].shape, bool))
    assert abs(out["max_abs_diff_to_env_reward"] - 0.5) < 1e-5


def test_missing_policy_is_one_line_and_exit_2(tmp_path, capsys):
    rc = reward_terms.main(["--policy", str(tmp_path / "nope.npz"), "--out-dir", str(tmp_path)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("reward_terms:") and "\n" not in err
    assert not os.path.exists(tmp_path / "reward_terms.md")


def test_bad_trials_is_refused(tmp_path, capsys):
    assert reward_terms.main(["--trials", "0", "--out-dir", str(tmp_path)]) == 2
    assert "--trials" in capsys.readouterr().err


def test_render_keeps_a_written_discussion(tmp_path):
    import common

    row = dict(tracking=-0.01, in_band=1.0, improving=0.4, return_per_trial=1390.0,
               position_rmse=0.1, pitch_rmse=0.05, fell=0.0, max_abs_diff_to_env_reward=0.0)
    args = reward_terms.parse_args(["--out-dir", str(tmp_path)])
    md = tmp_path / "reward_terms.md"
    md.write_text(reward_terms.render(args, {"LQR": row}, "Measured by hand.\n"))
    text = reward_terms.render(args, {"LQR": row},
                               common.keep_section(str(md), "Discussion", "(to be written)\n"))
    assert "## Discussion\n\nMeasured by hand." in text
    assert "| LQR | -0.0100 | 1.000 | 0.400 | 1390.0 | 0.100 | 0.050 | 0 |" in text


def test_the_envs_own_terms_are_read_when_the_trajectory_has_them():
    traj = _traj(np.random.default_rng(2))
    alive = np.ones(traj["x"].shape, bool)
    alive[1, 20:] = False
    parts = reward_terms._recomputed(traj)  # ticks 1..T-1; tick 0's terms made up below
    for k, v in parts.items():
        traj[f"reward_{k}"] = np.concatenate([np.full((3, 1), 0.5), v], axis=1)
    traj["reward"][:, 0] = 1.5  # tick 0: the three made-up terms' sum
    out = reward_terms.terms_of(traj, alive)
    assert out["terms_from"] == "env" and out["max_abs_diff_to_env_reward"] < 1e-5
    n = alive.sum()
    assert np.isclose(out["in_band"], (traj["reward_in_band"] * alive).sum() / n)
    assert reward_terms.terms_of({k: traj[k] for k in ("x", "x_des", "theta", "reward")},
                                 alive)["terms_from"] == "recomputed"


def test_with_residual_adds_the_bias_and_a_fresh_bounded_draw_every_tick():
    import jax
    import jax.numpy as jnp

    def base(p, obs, tau_lqr, key):
        return jnp.reshape(2.0 * p, (1,))

    fn = reward_terms.with_residual(base)
    assert reward_terms.with_residual(base) is fn  # one compiled rollout for every (b, a)
    keys = jax.random.split(jax.random.PRNGKey(0), 256)
    run = jax.vmap(lambda k, a: fn((jnp.float32(0.1), jnp.float32(0.3), a), None, 0.0, k),
                   in_axes=(0, None))
    plain = np.asarray(run(keys, jnp.float32(0.0)))[:, 0]
    np.testing.assert_allclose(plain, 0.5, rtol=1e-6)  # 2 x 0.1 + b, no noise at a = 0
    noisy = np.asarray(run(keys, jnp.float32(0.4)))[:, 0]
    assert noisy.min() >= 0.1 - 1e-6 and noisy.max() <= 0.9 + 1e-6
    assert noisy.std() > 0.15 and abs(noisy.mean() - 0.5) < 0.06  # U(-0.4, 0.4): std 0.23


def test_negative_noise_is_one_line_and_exit_2(tmp_path, capsys):
    rc = reward_terms.main(["--noise", "-0.5", "--out-dir", str(tmp_path)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("reward_terms:") and "--noise" in err
    assert not list(tmp_path.iterdir())
