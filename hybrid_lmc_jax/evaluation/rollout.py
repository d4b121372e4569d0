"""Batched evaluation rollouts: many trials x physical cases x LQR gains in one jitted call.

A policy is ``policy_apply(params, obs, tau_lqr, key) -> action (1,)`` for one robot (it
is vmapped here); ``params`` is an argument, not a closure, so one compilation serves every
checkpoint. Trials that fall are frozen at their last state (their metrics stop counting,
see :mod:`hybrid_lmc_jax.evaluation.metrics`).
"""

from __future__ import annotations

from collections.abc import Callable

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


def make_rollout(env, policy_apply: PolicyApply, n_steps: int | None = None,
                 record: bool = False, signals: SignalsFn | None = None):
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
    """
    steps = env.episode_steps if n_steps is None else n_steps

    def run(params, keys, phys, ref_params=None, gains=None, task_id=None, lqr_on=None,
            mask_id=None):
        b = keys.shape[0]
        reset = jax.vmap(env.reset_with)
        k_reset, k_act = jax.vmap(lambda k: tuple(jax.random.split(k)))(keys)
        state = reset(k_reset, phys, ref_params, gains, task_id, lqr_on, mask_id)
        act = jax.vmap(policy_apply, in_axes=(None, 0, 0, 0))
        sig = None if signals is None else jax.vmap(signals, in_axes=(None, 0, 0))
        names = None if sig is None else tuple(
            jax.eval_shape(sig, params, state.obs, state.info["tau_lqr"]))

        def tick(carry, _):
            st, acc, k = carry
            k, kt = jax.vmap(lambda x: tuple(jax.random.split(x)))(k)
            a = act(params, st.obs, st.info["tau_lqr"], kt)
            fusion = None if sig is None else sig(params, st.obs, st.info["tau_lqr"])
            nxt = jax.vmap(env.step)(st, a)
            acc2 = accumulate(acc, nxt.metrics, nxt.reward, nxt.done, fusion)
            nxt = _freeze(acc.fell, nxt, st)
            return (nxt, acc2, k), (nxt.metrics if record else None)

        carry = (state, init_errors((b,), names), k_act)
        (_, acc, _), traj = jax.lax.scan(tick, carry, None, length=steps)
        return acc, traj

    return run


def evaluate(env, policy_apply: PolicyApply, params, keys, phys, ref_params=None, gains=None,
             n_steps=None) -> RunningErrors:
    """One jitted batched evaluation (compiled per env / policy / batch shape)."""
    run = make_rollout(env, policy_apply, n_steps)
    return jax.jit(run)(params, keys, phys, ref_params, gains)[0]
