"""The SATYRR environment, on brax's environment API, stepping MJX directly.

``SatyrrEnv.reset(key) -> State`` and ``SatyrrEnv.step(State, action) -> State`` follow
``brax.envs.base.Env`` (fields obs / reward / done / metrics / info, ``pipeline_state``
is the ``mjx.Data``), and the env is registered as ``"satyrr"``, so brax's own trainers
run on it unchanged.

Timing: physics at ``sim.timestep`` (2 ms), control at ``control_dt`` (10 ms, 100 Hz):
the wheel torque of a tick is held over ``control_dt / timestep`` physics steps, while the
height PD servoes the torso at every physics step; the yaw PD runs at the control rate.

Action: one number in [-1, 1], a normalized total wheel torque; the env executes
``tau_phi = action_scale * a`` (N m), plus the LQR's torque when ``lqr_in_loop``
(residual methods, eq. (2)): ``tau_c = tau_LQR + tau_phi``. The LQR torque for the
current state, which fusion methods need before they act, is ``state.info["tau_lqr"]``.

Termination (a fall: learners must not bootstrap through it): |pitch| > ``fall_pitch``, or
the torso's top below ``fall_height`` (body on the floor), or the position error above
``max_position_error`` (runaway). Truncation (time limit: learners bootstrap through it):
``episode_time`` reached without a fall; it is ``info["truncation"]``, and ``done`` stays
0 for it, as brax's ``EpisodeWrapper`` expects.

Domain randomization: every instance carries its own physical parameters in
``info["phys"]``, drawn at every reset from ``randomize`` ranges (or fixed to ``params``,
by default the plant's nominal robot),
and written into the MJX model inside ``step`` (no recompilation, any batch size), as are
the LQR gains ``info["K"]`` (so Table IV's gain study is a batch, not a recompile).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State

from hybrid_lmc_jax.control import Desired, controller, default_gains
from hybrid_lmc_jax.control.lqr import PAPER_K
from hybrid_lmc_jax.envs.dynamics import control_step
from hybrid_lmc_jax.envs.observation import full_observation, mask_indices, push
from hybrid_lmc_jax.envs.references import make_task
from hybrid_lmc_jax.envs.reward import REWARD_K, REWARD_TERMS, reward_terms_eq6
from hybrid_lmc_jax.robot import ParamBatch, ParamRanges, PhysicalParams, Satyrr, SimOptions
from hybrid_lmc_jax.robot import params as P


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Settings of the SATYRR env (RL hyperparameters live in the trainer's presets)."""

    task: str = "velocity"
    # Several tasks in one env (one program trains or evaluates them batched): each
    # instance carries a task index into ``tasks`` (default: just ``task``). Then
    # info["ref"] holds one reference draw per task, a tuple.
    tasks: tuple[str, ...] = ()
    episode_time: float = 10.0  # s
    control_dt: float = 0.01  # s (100 Hz)
    sim: SimOptions = SimOptions()
    action_scale: float = 1.0  # N m of total wheel torque per unit action (tanh bound)
    lqr_in_loop: bool = True  # residual: execute tau_LQR + tau_phi
    lqr_gains: tuple[float, float, float, float] = PAPER_K
    obs_mask: str = "full"  # full | no_history | no_torques | no_both (Table III)
    # Several observation masks in one env (Table III's ablations batched in one
    # program): the observation keeps all 15 entries and zeroes the dropped ones, the
    # mask chosen per instance by info["mask_id"], an index into ``obs_masks``. A network
    # on zeroed inputs computes what one without them does (their first-layer weights
    # get no gradient), up to the first layer's initialization scale (fan-in 15).
    obs_masks: tuple[str, ...] = ()
    # the robot's physical parameters (used when randomize is None, and on the axes that
    # randomize leaves fixed); None: the plant's nominal robot (``physical``)
    params: PhysicalParams | None = None
    randomize: ParamRanges | None = None
    init_pitch: float = 0.05  # rad, initial lean drawn from U(-init_pitch, init_pitch)
    fall_pitch: float = 0.6  # rad
    fall_height: float = 0.15  # m, torso top above the floor
    max_position_error: float = 3.0  # m
    reward_k: tuple[float, float] = REWARD_K

    @property
    def plant(self) -> str:
        return self.sim.plant

    @property
    def physical(self) -> PhysicalParams:
        """``params``, or the plant's nominal robot where it is None."""
        return P.nominal(self.sim.plant) if self.params is None else self.params

    @property
    def n_substeps(self) -> int:
        n = round(self.control_dt / self.sim.timestep)
        if n < 1 or abs(n * self.sim.timestep - self.control_dt) > 1e-9:
            raise ValueError(f"control_dt={self.control_dt} must be a multiple of the physics "
                             f"timestep {self.sim.timestep}")
        return n

    @property
    def episode_steps(self) -> int:
        return int(round(self.episode_time / self.control_dt))


def _config_from_kwargs(config: EnvConfig | None, kwargs: dict[str, Any]) -> EnvConfig:
    config = EnvConfig() if config is None else config
    names = {f.name for f in dataclasses.fields(EnvConfig)}
    unknown = sorted(set(kwargs) - names)
    if unknown:
        raise ValueError(f"unknown env option(s) {', '.join(unknown)}; known: {', '.join(sorted(names))}")
    return dataclasses.replace(config, **kwargs)


class SatyrrEnv(Env):
    """SATYRR on MJX with the model-based controller in the loop (brax Env API)."""

    def __init__(self, config: EnvConfig | None = None, **kwargs):
        self.config = cfg = _config_from_kwargs(config, kwargs)
        self.robot = Satyrr(cfg.sim)
        self.task = make_task(cfg.task, cfg.episode_time)
        names = cfg.tasks or (cfg.task,)
        if cfg.task not in names:
            raise ValueError(f"task {cfg.task!r} must be one of tasks {names}")
        self.tasks = tuple(make_task(n, cfg.episode_time) for n in names)
        self.task_index = names.index(cfg.task)
        self.multi_task = len(self.tasks) > 1
        self.obs_index = mask_indices(cfg.obs_mask)
        self.multi_mask = len(cfg.obs_masks) > 0
        if self.multi_mask:
            if cfg.obs_mask not in cfg.obs_masks:
                raise ValueError(f"obs_mask {cfg.obs_mask!r} must be one of obs_masks "
                                 f"{cfg.obs_masks}")
            keep = np.zeros((len(cfg.obs_masks), 15), np.float32)
            for i, name in enumerate(cfg.obs_masks):
                keep[i, mask_indices(name)] = 1.0
            self._keep = keep
            self.obs_index = np.arange(15, dtype=np.int32)
        self.mask_index = cfg.obs_masks.index(cfg.obs_mask) if self.multi_mask else 0
        self.n_substeps = cfg.n_substeps
        self.episode_steps = cfg.episode_steps
        base = default_gains(cfg.lqr_gains)
        self._pd_gains = base._replace(K=None)
        self._phys_lo, self._phys_hi = P.bounds(cfg.physical, cfg.randomize)

    # ------------------------------------------------------------------ brax API
    @property
    def observation_size(self) -> int:
        return int(self.obs_index.shape[0])

    @property
    def action_size(self) -> int:
        return 1

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def dt(self) -> float:
        return self.config.control_dt

    @property
    def unwrapped(self) -> SatyrrEnv:
        return self

    def reset(self, rng: jax.Array) -> State:
        k_phys, k_rest = jax.random.split(rng)
        return self.reset_with(k_rest, P.draw(k_phys, self._phys_lo, self._phys_hi))

    def reset_with(self, rng: jax.Array, phys: ParamBatch, ref_params=None, gains=None,
                   task_id=None, lqr_on=None, mask_id=None, start_tick=None) -> State:
        """Reset with given physical parameters (scalars), and optionally given reference
        parameters, LQR gains K (4,), task index (into ``config.tasks``), whether the
        LQR torque is executed (``lqr_on``, default ``config.lqr_in_loop``) and the
        observation mask index (into ``config.obs_masks``); what is not given is drawn /
        the configured one.

        ``start_tick`` (int, may be traced): begin the episode that many ticks into its
        reference, on it (reference state initialization): the robot starts at x_des,
        rolling at xdot_des along yaw_des, and the episode ends at the usual time limit,
        so it is shorter. None (default): tick 0, at rest at x = 0."""
        k_ref, k_pitch = jax.random.split(rng)
        ref = self.sample_refs(k_ref) if ref_params is None else ref_params
        K = jnp.asarray(self.config.lqr_gains if gains is None else gains, jnp.float32)
        task_id = jnp.asarray(self.task_index if task_id is None else task_id, jnp.int32)
        mask_id = jnp.asarray(self.mask_index if mask_id is None else mask_id, jnp.int32)
        lqr_on = jnp.asarray(self.config.lqr_in_loop if lqr_on is None else lqr_on,
                             jnp.float32)
        pitch0 = self.config.init_pitch * jax.random.uniform(k_pitch, (), minval=-1.0, maxval=1.0)
        model = self.robot.apply_params(*phys)
        t0 = jnp.zeros((), jnp.int32) if start_tick is None else jnp.asarray(start_tick,
                                                                            jnp.int32)
        des = self._desired(ref, task_id, t0 * self.config.control_dt)
        if start_tick is None:
            data = self.robot.init_data(model, pitch=pitch0, forward=False)
        else:
            data = self.robot.init_data(model, pitch=pitch0, x=des.q[0], yaw=des.yaw,
                                        qvel=self.robot.rolling_qvel(des.q[2], des.yaw),
                                        forward=False)
        meas = self.robot.measure(data)
        tau_lqr = controller(meas, des, self._gains(K)).tau_lqr
        ex = des.q[0] - meas.x
        info = {
            "phys": ParamBatch(*(jnp.asarray(p, jnp.float32) for p in phys)),
            "ref": ref,
            "K": K,
            "task_id": task_id,
            "mask_id": mask_id,
            "lqr_on": lqr_on,
            "t": t0,
            "prev_tau": jnp.zeros(3, jnp.float32),
            "x_err_hist": jnp.full(3, ex, jnp.float32),
            "xdot_hist": jnp.full(3, meas.xdot, jnp.float32),
            "tau_lqr": tau_lqr,
            "truncation": jnp.zeros((), jnp.float32),
            "fell": jnp.zeros((), jnp.float32),
        }
        obs = self._observe(meas, des, info)
        zero = jnp.zeros((), jnp.float32)
        metrics = self._metrics(meas, des, zero, zero, zero, zero, (zero,) * 3, zero)
        return State(data, obs, zero, zero, metrics, info)

    def step(self, state: State, action: jax.Array) -> State:
        """One control tick (``n_substeps`` MJX steps under the controller of eq. (1)).
        Jitted per config and input shapes (:func:`_step_program`), so the programs that
        step an env of one config (a training's chunk, its evaluations, an experiment's
        evaluation grids) trace the MJX step once between them, not once each."""
        return _step_program(self, state, action)

    def __eq__(self, other) -> bool:  # everything an env holds derives from its config
        return type(other) is type(self) and other.config == self.config

    def __hash__(self) -> int:
        return hash((type(self), self.config))

    def _step(self, state: State, action: jax.Array) -> State:
        cfg, info = self.config, state.info
        model = self.robot.apply_params(*info["phys"])
        gains = self._gains(info["K"])
        meas = self.robot.measure(state.pipeline_state)
        des = self._desired(info["ref"], info["task_id"], info["t"] * cfg.control_dt)
        tau_phi = cfg.action_scale * jnp.clip(jnp.reshape(action, (-1,))[0], -1.0, 1.0)
        w = controller(meas, des, gains, tau_extra=tau_phi, use_lqr=info["lqr_on"] > 0)
        data = control_step(self.robot, model, state.pipeline_state, w.left, w.right, des,
                            gains, self.n_substeps)
        t = info["t"] + 1
        new = self.robot.measure(data)
        des_new = self._desired(info["ref"], info["task_id"], t * cfg.control_dt)
        # eq. (6): err' compares the previous tick's state (meas) with the new target
        terms = reward_terms_eq6(des_new.q[0], new.x, new.theta, meas.x, meas.theta,
                                 cfg.reward_k)
        reward = terms[0] + terms[1] + terms[2]  # reward_eq6, its terms kept for metrics
        fell = self._fell(data, new, des_new)
        trunc = jnp.where((t >= self.episode_steps) & (fell == 0), 1.0, 0.0)
        ex = des_new.q[0] - new.x
        info = {
            **info,
            "t": t,
            "prev_tau": jnp.stack([w.tau_lqr, tau_phi, w.tau_c]).astype(jnp.float32),
            "x_err_hist": push(info["x_err_hist"], ex),
            "xdot_hist": push(info["xdot_hist"], new.xdot),
            "tau_lqr": controller(new, des_new, gains).tau_lqr,
            "truncation": trunc.astype(jnp.float32),
            "fell": fell,
        }
        obs = self._observe(new, des_new, info)
        metrics = self._metrics(new, des_new, w.tau_c, reward, w.left, w.right, terms,
                                tau_phi)
        return state.replace(pipeline_state=data, obs=obs, reward=reward.astype(jnp.float32),
                             done=fell, metrics=metrics, info=info)

    # ------------------------------------------------------------------ pieces
    def _gains(self, K):
        return self._pd_gains._replace(K=K)

    def sample_refs(self, key):
        """The reference parameters a reset draws from ``key``: one task's, or in a
        multi-task env a tuple of every task's, all drawn from the same key (an instance
        runs one of them), so a task's references do not depend on which other tasks the
        env holds: a trial key gives the same velocity profile in a one-task env as in
        Table II's three-task one."""
        if not self.multi_task:
            return self.task.sample(key)
        return tuple(task.sample(key) for task in self.tasks)

    def reference(self, ref_params, task_id, t):
        """The desired values (references.Reference) of an instance at time t (s)."""
        t = jnp.asarray(t, jnp.float32)
        if not self.multi_task:
            return self.task(ref_params, t)
        refs = [task(p, t) for task, p in zip(self.tasks, ref_params, strict=True)]
        return jax.tree_util.tree_map(
            lambda *xs: jnp.select([task_id == i for i in range(len(xs))], list(xs)), *refs)

    def _desired(self, ref_params, task_id, t) -> Desired:
        r = self.reference(ref_params, task_id, t)
        z = jnp.zeros((), jnp.float32)
        q = jnp.stack([r.x, z, r.xdot, z]).astype(jnp.float32)
        return Desired(q, r.yaw, r.yawdot, z)

    def _observe(self, meas, des: Desired, info) -> jax.Array:
        s = full_observation(meas.q, info["prev_tau"], des.q[0], info["x_err_hist"],
                             info["xdot_hist"])
        if self.multi_mask:
            return s * jnp.asarray(self._keep)[info["mask_id"]]
        return s[self.obs_index]

    def _fell(self, data, meas, des: Desired) -> jax.Array:
        cfg = self.config
        low = self.robot.torso_top_z(data) < cfg.fall_height
        fell = (jnp.abs(meas.theta) > cfg.fall_pitch) | low
        fell = fell | (jnp.abs(des.q[0] - meas.x) > cfg.max_position_error)
        fell = fell | ~jnp.all(jnp.isfinite(data.qpos))
        return fell.astype(jnp.float32)

    @staticmethod
    def _metrics(meas, des: Desired, tau_c, reward, left, right, terms, tau_phi
                 ) -> dict[str, jax.Array]:
        """The tick's metrics: the state against its targets, the torques (tau_phi: the
        learned torque executed, eq. (2)), eq. (6)'s reward and its three terms
        (``reward_tracking``, ``reward_in_band``, ``reward_improving``: they sum to it)."""
        f = jnp.float32
        parts = {f"reward_{n}": jnp.asarray(v, f) for n, v in zip(REWARD_TERMS, terms,
                                                                   strict=True)}
        return {
            "x": meas.x.astype(f), "x_des": des.q[0], "xdot": meas.xdot.astype(f),
            "xdot_des": des.q[2], "theta": meas.theta.astype(f), "yaw": meas.yaw.astype(f),
            "yaw_des": jnp.asarray(des.yaw, f), "tau_c": jnp.asarray(tau_c, f),
            "reward": jnp.asarray(reward, f), "tau_left": jnp.asarray(left, f),
            "tau_right": jnp.asarray(right, f), "tau_phi": jnp.asarray(tau_phi, f), **parts,
        }

    def phys_batch(self, params: list[PhysicalParams]) -> ParamBatch:
        """Validated physical parameter sets as a ParamBatch for ``vmap(reset_with)``."""
        return P.as_batch(params)


# the env is static (hashed by its config): a nested jit, inlined by XLA, so a program
# compiles as without it; what it saves is the trace (about 1 s on a CPU) of every program
# after the first that steps an env of the same config
_step_program = jax.jit(lambda env, state, action: env._step(state, action), static_argnums=0)
