"""The SATYRR env (issue: environment): shapes and NaNs for every task x case, the 15
observation entries by hand, the masks, eq. (6) by hand, no retracing on resets with new
physical parameters and references, and brax's own SAC training on the env."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hybrid_lmc_jax.control.lqr import PAPER_K
from hybrid_lmc_jax.envs import MASKS, OBS_NAMES, EnvConfig, ParamRanges, SatyrrEnv, reward_eq6
from hybrid_lmc_jax.envs.reward import reward_terms_eq6
from hybrid_lmc_jax.robot import CASES, PhysicalParams
from hybrid_lmc_jax.robot import params as P

TASKS = ("balance", "velocity", "position", "human")


def _rollout_fn(env, n_steps):
    def run(keys, phys, task_ids):
        st = jax.vmap(lambda k, p, i: env.reset_with(k, p, task_id=i))(keys, phys, task_ids)

        def body(s, k):
            a = jax.random.uniform(k, (keys.shape[0], 1), minval=-1.2, maxval=1.2)
            s = jax.vmap(env.step)(s, a)
            return s, (s.obs, s.reward, s.done, s.metrics, a[:, 0], s.info["prev_tau"])

        ks = jax.random.split(keys[0], n_steps)
        return jax.lax.scan(body, st, ks)[1]

    return jax.jit(run)


@pytest.fixture(scope="module")
def csv_task(tmp_path_factory):
    path = tmp_path_factory.mktemp("cmds") / "cmds.csv"
    t = np.arange(0, 3.0, 0.1)
    rows = ["t,x_des,xdot_des,yaw_des"] + [f"{a:.2f},{0.2*a:.4f},0.2,{0.1*a:.4f}" for a in t]
    path.write_text("\n".join(rows) + "\n")
    return f"file:{path}"


@pytest.fixture(scope="module")
def every_task_rollout(csv_task):
    """200 ticks of the 3 cases on each task (TASKS, then the CSV commands), in one env
    that holds all five (each robot runs its task's reference: a task's references do not
    depend on the env's other tasks, see the last test), so that one program, compiled
    once, rolls out the 15 robots: {task: its 3 robots' (obs, reward, done, metrics,
    action, prev_tau)}."""
    names = TASKS + (csv_task,)
    env = SatyrrEnv(task="balance", tasks=names, episode_time=2.0)
    cases = [CASES[c] for c in ("case1", "case2", "case3")]
    phys = env.phys_batch(cases * len(names))
    keys = jnp.tile(jax.random.split(jax.random.PRNGKey(1), 3), (len(names), 1))
    task_ids = jnp.repeat(jnp.arange(len(names), dtype=jnp.int32), 3)
    out = _rollout_fn(env, 200)(keys, phys, task_ids)
    assert out[0].shape == (200, 3 * len(names), 15)
    return {task: jax.tree_util.tree_map(lambda x, i=i: x[:, 3 * i:3 * i + 3], out)
            for i, task in enumerate(TASKS + ("csv",))}


@pytest.mark.parametrize("task", TASKS + ("csv",))
def test_every_task_and_case_reset_and_200_steps(task, csv_task, every_task_rollout):
    obs, rew, done, metrics, a, prev_tau = every_task_rollout[task]
    # each robot ran its own task: its x_des is that of a one-task env of that task
    one = SatyrrEnv(task=csv_task if task == "csv" else task, episode_time=2.0)
    ticks = jnp.arange(1, 201) * one.dt
    for j, key in enumerate(jax.random.split(jax.random.PRNGKey(1), 3)):
        ref = one.sample_refs(jax.random.split(key)[0])
        des = jax.vmap(lambda t, ref=ref: one.reference(ref, 0, t))(ticks)
        np.testing.assert_allclose(metrics["x_des"][:, j], des.x, rtol=1e-6, atol=1e-6)
    assert obs.shape == (200, 3, 15) and rew.shape == (200, 3) and done.shape == (200, 3)
    assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))
    # eq. (6)'s three terms, in the step's metrics, sum to its reward on every tick
    terms = [np.asarray(metrics[f"reward_{k}"]) for k in ("tracking", "in_band", "improving")]
    np.testing.assert_array_equal(terms[0] + terms[1] + terms[2], rew)
    np.testing.assert_array_equal(metrics["reward"], rew)
    assert np.all(terms[0] <= 0) and set(np.unique(terms[1] + 2 * terms[2])) <= {0, 1, 2, 3}
    # tau_phi: the learned torque executed, the action clipped to [-1, 1] (action_scale 1)
    # (atol: the action is drawn as u * 2.4 - 1.2 in float32, and XLA may compute that
    # affine map once fused (FMA) and once not, for the step and for the record)
    np.testing.assert_allclose(metrics["tau_phi"], np.clip(a, -1.0, 1.0), rtol=1e-6,
                               atol=3e-7)
    np.testing.assert_allclose(metrics["tau_phi"], prev_tau[..., 1], rtol=1e-6, atol=3e-7)


def test_observation_entries_by_hand_over_3_scripted_steps():
    env = SatyrrEnv(task="velocity", params=CASES["case2"], init_pitch=0.04)
    reset = jax.jit(env.reset)
    step = jax.jit(env.step)
    st = reset(jax.random.PRNGKey(3))
    ref = st.info["ref"]
    K = np.array(PAPER_K)
    actions = [0.3, -0.2, 0.5]
    qs, x_des = [], []

    def record(s, t):
        m = env.robot.measure(s.pipeline_state)
        qs.append(np.array([m.x, m.theta, m.xdot, m.thetadot], np.float64))
        d = env.task(ref, t * env.dt)
        x_des.append((float(d.x), float(d.xdot)))

    record(st, 0)
    for k, a in enumerate(actions):
        prev_q, (xd_prev, xdotd_prev) = qs[-1], x_des[-1]
        st = step(st, jnp.array([a]))
        record(st, k + 1)
        q, (xd, _) = qs[-1], x_des[-1]
        tau_lqr = -P.R_WHEEL * K @ (prev_q - np.array([xd_prev, 0.0, xdotd_prev, 0.0]))
        tau_phi = 1.0 * a
        hist = [max(0, k + 1 - 2), max(0, k), k + 1]  # ticks k-1, k, k+1 (clamped at reset)
        expected = np.concatenate([
            q, [tau_lqr, tau_phi, tau_lqr + tau_phi], [xd, 0.0],
            [x_des[i][0] - qs[i][0] for i in hist], [qs[i][2] for i in hist]])
        np.testing.assert_allclose(np.asarray(st.obs), expected, rtol=1e-4, atol=1e-5,
                                   err_msg=f"tick {k + 1}: {OBS_NAMES}")
    # the LQR torque offered to the agent for the next action is that of the new state
    q, (xd, xdotd) = qs[-1], x_des[-1]
    assert float(st.info["tau_lqr"]) == pytest.approx(
        -P.R_WHEEL * K @ (q - np.array([xd, 0, xdotd, 0])), rel=1e-4, abs=1e-6)


@pytest.mark.parametrize("mask,dropped", [
    ("full", ()),
    ("no_history", ("x_err_tm2", "x_err_tm1", "x_err_t", "xdot_tm2", "xdot_tm1", "xdot_t")),
    ("no_torques", ("tau_lqr_prev", "tau_phi_prev", "tau_c_prev")),
    ("no_both", ("x_err_tm2", "x_err_tm1", "x_err_t", "xdot_tm2", "xdot_tm1", "xdot_t",
                 "tau_lqr_prev", "tau_phi_prev", "tau_c_prev")),
])
def test_ablation_masks_remove_exactly_their_entries(mask, dropped):
    kept = [OBS_NAMES[i] for i in MASKS[mask]]
    assert kept == [n for n in OBS_NAMES if n not in dropped]
    assert len(kept) == {"full": 15, "no_history": 9, "no_torques": 12, "no_both": 6}[mask]
    full = SatyrrEnv(task="balance")
    env = SatyrrEnv(task="balance", obs_mask=mask)
    key = jax.random.PRNGKey(0)
    s_full, s = full.reset(key), env.reset(key)
    assert env.observation_size == len(kept)
    np.testing.assert_array_equal(np.asarray(s.obs), np.asarray(s_full.obs)[list(MASKS[mask])])


def test_unknown_mask_and_option_rejected():
    with pytest.raises(ValueError, match="unknown observation mask"):
        SatyrrEnv(obs_mask="no_legs")
    with pytest.raises(ValueError, match="unknown env option"):
        SatyrrEnv(episode_len=3)


def test_reward_eq6_by_hand():
    # e_x = 1.0 - 0.8 = 0.2, e_th = -0.1; -sqrt(0.02^2 + 0.01^2) = -0.0223607;
    # in band (|0.2| < 1, |0.1| < 0.35): +1; improving (0.2 < 0.3, 0.1 < 0.2): +1
    assert float(reward_eq6(1.0, 0.8, 0.1, 0.7, 0.2)) == pytest.approx(2 - 0.0223607, abs=1e-6)
    # e_x = -1.5 out of band: 0; |e_x| 1.5 > |e'_x| 1.2, not improving: 0; -0.15
    assert float(reward_eq6(0.0, 1.5, 0.0, 1.2, 0.0)) == pytest.approx(-0.15, abs=1e-6)
    # position improves (0.1 < 0.2) but pitch does not (0.3 > 0.2): -sqrt(0.01^2+0.03^2)+1
    assert float(reward_eq6(0.5, 0.4, 0.3, 0.3, 0.2)) == pytest.approx(1 - 0.0316228, abs=1e-6)
    # pitch outside 0.35 band: only the tracking term, improving needs both
    assert float(reward_eq6(0.0, 0.0, 0.5, 0.0, 0.6)) == pytest.approx(-0.05, abs=1e-6)
    # the terms one by one (the first case above): tracking, in band, improving
    got = [float(v) for v in reward_terms_eq6(1.0, 0.8, 0.1, 0.7, 0.2)]
    assert got == pytest.approx([-0.0223607, 1.0, 1.0], abs=1e-6)
    got = [float(v) for v in reward_terms_eq6(0.5, 0.4, 0.3, 0.3, 0.2)]
    assert got == pytest.approx([-0.0316228, 1.0, 0.0], abs=1e-6)


def test_the_mujoco_engines_reward_is_the_envs():
    """The C engine's numpy eq. (6) (evaluation/mujoco_engine.py, float64, one tick at a
    time) equals envs/reward.py's on the same ticks: random ones over and around both
    bands, with the paper's K and another, and the edges (|err x| at the band, errors
    equal to the previous tick's: not improving)."""
    from hybrid_lmc_jax.evaluation.mujoco_engine import reward_eq6 as mj_reward_eq6

    rng = np.random.default_rng(6)
    n = 2000
    # float32-exact inputs: the env computes in float32, the engine in float64
    x_des, x, x_prev = (rng.uniform(-2.0, 2.0, n).astype(np.float32) for _ in range(3))
    theta, theta_prev = (rng.uniform(-0.6, 0.6, n).astype(np.float32) for _ in range(2))
    edges = np.array([[1.0, 0.0, 0.1, 0.5, 0.2],  # |err x| = 1: out of band
                      [0.5, 0.25, 0.1, 0.25, 0.2],  # x = x_prev: not improving
                      [0.5, 0.25, 0.1, 0.0, 0.1],  # theta = theta_prev: not improving
                      [0.0, 0.0, 0.0, 0.5, 0.3]], np.float32)  # on target
    cols = [np.concatenate([c, e]) for c, e in zip((x_des, x, theta, x_prev, theta_prev),
                                                    edges.T, strict=True)]
    for k in ((0.1, 0.1), (5.0, 2.5)):
        want = np.asarray(reward_eq6(*cols, k=k))
        got = np.array([mj_reward_eq6(*map(float, tick), k) for tick in zip(*cols, strict=True)])
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-5)
    indicators = np.round(got - np.asarray(reward_terms_eq6(*cols, k=k)[0]), 4)
    assert set(indicators[:n]) == {0.0, 1.0, 2.0}  # the random ticks reach every sum
    assert indicators[n:].tolist() == [0.0, 1.0, 1.0, 2.0]  # the edges, by hand

def test_new_params_and_references_do_not_retrace():
    env = SatyrrEnv(task="velocity", randomize=ParamRanges())
    traces = {"n": 0}

    def episode(key, phys):
        traces["n"] += 1
        s = jax.vmap(env.reset_with)(jax.random.split(key, 2), phys)
        s = jax.vmap(env.step)(s, jnp.zeros((2, 1)))
        return s.obs, s.info["phys"], s.info["ref"]

    f = jax.jit(episode)
    draws = []
    for i, (m1, m2) in enumerate([(4.05, 8.0), (14.0, 3.0), (6.0, 6.5)]):
        phys = env.phys_batch([PhysicalParams(mass=m1, gear=1.0 + 0.1 * i),
                               PhysicalParams(mass=m2, friction=0.7)])
        obs, ph, ref = f(jax.random.PRNGKey(i), phys)
        np.testing.assert_allclose(np.asarray(ph.mass), [m1, m2], rtol=1e-6)
        draws.append(np.asarray(ref[0]))
    assert traces["n"] == 1
    assert not np.allclose(draws[0], draws[1])  # new references every reset
    # randomized resets draw new physics every time, also without retracing
    r = jax.jit(jax.vmap(env.reset))
    a = r(jax.random.split(jax.random.PRNGKey(0), 64)).info["phys"]
    b = r(jax.random.split(jax.random.PRNGKey(1), 64)).info["phys"]
    assert np.all((np.asarray(a.mass) >= 3.0) & (np.asarray(a.mass) <= 15.0))
    assert np.std(np.asarray(a.mass)) > 1.0 and not np.allclose(a.mass, b.mass)
    assert r._cache_size() == 1


def test_fall_terminates_and_time_limit_truncates():
    """One env config steps both episodes (one compiled step): an upright robot reset 5
    ticks before the time limit (start_tick) is truncated after 5 steps, not done; a robot
    reset leaning 0.3 rad (a reset of the same config but for init_pitch, which only the
    reset reads) falls: done, not truncated."""
    env = SatyrrEnv(task="balance", lqr_in_loop=False, init_pitch=0.0)
    step = jax.jit(env.step)
    phys = tuple(jnp.float32(v) for v in CASES["case1"].as_tuple())
    st = env.reset_with(jax.random.PRNGKey(0), phys, start_tick=env.episode_steps - 5)
    for _ in range(4):
        st = step(st, jnp.zeros(1))
    assert float(st.info["truncation"]) == 0.0 and float(st.done) == 0.0
    st = step(st, jnp.zeros(1))
    assert float(st.info["truncation"]) == 1.0 and float(st.done) == 0.0
    fall = SatyrrEnv(dataclasses.replace(env.config, init_pitch=0.3))
    st = fall.reset(jax.random.PRNGKey(2))
    for _ in range(100):
        st = step(st, jnp.zeros(1))
        if float(st.done):
            break
    assert float(st.done) == 1.0 and float(st.info["truncation"]) == 0.0
    assert abs(float(st.metrics["theta"])) > fall.config.fall_pitch
    assert int(st.info["t"]) < env.episode_steps  # it fell within the episode


def test_brax_sac_trains_on_the_env():
    from hybrid_lmc_jax.brax_compat import ensure_brax_trainers_run

    ensure_brax_trainers_run()
    from brax import envs
    from brax.training.agents.sac import networks as sac_networks
    from brax.training.agents.sac import train as sac

    env = envs.get_environment("satyrr", task="balance", episode_time=0.5)
    assert isinstance(env, SatyrrEnv) and isinstance(env.config, EnvConfig)
    seen = []
    _, params, metrics = sac.train(
        environment=env, num_timesteps=400, episode_length=50, num_envs=4, num_eval_envs=2,
        batch_size=16, num_evals=2, min_replay_size=32, max_replay_size=2000,
        network_factory=functools.partial(sac_networks.make_sac_networks,
                                          hidden_layer_sizes=(16, 16)),
        progress_fn=lambda s, m: seen.append((s, float(m["eval/episode_reward"]))))
    assert len(seen) == 2 and all(np.isfinite(r) for _, r in seen)
    assert seen[-1][0] >= 400


def test_several_masks_in_one_env_zero_the_dropped_entries():
    env = SatyrrEnv(task="balance", obs_masks=("full", "no_history", "no_both"))
    full = SatyrrEnv(task="balance")
    assert env.observation_size == 15
    key = jax.random.PRNGKey(4)
    phys = env.phys_batch([CASES["case1"]])
    ref = jax.vmap(full.reset_with)(key[None], phys).obs[0]
    for mask_id, name in enumerate(("full", "no_history", "no_both")):
        st = jax.vmap(lambda k, p, m=mask_id: env.reset_with(k, p, mask_id=m))(key[None], phys)
        keep = np.zeros(15)
        keep[list(MASKS[name])] = 1
        np.testing.assert_allclose(np.asarray(st.obs[0]), np.asarray(ref) * keep, atol=1e-6)


@pytest.mark.parametrize("task", ("velocity", "human"))
def test_a_reset_at_a_start_tick_begins_on_the_reference(task):
    """reset_with(start_tick=k): t = k, and the robot starts at x_des(k), rolling at
    xdot_des(k) along yaw_des(k) (here the tick of the fastest reference speed), with zero
    tracking error in its histories; the LQR then tracks it without falling."""
    env = SatyrrEnv(task=task, init_pitch=0.0)
    key = jax.random.PRNGKey(4)
    ref = env.task.sample(jax.random.split(key)[0])
    ticks = np.arange(env.episode_steps)
    des = jax.vmap(lambda t: env.reference(ref, 0, t * env.config.control_dt))(ticks)
    k = int(np.argmax(np.abs(np.asarray(des.xdot))))
    assert abs(float(des.xdot[k])) > 0.1
    phys = tuple(jnp.float32(v) for v in CASES["case1"].as_tuple())
    st = jax.jit(lambda t: env.reset_with(key, phys, ref, start_tick=t))(k)
    m = env.robot.measure(st.pipeline_state)
    assert int(st.info["t"]) == k
    np.testing.assert_allclose([float(m.x), float(m.xdot), float(m.yaw)],
                               [float(des.x[k]), float(des.xdot[k]), float(des.yaw[k])],
                               atol=1e-5)
    np.testing.assert_allclose(np.asarray(st.info["x_err_hist"]), 0.0, atol=1e-5)
    step = jax.jit(env.step)
    for _ in range(50):
        st = step(st, jnp.zeros(1))
    err = float(st.metrics["x_des"] - st.metrics["x"])
    assert float(st.done) == 0.0 and abs(err) < 0.1, err


def test_a_tasks_references_do_not_depend_on_the_other_tasks_of_the_env():
    """A reset key draws the same velocity profile in a one-task env, in Table III's
    (velocity, balance) env and in Table II's (balance, velocity, position) env, so every
    table evaluates on the same trials (and as ``hlmc eval``'s trial_refs does)."""
    key = jax.random.PRNGKey(7)
    phys = tuple(jnp.float32(v) for v in CASES["case1"].as_tuple())
    draws = []
    for tasks in ((), ("velocity", "balance"), ("balance", "velocity", "position")):
        env = SatyrrEnv(task="velocity", tasks=tasks, episode_time=1.0)
        ref = jax.jit(env.reset_with)(key, phys).info["ref"]
        draws.append(ref if not tasks else ref[tasks.index("velocity")])
    for d in draws[1:]:
        jax.tree_util.tree_map(np.testing.assert_array_equal, d, draws[0])
    again = SatyrrEnv(task="velocity", episode_time=1.0).reset_with(
        jax.random.PRNGKey(8), phys).info["ref"]
    assert not np.array_equal(np.asarray(jax.tree_util.tree_leaves(again)[0]),
                              np.asarray(jax.tree_util.tree_leaves(draws[0])[0]))
