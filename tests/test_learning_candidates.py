"""experiments/learning_candidates.py without training: each candidate changes what it
says and nothing else, and the results accumulate over invocations."""

import dataclasses
import json
import os
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "experiments"))

import common as C  # noqa: E402
import learning_candidates as LC  # noqa: E402

SZ = C.size(True)


def _diff(a, b, prefix=""):
    out = set()
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if dataclasses.is_dataclass(x) and f.name in ("sac", "ddpg", "env"):
            out |= _diff(x, y, f"{f.name}.")
        elif x != y:
            out.add(prefix + f.name)
    return out


@pytest.mark.parametrize("name,changed", [
    ("baseline", set()),
    ("longer", {"total_steps"}),
    ("fused_loss", {"actor_loss_at"}),
    ("target_entropy_-3", {"sac.target_entropy"}),
    ("alpha_max_0.2", {"sac.alpha_max"}),
    ("reward_scale_10", {"sac.reward_scale"}),
    ("obs_norm", {"normalize_obs"}),
    ("reward_k_1", {"env.reward_k"}),
    ("replay_ratio_64", {"grad_steps"}),
    ("prior_torque_units", {"prior_units"}),
    ("prior_torque_units+fused_loss", {"prior_units", "actor_loss_at"}),
    ("prior_torque_units+lean_physics", {"prior_units", "env.sim"}),
    ("paper_schedule", {"num_envs", "collect_steps", "grad_steps", "batch_size",
                        "iters_per_chunk"}),
])
def test_each_candidate_changes_only_its_own_fields(name, changed):
    base, cfg = LC.config_of("baseline", SZ), LC.config_of(name, SZ)
    assert _diff(base, cfg) == changed
    assert cfg.method == "hybrid_lmc" and cfg.env.task == "velocity"


def test_paper_schedule_keeps_the_env_steps_between_evaluations():
    big = SZ._replace(overrides={**SZ.overrides, "num_envs": 512, "collect_steps": 1,
                                 "iters_per_chunk": 100})
    base, cfg = LC.config_of("baseline", big), LC.config_of("paper_schedule", big)
    assert cfg.num_envs * cfg.collect_steps * cfg.iters_per_chunk == 51_000
    assert base.num_envs * base.collect_steps * base.iters_per_chunk == 51_200
    assert (cfg.grad_steps, cfg.batch_size) == (1000, 64)


def test_replay_ratio_64_draws_each_transition_64_times_a_member():
    assert LC.PAPER_REPLAY_RATIO == 64  # the paper's 1,000 steps of batch 64 per 1,000
    for shape in ({}, {"num_envs": 512, "collect_steps": 1, "batch_size": 256}):
        sz = SZ._replace(overrides={**SZ.overrides, **shape})
        base, cfg = LC.config_of("baseline", sz), LC.config_of("replay_ratio_64", sz)
        per_iter = cfg.num_envs * cfg.collect_steps
        assert cfg.grad_steps * cfg.batch_size == LC.PAPER_REPLAY_RATIO * per_iter
        assert cfg.grad_steps > base.grad_steps


def test_a_candidate_on_other_physics_is_scored_on_the_scripts(monkeypatch):
    cfg = LC.config_of("prior_torque_units+lean_physics", SZ)
    base = LC.config_of("baseline", SZ).env.sim
    assert cfg.env.sim.iterations == 2 and base.iterations == 4
    assert dataclasses.replace(cfg.env.sim, iterations=4) == base  # nothing else moved
    seen = []

    def grid(env, spec, params, lqr_on, tasks, cases, trials, lqr_only=False):
        seen.append((env.sim, env.reward_k, lqr_only))
        n = 1 if lqr_only else 2
        return C.Cells(np.full((n, 1, 1, trials, 4), 0.1), np.zeros((n, 1, 1, trials)),
                       np.ones((n, 1, 1, trials)), np.ones((n, 1, 1, trials)), {}, 0.01)

    monkeypatch.setattr(C, "evaluate_grid", grid)
    tr = C.Trained([], None, [], None, cfg.env, 0.0, None, 1.0)
    out = LC.evaluate(cfg, tr, 3, base)
    assert [s for s, _, _ in seen] == [base, base]  # the policy and the LQR alike
    assert all(k == LC.REWARD_K for _, k, _ in seen)
    assert out["config"]["solver_iterations"] == 2 and out["position_ratio"] == [1.0, 1.0]


def _fake(monkeypatch, calls):
    def train_group(cfg, runs, work_dir, log=print):
        calls.append(os.path.basename(work_dir))
        return C.Trained(runs, None, [{"run": r.name, "eval_w": 0.4} for r in runs], None,
                         cfg.env, 0.0, None, 12.0)

    def evaluate(cfg, tr, trials, sim):
        k = len(calls)
        return {"position_ratio": [0.5 * k, 0.5 * k], "pitch_ratio": [0.9, 0.9],
                "position": [0.1, 0.1], "pitch": [0.02, 0.02], "lqr_position": 0.2,
                "lqr_pitch": 0.02, "fell": 0.0, "lqr_fell": 0.0, "return": [900.0, 910.0],
                "lqr_return": 880.0, "eval_w_last": [0.4, 0.4], "train_s": 12.0,
                "config": {"total_steps": cfg.total_steps},
                **({"measured": {"card": "H100", "commit": "abc1234",
                                 "date": "2026-12-17 21:00 UTC"}} if k == 1 else {})}

    monkeypatch.setattr(C, "train_group", train_group)
    monkeypatch.setattr(LC, "evaluate", evaluate)


def test_results_accumulate_and_a_finished_candidate_is_not_retrained(monkeypatch, tmp_path):
    calls = []
    _fake(monkeypatch, calls)
    out = str(tmp_path)
    assert LC.main(["--quick", "--candidates", "baseline", "--out-dir", out]) == 0
    assert LC.main(["--quick", "--candidates", "baseline,fused_loss", "--out-dir", out]) == 0
    assert calls == ["baseline", "fused_loss"]  # baseline was kept, not retrained
    doc = json.load(open(os.path.join(out, "learning_candidates.json")))["results"]
    assert set(doc) == {"baseline", "fused_loss"}
    md = open(os.path.join(out, "learning_candidates.md")).read()
    steps = f"{LC.config_of('baseline', SZ).total_steps:,}"  # each row says its own size
    assert f"| baseline | {steps} | 0.500 ± 0.000 |" in md
    assert f"| fused_loss | {steps} | 1.000 ± 0.000 |" in md
    # each candidate says where and when it was measured (the file accumulates)
    assert "| 12 | H100, abc1234, 2026-12-17 21:00 UTC |" in md and "| 12 | not recorded |" in md
    rec = C.provenance()
    assert set(rec) == {"card", "platform", "commit", "date"} and rec["platform"] == "cpu"
    assert "at the goal (position <= 0.6 x the LQR, pitch <= the LQR's, no fall): baseline." in md
    assert os.path.isfile(os.path.join(out, "learning_candidates.png"))
    assert LC.main(["--quick", "--candidates", "baseline", "--rerun", "--out-dir", out]) == 0
    assert calls[-1] == "baseline"
    assert np.isclose(json.load(open(os.path.join(out, "learning_candidates.json")))
                      ["results"]["baseline"]["position_ratio"][0], 1.5)


def test_a_change_of_eq6_is_marked_outside_the_paper(monkeypatch, tmp_path):
    calls = []
    _fake(monkeypatch, calls)
    assert LC.config_of("reward_k_1", SZ).env.reward_k == (1.0, 1.0)
    assert LC.main(["--quick", "--candidates", "reward_k_1", "--out-dir", str(tmp_path)]) == 0
    md = open(os.path.join(tmp_path, "learning_candidates.md")).read()
    assert "- **reward_k_1**: " in md and "OUTSIDE the paper (measured, never a default)" in md
    assert "no fall): reward_k_1 (outside the paper)." in md
    assert md.count("Within the paper: ") == sum(c.inside for c in LC.CANDIDATES.values())


def test_an_unknown_candidate_exits_2_in_one_line(capsys, tmp_path):
    with pytest.raises(SystemExit) as e:
        LC.main(["--candidates", "baseline,bigger_net", "--out-dir", str(tmp_path)])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "bigger_net unknown" in err
    assert not os.listdir(tmp_path)


def test_the_header_names_a_size_above_full_as_larger_not_reduced():
    full = C.size(False)
    assert C.size_mode(full, False) == "full size"
    assert C.size_mode(C.size(False, 2, 64_000), False).startswith("REDUCED size (2 seeds")
    assert C.size_mode(C.size(False, full.seeds, 2 * full.steps), False).startswith(
        "LARGER than full size (5 seeds x 2,000,000")
    assert C.size_mode(C.size(False, 2, 2 * full.steps), False).startswith("OTHER size")
