"""Section 2, ``updates``: updates/s of the vmapped ensemble: the trainer's own
``update_phase`` (a ``lax.scan`` of U gradient steps; every member its own minibatch from a
replay buffer of random transitions; SAC actor + twin critics + temperature, Adam) for M
members at batch B; one "update" is one gradient step of every member."""

from __future__ import annotations

import functools
import gc

import jax
import jax.numpy as jnp

from hybrid_lmc_jax import xla_options
from hybrid_lmc_jax.agents import SACConfig, ensemble_init, sac_init
from hybrid_lmc_jax.agents.sac import Transition
from hybrid_lmc_jax.bench.plan import Plan
from hybrid_lmc_jax.bench.timing import (
    Budget,
    block_ready,
    compile_ahead,
    err,
    log,
    median_of,
    timed,
)
from hybrid_lmc_jax.training.buffer import BufferState
from hybrid_lmc_jax.training.trainer import Sizes, TrainConfig, update_phase


def random_buffer(capacity: int, obs_dim: int, act_dim: int, key):
    """A full replay buffer of random transitions (what section 2 updates from)."""
    k = jax.random.split(key, 5)
    data = Transition(
        obs=jax.random.normal(k[0], (capacity, obs_dim)),
        action=jax.random.uniform(k[1], (capacity, act_dim), minval=-1.0, maxval=1.0),
        reward=jax.random.normal(k[2], (capacity,)),
        next_obs=jax.random.normal(k[3], (capacity, obs_dim)),
        discount=(jax.random.uniform(k[4], (capacity,)) > 0.01).astype(jnp.float32))
    return BufferState(data=data, insert_pos=jnp.int32(0), size=jnp.int32(capacity))


def _critic_dtype(plan: Plan) -> str:
    return str(dict(plan.train_overrides).get("critic_dtype", "float32"))


def _flat_updates(plan: Plan) -> bool:
    return bool(dict(plan.train_overrides).get("flat_updates", False))


def update_program(members: int, batch: int, hidden, updates: int, buffer_size: int,
                   critic_dtype: str = "float32", flat_updates: bool = False):
    """(jitted ensemble init, jitted ``trainer.update_phase`` of ``updates`` gradient steps
    of every member at ``batch``): section 2's program, also traced by update_profile.
    ``flat_updates``: ``SACConfig.flat_updates`` (Adam and Polyak on flat buffers)."""
    cfg = TrainConfig(method="hybrid_lmc", members=members, batch_size=batch,
                      grad_steps=updates, buffer_size=buffer_size, num_envs=1, collect_steps=1,
                      sac=SACConfig(hidden=tuple(hidden), critic_dtype=critic_dtype,
                                    flat_updates=flat_updates))
    sz = Sizes(members, 1, 1, 1, 15, 1)
    opts = xla_options.checked()  # the trainer's options (HLMC_XLA_OPTIONS), as its programs
    init = jax.jit(lambda key: ensemble_init(
        functools.partial(sac_init, cfg.sac, obs_dim=15, act_dim=1), key, members),
        compiler_options=opts)
    step = jax.jit(functools.partial(update_phase, cfg, sz), compiler_options=opts)
    return init, step


def section_updates(plan: Plan, budget: Budget) -> dict:
    rows: list[dict] = []
    buffer = block_ready(random_buffer(plan.update_buffer, 15, 1, jax.random.PRNGKey(1)))
    U = plan.updates_per_call
    last_cost = None  # (s per member-sample-update, compile s)
    for batch in plan.batches:
        for m in plan.members:
            if last_cost is not None:
                per, comp = last_cost
                est = comp + (plan.reps + 1) * per * m * batch * U
                if est > budget.left:
                    rows.append({"members": m, "batch": batch, "status": "skipped",
                                 "error": f"estimated {est:.0f} s > {budget.left:.0f} s left"})
                    log(f"2 updates: M={m} batch {batch} skipped (budget)")
                    continue
            try:
                init, step = update_program(m, batch, plan.hidden, U, plan.update_buffer,
                                             _critic_dtype(plan), _flat_updates(plan))
                agent = block_ready(init(jax.random.PRNGKey(m)))
                compiled, c_s = compile_ahead(step, agent, buffer, jax.random.PRNGKey(0))
                state = {"agent": agent, "i": 0}

                def call(compiled=compiled, state=state):
                    state["i"] += 1
                    new, metrics = compiled(state["agent"], buffer,
                                            jax.random.PRNGKey(state["i"]))
                    state["agent"] = new
                    return new, metrics

                first, times, out = timed(call, plan.reps)
                finite = bool(jax.numpy.isfinite(out[1]["critic_loss"]))
                med = median_of(times)
                row = {"members": m, "batch": batch, "hidden": list(plan.hidden),
                       "updates_per_call": U, "compile_s": c_s, "first_call_s": first,
                       "times_s": times, "median_s": med, "updates_per_s": U / med,
                       "member_updates_per_s": m * U / med,
                       "samples_per_s": m * U * batch / med, "s_per_update": med / U,
                       "finite": finite, "status": "ok"}
                last_cost = (med / (m * batch * U), c_s)
                log(f"2 updates: M={m} batch {batch}: compile {c_s:.1f} s, "
                    f"{row['updates_per_s']:,.0f} updates/s")
            except Exception as e:  # noqa: BLE001
                row = {"members": m, "batch": batch, "status": "error", "error": err(e)}
                log(f"2 updates: M={m} batch {batch} failed: {err(e)}")
            state = agent = None
            gc.collect()
            rows.append(row)
    ratios = {}
    lo, hi = min(plan.members), max(plan.members)
    for batch in plan.batches:
        a = next((r for r in rows if r["batch"] == batch and r["members"] == lo
                  and r["status"] == "ok"), None)
        b = next((r for r in rows if r["batch"] == batch and r["members"] == hi
                  and r["status"] == "ok"), None)
        if a and b and hi != lo:
            ratios[str(batch)] = {"members": [lo, hi],
                                  "cost_ratio": b["s_per_update"] / a["s_per_update"]}
    params = {"obs_dim": 15, "act_dim": 1, "hidden": list(plan.hidden),
              "critic_dtype": _critic_dtype(plan), "flat_updates": _flat_updates(plan),
              "updates_per_call": U, "buffer": plan.update_buffer, "reps": plan.reps,
              "what": "trainer.update_phase: lax.scan of U gradient steps; each member its "
                      "own minibatch; SAC actor + twin critics + temperature, Adam",
              "members": list(plan.members), "batches": list(plan.batches)}
    return {"params": params, "rows": rows,
            "summary": {"cost_ratio_max_over_min_members": ratios}}
