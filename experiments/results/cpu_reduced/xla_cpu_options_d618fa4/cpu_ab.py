"""XLA:CPU options for make train's programs, A/B, one fresh process a reading (the
options are HLMC_XLA_OPTIONS, set by the caller). Run from the repository's root:

    HLMC_XLA_OPTIONS=none python experiments/results/cpu_reduced/xla_cpu_options_d618fa4/cpu_ab.py update
    HLMC_XLA_OPTIONS=--xla_cpu_experimental_ynn_fusion_type= python .../cpu_ab.py chunk

``update``: bench section 2's update program at M = 10, batch 256, 256 x 256, 16 steps a
call (one make-train iteration's update): compile s, the median and min of 7 calls, and
a checksum of the actors after one call. ``chunk``: make train's init and chunk (fast
preset, hybrid_lmc, velocity), compiled together, then three chunks timed, with each
chunk's mean reward (the first chunk has the 10k warm-up steps without updates)."""
import dataclasses
import json
import os
import sys
import time

import jax
import numpy as np

from hybrid_lmc_jax.bench.updates import random_buffer, update_program
from hybrid_lmc_jax.training import loop
from hybrid_lmc_jax.training.compile_ahead import compile_programs
from hybrid_lmc_jax.training.presets import preset


def update() -> dict:
    init, step = update_program(10, 256, (256, 256), 16, 100_000)
    ag = init(jax.random.PRNGKey(0))
    buf = random_buffer(100_000, 15, 1, jax.random.PRNGKey(1))
    t = time.perf_counter()
    c = step.lower(ag, buf, jax.random.PRNGKey(2)).compile()
    comp = time.perf_counter() - t
    out = jax.block_until_ready(c(ag, buf, jax.random.PRNGKey(2)))
    chk = float(sum(np.abs(np.asarray(x, np.float64)).sum()
                    for x in jax.tree_util.tree_leaves(out[0].actor_params)))
    ts = []
    for i in range(7):
        t = time.perf_counter()
        jax.block_until_ready(c(ag, buf, jax.random.PRNGKey(3 + i)))
        ts.append(time.perf_counter() - t)
    return {"compile_s": round(comp, 2), "median_s": round(float(np.median(ts)), 4),
            "min_s": round(min(ts), 4), "checksum": chk}


def chunk() -> dict:
    cfg = preset("fast", method="hybrid_lmc")
    cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, task="velocity"))
    prog = loop.build_program(cfg, loop.make_runs(cfg))
    t = time.perf_counter()
    progs = compile_programs(prog, ("init", "chunk"))
    comp = time.perf_counter() - t
    ts = jax.block_until_ready(progs["init"][0]())
    times, rewards = [], []
    for _ in range(3):
        t = time.perf_counter()
        ts, m = progs["chunk"][0](ts)
        jax.block_until_ready(ts)
        times.append(round(time.perf_counter() - t, 2))
        rewards.append(float(np.mean(np.asarray(m["reward"]))))
    return {"compile_s": round(comp, 1), "chunks_s": times, "reward": rewards}


if __name__ == "__main__":
    rec = {"update": update, "chunk": chunk}[sys.argv[1]]()
    print(json.dumps({"opts": os.environ.get("HLMC_XLA_OPTIONS", "default"),
                      "mode": sys.argv[1], **rec}), flush=True)
