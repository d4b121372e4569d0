"""experiments/learning_dynamics.py: its per-evaluation series and first-hit steps from a
training log, the committed Table II Hybrid LMC log analysed end to end, and bad logs
refused in one line."""

import json
import os
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "experiments"))

import learning_dynamics as LD  # noqa: E402

from hybrid_lmc_jax.training.trainer import TrainConfig  # noqa: E402

LOGS = os.path.join(ROOT, "experiments", "results", "wip_plant", "gpu_h100_full", "logs", "training")


def _rec(steps, rmse, fell=0.0, var_pi=0.6, entropy=0.0, alpha=0.5):
    return {"env_steps": steps, "eval_rmse_position": rmse, "eval_rmse_velocity": 2 * rmse,
            "eval_fell": fell, "var_pi": var_pi, "entropy": entropy, "alpha": alpha,
            "eval_return": 100.0, "wall_s": steps / 10}


def test_series_ratios_shares_and_first_hits():
    cfg = TrainConfig(method="hybrid_lmc", sigma_h2=0.4)
    recs = {"a": [_rec(10, 0.2), _rec(20, 0.05, fell=0.2), _rec(30, 0.05, entropy=-0.95)],
            "b": [_rec(10, 0.1), _rec(20, 0.09), _rec(30, 0.2, entropy=-1.05),
                  _rec(40, 0.01)]}  # b's last has no partner in a: left out
    lqr = {"a": {"position": 0.1, "velocity": 0.2}, "b": {"position": 0.1, "velocity": 0.4}}
    s = LD.series(cfg, recs, lqr)
    assert s["env_steps"] == [10.0, 20.0, 30.0]
    np.testing.assert_allclose(s["ratio"], [[2.0, 0.5, 0.5], [1.0, 0.9, 2.0]])
    np.testing.assert_allclose(s["velocity_ratio"], [[2.0, 0.5, 0.5], [0.5, 0.45, 1.0]])
    np.testing.assert_allclose(s["ensemble_share"], 0.4 / (0.4 + 0.6))  # eq. (3)'s weight
    # a's 0.5 x at 20 fell, so its first hit is at 30; b never reaches 0.6 x
    assert LD.first_steps(s, 0.6) == [30.0, None]
    assert LD.first_steps(s, 1.0) == [30.0, 10.0]
    assert LD.entropy_settled(s, -1.0) == 30.0
    sm = LD.summary(cfg, s)
    np.testing.assert_allclose(sm["best_ratio"], [0.5, 0.9])  # a's best without a fall
    assert sm["best_ratio_steps"] == [30.0, 20.0]
    s["fell"][0] = 1.0  # every evaluation of a fell: no best, no first hit
    sm = LD.summary(cfg, s)
    assert sm["best_ratio"][0] is None and sm["first_steps"]["1"][0] is None
    assert "every evaluation fell" in LD.run_lines(s, sm)
    sac = LD.series(TrainConfig(method="sac"), recs, lqr)
    assert np.all(np.isnan(sac["ensemble_share"]))  # no LQR prior without fusion


@pytest.mark.slow
def test_the_committed_hybrid_lmc_log_end_to_end(tmp_path):
    assert LD.main(["--out-dir", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "learning_dynamics.json").read_text())
    lqr = doc["lqr_rmse"]
    # the log is of the wip plant, where the LQR tracks Task 2's references (refitted on
    # the satyrr plant's LQR column) to a few cm
    assert len(lqr) == 5 and all(0.01 < v["position"] < 0.5 for v in lqr.values())
    assert len(set(round(v["position"], 6) for v in lqr.values())) == 5  # each seed's trials
    s = doc["series"]
    assert len(s["env_steps"]) == 20 and np.array(s["ratio"]).shape == (5, 20)
    assert doc["summary"]["target_entropy"] == -1.0
    md = (tmp_path / "learning_dynamics.md").read_text()
    assert md.count("\n| 1,024,000 |") == 1 and "## Per run" in md
    assert (tmp_path / "learning_dynamics.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_runs_prefix_selects_a_method_of_a_group_log():
    cfg, runs, recs = LD.load(os.path.join(LOGS, "table2_sac"), "sac_lqr_velocity_")
    assert [r.name for r in runs] == [f"sac_lqr_velocity_seed{i}" for i in range(5)]
    assert set(recs) == {r.name for r in runs} and all(len(v) == 20 for v in recs.values())
    assert {r.method for r in runs} == {"sac_lqr"} and cfg.method == "sac"
    with pytest.raises(LD.LogError, match="no run of"):
        LD.load(os.path.join(LOGS, "table2_sac"), "hybrid_lmc")


@pytest.mark.parametrize("log,message", [
    ("nothere", "no such directory"),
    (os.path.join(LOGS, "table2_ddpg"), "has no SAC temperature"),
    (os.path.join(ROOT, "experiments"), "no config.json there"),
])
def test_a_log_it_cannot_read_is_one_line_and_exit_2(log, message, capsys, tmp_path):
    assert LD.main(["--log", log, "--out-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err
    assert not os.listdir(tmp_path)
