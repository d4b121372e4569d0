"""experiments/action_credit.py: the slope arithmetic and its refusals (no rollout compiled)."""

import os
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from hybrid_lmc_jax.cliutil import UserError

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "experiments"))

import action_credit as AC  # noqa: E402


def _branches(slope_per_tick: np.ndarray, n=2, s=3) -> np.ndarray:
    """(2, n, s, H, 3): branches -delta / +delta whose rewards differ by 2 delta x slope."""
    base = np.random.default_rng(0).normal(size=(n, s) + slope_per_tick.shape)
    return np.stack([base - AC.DELTA * slope_per_tick, base + AC.DELTA * slope_per_tick])


def test_slopes_discount_per_tick_by_gamma_to_the_one_over_hold():
    H = 300
    per_tick = np.zeros((H, 3))
    per_tick[:, 0] = 1.0  # tracking: +1 per tick per N m
    per_tick[10, 2] = 5.0  # improving: once, ten ticks later
    for hold in (1, 5):
        g = AC.GAMMA ** (1.0 / hold)
        out = AC.slopes(_branches(per_tick), hold)
        assert out["per_state"].shape == (6, 3)
        np.testing.assert_allclose(out["mean"], [(1 - g ** H) / (1 - g), 0.0, 5 * g ** 10],
                                   rtol=1e-9)
        np.testing.assert_allclose(out["se"], 0.0, atol=1e-9)
    undiscounted = AC.slopes(_branches(per_tick), 1, gamma=1.0)
    np.testing.assert_allclose(undiscounted["mean"][0], H)


def test_critic_row_scales_the_tracking_term_by_the_candidates_k():
    per_state = np.array([[0.01, 0.0, 1.0], [0.03, 0.0, -1.0]])
    ref = {"per_state": per_state}
    rng = np.random.default_rng(1)
    pr = {k: rng.normal(size=(2, 3, 5)) for k in
          ("slope_lqr", "slope_buffer", "q_range", "argmax", "mean_action")}
    pr["slope_lqr"] = np.abs(pr["slope_lqr"])
    pr["slope_lqr"][0, 0] = -5.0  # one member (of six) with a negative mean slope
    for k, tracking in ((0.1, 0.02), (1.0, 0.2)):
        cfg = SimpleNamespace(env=SimpleNamespace(reward_k=(k, k)),
                              sac=SimpleNamespace(reward_scale=1.0))
        row = AC.critic_row("c", cfg, pr, ref)
        assert row["true_tracking"] == pytest.approx(tracking)
        assert row["true_mean"] == pytest.approx(tracking)  # the indicator's +1 / -1 cancel
        assert row["true_sd"] == pytest.approx(np.std((k / 0.1) * per_state[:, 0]
                                                      + per_state[:, 2]))
        assert row["lqr_positive"] == pytest.approx(5 / 6)
        assert row["action_vs_argmax"] == pytest.approx(np.mean(
            [np.corrcoef(a, b)[0, 1] for a, b in zip(pr["mean_action"].reshape(6, 5),
                                                     pr["argmax"].reshape(6, 5), strict=True)]))
    assert "| c | 1 | +0.200 ± " in AC.critic_tables([row])


@pytest.mark.parametrize("argv", [["--bias", "1.5"], ["--hold", "0"], ["--trials", "0"],
                                  ["--critics", "nope"], ["--policy-credit", "nope"]])
def test_bad_arguments_exit_2(argv, tmp_path):
    with pytest.raises(SystemExit) as e:
        AC.main(argv + ["--out-dir", str(tmp_path)])
    assert e.value.code == 2


def test_a_missing_training_is_refused_before_any_rollout(tmp_path):
    with pytest.raises(UserError, match="--critics baseline: no training"):
        AC.main(["--critics", "baseline", "--work-dir", str(tmp_path / "none"),
                 "--out-dir", str(tmp_path)])
    assert not os.listdir(tmp_path)


def test_a_scripts_user_error_is_one_line_and_exit_2(capsys):
    import common

    def main():
        raise UserError("--critics baseline: no training of 5 seeds x 64000 steps in /x")
    with pytest.raises(SystemExit) as e:
        common.run_script(main)
    err = capsys.readouterr().err
    assert e.value.code == 2 and err == "error: --critics baseline: no training of 5 seeds " \
        "x 64000 steps in /x\n"
    with pytest.raises(SystemExit) as e:
        common.run_script(lambda: 0)
    assert e.value.code == 0


def test_a_stop_in_section_3_still_writes_sections_1_and_2(monkeypatch, tmp_path):
    """SIGINT during the long section 3: the first two sections' results are written,
    section 3 says it did not finish, and the exit code is 130 (nothing compiled here:
    the rollouts and the trained critics are stand-ins)."""
    cfg = SimpleNamespace(normalize_obs=False)
    one = {"mean": np.array([0.0085, 0.0, 0.05]), "se": np.zeros(3), "sd": np.ones(3),
           "per_state": np.zeros((4, 3))}
    monkeypatch.setattr(AC, "env_of", lambda sz: SimpleNamespace(
        episode_steps=1000, config=SimpleNamespace(plant="satyrr")))
    monkeypatch.setattr(AC, "training_of", lambda name, a: (cfg, None, None))
    monkeypatch.setattr(AC, "load_training", lambda name, a: (cfg, None, None))
    monkeypatch.setattr(AC, "true_credit", lambda *args: {(0.0, 1): {
        "one_step": one, "persistent": one, "one_step_undiscounted": one, "obs": None}})
    monkeypatch.setattr(AC, "buffer_obs", lambda st, n: None)
    monkeypatch.setattr(AC, "probe_members", lambda *args: None)
    monkeypatch.setattr(AC, "critic_row", lambda name, c, pr, ref: {"candidate": name,
                                                                    "lqr_slope": -0.03,
                                                                    "true_mean": 0.1,
                                                                    "q_range": 1.9})
    monkeypatch.setattr(AC, "critic_tables", lambda rows: "CRITICS TABLE")
    monkeypatch.setattr(AC, "plot", lambda tc, rows, path: open(path, "wb").close())

    def interrupted(*args):
        raise KeyboardInterrupt
    monkeypatch.setattr(AC, "policy_credit", interrupted)
    out = str(tmp_path)
    assert AC.main(["--critics", "baseline", "--policy-credit", "baseline",
                    "--out-dir", out]) == 130
    md = open(os.path.join(out, "action_credit.md")).read()
    assert "CRITICS TABLE" in md and "+0.0085" in md
    assert "stopped (SIGINT) before this section finished" in md
    import json
    doc = json.load(open(os.path.join(out, "action_credit.json")))
    assert doc["section_3_stopped"] is True and doc["policy_credit"]["rows"] == []
    assert doc["critics"][0]["candidate"] == "baseline"
