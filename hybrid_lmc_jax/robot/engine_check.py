"""MJX against MuJoCo's C engine on the same model: open-loop controls that move every
actuator (:func:`fixed_controls`), and the state trajectory of each engine from the same
initial qpos (:func:`c_rollout`, :func:`mjx_rollout`). tests/test_robot.py bounds their
difference; experiments/physics_options.py measures it for other solver options."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from hybrid_lmc_jax.robot.model import mjx


def fixed_controls(robot, n_steps: int = 300) -> np.ndarray:
    """(n_steps, nu) open-loop controls, one row a physics step: wheel torques of 0.3 N m
    sines, and leg commands that move the hip (``wip``: the slide's force about the
    torso's weight; ``satyrr``: knee / hip targets). 300 steps = 0.6 s at 2 ms, in which the
    open-loop robot leans to ~0.8 rad."""
    m = robot.mj_model
    t = np.arange(n_steps) * m.opt.timestep
    c = np.zeros((n_steps, m.nu))
    c[:, robot.idx.act_wheel_l] = 0.3 * np.sin(6 * t)
    c[:, robot.idx.act_wheel_r] = 0.3 * np.sin(6 * t) + 0.1 * np.cos(4 * t)
    legs = ([39.7 + 5 * np.sin(10 * t)] if robot.plant == "wip"
            else [0.1 * np.sin(5 * t), -0.05 * np.sin(5 * t)])
    for a, v in zip(robot.idx.act_legs, legs, strict=True):
        c[:, a] = v
    return c


def c_rollout(m: mujoco.MjModel, qpos0, ctrl) -> np.ndarray:
    """(T, nq + nv) float64: [qpos, qvel] after each ``mj_step`` with ``ctrl[t]``."""
    d = mujoco.MjData(m)
    d.qpos[:] = qpos0
    mujoco.mj_forward(m, d)
    out = []
    for c in ctrl:
        d.ctrl[:] = c
        mujoco.mj_step(m, d)
        out.append(np.concatenate([d.qpos, d.qvel]))
    return np.array(out)


def mjx_rollout(m: mujoco.MjModel, qpos0, ctrl) -> np.ndarray:
    """:func:`c_rollout` in MJX (one jitted scan; float64 where x64 is on)."""
    mx = mjx.put_model(m)
    d = mjx.make_data(mx)
    d = jax.jit(mjx.forward)(mx, d.replace(qpos=jnp.asarray(qpos0, d.qpos.dtype)))

    def body(dd, c):
        dd = mjx.step(mx, dd.replace(ctrl=c.astype(dd.ctrl.dtype)))
        return dd, jnp.concatenate([dd.qpos, dd.qvel])

    _, out = jax.jit(lambda dd, cs: jax.lax.scan(body, dd, cs))(d, jnp.asarray(ctrl))
    return np.asarray(out, np.float64)
