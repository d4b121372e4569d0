"""Evaluation (issue: evaluation): the RMSE / fall metrics by hand on a synthetic trajectory,
batched evaluation equal to separate ones, MuJoCo's C engine against MJX for the LQR on
every task and case, and the fields of ``hlmc eval --json``.

Compilations (about 20 s each on a 2-core CPU at XLA opt level 0): the balance LQR at
batch 4 and at batch 2 (the per-case evaluations, reused by the --json test), and one
multi-task program for 4 tasks x 3 cases x 2 trials. Episodes are 2 s.
"""

import json
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hybrid_lmc_jax.agents import SACConfig, ensemble_init, sac_init
from hybrid_lmc_jax.agents.policy import PolicySpec
from hybrid_lmc_jax.cli import main
from hybrid_lmc_jax.envs import EnvConfig
from hybrid_lmc_jax.evaluation import evaluate as E
from hybrid_lmc_jax.evaluation import metrics as M
from hybrid_lmc_jax.evaluation import mujoco_engine as MJ
from hybrid_lmc_jax.export import export_policy, load_policy
from hybrid_lmc_jax.methods import METHODS
from hybrid_lmc_jax.robot import CASES, Satyrr, SimOptions, get_case
from hybrid_lmc_jax.robot import params as P

EP = 2.0  # s per episode (200 ticks)
TASKS = ("balance", "velocity", "position", "human")
CASE_NAMES = ("case1", "case2", "case3")
# MuJoCo (C, float64, deploy.Controller) vs MJX (float32), LQR, 2 s episodes, 2 trials per
# task x case. Measured on this machine: largest |difference| of a trial's RMSE 5.2e-4
# (velocity RMSE of balance on case 2, 0.0591 vs 0.0586 m/s), largest relative difference
# 1.0% (balance, where the RMSEs are small, 1-6 cm); the position and human tasks agree to
# 0.1%; same falls (none) and lasted fractions; returns within 0.4% (1.2% over 10 s episodes:
# eq. (6)'s "improving" indicator flips on near-ties). Chosen bound, with a margin of 4x
# or more: |mujoco - mjx| <= ATOL + RTOL * |mjx| per trial and channel, returns within
# RET_RTOL. A case's physics not written into the MjModel moves the RMSEs by 10% or more.
ATOL, RTOL, RET_RTOL = 5e-4, 0.03, 0.03


@pytest.fixture(scope="module")
def balance():
    """The LQR on balance: cases 1 and 3 together (batch 4), and each alone (batch 2)."""
    cfg, apply, params = E.lqr_setup(EnvConfig(task="balance", episode_time=EP))
    cases = [CASES["case1"], CASES["case3"]]
    both = E.evaluate_policy(cfg, apply, params, cases, trials=2, seed=0)
    alone = [E.evaluate_policy(cfg, apply, params, [c], trials=2, seed=0) for c in cases]
    return cfg, both, alone


@pytest.fixture(scope="module")
def all_tasks():
    """The LQR on 4 tasks x 3 cases x 2 trials in one call."""
    cfg, apply, params = E.lqr_setup(EnvConfig(episode_time=EP))
    before = E.TRACES[0]
    res = E.evaluate_tasks(cfg, apply, params, TASKS, [CASES[c] for c in CASE_NAMES], trials=2)
    assert E.TRACES[0] - before == 1  # one program for every task
    return cfg, res


def _tick(x_des, x, xdot_des, xdot, theta, yaw_des, yaw):
    f = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
    return {"x_des": f(x_des), "x": f(x), "xdot_des": f(xdot_des), "xdot": f(xdot),
            "theta": f(theta), "yaw_des": f(yaw_des), "yaw": f(yaw)}


def test_metrics_by_hand_on_a_synthetic_trajectory():
    # two trials (the last axis), five ticks; trial B falls at tick 3 (done = 1 there)
    #            x_des       x            xdot_des  xdot        theta         yaw_des   yaw
    ticks = [_tick([0.1, 0.0], [0.0, 0.1], [0, 0], [0.2, 0.0], [0.1, 0.2], [0, 3.5], [0, 0]),
             _tick([0.2, 0.0], [0.0, 0.2], [0, 0], [0.0, 0.4], [-0.1, 0.3], [0, 0], [0, 0]),
             _tick([0.3, 0.0], [0.3, 0.6], [0, 0], [0.2, 0.0], [0.1, 0.7], [0, 0], [0, 0]),
             _tick([0.3, 0.0], [0.3, 9.0], [0, 0], [0.0, 9.0], [0.0, 9.0], [0, 0], [0, 9]),
             _tick([0.3, 0.0], [0.2, 9.0], [0, 0], [0.0, 9.0], [0.0, 9.0], [0, 0], [0, 9])]
    rewards = [[1.0, 2.0], [1.0, 2.0], [1.0, 2.0], [1.0, 50.0], [1.0, 50.0]]
    done = [[0, 0], [0, 0], [0, 1], [0, 1], [0, 1]]  # the env keeps done = 1 after a fall
    acc = M.init_errors((2,))
    for m, r, d in zip(ticks, rewards, done, strict=True):
        acc = M.accumulate(acc, m, jnp.asarray(r, jnp.float32), jnp.asarray(d, jnp.float32))
    tm = M.finalize(acc, episode_steps=5)
    # trial A, all 5 ticks: position errors 0.1, 0.2, 0, 0, 0.1 -> sqrt(0.06 / 5);
    # velocity -0.2, 0, -0.2, 0, 0 -> sqrt(0.08 / 5); pitch -0.1, 0.1, -0.1, 0, 0 ->
    # sqrt(0.03 / 5); yaw 0
    # trial B, ticks 1-3 (the fall's tick counts, the two after it do not): position
    # -0.1, -0.2, -0.6 -> sqrt(0.41 / 3); velocity 0, -0.4, 0 -> sqrt(0.16 / 3); pitch
    # -0.2, -0.3, -0.7 -> sqrt(0.62 / 3); yaw: 3.5 rad wraps to 3.5 - 2 pi = -2.7832
    # -> sqrt(2.7832^2 / 3)
    want_a = np.sqrt(np.array([0.06, 0.08, 0.03, 0.0]) / 5)
    want_b = np.sqrt(np.array([0.41, 0.16, 0.62, (2 * np.pi - 3.5) ** 2]) / 3)
    np.testing.assert_allclose(tm.rmse, np.stack([want_a, want_b]), rtol=1e-5, atol=1e-7)
    np.testing.assert_array_equal(tm.fell, [0.0, 1.0])
    np.testing.assert_allclose(tm.lasted, [1.0, 3 / 5])  # 3 of 5 ticks
    np.testing.assert_allclose(tm.ret, [5.0, 6.0])  # 2 + 2 + 2 while alive
    s = M.summarize(tm, commands_yaw=False)
    assert set(s["rmse"]) == {"position", "velocity", "pitch"}
    assert s["fell"] == 1 and s["lasted"] == pytest.approx(0.8)  # (1 + 0.6) / 2
    assert s["rmse"]["position"] == pytest.approx((want_a[0] + want_b[0]) / 2, rel=1e-5)
    assert "yaw" in M.summarize(tm, commands_yaw=True)["rmse"]


def test_two_cases_by_two_trials_equal_separate_evaluations(balance):
    cfg, both, alone = balance
    for c in range(2):
        for name in ("rmse", "fell", "lasted", "ret"):
            np.testing.assert_allclose(getattr(both.metrics, name)[c],
                                       getattr(alone[c].metrics, name)[0], rtol=1e-6, atol=1e-8)
        s, t = both.summary(c), alone[c].summary(0)
        assert s["rmse"] == pytest.approx(t["rmse"], rel=1e-6)
        assert (s["fell"], s["lasted"]) == (t["fell"], t["lasted"])
    rmse = both.metrics.rmse
    assert np.all(rmse[..., :3] > 0) and np.all(both.metrics.fell == 0)
    assert not np.allclose(rmse[:, 0], rmse[:, 1], rtol=1e-3)  # trials differ (the lean)
    assert not np.allclose(rmse[0], rmse[1], rtol=1e-3)  # cases differ (the physics)
    # the same compiled program for other cases, seeds and gains
    before = E.TRACES[0]
    _, apply, params = E.lqr_setup(cfg)
    other = E.evaluate_policy(cfg, apply, params, [CASES["case2"], CASES["case1"]], trials=2,
                              seed=3, gains=(-120.0, -330.0, -45.0, -40.0))
    assert E.TRACES[0] == before
    assert not np.allclose(other.metrics.rmse[1], both.metrics.rmse[0], rtol=1e-3)


def test_a_task_in_a_multi_task_batch_equals_its_own_evaluation(balance, all_tasks):
    _, _, alone = balance
    _, res = all_tasks
    multi = res["balance"]
    for c, k in ((0, 0), (1, 2)):  # case1 and case3
        np.testing.assert_allclose(multi.metrics.rmse[k], alone[c].metrics.rmse[0], rtol=1e-5,
                                   atol=1e-7)
    assert res["human"].commands_yaw and not res["velocity"].commands_yaw
    assert len({float(r.metrics.rmse[0, 0, 0]) for r in res.values()}) == 4  # tasks differ


@pytest.mark.parametrize("plant", ["satyrr", "wip"])
def test_numpy_measurements_and_model_fields_match_jax(plant):
    robot = Satyrr(SimOptions(plant=plant))
    rng = np.random.default_rng(0)
    i = robot.idx
    measure = jax.jit(lambda q, v: robot.measure(types.SimpleNamespace(qpos=q, qvel=v)))
    for _ in range(5):
        qpos = np.array(robot.mj_model.qpos0, np.float64)
        quat = np.array([1.0, 0, 0, 0]) + rng.normal(scale=0.3, size=4)  # roll, pitch, yaw
        qpos[i.qpos_quat: i.qpos_quat + 4] = quat / np.linalg.norm(quat)
        qpos[list(i.qpos_legs)] = rng.normal(scale=0.01 if plant == "wip" else 0.1,
                                             size=len(i.qpos_legs))
        qpos[i.qpos_wheel_l], qpos[i.qpos_wheel_r] = rng.normal(size=2)
        qvel = rng.normal(size=robot.mj_model.nv)
        want = measure(qpos.astype(np.float32), qvel.astype(np.float32))  # reads qpos, qvel
        np.testing.assert_allclose(MJ.measure(robot, qpos, qvel), [float(v) for v in want],
                                   rtol=1e-5, atol=1e-5)
    case3 = get_case("case3", plant)
    model = MJ.mj_model_for(robot, case3)
    mjx_model = jax.jit(robot.apply_params)(*case3.as_tuple())
    for name in ("body_mass", "body_inertia", "body_ipos", "body_subtreemass", "actuator_gear",
                 "pair_friction"):
        np.testing.assert_allclose(getattr(model, name), np.asarray(getattr(mjx_model, name)),
                                   rtol=1e-6, atol=1e-7, err_msg=name)
    assert robot.mj_model.body_mass[robot.idx.body_torso] == pytest.approx(4.05)  # a copy


@pytest.mark.parametrize("task", TASKS)
def test_mujoco_engine_agrees_with_mjx_for_the_lqr(task, all_tasks):
    cfg, res = all_tasks
    cases = [CASES[c] for c in CASE_NAMES]
    mcfg = E.eval_env_config(cfg, task=TASKS[0], tasks=TASKS)  # the multi-task env mirrored
    mj = MJ.evaluate_mujoco(mcfg, MJ.lqr_raw(mcfg), cases, trials=2, task=task)
    mx = res[task]
    ch = 4 if mx.commands_yaw else 3
    a, b = mx.metrics.rmse[..., :ch], mj.metrics.rmse[..., :ch]
    assert np.all(a[..., :3] > 1e-3)  # the robots moved: a real comparison
    worst = np.max(np.abs(a - b) - (ATOL + RTOL * np.abs(a)))
    assert worst <= 0, f"{task}: RMSEs differ beyond tolerance\nmjx {a}\nmujoco {b}"
    np.testing.assert_array_equal(mj.metrics.fell, mx.metrics.fell)
    np.testing.assert_allclose(mj.metrics.lasted, mx.metrics.lasted, atol=1e-9)
    np.testing.assert_allclose(mj.metrics.ret, mx.metrics.ret, rtol=RET_RTOL)
    print(f"{task}: max |mujoco - mjx| RMSE {np.max(np.abs(a - b)):.2e}, relative "
          f"{np.max(np.abs(a - b) / np.abs(a)):.2%}")


def test_eval_json_has_exactly_the_fields(balance, capsys):
    _, _, alone = balance
    before = E.TRACES[0]
    args = ["eval", "--method", "lqr", "--task", "balance", "--case", "case3", "--trials", "2",
            "--episode-time", str(EP), "--json"]
    assert main(args) == 0
    doc = json.loads(capsys.readouterr().out)
    assert E.TRACES[0] == before  # the cached program of the per-case evaluation
    assert list(doc) == ["method", "task", "plant", "params", "trials", "rmse", "fell",
                         "lasted"]
    assert doc["method"] == "lqr" and doc["task"] == "balance" and doc["trials"] == 2
    assert doc["params"] == {"mass": 14.05, "gear": 0.9, "friction": 1.1, "com": -0.12,
                             "torso_com_x": P.PLANT_TORSO_COM_X["satyrr"]}
    assert doc["plant"] == "satyrr"
    assert list(doc["rmse"]) == ["position", "velocity", "pitch"]  # balance commands no yaw
    assert doc["rmse"] == pytest.approx(alone[1].summary(0)["rmse"])
    assert doc["fell"] == 0 and doc["lasted"] == 1.0
    assert main(args + ["--engine", "mujoco"]) == 0
    mj = json.loads(capsys.readouterr().out)
    assert list(mj) == list(doc) and mj["rmse"] == pytest.approx(doc["rmse"], rel=RTOL, abs=ATOL)


def test_exported_policies_act_as_policy_fn_and_ensemble_only(tmp_path):
    sac = SACConfig(hidden=(16, 16))
    params = jax.jit(lambda k: ensemble_init(lambda kk: sac_init(sac, kk, 15, 1), k, 3))(
        jax.random.PRNGKey(2)).actor_params
    spec = PolicySpec(METHODS["bcf"], sac)
    cfg = EnvConfig(task="velocity", lqr_in_loop=False)
    mean, std = np.linspace(-0.1, 0.1, 15), np.linspace(0.5, 2.0, 15)
    lp = load_policy(export_policy(tmp_path / "b.npz", spec, params, cfg, obs_mean=mean,
                                   obs_std=std))
    env_cfg, apply, p, got_spec = E.exported_setup(lp, task="balance", episode_time=1.0)
    assert env_cfg.task == "balance" and env_cfg.episode_time == 1.0 and not env_cfg.lqr_in_loop
    g = lp.golden
    ref = lp.policy_fn()
    keys = jax.random.split(jax.random.PRNGKey(0), len(g["tau_lqr"]))
    both = jax.jit(jax.vmap(lambda o, t, k: (apply(p, o, t, k), ref(lp.actor_params, o, t, k))))
    ours, theirs = both(g["obs"], g["tau_lqr"], keys)
    np.testing.assert_allclose(ours, theirs, atol=1e-6)
    np.testing.assert_allclose(ours, g["action"], atol=1e-5)  # JAX's stored golden actions
    _, apply_e, _, spec_e = E.exported_setup(lp, ensemble_only=True)
    assert spec_e.ensemble_only and apply_e is not apply
    assert E.exported_setup(lp, ensemble_only=True)[1] is apply_e  # one function per spec
    lqr = load_policy(export_policy(tmp_path / "l.npz", PolicySpec(METHODS["sac_lqr"], sac),
                                    jax.tree.map(lambda x: x[:1], params), EnvConfig()))
    with pytest.raises(ValueError, match="ensemble-only applies"):
        E.exported_setup(lqr, ensemble_only=True)


def test_the_wip_plant_reproduces_the_results_from_before_the_multi_body_plant():
    """`hlmc eval --method lqr --task balance --case case1 --plant wip --json` gave these
    numbers before the multi-body plant existed (5 trials, seed 0, 10 s); the plant is
    kept for that. (Tasks 2 and 3 changed their reference ranges since, a task change.)"""
    cfg, apply, params = E.lqr_setup(EnvConfig(task="balance", sim=SimOptions(plant="wip")))
    res = E.evaluate_policy(cfg, apply, params, [get_case("case1", "wip")], trials=5, seed=0)
    rmse = res.summary(0)["rmse"]
    assert rmse["position"] == pytest.approx(0.0072011398, rel=1e-4)
    assert rmse["velocity"] == pytest.approx(0.0176491889, rel=1e-4)
    assert rmse["pitch"] == pytest.approx(0.0040140348, rel=1e-4)


def test_rollout_over_policies_equals_the_vmap_of_rollouts():
    """make_rollout(policy_axes=...) (the vmap inside the time scan, as the experiment
    scripts evaluate P policies) gives the values and shapes of jax.vmap(run): per-policy
    params, LQR switch and gains, shared keys and physics; recorded ticks too."""
    from hybrid_lmc_jax.envs import SatyrrEnv
    from hybrid_lmc_jax.evaluation.rollout import make_rollout

    env = SatyrrEnv(EnvConfig(task="velocity", episode_time=0.3, sim=SimOptions(plant="wip")))

    def policy(params, obs, tau_lqr, key):  # a residual that depends on params and state
        return jnp.tanh(params * obs[:1] + 0.1 * jax.random.normal(key, (1,)))

    n, axes = 3, (0, None, None, None, 0, None, 0)
    params = jnp.asarray([0.0, 2.0])
    keys = jax.random.split(jax.random.PRNGKey(3), n)
    phys = P.nominal_batch(n, "wip")
    gains = jnp.stack([jnp.tile(jnp.asarray(env.config.lqr_gains, jnp.float32), (n, 1)),
                       jnp.tile(jnp.asarray([-150.0, -350, -50, -50]), (n, 1))])
    lqr_on = jnp.asarray([[1.0] * n, [0.0, 1.0, 1.0]])
    task = jnp.zeros((n,), jnp.int32)
    args = (params, keys, phys, None, gains, task, lqr_on)
    want = jax.jit(jax.vmap(make_rollout(env, policy, record=True), in_axes=axes))(*args)
    got = jax.jit(make_rollout(env, policy, record=True, policy_axes=axes))(*args)
    assert jax.tree.structure(got) == jax.tree.structure(want)
    for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
        assert g.shape == w.shape and g.shape[0] == 2
        np.testing.assert_allclose(np.asarray(g), np.asarray(w), rtol=1e-5, atol=1e-6)
    ret = np.asarray(got[0].ret)
    assert abs(ret[0] - ret[1]).max() > 1e-3  # the two policies differ
