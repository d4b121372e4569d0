"""Sim-to-sim check: an exported policy through ``deploy.Controller`` (numpy) in MuJoCo's C
engine on the CPU, with the same MJCF, reporting the MJX evaluation's metrics.

No JAX code runs inside the loop. JAX runs once, before it, to draw what the MJX
evaluation draws from the same trial keys (:func:`trial_draws`: the initial lean, the
reference parameters, and the desired values at every tick), which the loop then reads as
numbers. The loop mirrors ``SatyrrEnv.reset_with`` / ``SatyrrEnv.step`` tick by tick:

* model: ``Satyrr.mj_model`` (the MJCF the MJX model is put from) with the fields that
  ``Satyrr.apply_params`` writes into the MJX model (``Satyrr._param_fields``: torso mass,
  scaled inertia, CoM offsets, subtree masses, wheel gear, pair friction) written in;
  nothing else is recomputed, as in MJX;
* reset: ``qpos = Satyrr.init_qpos(lean)``, ``qvel = 0``, a fresh controller (zero
  previous torques, histories filled at the first tick);
* tick k: measure -> ``Controller.step`` with the desired values at ``k * control_dt`` ->
  the wheel torques held for ``n_substeps`` physics steps with the plant's height servo
  (``satyrr``: the knee / hip targets ``Controller.leg_targets``, set once a tick; ``wip``:
  ``Controller.height_force`` at every physics step); MuJoCo's ctrlrange clips as in MJX;
* after the tick: the errors against the desired values at ``(k + 1) * control_dt``,
  eq. (6)'s reward, and the env's fall rules (|pitch| > fall_pitch, torso top below
  fall_height from ``geom_xpos`` / ``geom_xmat``, |x_des - x| > max_position_error, a
  non-finite qpos). A trial stops at its fall; the fall's tick counts, as in
  :func:`hybrid_lmc_jax.evaluation.metrics.accumulate`.

Measurements use :func:`measure`, ``Satyrr.measure``'s own function in numpy float64. The MJX run is float32,
this one float64: expect agreement to a few percent, not bitwise.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from hybrid_lmc_jax import deploy
from hybrid_lmc_jax.envs import EnvConfig
from hybrid_lmc_jax.envs.reward import PITCH_BAND, POSITION_BAND
from hybrid_lmc_jax.evaluation.evaluate import (
    TRAJ_KEYS,
    EvalResult,
    case_gains,
    env_for,
    eval_env_config,
    reset_keys,
    trial_keys,
    trial_refs,
)
from hybrid_lmc_jax.evaluation.metrics import RunningErrors, finalize
from hybrid_lmc_jax.robot import PhysicalParams
from hybrid_lmc_jax.robot.model import measure_arrays


@dataclasses.dataclass(frozen=True)
class TrialDraws:
    """What the MJX evaluation draws for each trial, as numpy (trials, ...) arrays."""

    qpos0: np.ndarray  # (trials, nq) initial configuration (the drawn lean)
    lean: np.ndarray  # (trials,) rad
    x_des: np.ndarray  # (trials, T + 1) desired values at ticks 0..T
    xdot_des: np.ndarray
    yaw_des: np.ndarray
    yawdot_des: np.ndarray


def trial_draws(env, keys, n_steps: int, task_id: int) -> TrialDraws:
    """What the MJX evaluation of these trial keys draws (one jit, cached per env and
    length): the lean ``init_pitch * U(-1, 1)`` from ``k_pitch`` and the references of
    :func:`~hybrid_lmc_jax.evaluation.evaluate.trial_refs`, evaluated by
    ``env.reference`` at ticks 0..n_steps for task ``task_id``."""
    draw = _draw_fn(env, int(n_steps))
    qpos, lean, r = jax.device_get(draw(keys, jnp.int32(task_id)))
    b = lambda a: np.broadcast_to(np.asarray(a, np.float64), (len(lean), n_steps + 1))  # noqa: E731
    return TrialDraws(np.asarray(qpos, np.float64), np.asarray(lean, np.float64), b(r.x),
                      b(r.xdot), b(r.yaw), b(r.yawdot))


@functools.lru_cache(maxsize=32)
def _draw_fn(env, n_steps: int):
    cfg = env.config

    def one(key, ref, task_id):
        _, k_pitch = reset_keys(key)
        lean = cfg.init_pitch * jax.random.uniform(k_pitch, (), minval=-1.0, maxval=1.0)
        t = jnp.arange(n_steps + 1, dtype=jnp.float32) * jnp.float32(cfg.control_dt)
        r = env.reference(ref, task_id, t)
        return env.robot.init_qpos(lean), lean, r

    return jax.jit(lambda keys, task_id: jax.vmap(one, in_axes=(0, 0, None))(
        keys, trial_refs(env, keys), task_id))


def mj_model_for(robot, params: PhysicalParams) -> mujoco.MjModel:
    """A copy of ``robot.mj_model`` with ``Satyrr._param_fields`` written in."""
    m = copy.deepcopy(robot.mj_model)
    for name, value in robot.param_fields(params).items():
        getattr(m, name)[...] = np.asarray(value, np.float64)
    return m


def measure(robot, qpos: np.ndarray, qvel: np.ndarray) -> tuple[float, ...]:
    """``Satyrr.measure`` in numpy float64 (the same function, ``robot.model.measure_arrays``
    on numpy): (x, theta, xdot, thetadot, yaw, yawdot, height, heightdot)."""
    return tuple(float(v) for v in measure_arrays(robot.idx, np.asarray(qpos, np.float64),
                                                  np.asarray(qvel, np.float64), np))


def torso_top_z(robot, data: mujoco.MjData) -> float:
    """``Satyrr.torso_top_z`` on MuJoCo data (geom_xmat is flattened row-major there)."""
    g = robot.idx.geom_torso
    return float(data.geom_xpos[g, 2] + robot.mj_model.geom_size[g, 2] * data.geom_xmat[g, 8])


def reward_eq6(x_des, x, theta, x_prev, theta_prev, k) -> float:
    """``envs.reward.reward_eq6`` in numpy (the same reading of eq. (6))."""
    ex, eth, ex_prev, eth_prev = x_des - x, -theta, x_des - x_prev, -theta_prev
    tracking = -np.sqrt((k[0] * ex) ** 2 + (k[1] * eth) ** 2)
    in_band = abs(ex) < POSITION_BAND and abs(eth) < PITCH_BAND
    improving = abs(ex) < abs(ex_prev) and abs(eth) < abs(eth_prev)
    return float(tracking + in_band + improving)


def _wrap(a):
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def run_trial(robot, model: mujoco.MjModel, ctl: deploy.Controller, cfg: EnvConfig,
              draws: TrialDraws, i: int, n_steps: int, record: bool):
    """One trial in MuJoCo: (squared-error sums (4,), alive ticks, fell, return, traj)."""
    idx, n_sub = robot.idx, cfg.n_substeps
    data = mujoco.MjData(model)
    data.qpos[:] = draws.qpos0[i]
    data.qvel[:] = 0.0
    ctl.reset()
    xd, vd, yd, yrd = draws.x_des[i], draws.xdot_des[i], draws.yaw_des[i], draws.yawdot_des[i]
    sq, alive, fell, ret = np.zeros(4), 0, 0.0, 0.0
    rows = []
    m = measure(robot, data.qpos, data.qvel)
    for k in range(n_steps):
        left, right = ctl.step(*m[:6], x_des=xd[k], xdot_des=vd[k], yaw_des=yd[k],
                               yawdot_des=yrd[k])
        tau_c = ctl.last["tau_c"]
        data.ctrl[idx.act_wheel_l], data.ctrl[idx.act_wheel_r] = left, right
        if robot.plant == "satyrr":  # the knee / hip servos' targets, once a tick
            data.ctrl[list(idx.act_legs)] = ctl.leg_targets(0.0)
        for _ in range(n_sub):
            if robot.plant == "wip":  # the slide's PD force, at the physics rate
                data.ctrl[idx.act_legs[0]] = ctl.height_force(data.qpos[idx.qpos_legs[0]],
                                                              data.qvel[idx.qvel_legs[0]])
            mujoco.mj_step(model, data)
        new = measure(robot, data.qpos, data.qvel)
        err = np.array([xd[k + 1] - new[0], vd[k + 1] - new[2], -new[1], _wrap(yd[k + 1] - new[4])])
        r = reward_eq6(xd[k + 1], new[0], new[1], m[0], m[1], cfg.reward_k)
        down = (abs(new[1]) > cfg.fall_pitch or torso_top_z(robot, data) < cfg.fall_height
                or abs(xd[k + 1] - new[0]) > cfg.max_position_error
                or not np.all(np.isfinite(data.qpos)))
        sq, alive, ret = sq + err**2, alive + 1, ret + r
        if record:
            rows.append((new[0], xd[k + 1], new[2], vd[k + 1], new[1], new[4], yd[k + 1], tau_c,
                         r, left, right))
        m = new
        if down:
            fell = 1.0
            break
    traj = None
    if record:
        arr = np.array(rows, np.float64)
        arr = np.concatenate([arr, np.repeat(arr[-1:], n_steps - len(arr), 0)])  # frozen tail
        traj = {key: arr[:, j] for j, key in enumerate(TRAJ_KEYS)}
    return sq, alive, fell, ret, traj


def controller_raw(raw: dict, gains=None, ensemble_only: bool | None = None) -> dict:
    """A copy of a policy file's entries with the LQR gain / ensemble_only replaced."""
    raw = dict(raw)
    if gains is not None:
        raw["lqr_K"] = np.asarray(gains, np.float64).reshape(4)
    if ensemble_only is not None:
        raw["ensemble_only"] = np.array(bool(ensemble_only))
    return raw


def lqr_raw(cfg: EnvConfig) -> dict:
    """The entries of an ``lqr`` policy file for ``cfg`` (exported to a temporary folder
    by ``export.export_policy``, then read back as a robot would)."""
    import os
    import tempfile

    from hybrid_lmc_jax.agents.policy import PolicySpec
    from hybrid_lmc_jax.export import export_policy
    from hybrid_lmc_jax.methods import METHODS

    with tempfile.TemporaryDirectory() as d:
        path = export_policy(os.path.join(d, "lqr.npz"), PolicySpec(METHODS["lqr"],
                                                                    action_scale=cfg.action_scale),
                             None, cfg, n_golden=1)
        return deploy.read_policy(path)


def evaluate_mujoco(env_config: EnvConfig, raw: dict, cases: Sequence[PhysicalParams],
                    trials: int = 5, seed: int = 0, gains=None, record: bool = False,
                    n_steps: int | None = None, task: str | None = None) -> EvalResult:
    """:func:`~hybrid_lmc_jax.evaluation.evaluate.evaluate_policy`'s result for the policy
    file entries ``raw`` run by ``deploy.Controller`` in MuJoCo (C engine, float64).

    env_config: the env whose rules and timing are mirrored (its lqr_in_loop must be the
    policy's); gains: K (4,) / (n_cases, 4) / None (the config's), written into the
    controller per case; task: which of the config's tasks (default its ``task``; a
    multi-task config mirrors :func:`~hybrid_lmc_jax.evaluation.evaluate.evaluate_tasks`).
    """
    cases = tuple(cases)
    if not cases:
        raise ValueError("need at least one physical case")
    cfg = eval_env_config(env_config)
    if bool(raw["lqr_in_loop"]) != cfg.lqr_in_loop:
        raise ValueError("the policy's lqr_in_loop differs from the env config's")
    env = env_for(cfg)
    robot = env.robot
    steps = env.episode_steps if n_steps is None else int(n_steps)
    g = case_gains(cfg, gains, len(cases))
    names = [t.name for t in env.tasks]
    task = cfg.task if task is None else task
    if task not in names:
        raise ValueError(f"task {task!r} is not one of the env's tasks {names}")
    task_id = names.index(task)
    draws = trial_draws(env, trial_keys(seed, trials), steps, task_id)
    shape = (len(cases), int(trials))
    sq, alive, fell, ret = np.zeros(shape + (4,)), np.zeros(shape), np.zeros(shape), np.zeros(shape)
    trajs = {k: np.zeros(shape + (steps,)) for k in TRAJ_KEYS} if record else None
    for c, params in enumerate(cases):
        model = mj_model_for(robot, params)
        ctl = deploy.Controller(controller_raw(raw, gains=g[c]), path="<eval>")
        for i in range(int(trials)):
            s, a, f, r, traj = run_trial(robot, model, ctl, cfg, draws, i, steps, record)
            sq[c, i], alive[c, i], fell[c, i], ret[c, i] = s, a, f, r
            if record:
                for k in TRAJ_KEYS:
                    trajs[k][c, i] = traj[k]
    tm = finalize(RunningErrors(sq, alive, fell, ret), steps)
    return EvalResult(cases, int(trials), int(seed), task, env.tasks[task_id].commands_yaw,
                      steps, cfg.control_dt, g, tm, alive, trajs)
