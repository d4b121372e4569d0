"""Evaluation lanes (``TrainConfig.eval_in_chunk``): the deterministic evaluation of the
actor at a chunk boundary, stepped inside the following chunks' scan as extra env lanes.

At the end of every evaluated chunk the actor on raw observations (``raw_actor``) enters a
free *slot*: the run's fixed evaluation trials (the same keys and physical draws as
``selection.make_evaluate``: every evaluation starts from the same states, kept in
``EvalLanes.start``) with that actor. Each slot then makes ``episode_steps`` evaluation
ticks, ``LaneSchedule.per_iter`` per iteration: the first ``shared`` of them (one per
collection tick) in the same vmapped ``env.step`` as the training envs, their lanes
concatenated, the rest (only where a chunk has fewer ticks than an evaluation needs
within ``MAX_EVAL_CHUNKS`` chunks) on their own. An evaluation therefore ends within
``LaneSchedule.chunks`` <= ``MAX_EVAL_CHUNKS`` chunks of its start, at most one a chunk
(they start at distinct boundaries), and ``LaneSchedule.slots`` are in flight at once.
A chunk's metrics carry the evaluation that ended in it (:class:`LaneResult`: its running
sums, the actor it evaluated, the chunk and env steps that actor came from); the host
keeps the best and writes the records (``pending_evals.LaneEvals``). A slot that is free
or done is still stepped (static shapes) but keeps its state and sums.

The evaluation ticks are those of ``make_rollout``'s scan (its :class:`Rollout` pieces),
only interleaved with training; they use no training key, so the training is the same
computation with the lanes as without them (its rounding is not: a wider vmap of the env
step vectorizes differently, docs/design.md's "Best model").
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from hybrid_lmc_jax.evaluation.rollout import Rollout, Trials

MAX_EVAL_CHUNKS = 10
"""An evaluation ends within this many chunks of its start (more evaluation ticks per
collection tick where a chunk is short): the slots, and the lag of the best model and of
the records, stay bounded."""


class LaneSchedule(NamedTuple):
    per_iter: int  # evaluation ticks per iteration
    # of them stepped with the training envs: one per collection tick (0 when the envs
    # are split across devices: trainer.make_train's lanes_apart)
    shared: int
    per_chunk: int  # evaluation ticks per chunk
    chunks: int  # chunks an evaluation spans: ceil(episode_steps / per_chunk)
    slots: int  # evaluations in flight at once


def schedule_of(iters_per_chunk: int, collect_steps: int, eval_every: int,
                episode_steps: int) -> LaneSchedule:
    """One evaluation tick per collection tick, or the fewest more (a whole number per
    collection tick) that end an evaluation within MAX_EVAL_CHUNKS chunks."""
    ticks = iters_per_chunk * collect_steps
    per_tick = -(-episode_steps // (ticks * MAX_EVAL_CHUNKS))
    chunks = -(-episode_steps // (per_tick * ticks))
    # an evaluation starting at a boundary is in flight at the next chunks - 1 ones too
    return LaneSchedule(per_tick * collect_steps, collect_steps, per_tick * ticks, chunks,
                        (chunks - 1) // eval_every + 1)


@struct.dataclass
class EvalLanes:
    actor: Any  # (S, ...) the actor each slot evaluates
    trials: Trials  # (S, T, ...) each slot's rollout of the run's T trials
    left: jax.Array  # (S,) int32: evaluation ticks left; 0: free (or just done)
    chunk: jax.Array  # (S,) int32: the chunk (0-based) whose actor the slot evaluates
    env_steps: jax.Array  # (S,) int32: the env steps that chunk ended at
    start: Trials  # (T, ...) where every evaluation starts


class LaneResult(NamedTuple):
    """The evaluation that ended in a chunk (``done`` False: none did; the rest is then a
    slot's stale content)."""

    done: jax.Array
    chunk: jax.Array
    env_steps: jax.Array
    acc: Any  # RunningErrors over the trials
    actor: Any


def lanes_init(start: Trials, actor, slots: int) -> EvalLanes:
    """``slots`` free slots (holding valid states: a free slot is stepped too)."""
    def rep(x):
        return jnp.broadcast_to(x, (slots,) + x.shape)

    zeros = jnp.zeros((slots,), jnp.int32)
    return EvalLanes(jax.tree_util.tree_map(rep, actor), jax.tree_util.tree_map(rep, start),
                     zeros, zeros, zeros, start)


def lanes_act(rollout: Rollout, lanes: EvalLanes):
    """Every slot's actions (S, T, act_dim), fusion signals and next keys."""
    return jax.vmap(rollout.act)(lanes.actor, lanes.trials)


def lanes_advance(rollout: Rollout, lanes: EvalLanes, nxt, fusion, keys) -> EvalLanes:
    """One evaluation tick of the slots in flight, from their next states ``nxt``."""
    new = jax.vmap(rollout.advance)(lanes.trials, nxt, fusion, keys)
    live = lanes.left > 0

    def pick(n, o):
        return jnp.where(live.reshape(live.shape + (1,) * (n.ndim - 1)), n, o)

    return lanes.replace(trials=jax.tree_util.tree_map(pick, new, lanes.trials),
                         left=jnp.maximum(lanes.left - 1, 0))


def lanes_ticks(rollout: Rollout, env, lanes: EvalLanes, n: int) -> EvalLanes:
    """``n`` evaluation ticks of the slots alone (a scan; none when n is 0)."""
    if n == 0:
        return lanes

    def tick(ln, _):
        a, fusion, keys = lanes_act(rollout, ln)
        nxt = jax.vmap(jax.vmap(env.step))(ln.trials.state, a)
        return lanes_advance(rollout, ln, nxt, fusion, keys), None

    return jax.lax.scan(tick, lanes, None, length=n)[0]


def step_with_lanes(env, states, actions, lane_states, lane_actions):
    """One vmapped ``env.step`` of the training envs (N, ...) and the lanes (S, T, ...):
    (the envs' next states, the lanes' next states)."""
    n, lead = actions.shape[0], lane_actions.shape[:2]

    def flat(x):  # (S, T, ...) -> (S * T, ...): a leaf may have no elements
        return x.reshape((lead[0] * lead[1],) + x.shape[2:])

    both = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, flat(b)]), states,
                                  lane_states)
    nxt = jax.vmap(env.step)(both, jnp.concatenate([actions, flat(lane_actions)]))
    return (jax.tree_util.tree_map(lambda x: x[:n], nxt),
            jax.tree_util.tree_map(lambda x: x[n:].reshape(lead + x.shape[1:]), nxt))


def lanes_result(lanes: EvalLanes, left_before: jax.Array) -> LaneResult:
    """The evaluation that ended since the slots had ``left_before`` ticks left."""
    ended = (left_before > 0) & (lanes.left == 0)
    i = jnp.argmax(ended)

    def take(x):
        return x[i]

    return LaneResult(jnp.any(ended), lanes.chunk[i], lanes.env_steps[i],
                      jax.tree_util.tree_map(take, lanes.trials.acc),
                      jax.tree_util.tree_map(take, lanes.actor))


def lanes_begin(lanes: EvalLanes, actor, chunk, env_steps, ticks: int, due) -> EvalLanes:
    """Where ``due``: the evaluation of ``actor`` (of 0-based ``chunk``, ended at
    ``env_steps``) over ``ticks`` ticks enters the first free slot."""
    slot = jnp.argmax(lanes.left == 0)

    def put(x, v):
        return x.at[slot].set(jnp.where(due, v, x[slot]))

    def put_tree(xs, vs):
        return jax.tree_util.tree_map(put, xs, vs)

    return lanes.replace(actor=put_tree(lanes.actor, actor),
                         trials=put_tree(lanes.trials, lanes.start),
                         left=put(lanes.left, ticks), chunk=put(lanes.chunk, chunk),
                         env_steps=put(lanes.env_steps, env_steps))
