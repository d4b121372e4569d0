"""experiments/residual_headroom.py: its hand-made gain-change residual on the paper's LQR
is the LQR with the other gain, and its --quick mode writes its results."""

import dataclasses
import json
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "experiments"))

import common as C  # noqa: E402
import residual_headroom as RH  # noqa: E402


def test_gain_change_residual_equals_the_lqr_with_that_gain():
    """Unclipped (a large action bound), tau_LQR(K_paper) + the exact residual of dK tracks
    as the LQR with K_paper + dK does; the observation-only residual (velocity error from
    the position-error history) comes close."""
    env = dataclasses.replace(C.train_config("hybrid_lmc", ("velocity",), C.size(True)).env,
                              action_scale=100.0)
    k_g = np.asarray([[-200.0, -315.0, -80.0, -40.0]], np.float32)
    dk = k_g - np.asarray(env.lqr_gains, np.float32)
    lqr = C.evaluate_grid(env, None, np.zeros((1,)), [1.0], ("velocity",), cases=("case1",),
                          trials=2, gains=k_g, lqr_only=True)
    got = {}
    for source in ("exact", "obs"):
        pol = RH.gain_change_policy(env.lqr_gains, env.action_scale, env.control_dt, source)
        got[source] = C.evaluate_grid(env, None, dk, [1.0], ("velocity",), cases=("case1",),
                                      trials=2, policy=pol)
    base = C.evaluate_grid(env, None, np.zeros((1,)), [1.0], ("velocity",),
                           cases=("case1",), trials=2, lqr_only=True)
    np.testing.assert_allclose(got["exact"].rmse, lqr.rmse, rtol=2e-3, atol=1e-5)
    np.testing.assert_allclose(got["obs"].rmse[..., 0], lqr.rmse[..., 0], rtol=0.15)
    assert not np.allclose(lqr.rmse[..., 0], base.rmse[..., 0], rtol=0.05)  # K_g differs


def test_quick_writes_results_with_the_paper_gain_first(tmp_path):
    # one trial a cell (quick: 2): nothing asserted here depends on the trials
    assert RH.main(["--quick", "--trials", "1", "--out-dir", str(tmp_path)]) == 0
    doc = json.load(open(tmp_path / "residual_headroom.json"))
    assert doc["sweep"]["gain"][0] == [-100.0, -315.0, -40.0, -40.0]
    assert len({tuple(g) for g in doc["sweep"]["gain"]}) == len(doc["sweep"]["gain"])
    assert set(doc["cells"]) == {"lqr", "lowest position (exact)", "highest return (exact)",
                                 "lowest position (obs)", "highest return (obs)"}
    low = doc["picked"]["lowest position"]
    i = doc["sweep"]["gain"].index(low)
    ok = [p for p, lasted in zip(doc["sweep"]["position"], doc["sweep"]["lasted"],
                                 strict=True) if lasted > 0.999]
    assert doc["sweep"]["position"][i] == min(ok)
    md = open(tmp_path / "residual_headroom.md").read()
    assert "| [-100, -315, -40, -40] (paper) |" in md and "## Discussion" in md
    assert "nothing trained" in md and "env steps per run" not in md  # it trains nothing
    assert os.path.getsize(tmp_path / "residual_headroom.png") > 0
