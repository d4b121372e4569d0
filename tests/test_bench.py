"""hlmc bench (issue: performance): ``--quick`` runs in the suite on CPU and writes
well-formed JSON and markdown; a rerun keeps the ``## Changes`` section verbatim and
carries over the sections it did not run. No timing is asserted anywhere here."""

import dataclasses
import datetime
import json
import math
import os
import subprocess
import sys

import pytest

from hybrid_lmc_jax import bench
from hybrid_lmc_jax.cli import main
from hybrid_lmc_jax.fileio import clean_json
from hybrid_lmc_jax.provenance import VERSION_PACKAGES, git_state

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# Faster XLA CPU compilation for the bench subprocesses (compilation is most of a --quick
# run on 2 cores); results agree to rounding, and nothing here measures speed.
FAST_COMPILE = " --xla_cpu_use_fusion_emitters=false --xla_llvm_disable_expensive_passes=true"


def _run(cmd, timeout=900):
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONUNBUFFERED="1")
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + FAST_COMPILE).strip()
    return subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=timeout)


def _pos(x):
    return isinstance(x, float) and math.isfinite(x) and x > 0


def _check_environment(env):
    assert isinstance(env["card"], str) and env["card"]
    assert isinstance(env["device_count"], int) and env["device_count"] >= 1
    assert env["devices_used"] == 1
    assert set(env["versions"]) == set(VERSION_PACKAGES)
    assert all(isinstance(v, str) and v for v in env["versions"].values())
    assert isinstance(env["git_commit"], str) and env["git_commit"]
    assert env["git_dirty"] in (True, False, None)
    datetime.datetime.fromisoformat(env["date"])


def _check_physics(s):
    rows = s["rows"]
    assert {(r["model"], r["envs"]) for r in rows} == {
        (m, n) for m in ("env", "reference") for n in (16, 64)}
    for r in rows:
        assert r["status"] == "ok", r
        assert _pos(r["physics_steps_per_s"]) and _pos(r["env_steps_per_s"])
        assert _pos(r["median_s"]) and _pos(r["compile_s"])
        assert len(r["times_s"]) == 3 and all(_pos(t) for t in r["times_s"])
        assert r["finite"] is True
        # physics steps/s = envs * physics steps per call / median time
        assert math.isclose(r["physics_steps_per_s"],
                            r["envs"] * r["physics_steps_per_call"] / r["median_s"])
        assert math.isclose(r["physics_steps_per_s"], 5 * r["env_steps_per_s"])
    env_rows = [r for r in rows if r["model"] == "env"]
    assert all(r["fell_fraction"] == 0.0 for r in env_rows)  # the LQR holds every robot
    assert all(r["upright_fraction"] == 1.0 for r in rows if r["model"] == "reference")
    ratio = s["summary"]["env_over_reference"]
    assert set(ratio) == {"16", "64"} and all(_pos(v) for v in ratio.values())
    assert abs(s["params"]["reference_total_mass_kg"] - 7.23) < 0.01


def _check_updates(s):
    rows = s["rows"]
    assert {(r["members"], r["batch"]) for r in rows} == {(1, 32), (2, 32)}
    for r in rows:
        assert r["status"] == "ok" and r["finite"] is True
        for k in ("updates_per_s", "member_updates_per_s", "samples_per_s", "s_per_update"):
            assert _pos(r[k]), (k, r)
        assert math.isclose(r["member_updates_per_s"], r["members"] * r["updates_per_s"])
    ratio = s["summary"]["cost_ratio_max_over_min_members"]["32"]
    assert ratio["members"] == [1, 2] and _pos(ratio["cost_ratio"])


def _check_time_to_target(s):
    su = s["summary"]
    assert _pos(su["lqr_rmse_position"])
    assert math.isclose(su["target_rmse_position"], 0.6 * su["lqr_rmse_position"])
    assert _pos(su["best_rmse_position"]) and _pos(su["compile_s"])
    assert isinstance(su["reached"], bool)
    if not su["reached"]:  # a tiny budget: "not reached" is reported as such
        assert su["seconds_to_target"] is None and su["env_steps_to_target"] is None
    steps = [p["env_steps"] for p in s["rows"]]
    assert steps[0] == 0 and steps == sorted(steps) and all(isinstance(x, int) for x in steps)
    assert all(isinstance(p["wall_s"], float) for p in s["rows"])
    assert su["stopped"] in ("target", "steps budget", "time budget", "section budget")


def _check_peer(s):
    su, rows = s["summary"], s["rows"]
    assert {r["who"] for r in rows} == {"ours", "brax"}
    for k in ("ours_max_return", "brax_max_return", "target_return"):
        assert isinstance(su[k], float) and math.isfinite(su[k])
    assert su["target_return"] == min(su["ours_max_return"], su["brax_max_return"])
    assert su["ratio_brax_over_ours"] is None or _pos(su["ratio_brax_over_ours"])
    assert su["brax_policy_conversion_error"] < 1e-4  # the same evaluation for both
    assert s["params"]["unmatched"] and all(isinstance(u, str) for u in s["params"]["unmatched"])
    kw = s["params"]["brax_kwargs"]
    assert kw["learning_rate"] == 1e-3 and kw["discounting"] == 0.99
    assert math.isclose(kw["tau"], 0.005) and kw["reward_scaling"] == 1.0
    assert kw["num_envs"] == s["params"]["config"]["num_envs"]


def _check_memory(s):
    assert s["params"]["kind"] == "planned, not measured"
    rows = {(r["envs"], r["buffer"]): r for r in s["rows"]}
    assert set(rows) == {(8, 1000), (16, 1000), (8, 4000)}
    for r in rows.values():
        assert r["status"] == "ok" and r["peak_bytes"] is None
        assert isinstance(r["planned_bytes"], int) and r["planned_bytes"] > 0
        assert r["planned_bytes"] == sum(r["planned"].values())
    assert rows[(16, 1000)]["planned_bytes"] > rows[(8, 1000)]["planned_bytes"]
    assert rows[(8, 4000)]["planned_bytes"] > rows[(8, 1000)]["planned_bytes"]


@pytest.mark.slow
def test_quick_bench_writes_json_and_md_and_keeps_changes(tmp_path):
    out = tmp_path / "bench"
    r = _run([sys.executable, "-m", "hybrid_lmc_jax.cli", "bench", "--quick",
              "--out-dir", str(out)])
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "hlmc bench summary" in r.stdout
    assert sorted(os.listdir(out)) == ["bench.json", "bench.md", "bench.png"]  # no temps
    doc = json.loads((out / "bench.json").read_text())
    assert doc["schema"] == bench.SCHEMA and doc["quick"] is True
    _check_environment(doc["environment"])
    names = [bench.SECTIONS[n][0] for n in (1, 2, 3, 4, 5)]  # the default sections
    assert sorted(doc["sections"]) == sorted(names)  # 6 (scaling) runs on request only
    for name in names:
        s = doc["sections"][name]
        assert s["status"] == "ok", (name, s.get("error"), s.get("traceback"))
        assert s["carried_over"] is False and s["quick"] is True
        assert isinstance(s["seconds"], float) and s["seconds"] >= 0
    _check_physics(doc["sections"]["physics"])
    _check_updates(doc["sections"]["updates"])
    _check_time_to_target(doc["sections"]["time_to_target"])
    _check_peer(doc["sections"]["peer"])
    _check_memory(doc["sections"]["memory"])
    assert [t["id"] for t in doc["targets"]] == [
        "28.1", "28.2", "28.3", "28.4", "28.5a", "28.5b", "28.5c", "25.5", "perf"]
    assert all(t["pass"] in (True, False, None) and t["note"] for t in doc["targets"])

    md = (out / "bench.md").read_text()
    assert md.startswith("# hlmc bench\n") and "## Targets" in md
    for n, (_, title) in bench.SECTIONS.items():
        assert f"## {n}. {title}" in md
    for header in ("| envs | env physics steps/s |", "| batch | M | updates/s |",
                   "| target |", "|  | ours (sac, M=1) | brax sac |", "| envs | buffer |"):
        assert header in md, header
    assert md.rstrip().endswith(bench.CHANGES_DEFAULT.rstrip())

    # the lead engineer's notes, then a second run of one section (through the script)
    changes = ("## Changes\n\n- 2026-12-12, H100: fused the substep scan | env 0.61 -> 0.72"
               "\n  (second line, kept as written)\n\n### sub-heading kept too\n")
    (out / "bench.md").write_text(md[:md.index("## Changes")] + changes)
    r = _run([sys.executable, os.path.join("experiments", "bench.py"), "--quick",
              "--sections", "5", "--out-dir", str(out)])  # the quickest section
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    md2 = (out / "bench.md").read_text()
    assert md2.endswith(changes) and md2.count("## Changes") == 1
    doc2 = json.loads((out / "bench.json").read_text())
    assert doc2["sections"]["memory"]["carried_over"] is False
    for name in ("physics", "updates", "time_to_target", "peer"):
        s2 = doc2["sections"][name]
        assert s2["carried_over"] is True
        assert s2["rows"] == doc["sections"][name]["rows"]
    assert "carried over from an earlier run" in md2
    assert "| envs | env physics steps/s |" in md2  # carried sections are still rendered


# ----------------------------------------------------------------------------- fast tests
def test_parse_sections_and_overrides():
    assert bench.parse_sections("3,1,3") == (1, 3)
    assert bench.parse_sections("physics, 5") == (1, 5)
    assert bench.parse_sections("newcomer") == (7,)
    for bad in ("9", "", "1,x"):
        with pytest.raises(bench.BenchError):
            bench.parse_sections(bad)
    ov = dict(bench.parse_train_overrides("num_envs=32,hidden=64x64,episode_time=2,"
                                          "agent_selection=random_one,batch_size=1e3"))
    assert ov == {"num_envs": 32, "hidden": (64, 64), "episode_time": 2.0,
                  "agent_selection": "random_one", "batch_size": 1000}
    for bad in ("nope=1", "num_envs=abc", "hidden=0x3", "num_envs", "critic_dtype=fp8"):
        with pytest.raises(bench.BenchError):
            bench.parse_train_overrides(bad)


def test_train_override_critic_dtype_reaches_the_sac_config():
    ov = bench.parse_train_overrides("critic_dtype=bfloat16,hidden=64x64,flat_updates=true")
    plan = bench.make_plan(bench.options(quick=True))
    cfg = bench.train_config(dataclasses.replace(plan, train_overrides=ov), "sac")
    assert cfg.sac.critic_dtype == "bfloat16" and cfg.sac.hidden == (64, 64)
    assert cfg.sac.flat_updates
    default = bench.train_config(plan, "sac").sac
    assert default.critic_dtype == "float32" and not default.flat_updates
    with pytest.raises(bench.BenchError, match="flat_updates must be bool"):
        bench.parse_train_overrides("flat_updates=yes")


def test_train_override_eval_in_chunk_reaches_the_train_config_and_its_record():
    """``--train eval_in_chunk=true``: sections 3 and 4 train with the evaluation lanes
    (their chunks' time includes them), so a GPU run can measure them."""
    ov = bench.parse_train_overrides("eval_in_chunk=true")
    assert dict(ov) == {"eval_in_chunk": True}
    plan = bench.make_plan(bench.options(quick=True))
    cfg = bench.train_config(dataclasses.replace(plan, train_overrides=ov), "hybrid_lmc")
    assert cfg.eval_in_chunk and bench.config_record(cfg)["eval_in_chunk"] is True
    assert not bench.train_config(plan, "hybrid_lmc").eval_in_chunk
    with pytest.raises(bench.BenchError, match="eval_in_chunk must be bool"):
        bench.parse_train_overrides("eval_in_chunk=maybe")


def test_train_override_sac_hyperparameters_reach_the_sac_config():
    ov = bench.parse_train_overrides("lr=3e-4,init_alpha=0.1,gamma=0.98,num_envs=8")
    assert dict(ov) == {"lr": 3e-4, "init_alpha": 0.1, "gamma": 0.98, "num_envs": 8}
    plan = dataclasses.replace(bench.make_plan(bench.options(quick=True)), train_overrides=ov)
    cfg = bench.train_config(plan, "hybrid_lmc")
    assert (cfg.sac.lr, cfg.sac.init_alpha, cfg.sac.gamma) == (3e-4, 0.1, 0.98)
    assert cfg.num_envs == 8 and cfg.sac.polyak == 0.995  # the others keep the preset's
    cfg = bench.train_config(dataclasses.replace(
        plan, train_overrides=bench.parse_train_overrides("reward_k=5x2.5")), "hybrid_lmc")
    assert cfg.env.reward_k == (5.0, 2.5) and cfg.env.task == "velocity"
    assert bench.train_config(plan, "hybrid_lmc").env.reward_k == (0.1, 0.1)  # the paper's
    for bad in ("gamma=1.5", "lr=0", "init_alpha=-1", "lr=abc", "polyak=1", "reward_k=5",
                "reward_k=1x-1", "reward_k=ax1"):
        with pytest.raises(bench.BenchError, match=bad.split("=")[0]):
            bench.parse_train_overrides(bad)


def test_train_override_solver_iterations_reaches_the_env():
    ov = bench.parse_train_overrides("solver_iterations=1")
    plan = bench.make_plan(bench.options(quick=True))
    one = dataclasses.replace(plan, train_overrides=ov)
    assert bench.train_config(one, "sac").env.sim.iterations == 1
    assert bench.sim_options(one).iterations == 1
    assert bench.train_config(plan, "sac").env.sim.iterations == 4
    for bad in ("solver_iterations=0", "solver_iterations=two"):
        with pytest.raises(bench.BenchError, match="solver_iterations must be"):
            bench.parse_train_overrides(bad)
    ls = dataclasses.replace(plan, train_overrides=bench.parse_train_overrides(
        "ls_iterations=5,solver_iterations=3"))  # 5: not the default (2)
    assert (bench.sim_options(ls).ls_iterations, bench.sim_options(ls).iterations) == (5, 3)
    assert bench.train_config(ls, "sac").env.sim.ls_iterations == 5


def test_quick_and_full_write_to_different_folders():
    assert bench.options(quick=True).out != bench.options().out
    assert bench.options(quick=True).out == bench.DEFAULT_OUT_QUICK
    assert bench.options(out_dir="x", quick=True).out == "x"


@pytest.mark.parametrize("args, words", [
    (["--sections", "9"], "unknown section"),
    (["--devices", "99", "--sections", "2"], "only 1 device"),
    (["--reps", "0"], "--reps"),
    (["--train", "bogus=1"], "unknown key"),
])
def test_bad_options_are_one_line_errors(tmp_path, capsys, args, words):
    rc = main(["bench", "--quick", "--out-dir", str(tmp_path / "o"), *args])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and words in err, err
    assert not (tmp_path / "o" / "bench.json").exists()


def test_changes_section_is_read_verbatim(tmp_path):
    md = tmp_path / "bench.md"
    assert bench.read_changes(str(md)).startswith("## Changes\n")
    md.write_text("# old\n\n## 1. x\n\n| a |\n\n## Changes\n\nkeep  me\n| x |\n")
    assert bench.read_changes(str(md)) == "## Changes\n\nkeep  me\n| x |\n"
    md.write_text("# no changes here\n")
    assert bench.read_changes(str(md)).startswith("## Changes\n")


def _synthetic(ratio16k=0.7, m10=1.6, ttt=45.0, peer=2.5):
    return {
        "physics": {"summary": {"env_over_reference": {"16384": ratio16k}}},
        "updates": {"rows": [{"members": 1, "batch": 256, "s_per_update": 1.0, "status": "ok"},
                             {"members": 10, "batch": 256, "s_per_update": m10,
                              "status": "ok"}]},
        "time_to_target": {"summary": {"seconds_to_target": ttt, "stopped": "target"}},
        "peer": {"summary": {"ratio_brax_over_ours": peer}},
    }


def _by_id(targets):
    return {t["id"]: t for t in targets}


def test_targets_pass_miss_and_not_measured():
    ids = ("perf", "28.1", "25.5", "28.4")  # the section rows _synthetic fills
    t = _by_id(bench.evaluate_targets(_synthetic()))
    assert [t[i]["pass"] for i in ids] == [True, False, True, True]
    assert "+8%" in t["perf"]["note"]  # 0.7 / 0.65 - 1
    t = _by_id(bench.evaluate_targets(_synthetic(ratio16k=0.6, m10=1.2, ttt=75.0,
                                                 peer=1.5)))
    assert [t[i]["pass"] for i in ids] == [False, True, False, False]
    assert "over by 15.0 s" in t["25.5"]["note"]
    none = bench.evaluate_targets({})
    assert all(x["pass"] is None for x in none) and len(none) == 9
    missed = _by_id(bench.evaluate_targets({"time_to_target": {"summary": {
        "seconds_to_target": None, "stopped": "steps budget", "env_steps_run": 160,
        "best_rmse_position": 0.2, "target_rmse_position": 0.1}}}))
    assert missed["25.5"]["pass"] is False and "not reached" in missed["25.5"]["note"]


def test_markdown_renders_errors_and_non_finite_numbers():
    doc = {"schema": bench.SCHEMA, "quick": False,
           "environment": {"card": "H100", "platform": "gpu", "device_count": 1,
                           "devices_used": 1, "versions": {"jax": "0.10"},
                           "git_commit": "abc", "git_dirty": False, "date": "2026-01-01"},
           "sections": {"physics": {"status": "error", "error": "XlaRuntimeError: OOM",
                                    "rows": [], "summary": {}},
                        "updates": {"status": "partial", "params": {"members": [1, 10]},
                                    "rows": [{"members": 1, "batch": 256, "status": "ok",
                                              "updates_per_s": float("nan"),
                                              "s_per_update": 1e-3},
                                             {"members": 10, "batch": 256,
                                              "status": "skipped", "error": "budget"}]}}}
    doc["targets"] = bench.evaluate_targets(doc["sections"])
    clean = clean_json(doc)
    json.dumps(clean, allow_nan=False)
    assert clean["sections"]["updates"]["rows"][0]["updates_per_s"] is None
    md = bench.render_md(clean, "## Changes\n\nx\n")
    assert "XlaRuntimeError: OOM" in md and "skipped: budget" in md
    assert "## 3. Time to target" in md and "Not run yet." in md
    assert md.endswith("## Changes\n\nx\n")
    assert "compilation cache" not in md
    clean["environment"]["compilation_cache"] = "/tmp/jax_cache"
    assert "- persistent compilation cache: `/tmp/jax_cache`" in bench.render_md(clean, "")
    assert "sections by card" not in md  # no section names a card: nothing to tell apart
    clean["sections"]["physics"]["card"] = "H100"
    clean["sections"]["updates"]["card"] = "H200"
    assert ("- sections by card (each section's ratios are within one card): 1 on H100; "
            "2 on H200") in bench.render_md(clean, "")


def test_two_wheel_reference_model():
    import mujoco

    from hybrid_lmc_jax.robot import SimOptions

    ref = bench.TwoWheelReference()
    m = ref.mj_model
    assert abs(ref.total_mass - 7.2297) < 1e-3
    assert m.npair == 2 and m.nu == 2 and m.nq == 9
    o = SimOptions()
    assert m.opt.timestep == o.timestep and m.opt.iterations == o.iterations
    assert m.opt.ls_iterations == o.ls_iterations
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert all(m.geom_contype == 0) and all(m.geom_conaffinity == 0)  # pairs only
    wheels = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"wheel_{s}")
              for s in ("left", "right")]
    assert all(m.geom_size[g, 0] == 0.06 for g in wheels)
    assert abs(m.body_pos[m.geom_bodyid[wheels[0]], 1] -
               m.body_pos[m.geom_bodyid[wheels[1]], 1] - 0.22) < 1e-9


def test_brax_run_stops_at_a_spent_section_budget_and_keeps_its_curve(monkeypatch):
    """brax's train is replaced by a fake that reports 4 evaluations: a spent budget stops it
    after the first, and the curve so far comes back, marked."""
    import brax.training.agents.sac.train as brax_train

    calls = []

    def fake_train(environment, progress_fn, num_timesteps, **kw):
        for i in range(4):
            calls.append(i)
            progress_fn(i * num_timesteps // 3, {"eval/episode_reward": float(i)})

    monkeypatch.setattr(brax_train, "train", fake_train)
    cfg = bench.train_config(bench.make_plan(bench.options(quick=True)), "sac")
    spent, ample = bench.Budget(0.0), bench.Budget(1e6)
    out = bench.run_brax_sac(cfg, 300, 4, None, None, budget=spent)
    assert calls == [0] and out["stopped_by"] == "section budget"
    assert [p["eval_return"] for p in out["curve"]] == [0.0]
    calls.clear()
    out = bench.run_brax_sac(cfg, 300, 4, None, None, budget=ample)
    assert calls == [0, 1, 2, 3] and out["stopped_by"] is None and len(out["curve"]) == 4


def test_hlmc_commit_overrides_git(monkeypatch):
    monkeypatch.setenv("HLMC_COMMIT", "0123abc")
    assert git_state() == ("0123abc", False)
    monkeypatch.delenv("HLMC_COMMIT")
    assert git_state()[0] != "0123abc"  # git's own answer again


def test_peer_ratio_needs_a_trained_evaluation_on_both_sides():
    # the H100 run at c660be3: brax was stopped at its first (untrained) evaluation,
    # whose return 76.9 ours had passed at its first trained one; that is no time to target
    ours = [{"env_steps": 0, "eval_return": 34.5, "wall_s": 5.4},
            {"env_steps": 51_200, "eval_return": 90.0, "wall_s": 27.9},
            {"env_steps": 102_400, "eval_return": 1600.0, "wall_s": 29.0}]
    brax = [{"env_steps": 0, "eval_return": 76.9, "wall_s": 7.3}]
    assert bench.common_return(ours, brax) == (None, 1600.0, None)
    assert "brax has no evaluation after training" in bench.no_ratio_reason(ours, brax, None)
    brax.append({"env_steps": 51_200, "eval_return": 120.0, "wall_s": 60.0})
    target, o_max, b_max = bench.common_return(ours, brax)
    assert (target, o_max, b_max) == (120.0, 1600.0, 120.0)
    assert bench.no_ratio_reason(ours, brax, target) is None
    assert bench.first_reach(bench.trained(ours), target)["env_steps"] == 102_400
    t = bench.evaluate_targets({"peer": {"summary": {
        "ratio_brax_over_ours": None, "no_ratio_because": "brax has no evaluation after "
        "training (stopped at its first)"}}})
    peer = _by_id(t)["28.4"]
    assert peer["pass"] is None and "brax has no evaluation after training" in peer["note"]
    summary = {"ratio_brax_over_ours": 1.42, "ours_seconds_to_target": 48.81,
               "brax_seconds_to_target": 69.32, "ours_compile_s": 33.07}
    peer = _by_id(bench.evaluate_targets({"peer": {"summary": summary}}))["28.4"]
    assert peer["pass"] is False and peer["note"] == (
        "brax/ours 1.42x (-29% vs the goal); to the return ours 48.8 s (33.1 s of it "
        "compiling), brax 69.3 s")
    del summary["ours_compile_s"], summary["brax_seconds_to_target"]  # an older record
    peer = _by_id(bench.evaluate_targets({"peer": {"summary": summary}}))["28.4"]
    assert peer["note"] == "brax/ours 1.42x (-29% vs the goal)"


def test_carried_sections_keep_the_sections_not_run_and_never_mix_modes():
    prev = {"quick": False, "sections": {"physics": {"status": "ok"},
                                         "updates": {"status": "ok"}, "bogus": {}}}
    kept = bench.carried_sections(prev, False, (2,))
    assert set(kept) == {"physics"} and kept["physics"]["carried_over"] is True
    assert bench.carried_sections(prev, True, (2,)) == {}  # quick keeps no full section
    assert bench.carried_sections({**prev, "quick": True}, False, ()) == {}
    assert bench.carried_sections({}, False, (1,)) == {}


def test_bench_figure_draws_every_section_or_says_why(tmp_path, capsys):
    from hybrid_lmc_jax.bench import plots as BP

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    with open(os.path.join(root, "experiments", "results", "bench.json")) as f:
        doc = json.load(f)  # the committed GPU measurements
    doc["sections"].pop("peer")
    doc["sections"]["memory"]["status"] = "error"
    fig = BP.bench_figure(doc)
    axes = fig.axes
    assert [a.get_title() for a in axes[:len(BP.PANELS)]] == [t for _, t, _ in BP.PANELS]
    assert len(axes[0].lines) == 2  # the env and the reference
    assert [t.get_text() for t in axes[3].texts] == ["not run"]
    assert [t.get_text() for t in axes[4].texts] == ["status error"]
    path = BP.write_bench_png(doc, str(tmp_path / "b.png"))
    assert open(path, "rb").read(8) == b"\x89PNG\r\n\x1a\n"
    assert BP.main([str(tmp_path / "missing.json")]) == 1
    assert "cannot read" in capsys.readouterr().err


def test_git_state_ignores_written_results_but_not_code(monkeypatch, tmp_path):
    monkeypatch.delenv("HLMC_COMMIT", raising=False)
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@t", "-C", str(tmp_path)]
    (tmp_path / "experiments" / "results").mkdir(parents=True)
    (tmp_path / "experiments" / "results" / "x.json").write_text("{}")
    (tmp_path / "code.py").write_text("a = 1\n")
    for cmd in (["init", "-q"], ["add", "."], ["commit", "-qm", "c"]):
        subprocess.run(git + cmd, check=True)
    head = subprocess.run(git + ["rev-parse", "HEAD"], capture_output=True, text=True).stdout
    assert git_state(str(tmp_path)) == (head.strip(), False)
    (tmp_path / "experiments" / "results" / "x.json").write_text('{"a": 1}')
    assert git_state(str(tmp_path)) == (head.strip(), False)  # a run's own output
    (tmp_path / "code.py").write_text("a = 2\n")
    assert git_state(str(tmp_path)) == (head.strip(), True)

