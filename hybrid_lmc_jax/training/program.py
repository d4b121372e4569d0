"""The jitted programs of a set of runs (:class:`Program`): init, chunk, evaluation and
best-actor bookkeeping, vmapped over the runs and laid out on the devices
(:mod:`hybrid_lmc_jax.training.sharding`); cached, so the same device configuration
compiles once."""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from hybrid_lmc_jax import xla_options
from hybrid_lmc_jax.training.memory import check_fits, tree_bytes
from hybrid_lmc_jax.training.runs import Run, check_runs, run_arrays
from hybrid_lmc_jax.training.selection import keep_best, keep_best_of, raw_actor
from hybrid_lmc_jax.training.sharding import (
    layout_of,
    minibatch_sharding,
    resolve_devices,
    state_sharding,
)
from hybrid_lmc_jax.training.trainer import (
    TrainConfig,
    Trainer,
    make_train,
    resolved_members,
    sizes_of,
)


class Program(NamedTuple):
    trainer: Trainer
    runs: list[Run]
    init: object  # jitted: () -> TrainState batched over runs
    chunk: object  # jitted: TrainState -> (TrainState, metrics)
    evaluate: object  # jitted: TrainState -> eval RunningErrors batched over runs
    devices: int = 1
    sharding: object = None  # the TrainState's shardings (see state_sharding)
    layout: str = "single"  # single, runs, envs or members (see layout_of)
    keep_best: object = None  # jitted: (TrainState, scores (runs,)) -> TrainState
    # jitted: (TrainState, actors stacked (eval_batch, runs, ...)) -> RunningErrors
    # (eval_batch, runs, ...): the evaluation of several chunks' actors in one program
    evaluate_many: object = None
    # jitted: (TrainState, actor (runs, ...), env_steps (runs,), scores (runs,)) -> TrainState
    keep_snapshot: object = None
    # TrainConfig.eval_in_chunk: jitted TrainState -> (TrainState, LaneResult), the
    # evaluation lanes stepped a chunk's ticks without training (trainer.finish_evaluations)
    finish: object = None


# Fields that only the host loop reads: programs differing in them compile the same
# (eval_every too, unless the evaluation lanes start in the chunk: host_only).
_HOST_ONLY = {"total_steps": 1, "eval_every": 1, "checkpoint_every": 1,
              "checkpoint_buffer": True, "eval_batch": 1}


def host_only(cfg: TrainConfig) -> dict:
    """The host-only fields of ``cfg`` (normalized in the programs' cache key)."""
    if cfg.eval_in_chunk:
        return {k: v for k, v in _HOST_ONLY.items() if k != "eval_every"}
    return _HOST_ONLY


def build_program(cfg: TrainConfig, runs: list[Run], devices: int | None = None,
                  layout: str = "auto") -> Program:
    """The jitted program of ``runs`` (cached: same device config -> same compilation),
    on the first ``devices`` devices (default: all) laid out as ``layout`` (see
    :func:`state_sharding`)."""
    key = dataclasses.replace(cfg, **host_only(cfg))
    prog = _build_program(key, tuple(runs), resolve_devices(devices), layout)
    # the cached trainer was built for the normalized host-only fields: it gets the real
    # config back, and the sizes (chunks) of its total_steps
    trainer = prog.trainer._replace(config=cfg, sizes=sizes_of(cfg, prog.trainer.env))
    return prog._replace(trainer=trainer, runs=list(runs))


@functools.lru_cache(maxsize=8)
def _build_program(cfg: TrainConfig, runs: tuple[Run, ...], n_dev: int = 1,
                   layout: str = "auto") -> Program:
    check_runs(cfg, list(runs))
    opts = xla_options.checked()  # a bad HLMC_XLA_OPTIONS fails before any tracing
    members = resolved_members(cfg)
    layout = layout_of(n_dev, len(runs), cfg.num_envs, members, layout)
    tr = make_train(cfg, minibatch_sharding(layout, n_dev, cfg.batch_size),
                    lanes_apart=layout in ("envs", "members"))
    args = init_args(cfg, runs)
    eval_keys = args[-1]

    def init_fn():
        return over_runs(tr.init, len(runs))(*args)

    sharding = state_sharding(jax.eval_shape(init_fn), n_dev, len(runs), cfg.num_envs,
                              members, layout)
    init = jax.jit(init_fn, out_shardings=sharding, compiler_options=opts)
    # chunk and keep donate their TrainState: its buffers become the result's, so a
    # training holds one state (not the old and the new) and the replay buffer is
    # updated in place; the caller must not use the state it passed in
    chunk = jax.jit(over_runs(tr.chunk, len(runs)), in_shardings=(sharding,),
                    out_shardings=(sharding, None), donate_argnums=0, compiler_options=opts)
    ev = tr.evaluate  # already over the runs
    evaluate = jax.jit(lambda ts: ev(raw_actor(ts), ts.phys_lo, ts.phys_hi,
                                     ts.task_id, ts.lqr_on, ts.mask_id, eval_keys),
                       in_shardings=(sharding,), compiler_options=opts)
    keep = jax.jit(over_runs(keep_best, len(runs)), in_shardings=(sharding, None),
                   out_shardings=sharding, donate_argnums=0, compiler_options=opts)
    ev_many = _over_actors(ev)  # over the kept actors
    evaluate_many = jax.jit(lambda ts, actors: ev_many(
        actors, ts.phys_lo, ts.phys_hi, ts.task_id, ts.lqr_on, ts.mask_id, eval_keys),
        in_shardings=(sharding, None), compiler_options=opts)
    keep_snapshot = jax.jit(over_runs(keep_best_of, len(runs)),
                            in_shardings=(sharding, None, None, None),
                            out_shardings=sharding, donate_argnums=0, compiler_options=opts)
    finish = None if tr.finish_evals is None else jax.jit(
        over_runs(tr.finish_evals, len(runs)), in_shardings=(sharding,),
        out_shardings=(sharding, None), donate_argnums=0, compiler_options=opts)
    return Program(tr, list(runs), init, chunk, evaluate, n_dev, sharding, layout, keep,
                   evaluate_many, keep_snapshot, finish)


def init_args(cfg: TrainConfig, runs) -> tuple:
    """The trainer's init arguments for ``runs``, stacked over them: the seeds' keys, the
    physical ranges, the task, LQR and mask ids, and the evaluation keys (the last)."""
    task_id, lqr_on, mask_id = run_arrays(cfg, list(runs))
    return (jnp.stack([jax.random.PRNGKey(r.seed) for r in runs]),
            jnp.asarray([r.phys_lo for r in runs], jnp.float32),
            jnp.asarray([r.phys_hi for r in runs], jnp.float32), task_id, lqr_on, mask_id,
            jnp.stack([jax.random.PRNGKey(10_000 + r.seed) for r in runs]))


def over_runs(fn, n_runs: int):
    """``jax.vmap(fn)`` over the runs' leading axis; for one run, ``fn`` of that run with
    the axis taken off and put back, the same computation without a batching pass over
    it: the trace of a one-run chunk (a training's default) takes about 60 % of the
    vmapped one's (docs/design.md, "Tracing")."""
    if n_runs != 1:
        return jax.vmap(fn)

    @functools.wraps(fn)
    def one(*args):
        out = fn(*jax.tree_util.tree_map(lambda x: x[0], args))
        return jax.tree_util.tree_map(lambda x: x[None], out)

    return one


def _over_actors(ev):
    """``jax.vmap(ev, in_axes=(0,) + (None,) * 6)`` for an evaluation ``ev`` over runs:
    A actors of every run (leaves (A, R, ...)) as A x R runs of one ``ev``, its results
    (A, R, ...)."""
    def many(actors, *per_run):
        a = jax.tree_util.tree_leaves(actors)[0].shape[0]
        flat = jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), actors)
        tiled = jax.tree_util.tree_map(
            lambda x: jnp.broadcast_to(x, (a,) + x.shape).reshape((-1,) + x.shape[1:]), per_run)
        out = ev(flat, *tiled)
        return jax.tree_util.tree_map(lambda x: x.reshape((a, -1) + x.shape[1:]), out)

    return many


def state_spec(prog: Program):
    """The TrainState's shapes, dtypes and shardings, without allocating it."""
    return jax.tree_util.tree_map(
        lambda s, sh: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=sh),
        jax.eval_shape(prog.init), prog.sharding)


def memory_plan(prog: Program) -> str:
    """Check, before anything is allocated, that the runs' state fits the device."""
    shapes = jax.eval_shape(prog.init)
    items = {"replay buffer": tree_bytes(shapes.buffer), "agents": tree_bytes(shapes.agent),
             "env states": tree_bytes(shapes.env_state)}
    if shapes.eval_lanes is not None:
        items["evaluation lanes"] = tree_bytes(shapes.eval_lanes)
    return check_fits(items)
