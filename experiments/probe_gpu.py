"""A first look at a GPU: env throughput, trainer chunk cost, and a short Hybrid LMC
learning curve against the LQR's RMSE. Writes probe.json to --out. Not a benchmark (see
``hlmc bench``, hybrid_lmc_jax/bench/); it informs the fast preset.

    python experiments/probe_gpu.py --out DIR [--learn-seconds 150]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from hybrid_lmc_jax.envs import EnvConfig, SatyrrEnv  # noqa: E402
from hybrid_lmc_jax.evaluation.metrics import finalize  # noqa: E402
from hybrid_lmc_jax.evaluation.rollout import lqr_policy, make_rollout  # noqa: E402
from hybrid_lmc_jax.training import loop  # noqa: E402
from hybrid_lmc_jax.training.presets import preset  # noqa: E402
from hybrid_lmc_jax.training.trainer import _draw_phys  # noqa: E402


def env_throughput(n, ticks=100, reps=3):
    env = SatyrrEnv(EnvConfig(task="velocity"))

    def run(keys):
        phys = env.phys_batch([env.config.params] * n)
        st = jax.vmap(env.reset_with)(keys, phys)

        def body(s, _):
            return jax.vmap(env.step)(s, jnp.zeros((n, 1))), None

        return jax.lax.scan(body, st, None, length=ticks)[0].obs

    f = jax.jit(run)
    keys = jax.random.split(jax.random.PRNGKey(0), n)
    t = time.perf_counter()
    f(keys).block_until_ready()
    compile_s = time.perf_counter() - t
    times = []
    for r in range(reps):
        keys = jax.random.split(jax.random.PRNGKey(r + 1), n)
        t = time.perf_counter()
        f(keys).block_until_ready()
        times.append(time.perf_counter() - t)
    med = float(np.median(times))
    return {"envs": n, "compile_s": compile_s, "median_s": med,
            "env_steps_per_s": n * ticks / med, "physics_steps_per_s": n * ticks * 5 / med}


def chunk_cost(cfg):
    runs = loop.make_runs(cfg)
    prog = loop.build_program(cfg, runs)
    ts = prog.init()
    t = time.perf_counter()
    ts, m = prog.chunk(ts)
    jax.block_until_ready(m)
    first = time.perf_counter() - t
    times = []
    for _ in range(2):
        t = time.perf_counter()
        ts, m = prog.chunk(ts)
        jax.block_until_ready(m)
        times.append(time.perf_counter() - t)
    med = float(np.median(times))
    steps = cfg.iters_per_chunk * cfg.num_envs * cfg.collect_steps
    upd = cfg.iters_per_chunk * cfg.grad_steps
    return {"num_envs": cfg.num_envs, "grad_steps": cfg.grad_steps, "batch": cfg.batch_size,
            "members": prog.trainer.sizes.members, "first_chunk_s": first, "chunk_s": med,
            "env_steps_per_s": steps / med, "updates_per_s": upd / med}


def lqr_rmse(cfg):
    """The LQR on the trainer's own evaluation trials (same keys as loop.build_program)."""
    env = SatyrrEnv(dataclasses.replace(cfg.env, lqr_in_loop=True))
    run = jax.jit(make_rollout(env, lqr_policy))
    k_phys, k_trials = jax.random.split(jax.random.PRNGKey(10_000 + cfg.seed))
    lo = jnp.asarray(cfg.env.params.as_tuple(), jnp.float32)
    phys = _draw_phys(k_phys, lo, lo, cfg.eval_trials)
    acc, _ = run(None, jax.random.split(k_trials, cfg.eval_trials), phys)
    tm = finalize(jax.device_get(acc), env.episode_steps)
    return float(np.mean(tm.rmse[:, 0])), float(np.mean(tm.ret))


def learn(cfg, seconds, out_dir):
    target_base, lqr_ret = lqr_rmse(cfg)
    runs = loop.make_runs(cfg)
    prog = loop.build_program(cfg, runs)
    ts = prog.init()
    curve, t0 = [], time.perf_counter()
    while time.perf_counter() - t0 < seconds and int(ts.iteration[0]) < prog.trainer.sizes.iterations:
        ts, m = prog.chunk(ts)
        ev = loop.eval_records(prog, ts)[0]
        curve.append({"wall_s": time.perf_counter() - t0, "env_steps": int(m["env_steps"][0]),
                      "alpha": float(m["alpha"][0]), "var_pi": float(m["var_pi"][0]), **ev})
        print(json.dumps(curve[-1]), flush=True)
    return {"lqr_rmse_position": target_base, "lqr_return": lqr_ret, "curve": curve,
            "config": {"num_envs": cfg.num_envs, "grad_steps": cfg.grad_steps,
                       "batch": cfg.batch_size, "collect_steps": cfg.collect_steps}}


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--out", required=True)
    p.add_argument("--learn-seconds", type=float, default=150)
    p.add_argument("--skip-env", action="store_true")
    a = p.parse_args()
    os.makedirs(a.out, exist_ok=True)
    res = {"device": str(jax.devices()[0].device_kind), "jax": jax.__version__}
    print(res, flush=True)
    if not a.skip_env:
        res["env"] = []
        for n in (1024, 4096, 16384):
            res["env"].append(env_throughput(n))
            print(res["env"][-1], flush=True)
    base = preset("fast", method="hybrid_lmc", env=EnvConfig(task="velocity"))
    res["chunks"] = []
    for over in ({}, dict(grad_steps=16, batch_size=256), dict(num_envs=4096, collect_steps=1)):
        c = dataclasses.replace(base, iters_per_chunk=20, **over)
        res["chunks"].append(chunk_cost(c))
        print(res["chunks"][-1], flush=True)
    res["learn"] = learn(dataclasses.replace(base, eval_trials=8), a.learn_seconds, a.out)
    with open(os.path.join(a.out, "probe.json"), "w") as f:
        json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
