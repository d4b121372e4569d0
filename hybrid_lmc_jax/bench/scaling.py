"""Section 6, ``scaling`` (run on request, ``--sections 6 --devices N``): strong scaling of
env physics (envs split), multi-seed training (runs split) and an LQR sweep (grid points x
trials split) over 1, 2, 4, ... of the first N devices."""

from __future__ import annotations

import jax
import numpy as np

from hybrid_lmc_jax.bench.physics import _env_program
from hybrid_lmc_jax.bench.plan import Plan, train_config
from hybrid_lmc_jax.bench.timing import Budget, err, log, median_of, threaded, timed
from hybrid_lmc_jax.envs import EnvConfig, SatyrrEnv
from hybrid_lmc_jax.evaluation.evaluate import split_batch
from hybrid_lmc_jax.evaluation.rollout import lqr_policy
from hybrid_lmc_jax.evaluation.sweep import grid, run_sweep
from hybrid_lmc_jax.robot import get_case
from hybrid_lmc_jax.training import loop


def _device_counts(n: int) -> list[int]:
    counts, d = [], 1
    while d <= n:
        counts.append(d)
        d *= 2
    return counts + ([n] if counts[-1] != n else [])


def _scaling_rows(what, unit, work, counts, run, budget, reps) -> list[dict]:
    """Time ``run(d) -> (compiled call)`` for every device count d; rate = work / median."""
    rows, base = [], None
    for d in counts:
        if budget.left < 10:
            rows.append({"what": what, "devices": d, "status": "skipped (budget)"})
            continue
        try:
            call = run(d)
            _, times, _ = timed(call, reps)
            med = median_of(times)
            rate = work / med
            base = rate if d == 1 else base
            eff = rate / (d * base) if base else None
            rows.append({"what": what, "devices": d, "rate": rate, "unit": unit,
                         "median_s": med, "times_s": times, "efficiency": eff,
                         "status": "ok"})
            log(f"6 scaling: {what} on {d} device(s): {rate:,.0f} {unit}")
        except Exception as e:  # noqa: BLE001 - record and go on
            rows.append({"what": what, "devices": d, "status": "error", "error": err(e)})
    return rows


def section_scaling(plan: Plan, budget: Budget) -> dict:
    """Env physics (envs split), multi-seed training (runs split) and an LQR sweep (grid
    points x trials split) on 1, 2, 4, ... of the first ``--devices`` devices."""
    n_dev = plan.devices if plan.devices > 1 else len(jax.devices())
    counts = _device_counts(n_dev)
    n_envs, ticks = (64, 5) if plan.quick else (16_384, 100)
    env = SatyrrEnv(EnvConfig(task="velocity", params=get_case("case1")))
    prog_env = _env_program(env, ticks)
    reset = jax.jit(jax.vmap(env.reset_with))
    state0 = reset(jax.random.split(jax.random.PRNGKey(0), n_envs),
                   env.phys_batch([get_case("case1")] * n_envs))

    def env_run(d):
        st, _ = split_batch(state0, d)
        compiled = prog_env.lower(st).compile()
        return lambda: compiled(st)

    rows = _scaling_rows(f"env, {n_envs:,} envs", "physics steps/s",
                         n_envs * ticks * env.n_substeps, counts, env_run, budget, plan.reps)
    seeds = 2 * n_dev if plan.quick else 4 * n_dev
    cfg = train_config(plan, "hybrid_lmc")
    runs = loop.make_runs(cfg, seeds)

    def train_run(d):
        prog = loop.build_program(cfg, runs, devices=d)
        ts = prog.init()
        return threaded(prog.chunk.lower(ts).compile(), ts)

    per_chunk = cfg.iters_per_chunk * cfg.num_envs * cfg.collect_steps * seeds
    rows += _scaling_rows(f"training, {seeds} seeds of hybrid_lmc", "env steps/s", per_chunk,
                          counts, train_run, budget, plan.reps)
    points = grid((4.05, 8.05, 14.05), (0.9, 1.0, 1.3), (1.0,), (0.0,)) if plan.quick else \
        grid(tuple(np.linspace(3, 15, 10)), tuple(np.linspace(0.8, 1.4, 10)), (1.0, 1.3),
             (0.0,))
    sweep_cfg = EnvConfig(task="velocity", episode_time=2.0 if plan.quick else 10.0)
    trials = 2 if plan.quick else 5

    def sweep_run(d):
        run_sweep(sweep_cfg, lqr_policy, None, points, trials, devices=d)  # compile
        return lambda: run_sweep(sweep_cfg, lqr_policy, None, points, trials, devices=d)

    rows += _scaling_rows(f"LQR sweep, {len(points)} points x {trials} trials",
                          "trials/s", len(points) * trials, counts, sweep_run, budget,
                          plan.reps)
    top = {r["what"]: r.get("efficiency") for r in rows
           if r.get("devices") == counts[-1] and r.get("status") == "ok"}
    return {"params": {"available": len(jax.devices()), "device_counts": counts,
                       "what": "Training splits the runs (seeds) across devices; the env "
                       "rollout splits its envs; the sweep its points x trials."},
            "rows": rows, "summary": {"devices": counts[-1], "efficiency_at_max": top}}
