"""Batched evaluation rollouts: many trials x physical cases x LQR gains in one jitted call.

A policy is ``policy_apply(params, obs, tau_lqr, key) -> action (1,)`` for one robot (it
is vmapped here); ``params`` is an argument, not a closure, so one compilation serves every
checkpoint. Trials that fall are frozen at their last state (their metrics stop counting,
see :mod:`hybrid_lmc_jax.evaluation.metrics`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from hybrid_lmc_jax.evaluation.metrics import RunningErrors, accumulate, init_errors

PolicyApply = Callable[[object, jax.Array, jax.Array, jax.Array], jax.Array]
SignalsFn = Callable[[object, jax.Array, jax.Array], dict]


def lqr_policy(params, obs, tau_lqr, key) -> jax.Array:
    """The LQR alone: no learned torque (the env adds tau_LQR when lqr_in_loop)."""
    del params, obs, tau_lqr, key
    return jnp.zeros((1,), jnp.float32)


def _freeze(done_before, new, old):
    def pick(n, o):
        mask = jnp.reshape(done_before, done_before.shape + (1,) * (n.ndim - done_before.ndim))
        return jnp.where(mask > 0, o, n)

    return jax.tree_util.tree_map(pick, new, old)


class Trials(NamedTuple):
    """The carry of a batched rollout: the trials' env states, their running sums and
    their action keys (leaves batched over the trials)."""

    state: object
    acc: RunningErrors
    key: jax.Array


class Rollout(NamedTuple):
    """A rollout's pieces for a batch of trials, for callers that step the env themselves
    (the trainer's evaluation lanes step it together with the training envs):
    ``start(params, keys, phys, ...) -> Trials``; ``act(params, trials) -> (actions,
    fusion signals, next keys)``; ``advance(trials, next states, fusion, next keys) ->
    Trials`` (the tick's sums added, fallen trials frozen); ``tick(params, trials) ->
    Trials``: the three of them around the env's step."""

    start: Callable
    act: Callable
    advance: Callable
    tick: Callable


def rollout_parts(env, policy_apply: PolicyApply, signals: SignalsFn | None = None) -> Rollout:
    """The pieces of :func:`make_rollout`'s rollout (arguments as there)."""
    act = jax.vmap(policy_apply, in_axes=(None, 0, 0, 0))
    sig = None if signals is None else jax.vmap(signals, in_axes=(None, 0, 0))

    def start(params, keys, phys, ref_params=None, gains=None, task_id=None, lqr_on=None,
              mask_id=None) -> Trials:
        k_reset, k_act = jax.vmap(lambda k: tuple(jax.random.split(k)))(keys)
        state = jax.vmap(env.reset_with)(k_reset, phys, ref_params, gains, task_id, lqr_on,
                                         mask_id)
        names = None if sig is None else tuple(
            jax.eval_shape(sig, params, state.obs, state.info["tau_lqr"]))
        return Trials(state, init_errors((keys.shape[0],), names), k_act)

    def actions(params, trials: Trials):
        k, kt = jax.vmap(lambda x: tuple(jax.random.split(x)))(trials.key)
        st = trials.state
        a = act(params, st.obs, st.info["tau_lqr"], kt)
        fusion = None if sig is None else sig(params, st.obs, st.info["tau_lqr"])
        return a, fusion, k

    def advance(trials: Trials, nxt, fusion, key) -> Trials:
        acc = accumulate(trials.acc, nxt.metrics, nxt.reward, nxt.done, fusion)
        return Trials(_freeze(trials.acc.fell, nxt, trials.state), acc, key)

    def tick(params, trials: Trials):
        a, fusion, key = actions(params, trials)
        return advance(trials, jax.vmap(env.step)(trials.state, a), fusion, key)

    return Rollout(start, actions, advance, tick)


def make_rollout(env, policy_apply: PolicyApply, n_steps: int | None = None,
                 record: bool = False, signals: SignalsFn | None = None,
                 policy_axes: tuple | None = None):
    """A function ``run(params, keys, phys, ref_params, gains, task_id, lqr_on)`` over a
    leading batch axis.

    keys: (B, 2) PRNG keys (initial lean and, if ref_params is None, reference draws);
    phys: ParamBatch of (B,) arrays; ref_params: batched reference parameters or None;
    gains: (B, 4) LQR gains or None (the env's); task_id: (B,) task indices into the env's
    ``tasks`` or None; lqr_on: (B,) whether tau_LQR is executed, or None (the env's
    config); mask_id: (B,) observation-mask indices into the env's ``obs_masks`` or None.
    Returns (RunningErrors of shape (B,),
    per-tick metrics stacked (T, B) if ``record`` else None). Not jitted: wrap it.

    ``signals`` (e.g. ``policy.fusion_signals(spec)``): ``(params, obs, tau_lqr) -> {name:
    scalar}`` for one robot, evaluated on the observation each action is taken on; given,
    the RunningErrors' ``signals`` sum them with eq. (6)'s terms and tau_phi over the
    alive ticks (:func:`metrics.finalize_signals`); None: no learning signals.

    ``policy_axes``: P rollouts at once, ``jax.vmap(run, in_axes=policy_axes)`` in effect
    (0: the argument has a leading P axis, None: shared; ``params``' entry must be 0 or
    None) with outputs of shape (P, B) and (P, T, B), but with the vmap inside the time
    scan: a vmap of a scan batches the scan's body once per pass of its fixpoint (twice
    here: the running sums start unbatched), the whole env step each time, so this traces
    in about half the time; the P x B robots' env steps are one vmap. The same values.
    """
    steps = env.episode_steps if n_steps is None else n_steps
    parts = rollout_parts(env, policy_apply, signals)
    if policy_axes is not None:
        return _rollout_over_policies(env, parts, steps, record, tuple(policy_axes))

    def run(params, keys, phys, ref_params=None, gains=None, task_id=None, lqr_on=None,
            mask_id=None):
        def tick(trials, _):
            trials = parts.tick(params, trials)  # a fallen trial's state is its last
            return trials, (trials.state.metrics if record else None)

        trials = parts.start(params, keys, phys, ref_params, gains, task_id, lqr_on, mask_id)
        trials, traj = jax.lax.scan(tick, trials, None, length=steps)
        return trials.acc, traj

    return run


_RUN_ARGS = 8  # run(params, keys, phys, ref_params, gains, task_id, lqr_on, mask_id)


def _rollout_over_policies(env, parts: Rollout, steps: int, record: bool, axes: tuple):
    """:func:`make_rollout`'s ``run`` over P policies (``policy_axes``): each tick is the
    P batches' actions and sums, vmapped, around one env step of all P x B robots; the
    scan over ticks is outside."""
    axes = axes + (None,) * (_RUN_ARGS - len(axes))

    def run(*args):
        args = args + (None,) * (_RUN_ARGS - len(args))
        trials = jax.vmap(parts.start, in_axes=axes)(*args)

        def tick(trials, _):
            a, fusion, key = jax.vmap(parts.act, in_axes=(axes[0], 0))(args[0], trials)
            nxt = _flat_step(env, trials.state, a)
            trials = jax.vmap(parts.advance)(trials, nxt, fusion, key)
            return trials, (trials.state.metrics if record else None)

        trials, traj = jax.lax.scan(tick, trials, None, length=steps)
        return trials.acc, jax.tree_util.tree_map(lambda x: jnp.moveaxis(x, 0, 1), traj)

    return run


def _flat_step(env, states, actions):
    """``vmap(vmap(env.step))`` over (P, B) robots as one vmap over P * B: the step's
    trace is batched once (batching the MJX step costs about 2 s a level on a CPU)."""
    lead = actions.shape[:2]
    nxt = jax.vmap(env.step)(*jax.tree_util.tree_map(
        lambda x: x.reshape((lead[0] * lead[1],) + x.shape[2:]), (states, actions)))
    return jax.tree_util.tree_map(lambda x: x.reshape(lead + x.shape[1:]), nxt)


def evaluate(env, policy_apply: PolicyApply, params, keys, phys, ref_params=None, gains=None,
             n_steps=None) -> RunningErrors:
    """One jitted batched evaluation (compiled per env / policy / batch shape)."""
    run = make_rollout(env, policy_apply, n_steps)
    return jax.jit(run)(params, keys, phys, ref_params, gains)[0]
