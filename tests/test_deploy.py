"""The numpy-only controller (hybrid_lmc_jax.deploy), run where jax cannot be imported:
its network path against the JAX policies, its torques against the JAX env's over a
closed-loop rollout, and its --selftest exit codes."""

import json
import os
import shutil
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import hybrid_lmc_jax.deploy as deploy
from hybrid_lmc_jax.agents import DDPGConfig, SACConfig, ddpg_init, ensemble_init, fusion, sac_init
from hybrid_lmc_jax.agents.policy import PolicySpec, act, policy_apply
from hybrid_lmc_jax.control.pd import height_pd, yaw_pd
from hybrid_lmc_jax.envs import OBS_NAMES, EnvConfig, SatyrrEnv
from hybrid_lmc_jax.envs.references import VelocityParams
from hybrid_lmc_jax.export import export_policy
from hybrid_lmc_jax.methods import METHODS
from hybrid_lmc_jax.robot import CASES, SimOptions
from hybrid_lmc_jax.robot.model import leg_targets

SAC = SACConfig(hidden=(32, 32))
DDPG = DDPGConfig(hidden=(32, 32))
TICKS = 50
TOL = 1e-5  # absolute, actions (normalized units) and torques (N m)

# Runs in a fresh interpreter (-I: no user site, no script dir on sys.path) with every
# project dependency but numpy blocked: `import jax` there raises ImportError.
RUNNER = r'''
import sys
for name in ("jax", "jaxlib", "flax", "optax", "brax", "mujoco", "hybrid_lmc_jax", "scipy"):
    sys.modules[name] = None
sys.path.insert(0, sys.argv[1])
import numpy as np
import deploy

mode, policy, inp, out = sys.argv[2:6]
d = dict(np.load(inp, allow_pickle=False))
ctl = deploy.Controller.load(policy)
if mode == "actions":
    res = {"action": np.array([ctl.action(o, t) for o, t in zip(d["obs"], d["tau_lqr"])])}
else:
    rows = []
    for m, c in zip(d["meas"], d["des"]):
        left, right = ctl.step(*m, x_des=c[0], xdot_des=c[1], yaw_des=c[2], yawdot_des=c[3])
        L = ctl.last
        rows.append([left, right, L["tau_lqr"], L["tau_c"], *L["obs"]])
    res = {"rows": np.array(rows)}
np.savez(out, **res)
print("jax-free", sorted(k for k, v in sys.modules.items() if v is not None and k.startswith("jax")))
'''


@pytest.fixture(scope="module")
def params():
    """Untrained stacked actors from sac_init / ddpg_init members (one jit: the critics are
    dead code): SAC M = 3 (its first member alone for M = 1) and DDPG M = 1."""

    def init(key):
        k1, k2 = jax.random.split(key)
        return {"sac3": ensemble_init(lambda k: sac_init(SAC, k, 15, 1), k1, 3).actor_params,
                "ddpg1": ensemble_init(lambda k: ddpg_init(DDPG, k, 15, 1), k2, 1).actor_params}

    p = jax.jit(init)(jax.random.PRNGKey(1))
    # log_std biases pushed past [-5, 2] for two members: exercises the clip in eq. (5)
    last = p["sac3"]["params"]["Dense_2"]
    clipped = {**last, "bias": last["bias"].at[0, 1].add(4.0).at[1, 1].add(-7.0)}
    sac3_clip = {"params": {**p["sac3"]["params"], "Dense_2": clipped}}
    return {**p, "sac1": jax.tree.map(lambda x: x[:1], p["sac3"]), "sac3_clip": sac3_clip}


@pytest.fixture(scope="module")
def robot_dir(tmp_path_factory):
    """deploy.py alone in a folder, with the runner script: what a robot computer has."""
    d = tmp_path_factory.mktemp("robot")
    shutil.copy(deploy.__file__, d / "deploy.py")
    (d / "runner.py").write_text(RUNNER)
    return d


def _run(robot_dir, *args, script="runner.py"):
    cmd = [sys.executable, "-I", str(robot_dir / script), *map(str, args)]
    return subprocess.run(cmd, cwd=robot_dir, capture_output=True, text=True, timeout=60)


def _jax_free(robot_dir, mode, policy, inputs: dict, tmp_path) -> dict:
    inp, out = tmp_path / f"{mode}_in.npz", tmp_path / f"{mode}_out.npz"
    np.savez(inp, **inputs)
    r = _run(robot_dir, robot_dir, mode, policy, inp, out)
    assert r.returncode == 0, r.stderr
    assert "jax-free []" in r.stdout
    return dict(np.load(out))


def test_the_runner_really_cannot_import_jax(robot_dir, tmp_path):
    (robot_dir / "probe.py").write_text(RUNNER.split("import numpy")[0] + "import jax\n")
    r = _run(robot_dir, robot_dir, script="probe.py")
    assert r.returncode != 0 and "import of jax halted" in r.stderr, r.stderr


def test_constants_match_the_package():
    assert deploy.OBS_NAMES == OBS_NAMES and deploy.VAR_EPS == fusion.VAR_EPS


@pytest.mark.parametrize("name,pkey", [("hybrid_lmc", "sac3"), ("sac_lqr", "sac1"),
                                       ("ddpg", "ddpg1"), ("bcf", "sac3"),
                                       ("hybrid_lmc", "sac3_clip")])
def test_numpy_actions_equal_jax_actions(name, pkey, params, robot_dir, tmp_path):
    cfg = EnvConfig(lqr_in_loop=METHODS[name].lqr_in_loop, action_scale=1.5)
    spec = PolicySpec(METHODS[name], SAC, DDPG, action_scale=1.5)
    params = params[pkey]
    policy = export_policy(tmp_path / "p.npz", spec, params, cfg)
    rng = np.random.default_rng(5)
    obs = rng.normal(scale=0.3, size=(64, 15)).astype(np.float32)
    obs[:, 4:7] *= 4.0  # previous torques, N m
    tau = rng.normal(scale=1.5, size=64).astype(np.float32)
    one = lambda o, t: act(spec, params, o, t, jax.random.PRNGKey(0), deterministic=True)[0]  # noqa: E731
    want = np.asarray(jax.jit(jax.vmap(one))(obs, tau))
    got = _jax_free(robot_dir, "actions", policy, {"obs": obs, "tau_lqr": tau}, tmp_path)["action"]
    assert got.shape == want.shape == (64, 1)
    assert np.std(want) > 0.01  # untrained but not trivial
    np.testing.assert_allclose(got, want, rtol=0, atol=TOL)


def _env_rollout(env, spec, params, key, refs: VelocityParams, phys):
    """TICKS control ticks of the JAX env (a batch of robots, jitted scan) under the
    deterministic JAX policy, recording each tick's measurements and commands and the
    wheel torques the env executed."""
    apply = policy_apply(spec)

    def tick(st, k):
        m = env.robot.measure(st.pipeline_state)
        r = env.task(st.info["ref"], st.info["t"] * env.dt)
        nxt = env.step(st, apply(params, st.obs, st.info["tau_lqr"], k))
        rec = {"meas": jnp.stack([m.x, m.theta, m.xdot, m.thetadot, m.yaw, m.yawdot]),
               "des": jnp.stack([r.x, r.xdot, r.yaw, r.yawdot]), "obs": st.obs,
               "tau_lqr": st.info["tau_lqr"], "left": nxt.metrics["tau_left"],
               "right": nxt.metrics["tau_right"], "tau_c": nxt.metrics["tau_c"]}
        return nxt, rec

    def run(params, key, refs, phys):
        st = env.reset_with(key, phys, refs)
        return jax.lax.scan(tick, st, jax.random.split(key, TICKS))[1]

    keys = jax.random.split(key, len(refs.speed))
    out = jax.jit(jax.vmap(run, in_axes=(None, 0, 0, 0)))(params, keys, refs, phys)
    return jax.tree.map(np.asarray, out)


def test_closed_loop_torques_equal_the_env(params, robot_dir, tmp_path):
    cfg = EnvConfig(task="velocity", init_pitch=0.1)
    spec = PolicySpec(METHODS["hybrid_lmc"], SAC, DDPG)
    env = SatyrrEnv(cfg)
    # velocity ramps that start at once (a drawn reference may start after 0.5 s)
    refs = VelocityParams(*(jnp.array(v, jnp.float32) for v in
                            ([0.6, -0.4], [0.0, 0.05], [0.25, 0.2], [0.1, 0.0])))
    phys = env.phys_batch([CASES["case1"], CASES["case2"]])
    rec = _env_rollout(env, spec, params["sac3"], jax.random.PRNGKey(4), refs, phys)
    policy = export_policy(tmp_path / "p.npz", spec, params["sac3"], cfg)
    lim = cfg.sim.wheel_torque_limit  # MuJoCo's ctrlrange clips what the env commands
    worst = 0.0
    for b in range(2):  # one robot, one fresh controller each
        rows = _jax_free(robot_dir, "closed_loop", policy,
                         {"meas": rec["meas"][b].astype(np.float64),
                          "des": rec["des"][b].astype(np.float64)}, tmp_path)["rows"]
        env_lr = np.clip(np.stack([rec["left"][b], rec["right"][b]], 1), -lim, lim)
        assert np.all(np.isfinite(rec["meas"][b])) and np.ptp(rec["des"][b, :, 1]) > 0.1
        assert np.max(np.abs(rec["tau_c"][b] - rec["tau_lqr"][b])) > 0.05  # the policy acts
        close = dict(rtol=0, atol=TOL)
        np.testing.assert_allclose(rows[:, 4:], rec["obs"][b], **close, err_msg="observation")
        np.testing.assert_allclose(rows[:, 2], rec["tau_lqr"][b], **close, err_msg="tau_LQR")
        np.testing.assert_allclose(rows[:, 3], rec["tau_c"][b], **close, err_msg="tau_c")
        np.testing.assert_allclose(rows[:, :2], env_lr, **close, err_msg="wheel torques")
        worst = max(worst, float(np.max(np.abs(rows[:, :2] - env_lr))))
    print(f"closed loop: max |deploy - env| wheel torque = {worst:.3g} N m, 2 x {TICKS} ticks")


def test_yaw_split_and_height_servo_match_the_jax_pds(tmp_path):
    cfg = EnvConfig(lqr_in_loop=True, sim=SimOptions(plant="wip"))
    ctl = deploy.Controller.load(export_policy(tmp_path / "l.npz", PolicySpec(METHODS["lqr"]),
                                               None, cfg))
    assert ctl.plant == "wip"
    with pytest.raises(ValueError, match="plant is wip"):
        ctl.leg_targets(0.0)
    rng = np.random.default_rng(0)
    for yaw, yaw_des, rate, rate_des in rng.uniform(-4, 4, size=(20, 4)):
        ctl.reset()
        left, right = ctl.step(0.0, 0.0, 0.0, 0.0, yaw, rate, yaw_des=yaw_des, yawdot_des=rate_des)
        psi = float(yaw_pd(yaw, rate, yaw_des, rate_des, 1.0, 0.2))  # wraps yaw_des - yaw
        assert right - left == pytest.approx(2 * np.clip(psi, -8, 8), abs=1e-5)
    for h, hdot in rng.normal(scale=[0.02, 0.2], size=(20, 2)):
        want = float(height_pd(h, hdot, 0.0, 5000.0, 285.0))
        assert ctl.height_force(h, hdot) == pytest.approx(np.clip(want, -600, 600), abs=1e-3)
    assert ctl.height_force(-1.0, 0.0) == 600.0  # clipped to height_force_limit


def test_leg_targets_match_the_simulators_servo(tmp_path):
    """The satyrr plant's knee / hip targets from numpy equal the env's (robot.model)."""
    ctl = deploy.Controller.load(export_policy(tmp_path / "s.npz", PolicySpec(METHODS["lqr"]),
                                               None, EnvConfig(lqr_in_loop=True)))
    assert ctl.plant == "satyrr"
    for dh in (0.0, -0.05, 0.03):
        want = [float(v) for v in leg_targets(jnp.float32(dh))]
        assert ctl.leg_targets(dh) == pytest.approx(want, abs=1e-6)
    assert ctl.leg_targets(0.0) == (0.0, 0.0)


def test_histories_reset_and_sampling(params, tmp_path):
    spec = PolicySpec(METHODS["hybrid_lmc"], SAC, DDPG)
    path = export_policy(tmp_path / "h.npz", spec, params["sac3"], EnvConfig())
    ctl, fresh = deploy.Controller.load(path), deploy.Controller.load(path)
    ctl.step(0.1, 0.02, 0.3, 0.1)
    first = dict(ctl.last)
    np.testing.assert_array_equal(first["obs"][4:7], 0.0)  # no previous torques yet
    np.testing.assert_allclose(first["obs"][9:15], [-0.1] * 3 + [0.3] * 3)  # filled
    ctl.step(0.2, 0.03, 0.4, 0.1, x_des=0.5)
    np.testing.assert_allclose(ctl.last["obs"][4:7],
                               [first["tau_lqr"], first["tau_phi"], first["tau_c"]])
    np.testing.assert_allclose(ctl.last["obs"][9:15], [-0.1, -0.1, 0.3, 0.3, 0.3, 0.4])
    assert ctl.last["obs"][7] == 0.5 and ctl.last["obs"][8] == 0.0  # x_des, theta_des
    ctl.reset()
    assert ctl.step(0.0, 0.01, 0.0, 0.0) == fresh.step(0.0, 0.01, 0.0, 0.0)
    with pytest.raises(ValueError, match="non-finite input.*pitch"):
        ctl.step(0.0, float("nan"), 0.0, 0.0)
    a = [deploy.Controller.load(path, rng_seed=3, deterministic=False) for _ in range(2)]
    s0 = [a[0].step(0.0, 0.05, 0.0, 0.0) for _ in range(5)]
    assert s0 == [a[1].step(0.0, 0.05, 0.0, 0.0) for _ in range(5)]  # seeded: reproducible
    det = deploy.Controller.load(path).step(0.0, 0.05, 0.0, 0.0)
    assert s0[0] != det and len(set(s0)) == 5  # sampled from phi, not its mean


def test_selftest_exit_codes(params, robot_dir, tmp_path):
    spec = PolicySpec(METHODS["hybrid_lmc"], SAC, DDPG)
    good = export_policy(tmp_path / "good.npz", spec, params["sac3"], EnvConfig(), n_golden=32)
    r = _run(robot_dir, good, "--selftest", script="deploy.py")
    assert r.returncode == 0 and r.stdout.startswith("selftest OK: 32 golden vectors"), r.stdout
    with np.load(good) as z:
        raw = {k: z[k] for k in z.files}
    raw["golden_action"] = raw["golden_action"].copy()
    raw["golden_action"][7, 0] += 1e-4
    np.savez(tmp_path / "tampered.npz", **raw)
    r = _run(robot_dir, tmp_path / "tampered.npz", "--selftest", script="deploy.py")
    assert r.returncode == 1 and "selftest FAILED: max |diff| = 0.0001" in r.stdout, r.stdout
    for bad in (tmp_path / "missing.npz", robot_dir / "runner.py"):
        r = _run(robot_dir, bad, "--selftest", script="deploy.py")
        assert r.returncode == 2 and r.stdout == "", (r.returncode, r.stdout)
        assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr and str(bad) in r.stderr
    assert json.loads(str(raw["obs_names"])) == list(OBS_NAMES)


def test_the_shipped_pretrained_policy_passes_the_numpy_selftest(robot_dir):
    """The package's pretrained Hybrid LMC: `deploy.py pretrained` finds it beside deploy.py
    (here: the package's own deploy.py, run jax-free) and its golden actions hold; a copied
    deploy.py without assets/ says so in one line."""
    assert os.path.isfile(deploy.pretrained_path())
    r = _run(robot_dir.parent, "pretrained", "--selftest", script=deploy.__file__)
    assert r.returncode == 0 and r.stdout.startswith("selftest OK: 16 golden vectors"), r
    with np.load(deploy.pretrained_path()) as z:
        assert str(z["method"]) == "hybrid_lmc" and int(z["members"]) == 10
    r = _run(robot_dir, "pretrained", "--selftest", script="deploy.py")
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r
    assert "assets/pretrained_hybrid_lmc.npz: no such policy file" in r.stderr
