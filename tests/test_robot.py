"""The two plants' models: Table I sums, the batched model (instance i carries set i), the
LQR's balance and its static offset, the measurements, the leg servo's geometry, and
MJX against MuJoCo's C engine."""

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
from hybrid_lmc_jax.control.lqr import PAPER_K
from hybrid_lmc_jax.envs.dynamics import control_step
from hybrid_lmc_jax.robot import PLANTS, PhysicalParams, default_robot, get_case, mjx, stack_params
from hybrid_lmc_jax.robot import params as P
from hybrid_lmc_jax.robot import satyrr as S
from hybrid_lmc_jax.robot.engine_check import c_rollout, fixed_controls, mjx_rollout
from hybrid_lmc_jax.robot.model import leg_targets, measure_arrays, quat_to_rpy

ROBOTS = {p: default_robot(p) for p in PLANTS}
ABOVE = {"satyrr": ("shin", "thigh", "torso"), "wip": ("legs", "torso")}


def _bid(m, name):
    return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)


def _com_frame(plant):
    """(bodies above the wheels, data at rest, their CoM in world coordinates)."""
    m = ROBOTS[plant].mj_model
    above = [_bid(m, n) for n in ABOVE[plant]]
    data = mujoco.MjData(m)
    mujoco.mj_forward(m, data)
    com = (m.body_mass[above, None] * data.xipos[above]).sum(0) / m.body_mass[above].sum()
    return m, above, data, com


@pytest.mark.parametrize("plant", PLANTS)
def test_mjcf_matches_table1(plant):
    m, above, data, com = _com_frame(plant)
    assert m.body_mass[above].sum() == pytest.approx(P.M0)
    axle = np.array([0.0, 0.0, P.R_WHEEL])
    assert np.linalg.norm((com - axle)[[0, 2]]) == pytest.approx(P.L, abs=1e-6)  # L about the axle
    # pitch inertia about that CoM = I0 (parallel axis in the sagittal plane)
    d2 = ((data.xipos[above] - com)[:, [0, 2]] ** 2).sum(1)
    assert (m.body_inertia[above, 1] + m.body_mass[above] * d2).sum() == pytest.approx(P.I0, abs=1e-6)
    wheels = [_bid(m, n) for n in ("wheel_left", "wheel_right")]
    assert m.body_mass[wheels].sum() == pytest.approx(P.M_W)
    assert m.body_inertia[wheels, 1].sum() == pytest.approx(P.I_W)
    assert abs(data.xpos[wheels[0], 1] - data.xpos[wheels[1], 1]) == pytest.approx(P.W_TRACK)
    assert m.geom_size[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "wheel_left"), 0] == P.R_WHEEL
    assert m.npair == 2 and np.all(m.geom_contype == 0) and np.all(m.geom_conaffinity == 0)


def test_satyrr_is_not_its_reduced_order_model():
    """The multi-body robot: two 0.15 m links with the hip at h, and a whole-body CoM off
    the axle-hip line (the WIP plant's is on it)."""
    m, _, data, com = _com_frame("satyrr")
    knee = data.xpos[_bid(m, "thigh")] - data.xpos[_bid(m, "shin")]
    hip = data.xpos[_bid(m, "torso")] - data.xpos[_bid(m, "thigh")]
    assert np.linalg.norm(knee) == pytest.approx(P.L_SINE) == pytest.approx(np.linalg.norm(hip))
    assert data.xpos[_bid(m, "torso")][2] - P.R_WHEEL == pytest.approx(P.H_HIP)
    assert knee[0] == pytest.approx(S.KNEE_X) and S.KNEE_X > 0.07  # knee forward
    assert com[0] == pytest.approx(S.NOMINAL.com_x, abs=1e-9) and S.NOMINAL.com_x > 0.005
    assert abs(_com_frame("wip")[3][0]) < 1e-9


SETS = [
    PhysicalParams(4.05, 1.0, 1.0, 0.0),
    PhysicalParams(8.05, 1.3, 1.3, 0.12),
    PhysicalParams(14.05, 0.9, 1.1, -0.12, 0.03),
    PhysicalParams(2.5, 2.0, 0.4, 0.05, -0.02),
]


@pytest.mark.parametrize("plant", PLANTS)
def test_batched_model_instance_i_carries_set_i(plant):
    robot = ROBOTS[plant]
    batch = stack_params(SETS)
    model, in_axes = robot.batch_model(batch)
    back = np.stack([np.asarray(a) for a in robot.params_of(model)], 1)
    for k in range(len(SETS)):
        np.testing.assert_allclose(back[k], SETS[k].as_tuple(), rtol=1e-6, atol=1e-6)
    # unchanged fields are shared, not copied
    assert in_axes.body_mass == 0 and in_axes.geom_size is None
    assert model.geom_size.ndim == robot.mjx_model.geom_size.ndim
    torso = robot.idx.body_torso
    z0 = float(robot.mj_model.body_ipos[torso, 2])

    # behaviour, in one vmapped call: gravity load (mass), torso CoM (com, torso_com_x,
    # in the torso frame), wheel actuator force for ctrl = 1 N m (gear), contact friction
    def probe(m):
        d = robot.init_data(m)
        d = mjx.forward(m, d.replace(ctrl=robot.ctrl(1.0, 0.0, jnp.zeros(len(robot.idx.act_legs)))))
        ipos = d.xipos[torso] - d.xpos[torso]
        about_axle = d.xipos[torso] - d.xpos[1]  # body 1: the free root, on the axle
        return (d.qfrc_bias[2], ipos, about_axle, d.qfrc_actuator[robot.idx.qvel_wheel_l],
                d._impl.contact.friction[:, 0] if hasattr(d, "_impl") else d.contact.friction[:, 0])

    bias_z, ipos, axle, f_act, mu = jax.jit(jax.vmap(probe, in_axes=(in_axes,)))(model)
    for k, p in enumerate(SETS):
        total = P.LEGS_MASS + p.mass + P.M_W
        assert float(bias_z[k]) == pytest.approx(total * P.GRAVITY, rel=1e-5)
        assert float(ipos[k, 2]) == pytest.approx(z0 + p.com, abs=1e-5)
        # case_com_axis "ray" (default): the case's com rises along the ray from the axle
        # through the CoM, which keeps its angle about the axle: x / z there is what
        # torso_com_x gives at com = 0 (at rest the torso is upright over the axle)
        z = float(axle[k, 2])
        assert float(axle[k, 0]) == pytest.approx(p.torso_com_x * z / (z - p.com), abs=1e-6)
        assert float(f_act[k]) == pytest.approx(p.gear, rel=1e-6)
        np.testing.assert_allclose(np.asarray(mu[k]), p.friction, rtol=1e-6)


def _lqr_rollout(robot, model, pitch0, n_ticks, gains, des):
    data = robot.init_data(model, pitch=pitch0)

    def tick(d, _):
        meas = robot.measure(d)
        w = controller(meas, des, gains)
        return control_step(robot, model, d, w.left, w.right, des, gains, 5), meas.q

    last, q = jax.lax.scan(tick, data, None, length=n_ticks)
    root = 1  # the free-floating root body (the axle's): its subtree is the whole robot
    return q, last.subtree_com[root] - last.xpos[root]


@pytest.mark.parametrize("plant", PLANTS)
def test_lqr_balances_each_case_with_the_plants_static_offset(plant):
    """The LQR holds every case of Table II for 10 s and settles. On the WIP plant it
    settles upright at its target; on the multi-body robot it settles leaning (its CoM
    over the axle) at x = -(K_theta / K_x) theta from its target: the paper's LQR's
    steady-state residual."""
    robot = ROBOTS[plant]
    cases = [get_case(c, plant) for c in ("case1", "case2", "case3") for _ in range(2)]
    model, in_axes = robot.batch_model(stack_params(cases))
    lean = jnp.array([0.05, -0.05] * 3)
    run = jax.jit(jax.vmap(lambda m, p0: _lqr_rollout(robot, m, p0, 1000, default_gains(),
                                                      desired()), in_axes=(in_axes, 0)))
    q, com = (np.asarray(a) for a in run(model, lean))  # q (6, 1000, 4): 10 s at 100 Hz
    assert q.shape == (6, 1000, 4) and np.all(np.isfinite(q))
    assert np.abs(q[..., 1]).max() < 0.35
    end = q[:, -100:]
    assert np.ptp(end[..., 1], axis=1).max() < 0.005  # settled, not just hanging on
    x, theta = end[..., 0].mean(1), end[..., 1].mean(1)
    if plant == "wip":
        assert np.abs(theta).max() < 0.005 and np.abs(x).max() < 0.02
    else:
        assert np.all(theta < -0.02)  # leaning back: the CoM is forward of the axle-hip line
        np.testing.assert_allclose(x / theta, -PAPER_K[1] / PAPER_K[0], rtol=0.02)
        # it settles with the whole robot's CoM over the axle, at about the lean of its
        # nominal mass properties (the servos' compliance under load adds a little; case
        # 3's heavy torso still sways a little at 10 s: 1.5 mm seen)
        assert np.abs(com[:, 0]).max() < 2e-3
        assert theta[0] == pytest.approx(S.NOMINAL.lean, abs=0.006)


def test_satyrr_measures_the_torso_imu_and_the_wheels():
    """measure_arrays (jax and numpy) against MuJoCo's own kinematics on a bent, rolled,
    turned, moving configuration: the torso body's pitch and yaw, and x from the wheels'
    absolute roll."""
    robot = ROBOTS["satyrr"]
    m, i = robot.mj_model, robot.idx
    rng = np.random.default_rng(3)
    d = mujoco.MjData(m)
    q = np.asarray(robot.init_qpos(pitch=0.1, x=0.3, yaw=0.4), np.float64)
    q[list(i.qpos_legs)] = (0.2, -0.07)
    d.qpos[:] = q
    d.qvel[:] = rng.normal(scale=0.3, size=m.nv)
    mujoco.mj_forward(m, d)
    got = measure_arrays(i, d.qpos.copy(), d.qvel.copy(), np)
    _, pitch, yaw = quat_to_rpy(d.xquat[i.body_torso], np)
    # (1e-6: init_qpos is float32, so its quaternion is unit to float32 rounding)
    assert got.theta == pytest.approx(pitch, abs=1e-6) and got.yaw == pytest.approx(yaw, abs=1e-6)
    # torso pitch rate: the torso's world angular velocity about the heading's lateral axis
    w = np.zeros(6)
    mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, i.body_torso, w, 0)  # world frame
    lateral = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    assert got.thetadot == pytest.approx(w[:3] @ lateral, abs=0.05)  # exact at zero roll
    _, shin_pitch, _ = quat_to_rpy(d.qpos[3:7], np)
    wheel = 0.5 * (d.qpos[i.qpos_wheel_l] + d.qpos[i.qpos_wheel_r])
    assert got.x == pytest.approx(P.R_WHEEL * (wheel + shin_pitch), abs=1e-12)
    jx = measure_arrays(i, jnp.asarray(d.qpos, jnp.float32), jnp.asarray(d.qvel, jnp.float32))
    np.testing.assert_allclose(np.array(jx), np.array(got), atol=2e-5)


@pytest.mark.parametrize("dh", [0.0, -0.04, 0.02])
def test_leg_targets_put_the_hip_at_height_with_the_torso_on_the_line(dh):
    robot = ROBOTS["satyrr"]
    m, i = robot.mj_model, robot.idx
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(robot.init_qpos(), np.float64)
    d.qpos[list(i.qpos_legs)] = leg_targets(dh, np)
    mujoco.mj_forward(m, d)
    line = d.xpos[i.body_torso] - d.xpos[_bid(m, "shin")]
    assert np.linalg.norm(line) == pytest.approx(P.H_HIP + dh, abs=1e-9)
    torso_z = d.xmat[i.body_torso].reshape(3, 3)[:, 2]
    assert np.cross(torso_z, line / np.linalg.norm(line)) == pytest.approx(np.zeros(3), abs=1e-9)
    meas = measure_arrays(i, d.qpos, d.qvel, np)
    assert meas.height == pytest.approx(dh, abs=1e-9)


def mjx_vs_mujoco_error(plant: str = "satyrr"):
    """Max |qpos, qvel| difference between MJX and mj_step over 0.6 s of fixed controls."""
    robot = ROBOTS[plant]
    m = robot.mj_model
    ctrl = fixed_controls(robot)
    qpos0 = np.asarray(robot.init_qpos(pitch=0.02), dtype=np.float64)
    err = np.abs(mjx_rollout(m, qpos0, ctrl) - c_rollout(m, qpos0, ctrl))
    nq = m.nq
    return float(err[:, :nq].max()), float(err[:, nq:].max())


# Tolerances. In float64 MJX reproduces MuJoCo's C engine to rounding (seen: 5e-14 on
# qpos, both plants): 1e-8 on qpos and qvel. (With leg servos of kv 21 instead of the
# shipped 12 it does not: 7e-7 on qpos and 5e-5 rad/s on qvel over the 0.6 s, which is
# why kv stays 12; robot/options.py.) In float32 the stiff soft contact of the first step
# (wheels placed at zero penetration) resolves differently by up to 0.14 rad/s of wheel
# speed, a transient gone within 20 ms; positions stay within 1.7e-3 with kp 400 servos
# and 7.1e-3 with the shipped kp 1,200 (seen, the satyrr plant: the stiffer servos pass
# the first step's rounding on faster) while the open-loop robot falls to 0.8 rad: 1e-2
# on qpos. (Past that, on its way through the floor, the rounding grows chaotically:
# 0.035 by 1 s.)
TOL_F64 = 1e-8
TOL_F32_QPOS = 1e-2


@pytest.mark.parametrize("plant", PLANTS)
def test_mjx_matches_mujoco_c_engine_float32(plant):
    qpos_err, _ = mjx_vs_mujoco_error(plant)
    assert qpos_err < TOL_F32_QPOS


def test_mjx_matches_mujoco_c_engine_float64():
    code = ("import jax, json; jax.config.update('jax_enable_x64', True);"
            "import tests.test_robot as t;"
            "print(json.dumps([t.mjx_vs_mujoco_error(p) for p in t.PLANTS]))")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True,
                         timeout=600, env={**os.environ, "JAX_ENABLE_X64": "1"})
    assert out.returncode == 0, out.stderr[-2000:]
    for qpos_err, qvel_err in json.loads(out.stdout.strip().splitlines()[-1]):
        assert qpos_err < TOL_F64 and qvel_err < TOL_F64
