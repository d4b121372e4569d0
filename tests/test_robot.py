"""Foundation tests 3 and 4, and the batched model: instance i carries parameter set i."""

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from hybrid_lmc_jax.control import controller, default_gains, desired
from hybrid_lmc_jax.envs.dynamics import control_step
from hybrid_lmc_jax.robot import CASES, PhysicalParams, default_robot, mjx, stack_params
from hybrid_lmc_jax.robot import params as P
from hybrid_lmc_jax.robot import satyrr as S

ROBOT = default_robot()


def test_mjcf_matches_table1():
    m = ROBOT.mj_model
    i = ROBOT.idx
    above = [i.body_legs, i.body_torso]
    assert m.body_mass[above].sum() == pytest.approx(P.M0)
    data = mujoco.MjData(m)
    mujoco.mj_forward(m, data)
    # CoM of legs + torso at L above the axle
    com = (m.body_mass[above, None] * data.xipos[above]).sum(0) / P.M0
    assert com[2] - P.R_WHEEL == pytest.approx(P.L, abs=1e-6)
    # pitch inertia about that CoM = I0 (parallel axis)
    iyy = sum(m.body_inertia[b, 1] + m.body_mass[b] * (data.xipos[b, 2] - com[2]) ** 2 for b in above)
    assert iyy == pytest.approx(P.I0, abs=1e-6)
    wheels = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in ("wheel_left", "wheel_right")]
    assert m.body_mass[wheels].sum() == pytest.approx(P.M_W)
    assert m.body_inertia[wheels, 1].sum() == pytest.approx(P.I_W)
    assert abs(data.xpos[wheels[0], 1] - data.xpos[wheels[1], 1]) == pytest.approx(P.W_TRACK)
    assert m.geom_size[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "wheel_left"), 0] == P.R_WHEEL
    assert m.npair == 2 and np.all(m.geom_contype == 0) and np.all(m.geom_conaffinity == 0)


SETS = [
    PhysicalParams(4.05, 1.0, 1.0, 0.0),
    PhysicalParams(8.05, 1.3, 1.3, 0.12),
    PhysicalParams(14.05, 0.9, 1.1, -0.12),
    PhysicalParams(2.5, 2.0, 0.4, 0.05),
]


def test_batched_model_instance_i_carries_set_i():
    batch = stack_params(SETS)
    model, in_axes = ROBOT.batch_model(batch)
    back = ROBOT.params_of(model)
    for k in range(4):
        np.testing.assert_allclose(np.array(back)[:, k], SETS[k].as_tuple(), rtol=1e-6, atol=1e-6)
    # unchanged fields are shared, not copied
    assert in_axes.body_mass == 0 and in_axes.geom_size is None
    assert model.geom_size.ndim == ROBOT.mjx_model.geom_size.ndim

    # behaviour, in one vmapped call: gravity load (mass), torso CoM height (com),
    # wheel actuator force for ctrl = 1 N m (gear), contact friction (friction)
    def probe(m):
        d = ROBOT.init_data(m)
        d = mjx.forward(m, d.replace(ctrl=jnp.array([1.0, 0.0, 0.0])))
        return (d.qfrc_bias[2], d.xipos[ROBOT.idx.body_torso, 2], d.qfrc_actuator[ROBOT.idx.qvel_wheel_l],
                d._impl.contact.friction[:, 0] if hasattr(d, "_impl") else d.contact.friction[:, 0])

    bias_z, torso_z, f_act, mu = jax.jit(jax.vmap(probe, in_axes=(in_axes,)))(model)
    for k, p in enumerate(SETS):
        total = P.LEGS_MASS + p.mass + P.M_W
        assert float(bias_z[k]) == pytest.approx(total * P.GRAVITY, rel=1e-5)
        assert float(torso_z[k]) == pytest.approx(P.R_WHEEL + S.TORSO_COM_Z + p.com, abs=1e-5)
        assert float(f_act[k]) == pytest.approx(p.gear, rel=1e-6)
        np.testing.assert_allclose(np.asarray(mu[k]), p.friction, rtol=1e-6)


def _lqr_rollout(model, pitch0, n_ticks, gains, des):
    data = ROBOT.init_data(model, pitch=pitch0)

    def tick(d, _):
        meas = ROBOT.measure(d)
        w = controller(meas, des, gains)
        return control_step(ROBOT, model, d, w.left, w.right, des, gains, 5), meas.theta

    return jax.lax.scan(tick, data, None, length=n_ticks)[1]


def test_lqr_keeps_satyrr_upright_10s_in_every_case():
    cases = [CASES[c] for c in ("case1", "case2", "case3") for _ in range(2)]
    model, in_axes = ROBOT.batch_model(stack_params(cases))
    lean = jnp.array([0.05, -0.05] * 3)
    run = jax.jit(jax.vmap(lambda m, p0: _lqr_rollout(m, p0, 1000, default_gains(), desired()),
                           in_axes=(in_axes, 0)))
    pitch = np.asarray(run(model, lean))  # (6, 1000): 10 s at 100 Hz
    assert pitch.shape == (6, 1000) and np.all(np.isfinite(pitch))
    assert np.abs(pitch).max() < 0.35
    assert np.abs(pitch[:, -100:]).max() < 0.01  # settled, not just hanging on


def _mujoco_rollout(m, qpos0, ctrl):
    d = mujoco.MjData(m)
    d.qpos[:] = qpos0
    mujoco.mj_forward(m, d)
    out = []
    for c in ctrl:
        d.ctrl[:] = c
        mujoco.mj_step(m, d)
        out.append(np.concatenate([d.qpos, d.qvel]))
    return np.array(out)


def _fixed_controls(m):
    t = np.arange(500) * m.opt.timestep  # 1 s
    return np.stack([0.3 * np.sin(6 * t), 0.3 * np.sin(6 * t) + 0.1 * np.cos(4 * t),
                     39.7 + 5 * np.sin(10 * t)], 1)


def mjx_vs_mujoco_error():
    """Max |qpos, qvel| difference between MJX and mj_step over 1 s of fixed controls."""
    m = ROBOT.mj_model
    ctrl = _fixed_controls(m)
    qpos0 = np.asarray(ROBOT.init_qpos(pitch=0.02), dtype=np.float64)
    ref = _mujoco_rollout(m, qpos0, ctrl)
    mx = mjx.put_model(m)
    d = mjx.make_data(mx)
    d = mjx.forward(mx, d.replace(qpos=jnp.asarray(qpos0, d.qpos.dtype)))

    def body(dd, c):
        dd = mjx.step(mx, dd.replace(ctrl=c.astype(dd.ctrl.dtype)))
        return dd, jnp.concatenate([dd.qpos, dd.qvel])

    _, out = jax.jit(lambda dd, cs: jax.lax.scan(body, dd, cs))(d, jnp.asarray(ctrl))
    err = np.abs(np.asarray(out, np.float64) - ref)
    nq = m.nq
    return float(err[:, :nq].max()), float(err[:, nq:].max())


# Tolerances. In float64 MJX reproduces MuJoCo's C engine to rounding (seen: 4e-14 on
# qpos, both engines, over 1 s): 1e-8 on qpos and qvel. In float32 the stiff soft contact
# of the first step (wheels placed at zero penetration) resolves differently by up to
# 0.11 rad/s of wheel speed, a transient gone within 20 ms; positions stay within 1.5e-3
# (seen) over the whole second, in which the robot (open loop) falls over: 5e-3 on qpos.
TOL_F64 = 1e-8
TOL_F32_QPOS = 5e-3


def test_mjx_matches_mujoco_c_engine_float32():
    qpos_err, _ = mjx_vs_mujoco_error()
    assert qpos_err < TOL_F32_QPOS


def test_mjx_matches_mujoco_c_engine_float64():
    code = ("import jax, json; jax.config.update('jax_enable_x64', True);"
            "import tests.test_robot as t; print(json.dumps(t.mjx_vs_mujoco_error()))")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True,
                         timeout=600, env={**os.environ, "JAX_ENABLE_X64": "1"})
    assert out.returncode == 0, out.stderr[-2000:]
    qpos_err, qvel_err = json.loads(out.stdout.strip().splitlines()[-1])
    assert qpos_err < TOL_F64 and qvel_err < TOL_F64
