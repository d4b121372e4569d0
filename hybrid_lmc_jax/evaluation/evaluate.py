"""Evaluate one policy on physical cases x trials in ONE jitted, batched MJX call.

Batch layout: robot ``b = c * trials + i`` runs case ``c`` in trial ``i``. Trial ``i``'s
PRNG key is ``jax.random.split(PRNGKey(seed), trials)[i]`` for every case, so all cases see
the same initial leans and reference draws (the cases differ only in their physics), and
a case evaluated alone gives the numbers it gets in a batch with others.

The jitted rollout is cached per (env config, policy function, steps, record, batch size):
calling :func:`evaluate_policy` again with other cases, gains, parameters or seeds of the
same sizes reuses the compilation (the physical parameters, reference parameters, LQR
gains and network parameters are all data). :data:`TRACES` counts how often a rollout was
traced, which the tests use to prove that a sweep compiles once.

:func:`evaluate_tasks` runs several tasks in the same single call (the env's multi-task
mode: the task is per-robot data). Reference parameters are drawn here, from the trial
key exactly as ``SatyrrEnv.reset_with`` draws them (:func:`trial_refs`), for every task
from the same key: a task's numbers in a multi-task batch equal its own evaluation's.

Three ways to build the policy (see :func:`lqr_setup`, :func:`exported_setup`):

* method ``lqr``: :func:`hybrid_lmc_jax.evaluation.rollout.lqr_policy` (a = 0) on an env
  with ``lqr_in_loop=True``;
* an exported policy (:func:`hybrid_lmc_jax.export.load_policy`): the env config stored in
  the file, with the command's task / episode length overriding it, and the policy of
  ``LoadedPolicy.policy_fn()``, here written as :func:`exported_apply` with the observation
  normalization passed as data instead of closed over, so that several policy files of one
  spec share a compilation (same arithmetic: ``apply(actor, (obs - mean) / std, ...)``);
* any ``policy_apply(params, obs, tau_lqr, key)`` and its ``params``.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from hybrid_lmc_jax.agents.policy import PolicySpec, policy_apply
from hybrid_lmc_jax.envs import EnvConfig, SatyrrEnv
from hybrid_lmc_jax.evaluation.metrics import TrialMetrics, finalize, summarize
from hybrid_lmc_jax.evaluation.rollout import lqr_policy, make_rollout
from hybrid_lmc_jax.robot import PhysicalParams

TRACES = [0]
"""How many rollouts were traced (= compiled) in this process; ``TRACES[0]``."""

_RUNS: dict[tuple, Callable] = {}
_ENVS: dict[EnvConfig, SatyrrEnv] = {}
TRAJ_KEYS = ("x", "x_des", "xdot", "xdot_des", "theta", "yaw", "yaw_des", "tau_c", "reward",
             "tau_left", "tau_right")


@dataclasses.dataclass(frozen=True, eq=False)
class EvalResult:
    """Metrics of ``len(cases)`` cases x ``trials`` trials.

    metrics: per-trial :class:`TrialMetrics`, arrays of shape (n_cases, trials[, 4]).
    traj: with ``record``, per-tick env metrics ``{name: (n_cases, trials, T)}`` (ticks
        after a fall repeat the fallen state; :meth:`alive_mask` marks the counted ones).
    """

    cases: tuple[PhysicalParams, ...]
    trials: int
    seed: int
    task: str
    commands_yaw: bool
    episode_steps: int
    control_dt: float
    gains: np.ndarray  # (n_cases, 4)
    metrics: TrialMetrics
    alive_ticks: np.ndarray  # (n_cases, trials)
    traj: dict[str, np.ndarray] | None = None

    def summary(self, c: int) -> dict:
        """Case c: ``{"rmse": {...}, "fell", "lasted", "return"}``, means over trials."""
        tm = TrialMetrics(*(np.asarray(a)[c] for a in self.metrics))
        return summarize(tm, self.commands_yaw)

    @property
    def summaries(self) -> list[dict]:
        return [self.summary(c) for c in range(len(self.cases))]

    def alive_mask(self) -> np.ndarray:
        """(n_cases, trials, T) True where a tick counts (the trial had not fallen before)."""
        t = np.arange(self.episode_steps)
        return t[None, None, :] < self.alive_ticks[..., None]


# ----------------------------------------------------------------------------- building


def trial_keys(seed: int, trials: int) -> jax.Array:
    """(trials, 2) keys: trial i's initial lean and reference draw, the same for every case."""
    if trials < 1:
        raise ValueError(f"--trials must be >= 1, got {trials}")
    return jax.random.split(jax.random.PRNGKey(int(seed)), int(trials))


def eval_env_config(cfg: EnvConfig, **overrides) -> EnvConfig:
    """The env config of an evaluation: ``overrides`` applied, randomization off and the
    plant's nominal case (cases are passed per robot, so configs differing only there
    compile once)."""
    cfg = dataclasses.replace(cfg, **overrides)
    return dataclasses.replace(cfg, params=None, randomize=None)


def env_for(cfg: EnvConfig) -> SatyrrEnv:
    """A cached :class:`SatyrrEnv` per config (building the MJX model is not free)."""
    env = _ENVS.get(cfg)
    if env is None:
        env = _ENVS[cfg] = SatyrrEnv(cfg)
    return env


@functools.cache
def exported_apply(spec: PolicySpec):
    """``LoadedPolicy.policy_fn()`` with the normalization as data:
    ``(params = {actor, obs_mean, obs_std}, obs, tau_lqr, key) -> action``. One function
    object per spec, so policy files of one spec share their compilation."""
    apply = policy_apply(spec)

    def fn(params, obs, tau_lqr, key):
        return apply(params["actor"], (obs - params["obs_mean"]) / params["obs_std"], tau_lqr,
                     key)

    return fn


def exported_params(loaded) -> dict:
    """The ``params`` of :func:`exported_apply` for a :class:`~hybrid_lmc_jax.export.LoadedPolicy`."""
    return {"actor": loaded.actor_params, "obs_mean": jnp.asarray(loaded.obs_mean, jnp.float32),
            "obs_std": jnp.asarray(loaded.obs_std, jnp.float32)}


def lqr_setup(base: EnvConfig | None = None, **overrides):
    """(env config, policy_apply, params) of method ``lqr``: the LQR in the loop, a = 0."""
    cfg = eval_env_config(base or EnvConfig(), lqr_in_loop=True, **overrides)
    return cfg, lqr_policy, None


def exported_setup(loaded, ensemble_only: bool = False, **overrides):
    """(env config, policy_apply, params, spec) of an exported policy.

    The env config is the one stored in the file with ``overrides`` (task, episode_time,
    ...); the observation layout must match it (``export.check_layout``). ``ensemble_only``
    (BCF as its authors deploy it): the spec rebuilt with ``ensemble_only=True``, the fused
    methods only.
    """
    from hybrid_lmc_jax.export import check_layout

    spec = loaded.spec
    if ensemble_only:
        if spec.method.fusion != "fused":
            raise ValueError(f"--ensemble-only applies to the ensemble methods (bcf, "
                             f"hybrid_lmc), not {spec.method.name}")
        spec = dataclasses.replace(spec, ensemble_only=True)
    cfg = eval_env_config(loaded.env_config, **overrides)
    check_layout(loaded, cfg)
    return cfg, exported_apply(spec), exported_params(loaded), spec


def reset_keys(key) -> tuple[jax.Array, jax.Array]:
    """(k_ref, k_pitch) of one trial key: the keys ``SatyrrEnv.reset_with`` splits from the
    reset key that ``make_rollout`` splits from the trial key."""
    k_reset, _ = jax.random.split(key)
    k_ref, k_pitch = jax.random.split(k_reset)
    return k_ref, k_pitch


def trial_refs(env: SatyrrEnv, keys: jax.Array):
    """Batched reference parameters of the trials (pass them to the rollout).

    What ``reset_with`` itself draws from these keys (``SatyrrEnv.sample_refs``; in a
    multi-task env every task's draw from that same key, so a task's trials in a
    multi-task batch are the trials of the single-task evaluation of that task).
    """
    return jax.vmap(lambda key: env.sample_refs(reset_keys(key)[0]))(keys)


def _compiled(cfg: EnvConfig, apply: Callable, n_steps: int, record: bool, batch: int):
    key = (cfg, apply, n_steps, record, batch)
    fn = _RUNS.get(key)
    if fn is None:
        env = env_for(cfg)
        run = make_rollout(env, apply, n_steps, record)

        def counted(params, keys, phys, gains, task_id):
            TRACES[0] += 1  # runs at trace time only
            return run(params, keys, phys, trial_refs(env, keys), gains, task_id)

        fn = _RUNS[key] = jax.jit(counted)
    return fn


def case_gains(cfg: EnvConfig, gains, n_cases: int) -> np.ndarray:
    """(n_cases, 4) float32 LQR gains: the config's, one (4,) gain for every case, or one
    per case."""
    g = np.asarray(cfg.lqr_gains if gains is None else gains, np.float32)
    if g.shape == (4,):
        g = np.broadcast_to(g, (n_cases, 4))
    if g.shape != (n_cases, 4) or not np.all(np.isfinite(g)):
        raise ValueError(f"gains must be finite, shape (4,) or ({n_cases}, 4); got {g.shape}")
    return np.array(g)


def split_batch(tree, n_dev: int):
    """Pad the leading (batch) axis of every leaf to a multiple of ``n_dev`` (repeating the
    last entry) and lay it out across the first ``n_dev`` devices; (tree, padded size).
    Trials are independent, so each device rolls out its share with no communication."""
    b = jax.tree_util.tree_leaves(tree)[0].shape[0]
    if n_dev <= 1:
        return tree, b
    pad = -b % n_dev

    def grow(x):
        x = jnp.asarray(x)
        return jnp.concatenate([x, jnp.repeat(x[-1:], pad, axis=0)]) if pad else x

    mesh = jax.sharding.Mesh(np.asarray(jax.devices()[:n_dev]), ("d",))
    spec = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("d"))
    return jax.device_put(jax.tree_util.tree_map(grow, tree), spec), b + pad


def _run(cfg, apply, params, cases, trials, seed, gains, record, n_steps, task_ids,
         devices=None):
    """The one batched call over task_ids x cases x trials; per-task EvalResults, split
    across ``devices`` devices (default: all)."""
    cases = tuple(cases)
    if not cases:
        raise ValueError("need at least one physical case")
    env = env_for(cfg)
    steps = env.episode_steps if n_steps is None else int(n_steps)
    if steps < 1:
        raise ValueError(f"an evaluation needs at least one tick, got {steps}")
    n_tasks, n_cases, trials = len(task_ids), len(cases), int(trials)
    keys = trial_keys(seed, trials)
    g = case_gains(cfg, gains, n_cases)
    per_task = n_cases * trials
    phys = env.phys_batch([p for p in cases for _ in range(trials)] * n_tasks)
    all_keys = jnp.tile(keys, (n_tasks * n_cases, 1))
    all_gains = jnp.asarray(np.tile(np.repeat(g, trials, axis=0), (n_tasks, 1)))
    task_id = jnp.asarray(np.repeat(np.asarray(task_ids, np.int32), per_task))
    from hybrid_lmc_jax.training.sharding import resolve_devices

    n = n_tasks * per_task
    batch, padded = split_batch((all_keys, phys, all_gains, task_id), resolve_devices(devices))
    fn = _compiled(cfg, apply, steps, bool(record), padded)
    acc, traj = jax.device_get(fn(params, *batch))
    acc = jax.tree_util.tree_map(lambda x: x[:n], acc)
    if record:
        traj = {k: v[:, :n] for k, v in traj.items()}
    shape = (n_tasks, n_cases, trials)
    tm = finalize(acc, steps)
    tm = TrialMetrics(*(np.asarray(a).reshape(shape + np.shape(a)[1:]) for a in tm))
    alive = np.asarray(acc.alive_ticks).reshape(shape)
    if record:
        traj = {k: np.moveaxis(np.asarray(v), 0, -1).reshape(shape + (steps,))
                for k, v in traj.items()}
    out = []
    for j, t in enumerate(task_ids):
        task = env.tasks[t]
        out.append(EvalResult(
            cases, trials, int(seed), task.name, task.commands_yaw, steps, cfg.control_dt, g,
            TrialMetrics(*(a[j] for a in tm)), alive[j],
            {k: v[j] for k, v in traj.items()} if record else None))
    return out


def evaluate_policy(env_config: EnvConfig, policy_apply: Callable, params: Any,
                    cases: Sequence[PhysicalParams], trials: int = 5, seed: int = 0,
                    gains=None, record: bool = False, n_steps: int | None = None,
                    devices: int | None = None) -> EvalResult:
    """All ``trials`` x ``cases`` in one jitted batched rollout; per-case summaries.

    env_config: the env (its ``params`` / ``randomize`` are ignored: ``cases`` are used);
        its ``task`` is evaluated.
    policy_apply: ``(params, obs, tau_lqr, key) -> action (1,)`` for one robot (deterministic
        for evaluation); params: its parameters (data: not compiled in).
    gains: LQR gain K (4,) for every case, (n_cases, 4), or None (the config's).
    record: also return the per-tick metrics (memory n_cases x trials x T x 11 floats).
    n_steps: ticks per trial (default: the config's episode).
    devices: split the trials x cases across this many devices (default: all).
    """
    cfg = eval_env_config(env_config, tasks=())
    env = env_for(cfg)
    return _run(cfg, policy_apply, params, cases, trials, seed, gains, record, n_steps,
                [env.task_index], devices)[0]


def evaluate_tasks(env_config: EnvConfig, policy_apply: Callable, params: Any,
                   tasks: Sequence[str], cases: Sequence[PhysicalParams], trials: int = 5,
                   seed: int = 0, gains=None, record: bool = False,
                   n_steps: int | None = None, devices: int | None = None
                   ) -> dict[str, EvalResult]:
    """:func:`evaluate_policy` on several tasks in ONE batched call (tasks are data in a
    multi-task env); ``{task: EvalResult}``, each equal to that task's own evaluation."""
    tasks = tuple(dict.fromkeys(tasks))
    if not tasks:
        raise ValueError("need at least one task")
    cfg = eval_env_config(env_config, task=tasks[0], tasks=tasks if len(tasks) > 1 else ())
    res = _run(cfg, policy_apply, params, cases, trials, seed, gains, record, n_steps,
               list(range(len(tasks))), devices)
    return dict(zip(tasks, res, strict=True))


def case_record(params: PhysicalParams, summary: dict) -> dict:
    """``{"params": {mass, gear, friction, com}, "rmse": ..., "fell", "lasted"}``."""
    return {"params": params.as_dict(), "rmse": summary["rmse"], "fell": summary["fell"],
            "lasted": summary["lasted"]}
