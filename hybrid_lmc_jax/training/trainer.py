"""The scan-based trainer: ``make_train(cfg)`` for any of the seven methods.

One *iteration* collects ``collect_steps`` ticks in ``num_envs`` parallel envs (acting with
the method's behaviour policy, :mod:`hybrid_lmc_jax.agents.policy`), inserts them into the
shared device replay buffer, and runs ``grad_steps`` gradient steps of every member (a
``lax.scan``, :mod:`hybrid_lmc_jax.training.update`; each member draws its own minibatch
with its own key, vmapped). A *chunk* is ``iters_per_chunk`` iterations inside one
``lax.scan``, jitted once; between chunks the host shows progress, evaluates, logs and
checkpoints (:mod:`hybrid_lmc_jax.training.loop`); the evaluation and the best model are
:mod:`hybrid_lmc_jax.training.selection`'s.

Everything a run depends on is data in :class:`TrainState` - the agents, the buffer, the
env states, the RNG, counters, and the run's physical-parameter range ``phys_lo/phys_hi``
(a fixed case has lo = hi) - so runs (seeds x cases) are a ``vmap`` of the same program.

Resets: envs that fall or reach the time limit restart from a pool of fresh resets drawn
at the start of each iteration (new physical parameters, reference and initial lean). An
env that ends twice within one iteration restarts from the same pool entry both times
(only possible when ``collect_steps`` exceeds the shortest episode).

Staggered first episodes (``stagger``, on by default): if all envs started at t = 0 they
would stay in lockstep through fixed-length episodes, and a run of fewer ticks per env
than an episode would never see the episode's end: 512 envs x 250,000 env steps is 488
ticks per env, so no transition after t = 4.9 s of a 10 s episode would reach the buffer.
Each env's first episode therefore starts at a tick drawn uniformly in [0, episode
ticks), on its reference (``SatyrrEnv.reset_with(start_tick=...)``: at x_des, rolling at
xdot_des), and ends at the usual time limit; later episodes start at t = 0, out of phase.
Only episodes that started at t = 0 count in the episode statistics (falls: all).

Algorithm 1's "Select a single agent randomly among M policies" is read two ways, chosen
by ``agent_selection``: ``"all"`` (default, as the BCF authors' code does): every member
updates on its own minibatch at every gradient step; ``"random_one"``: at each iteration
one member, drawn uniformly, updates and the others keep their parameters. In both, all
members act together through the fused policy, as Algorithm 1's inner loop says.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from hybrid_lmc_jax.agents import ensemble_init
from hybrid_lmc_jax.agents.learners import config_of, configs_of, learner_of
from hybrid_lmc_jax.agents.obs_norm import normalize, stats_init, stats_update
from hybrid_lmc_jax.agents.policy import PolicySpec, act, prior_mean
from hybrid_lmc_jax.agents.sac import Transition
from hybrid_lmc_jax.envs import SatyrrEnv
from hybrid_lmc_jax.methods import Method, get_method
from hybrid_lmc_jax.robot.params import bounds as param_bounds
from hybrid_lmc_jax.robot.params import draw as draw_params
from hybrid_lmc_jax.training.buffer import (
    BufferState,
    buffer_init,
    buffer_insert,
)
from hybrid_lmc_jax.training.eval_lanes import (
    LaneSchedule,
    lanes_act,
    lanes_advance,
    lanes_begin,
    lanes_init,
    lanes_result,
    lanes_ticks,
    schedule_of,
    step_with_lanes,
)
from hybrid_lmc_jax.training.selection import eval_rollout, eval_trials, make_evaluate, raw_actor
from hybrid_lmc_jax.training.train_config import (  # noqa: F401  (TrainConfig re-exported)
    TrainConfig,
    resolved_prior_units,
)
from hybrid_lmc_jax.training.update import (  # noqa: F401  (update_phase, over_members re-exported)
    over_members,
    update_phase,
    zero_update_metrics,
)


class Sizes(NamedTuple):
    """Sizes derived from a TrainConfig (never written back into it), and the device
    layout of the minibatches (see training.sharding.state_sharding)."""

    members: int
    steps_per_iter: int
    iterations: int
    chunks: int
    obs_dim: int
    act_dim: int
    # sharding of the sampled minibatches (G, M, B, ...) when the envs are split across
    # devices: the batch axis B is split too, so every device computes the gradients of
    # its part of each member's minibatch and XLA all-reduces them (data parallelism)
    batch_sharding: Any = None
    # the evaluation lanes' schedule when ``TrainConfig.eval_in_chunk`` (training/eval_lanes.py)
    lanes: LaneSchedule | None = None


@struct.dataclass
class TrainState:
    agent: Any  # SACState / DDPGState with a leading member axis (M, ...)
    buffer: BufferState
    env_state: Any  # brax State batched over num_envs
    key: jax.Array
    iteration: jax.Array  # int32
    env_steps: jax.Array  # int32
    ep_return: jax.Array  # (num_envs,) running return of each env's episode
    ep_length: jax.Array  # (num_envs,)
    phys_lo: jax.Array  # (5,) over robot.params.AXES
    phys_hi: jax.Array  # (5,)
    task_id: jax.Array  # int32: the run's task, an index into the env's tasks
    lqr_on: jax.Array  # float32: does the run's method execute tau_LQR (sac vs sac_lqr)
    mask_id: jax.Array  # int32: the run's observation mask, an index into env obs_masks
    # "we chose the best model from each method" (Experiments): the actor parameters of the
    # run's best evaluation so far (see selection.keep_best), its score and env steps
    best_actor: Any
    best_score: jax.Array  # float32, inf before the first evaluation
    best_env_steps: jax.Array  # int32
    # the running statistics of the observations (agents/obs_norm.py) when
    # ``TrainConfig.normalize_obs``, else None (no leaves: the state is as before)
    obs_stats: Any = None
    # the evaluations in flight (training/eval_lanes.py) when ``TrainConfig.eval_in_chunk``,
    # else None
    eval_lanes: Any = None


class Trainer(NamedTuple):
    """The pure functions of one configuration (jit them; vmap them over runs, except
    ``evaluate``, which takes the runs' axis itself)."""

    config: TrainConfig
    sizes: Sizes
    method: Method
    spec: PolicySpec
    env: SatyrrEnv
    init: Any  # (key, phys_lo, phys_hi, task_id, lqr_on, mask_id) -> TrainState
    chunk: Any  # TrainState -> (TrainState, metrics)
    # (params, phys_lo, phys_hi, task_id, lqr_on, mask_id, key), each with a leading runs
    # axis -> RunningErrors (runs, trials): selection.make_evaluate
    evaluate: Any
    # eval_in_chunk: TrainState -> (TrainState, LaneResult), a chunk's evaluation ticks
    # without its training (what ends the evaluations in flight); else None
    finish_evals: Any = None


def resolved_members(cfg: TrainConfig) -> int:
    """The ensemble size M of ``cfg`` (its ``members``, else the method's default)."""
    return cfg.members or max(get_method(cfg.method).members, 1)


def sizes_of(cfg: TrainConfig, env: SatyrrEnv) -> Sizes:
    members = resolved_members(cfg)
    per_iter = cfg.num_envs * cfg.collect_steps
    iterations = max(1, -(-cfg.total_steps // per_iter))
    chunks = max(1, -(-iterations // cfg.iters_per_chunk))
    lanes = (schedule_of(cfg.iters_per_chunk, cfg.collect_steps, cfg.eval_every,
                         env.episode_steps) if cfg.eval_in_chunk else None)
    return Sizes(members, per_iter, chunks * cfg.iters_per_chunk, chunks,
                 env.observation_size, env.action_size, lanes=lanes)


def env_for(cfg: TrainConfig) -> SatyrrEnv:
    """The training env: the method decides whether the LQR is in the loop."""
    m = get_method(cfg.method)
    return SatyrrEnv(dataclasses.replace(cfg.env, lqr_in_loop=m.lqr_in_loop))


def spec_for(cfg: TrainConfig, env: SatyrrEnv) -> PolicySpec:
    units = resolved_prior_units(cfg)
    prior = cfg.env.sim.wheel_torque_limit if units == "torque_limit" else None
    return PolicySpec(get_method(cfg.method), action_scale=cfg.env.action_scale,
                      sigma_h2=cfg.sigma_h2, ensemble_only=False, act_dim=env.action_size,
                      prior_scale=prior, **configs_of(cfg))


# ----------------------------------------------------------------------------- init
def _agent_init(cfg: TrainConfig, sz: Sizes, key):
    # the method's learner (agents/learners.py); the LQR gets a never trained stub
    learner = learner_of(get_method(cfg.method))
    fn = functools.partial(learner.init, config_of(cfg, learner), obs_dim=sz.obs_dim,
                           act_dim=sz.act_dim)
    return ensemble_init(fn, key, sz.members)


def _example_transition(cfg: TrainConfig, sz: Sizes) -> Transition:
    z = jnp.zeros((), jnp.float32)
    mu_h = jnp.zeros(sz.act_dim) if cfg.actor_loss_at == "fused" else None
    return Transition(jnp.zeros(sz.obs_dim), jnp.zeros(sz.act_dim), z, jnp.zeros(sz.obs_dim), z,
                      mu_h, mu_h)


def _reset_pool(env, key, lo, hi, n, task_id, lqr_on, mask_id, stagger=False):
    """n fresh resets; ``stagger``: each starts at its own uniform tick (the first
    episodes, module docstring)."""
    k_phys, k_reset = jax.random.split(key)
    ticks = (jax.random.randint(jax.random.fold_in(k_reset, 1), (n,), 0, env.episode_steps,
                                jnp.int32) if stagger else None)  # None: tick 0, at rest

    def reset(k, p, t):
        return env.reset_with(k, p, None, None, task_id, lqr_on, mask_id, start_tick=t)

    return jax.vmap(reset)(jax.random.split(k_reset, n), draw_params(k_phys, lo, hi, n), ticks)


def init_state(cfg: TrainConfig, env, sz: Sizes, key, phys_lo, phys_hi, task_id,
               lqr_on, mask_id=0, eval_key=None) -> TrainState:
    """A run's first state; ``eval_key``: its evaluation key (the one ``evaluate`` is
    given), needed by the evaluation lanes (``eval_in_chunk``) only."""
    k_agent, k_env, k_run = jax.random.split(key, 3)
    lo, hi = jnp.asarray(phys_lo, jnp.float32), jnp.asarray(phys_hi, jnp.float32)
    task_id, lqr_on = jnp.asarray(task_id, jnp.int32), jnp.asarray(lqr_on, jnp.float32)
    mask_id = jnp.asarray(mask_id, jnp.int32)
    n = cfg.num_envs
    agent = _agent_init(cfg, sz, k_agent)
    return TrainState(
        agent=agent,
        buffer=buffer_init(_example_transition(cfg, sz), cfg.buffer_size),
        env_state=_reset_pool(env, k_env, lo, hi, n, task_id, lqr_on, mask_id, cfg.stagger),
        key=k_run,
        iteration=jnp.zeros((), jnp.int32),
        env_steps=jnp.zeros((), jnp.int32),
        ep_return=jnp.zeros((n,), jnp.float32),
        ep_length=jnp.zeros((n,), jnp.float32),
        phys_lo=lo,
        phys_hi=hi,
        task_id=task_id,
        lqr_on=lqr_on,
        mask_id=mask_id,
        best_actor=agent.actor_params,
        best_score=jnp.asarray(jnp.inf, jnp.float32),
        best_env_steps=jnp.zeros((), jnp.int32),
        obs_stats=stats_init(sz.obs_dim) if cfg.normalize_obs else None,
        eval_lanes=None if sz.lanes is None else _lanes_init(
            cfg, env, sz, agent.actor_params, lo, hi, task_id, lqr_on, mask_id, eval_key),
    )


def _lanes_init(cfg, env, sz, actor, lo, hi, task_id, lqr_on, mask_id, eval_key):
    if eval_key is None:
        raise ValueError("eval_in_chunk: init needs the run's evaluation key (eval_key)")
    rollout = eval_rollout(env, spec_for(cfg, env))
    start = rollout.start(actor, *eval_trials(cfg.eval_trials, lo, hi, task_id, lqr_on,
                                              mask_id, eval_key))
    return lanes_init(start, actor, sz.lanes.slots)


# ----------------------------------------------------------------------------- collect
def _select_envs(mask, a, b):
    """Per env: ``a`` where mask else ``b`` (mask (N,), leaves (N, ...))."""
    def pick(x, y):
        return jnp.where(jnp.reshape(mask, mask.shape + (1,) * (x.ndim - 1)) > 0, x, y)

    return jax.tree_util.tree_map(pick, a, b)


class _Tick(NamedTuple):
    transition: Transition
    reward: jax.Array
    var_pi: jax.Array
    ended_return: jax.Array  # sum of returns of episodes that ended this tick
    ended: jax.Array  # number of episodes that ended
    fell: jax.Array  # number of falls


def collect_tick(spec: PolicySpec, env, actor_params, pool, carry, key, store_prior=False,
                 obs_stats=None):
    """One tick of all envs; ``store_prior``: the transitions carry mu_H of s and s' (the
    ``fused`` reading of the losses); ``obs_stats``: the actors act on normalised
    observations (the transitions keep the raw ones)."""
    a, var_pi = _behaviour(spec, actor_params, carry[0], key, obs_stats)
    nxt = jax.vmap(env.step)(carry[0], a)
    return _after_step(spec, pool, carry, a, var_pi, nxt, store_prior)


def collect_tick_with_lanes(spec: PolicySpec, env, rollout, actor_params, pool, carry, key,
                            store_prior=False, obs_stats=None):
    """:func:`collect_tick` with one evaluation tick of the evaluation lanes (carry: the
    envs' carry and the EvalLanes), stepped in the same ``env.step``."""
    envs, lanes = carry
    a, var_pi = _behaviour(spec, actor_params, envs[0], key, obs_stats)
    a_eval, fusion, keys = lanes_act(rollout, lanes)
    nxt, nxt_eval = step_with_lanes(env, envs[0], a, lanes.trials.state, a_eval)
    envs, tick = _after_step(spec, pool, envs, a, var_pi, nxt, store_prior)
    return (envs, lanes_advance(rollout, lanes, nxt_eval, fusion, keys)), tick


def _behaviour(spec: PolicySpec, actor_params, st, key, obs_stats):
    """The behaviour policy's actions and var_Pi in every env."""
    keys = jax.random.split(key, st.obs.shape[0])
    return jax.vmap(act, in_axes=(None, None, 0, 0, 0))(
        spec, actor_params, normalize(obs_stats, st.obs), st.info["tau_lqr"], keys)


def _after_step(spec: PolicySpec, pool, carry, a, var_pi, nxt, store_prior):
    """A tick's transitions and statistics from the envs' next states; ended envs reset."""
    st, ep_ret, ep_len = carry
    prior = ((prior_mean(spec, st.info["tau_lqr"]), prior_mean(spec, nxt.info["tau_lqr"]))
             if store_prior else (None, None))
    tr = Transition(st.obs, a, nxt.reward, nxt.obs, 1.0 - nxt.done, *prior)
    end = jnp.maximum(nxt.done, nxt.info["truncation"])  # a fall or the time limit
    ret = ep_ret + nxt.reward
    # counted: episodes that started at t = 0 (not a staggered first one)
    whole = end * (nxt.info["t"].astype(jnp.float32) == ep_len + 1.0)
    tick = _Tick(tr, jnp.mean(nxt.reward), jnp.mean(var_pi), jnp.sum(whole * ret),
                 jnp.sum(whole), jnp.sum(nxt.done))
    st = _select_envs(end, pool, nxt)
    carry = (st, jnp.where(end > 0, 0.0, ret), jnp.where(end > 0, 0.0, ep_len + 1.0))
    return carry, tick


# ----------------------------------------------------------------------------- iteration
def iteration(cfg: TrainConfig, sz: Sizes, spec: PolicySpec, env, ts: TrainState, _):
    """One iteration: :func:`collect_phase`, then :func:`learn_phase` with its key."""
    ts, k_upd, collected = collect_phase(cfg, sz, spec, env, ts)
    ts, upd_metrics = learn_phase(cfg, sz, ts, k_upd)
    return ts, {**collected, **upd_metrics}


def collect_phase(cfg: TrainConfig, sz: Sizes, spec: PolicySpec, env, ts: TrainState):
    """An iteration's collection: ``collect_steps`` ticks of every env into the replay
    buffer (resets from a fresh pool). Returns (state, the key of the iteration's update,
    the collection metrics); the state's key, counters and buffer are advanced."""
    key, k_pool, k_collect, k_upd = jax.random.split(ts.key, 4)
    pool = _reset_pool(env, k_pool, ts.phys_lo, ts.phys_hi, cfg.num_envs, ts.task_id,
                       ts.lqr_on, ts.mask_id)
    (env_state, ep_ret, ep_len), lanes, ticks = _collect(cfg, sz, spec, env, ts, pool,
                                                         k_collect)
    flat = jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), ticks.transition)
    obs_stats = None if ts.obs_stats is None else stats_update(ts.obs_stats, flat.obs)
    metrics = {
        "reward": jnp.mean(ticks.reward),
        "var_pi": jnp.mean(ticks.var_pi),
        "ended_return": jnp.sum(ticks.ended_return),
        "episodes": jnp.sum(ticks.ended),
        "falls": jnp.sum(ticks.fell),
    }
    ts = ts.replace(buffer=buffer_insert(ts.buffer, flat), env_state=env_state, key=key,
                    iteration=ts.iteration + 1, env_steps=ts.env_steps + sz.steps_per_iter,
                    ep_return=ep_ret, ep_length=ep_len, obs_stats=obs_stats,
                    eval_lanes=lanes)
    return ts, k_upd, metrics


def learn_phase(cfg: TrainConfig, sz: Sizes, ts: TrainState, k_upd):
    """An iteration's update (:func:`update_phase` with key ``k_upd``) once the method
    trains and the buffer holds ``warmup_steps`` (the state's env steps, this iteration's
    included); the update metrics are zeros, and ``learning`` 0, before that."""
    learn = get_method(cfg.method).trains & (ts.env_steps >= cfg.warmup_steps)
    upd = functools.partial(update_phase, cfg, sz)
    zero = functools.partial(zero_update_metrics, cfg, sz)
    agent, metrics = jax.lax.cond(
        learn, upd, lambda a, b, k, o: (a, zero(a, b, k, o)), ts.agent, ts.buffer, k_upd,
        ts.obs_stats)
    return ts.replace(agent=agent), {"learning": learn.astype(jnp.float32), **metrics}


def _collect(cfg: TrainConfig, sz: Sizes, spec: PolicySpec, env, ts: TrainState, pool, key):
    """An iteration's ``collect_steps`` ticks (a scan): (the envs' carry, the evaluation
    lanes after their ``per_iter`` ticks or None, the ticks)."""
    kw = dict(store_prior=cfg.actor_loss_at == "fused", obs_stats=ts.obs_stats)
    carry = (ts.env_state, ts.ep_return, ts.ep_length)
    keys = jax.random.split(key, cfg.collect_steps)
    lanes = ts.eval_lanes
    if lanes is not None and sz.lanes.shared:
        rollout = eval_rollout(env, spec)
        tick = functools.partial(collect_tick_with_lanes, spec, env, rollout,
                                 ts.agent.actor_params, pool, **kw)
        (carry, lanes), ticks = jax.lax.scan(tick, (carry, lanes), keys)
    else:
        tick = functools.partial(collect_tick, spec, env, ts.agent.actor_params, pool, **kw)
        carry, ticks = jax.lax.scan(tick, carry, keys)
    if lanes is not None:  # the evaluation ticks not stepped with the envs
        lanes = lanes_ticks(eval_rollout(env, spec), env, lanes,
                            sz.lanes.per_iter - sz.lanes.shared)
    return carry, lanes, ticks


_SUMMED = ("ended_return", "episodes", "falls")
_COLLECTED = ("reward", "var_pi", "learning")  # every iteration has them


def _reduce(metrics):
    """Chunk metrics: sums of counts; means of the collection metrics; the update
    metrics (losses, alpha, ...) averaged over the iterations that updated (0 when none
    did), so a chunk that ends the warm-up does not show its zeros."""
    w = metrics["learning"]
    n = jnp.maximum(jnp.sum(w), 1.0)

    def one(k, v):
        if k in _SUMMED:
            return jnp.sum(v)
        if k in _COLLECTED:
            return jnp.mean(v)
        return jnp.sum(v * w) / n

    return {k: one(k, v) for k, v in metrics.items()}


def sum_terms(metrics: dict) -> dict:
    """One iteration's terms of :func:`_reduce`'s sums (the chunk run as its phases adds
    them up, training/phases.py): the update metrics weighted by ``learning``, and
    ``_iterations`` and ``_learned`` to divide by."""
    w = metrics["learning"]
    terms = {k: v if k in _SUMMED or k in _COLLECTED else v * w for k, v in metrics.items()}
    return {**terms, "_iterations": jnp.ones((), jnp.float32), "_learned": w}


def reduced(acc: dict) -> dict:
    """The chunk metrics of :func:`_reduce` from the sums of :func:`sum_terms`."""
    n, n_w = acc["_iterations"], jnp.maximum(acc["_learned"], 1.0)

    def one(k, v):
        if k in _SUMMED:
            return v
        return v / n if k in _COLLECTED else v / n_w

    return {k: one(k, v) for k, v in acc.items() if not k.startswith("_")}


def chunk_summary(ts: TrainState, metrics: dict) -> dict:
    """A chunk's reduced ``metrics`` with the state's counters and a finiteness check of
    its agents' parameters."""
    return {**metrics, "params_finite": _all_finite(ts.agent).astype(jnp.float32),
            "env_steps": ts.env_steps, "iteration": ts.iteration}


def _all_finite(tree) -> jax.Array:
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree)
              if jnp.issubdtype(x.dtype, jnp.floating)]
    return jnp.all(jnp.stack(leaves))


def chunk(cfg: TrainConfig, sz: Sizes, spec: PolicySpec, env, ts: TrainState):
    """``iters_per_chunk`` iterations; with the evaluation lanes, the metrics' ``eval_lanes``
    is the evaluation that ended in this chunk (a LaneResult), and this chunk's actor
    enters a slot when it is evaluated (training/eval_lanes.py)."""
    left = None if ts.eval_lanes is None else ts.eval_lanes.left
    body = functools.partial(iteration, cfg, sz, spec, env)
    ts, metrics = jax.lax.scan(body, ts, None, length=cfg.iters_per_chunk)
    out = chunk_summary(ts, _reduce(metrics))
    if left is not None:
        out["eval_lanes"] = lanes_result(ts.eval_lanes, left)
        ts = _begin_evaluation(cfg, env, ts)
    return ts, out


def _begin_evaluation(cfg: TrainConfig, env, ts: TrainState) -> TrainState:
    """The chunk that just ended enters an evaluation lane when it is evaluated (every
    ``eval_every``-th chunk, as the host loop's evaluations)."""
    done = ts.iteration // cfg.iters_per_chunk  # chunks done, this one included
    lanes = lanes_begin(ts.eval_lanes, raw_actor(ts), done - 1, ts.env_steps,
                        env.episode_steps, done % cfg.eval_every == 0)
    return ts.replace(eval_lanes=lanes)


def finish_evaluations(sz: Sizes, spec: PolicySpec, env, ts: TrainState):
    """A chunk's evaluation ticks without its training: (state, the evaluation that ended
    in them, a LaneResult); the host calls it until the evaluations in flight are done."""
    left = ts.eval_lanes.left
    lanes = lanes_ticks(eval_rollout(env, spec), env, ts.eval_lanes, sz.lanes.per_chunk)
    return ts.replace(eval_lanes=lanes), lanes_result(lanes, left)


# ----------------------------------------------------------------------------- assembly
def phys_range(cfg: TrainConfig) -> tuple[jnp.ndarray, jnp.ndarray]:
    lo, hi = param_bounds(cfg.env.physical, cfg.env.randomize)
    return jnp.asarray(lo), jnp.asarray(hi)


def make_train(cfg: TrainConfig, batch_sharding=None, lanes_apart: bool = False) -> Trainer:
    """All pure functions of a configuration; the host loop (training/loop.py) drives them
    chunk by chunk. ``batch_sharding``: see :class:`Sizes` (multi-device data parallelism);
    ``lanes_apart``: the evaluation lanes make all their ticks in their own env step (the
    envs split across devices: concatenating replicated lanes to them would move data
    between the devices every tick)."""
    env = env_for(cfg)
    sz = sizes_of(cfg, env)._replace(batch_sharding=batch_sharding)
    if lanes_apart and sz.lanes is not None:
        sz = sz._replace(lanes=sz.lanes._replace(shared=0))
    spec = spec_for(cfg, env)
    init = functools.partial(init_state, cfg, env, sz)
    chunk_fn = functools.partial(chunk, cfg, sz, spec, env)
    finish = None if sz.lanes is None else functools.partial(finish_evaluations, sz, spec, env)
    return Trainer(cfg, sz, get_method(cfg.method), spec, env, init, chunk_fn,
                   make_evaluate(cfg, env, spec), finish)
